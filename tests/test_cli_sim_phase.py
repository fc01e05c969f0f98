"""`smcrt sim` with a loop in a phased task (regression: it crashed in the metrics with
``band must be a finite number >= 0, got nan``)."""

import json

from tests.config.cli import smcrt

SLOW = ("--set", "scan.tasks={main: {}, slow: {period: 1.0, phase: 1}}",
        "--set", "loops.TIC101.task=slow")


def test_sim_with_a_loop_in_a_phased_task_reports_its_phases():
    out = smcrt("sim", "config/examples/bumptest-tank.yaml", *SLOW, "--json")
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stderr
    phases = json.loads(out.stdout)["loops"]["TIC101"]["phases"]
    assert [p["name"] for p in phases] == ["start", "set-point step", "load step"]
    for p in phases:
        assert p["iae"] is not None and p["settling_band"] is not None, p
        assert "note" not in p          # every sample of the loop's own executions has a PV
    step = phases[1]
    assert step["phase"] == "setpoint" and step["overshoot_pct"] > 0
    assert step["settling_time"] is not None


def test_sim_table_with_a_loop_in_a_phased_task():
    out = smcrt("sim", "config/examples/bumptest-tank.yaml", *SLOW)
    assert out.returncode == 0, out.stderr
    assert "set-point step" in out.stdout and "load step" in out.stdout
