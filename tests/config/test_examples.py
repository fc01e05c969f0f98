"""The shipped examples validate; the paper examples run in ``sim``; ``sim`` is deterministic;
``run`` of a sim example runs in real time and stops cleanly on SIGTERM."""

from __future__ import annotations

import json
import signal
import time

import pytest

from runtime.config import load_config
from tests.config.cli import EXAMPLES, REPO, run_inprocess, smcrt_process

CONFIGS = sorted(p for p in EXAMPLES.glob("*.yaml")
                 if not p.name.endswith((".scenario.yaml", ".plant.yaml", ".faults.yaml")))
SCENARIOS = sorted(EXAMPLES.glob("*.scenario.yaml"))
SPECS = sorted(EXAMPLES.glob("*.plant.yaml"))
PAPER = [p for p in CONFIGS if p.name.startswith("paper-")]


def test_the_examples_are_there():
    names = {p.name for p in CONFIGS}
    assert {"paper-4.1-imsmc.yaml", "paper-4.2-tdsmc.yaml", "paper-4.3-spsmc.yaml",
            "modbus-sil.yaml", "can-sil.yaml", "canopen-cia401.yaml", "ratio.yaml",
            "gain-schedule.yaml"} <= names


TEMPLATES = sorted((REPO / "config" / "templates").glob("*.yaml"))


@pytest.mark.parametrize("path", TEMPLATES, ids=[p.stem for p in TEMPLATES])
def test_field_template_validates(path, capsys):
    """config/templates/ holds field configurations (a real PLC, a real CAN bus): they are
    checked here; the examples in config/examples/ also run (test_examples_sil.py and below)."""
    rc, out, err = run_inprocess(capsys, "validate", str(path.relative_to(REPO)))
    assert rc == 0, err
    assert out.startswith("OK ")


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_example_validates(path, capsys):
    rc, out, err = run_inprocess(capsys, "validate", str(path.relative_to(REPO)))
    assert rc == 0, err
    assert out.startswith("OK ")
    assert "loops:" in out


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_example_scenario_loads_against_its_config(path):
    from runtime.config.scenario import load_scenario
    cfg = load_config(EXAMPLES / path.name.replace(".scenario.yaml", ".yaml"))
    assert load_scenario(path, cfg).events


@pytest.mark.parametrize("path", SPECS, ids=[p.stem for p in SPECS])
def test_example_simulator_spec_serves_a_driver_of_its_config(path):
    """The simulator reads the runtime's own file and serves one of its drivers (in lockstep
    with it when the driver has ``lockstep``); every input of the driver is a plant's sensor
    or a signal a fallback PLC publishes (``plc``: its track and in-control signals)."""
    from sim_plant.cli import build_device, load_spec
    spec = load_spec(path)
    cfg = load_config(path.parent / spec["runtime_config"])
    (section,) = [k for k in ("modbus", "can") if spec.get(k)]
    import yaml
    driver = yaml.safe_load(path.read_text())[section]["driver"]     # {driver: NAME}
    assert spec[section].get("lockstep") == cfg.drivers[driver].section.get("lockstep")
    device = build_device(spec["device"], cfg.period)
    published = {p[k] for p in spec.get("plc") or () for k in ("track", "in_control")}
    assert {c.y for c in device.channels} | published == set(cfg.drivers[driver].inputs)


def test_validate_json_summary(capsys):
    rc, out, _ = run_inprocess(capsys, "validate", "config/templates/modbus-tcp.yaml", "--json")
    assert rc == 0
    s = json.loads(out)
    assert s["drivers"] == {"plc": "modbus_tcp"}
    assert s["points"] == {"inputs": 2, "outputs": 1}
    assert s["tasks"]["slow"]["divisor"] == 5           # 1 s on the 0.2 s base scan
    assert s["loops"]["LIC101"]["period"] == pytest.approx(1.0)
    assert any(f.endswith("devices/tank-plc.yaml") for f in s["files"])


@pytest.mark.parametrize("path", PAPER, ids=[p.stem for p in PAPER])
def test_paper_example_runs_in_sim(path, capsys):
    rc, out, err = run_inprocess(capsys, "sim", str(path.relative_to(REPO)), "--duration", "30",
                                 "--json")
    assert rc == 0, err
    res = json.loads(out)
    assert res["duration"] == pytest.approx(30.0)
    cfg = load_config(path)
    assert set(res["loops"]) == set(cfg.loops)
    for name, loop in res["loops"].items():
        sp = loop["phases"][0]
        assert sp["phase"] == "setpoint"
        assert sp["iae"] > 0
        assert loop["final"]["mode"] == "auto"


def test_paper_41_full_scenario_matches_the_paper_harness(capsys):
    """The config-built loop gives the figures of docs/paper-reproduction.md (case 4.1,
    IM-SMC, equations, predictor reading): IAE 8.166 on the set point, 1.565 on the load."""
    rc, out, _ = run_inprocess(capsys, "sim", "config/examples/paper-4.1-imsmc.yaml", "--json")
    assert rc == 0
    sp, load = json.loads(out)["loops"]["tic1"]["phases"]
    assert sp["iae"] == pytest.approx(8.166, abs=2e-3)
    assert load["iae"] == pytest.approx(1.565, abs=2e-3)
    assert sp["overshoot_pct"] == pytest.approx(11.05, abs=0.1)


def test_sim_table_output(capsys):
    rc, out, _ = run_inprocess(capsys, "sim", "config/examples/paper-4.1-imsmc.yaml",
                               "--duration", "20")
    assert rc == 0
    assert "IAE" in out and "set-point step" in out and "tic1 at the end: auto" in out


def test_sim_is_bit_identical_across_runs(tmp_path, capsys):
    outs = []
    for i in range(2):
        f = tmp_path / f"trend{i}.csv"
        rc, out, _ = run_inprocess(capsys, "sim", "config/examples/paper-4.3-spsmc.yaml",
                                   "--duration", "90", "--out", str(f), "--json")
        assert rc == 0
        outs.append((f.read_bytes(), json.loads(out)["loops"]))
    assert outs[0][0] == outs[1][0]
    assert outs[0][1] == outs[1][1]
    lines = outs[0][0].decode().splitlines()
    assert lines[0] == "t,utc,loop,sp,pv,op,mode,quality,limited,fallback,pv_unit,op_unit"
    assert len(lines) == 1 + 2 * int(90 / 0.05)      # every scan, both loops


def test_sim_refuses_a_config_with_real_drivers(capsys):
    rc, _, err = run_inprocess(capsys, "sim", "config/templates/modbus-tcp.yaml",
                               "--duration", "1")
    assert rc == 2
    assert "plc (modbus_tcp)" in err


def test_run_sim_example_in_real_time_and_stop_on_sigterm(tmp_path):
    cfg = tmp_path / "run.yaml"
    text = (EXAMPLES / "paper-4.1-imsmc.yaml").read_text()
    text = text.replace("sim:\n  scenario: paper-4.1-imsmc.scenario.yaml\n", "")
    text += (f"trend: {{path: {tmp_path / 'trend.csv'}}}\n"
             f"retain: {{path: {tmp_path / 'retain.json'}, period: 0.2}}\n")
    text = text.replace("initial_sp: 0.0", "initial_sp: 1.0")
    cfg.write_text(text)
    p = smcrt_process("run", str(cfg), "--status-every", "0.5")
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "trend.csv").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)             # about a second of real-time scanning
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert "SIGTERM received" in err
    assert "outputs at safe values, drivers closed" in err
    rows = (tmp_path / "trend.csv").read_text().splitlines()
    assert rows[0].startswith("t,utc,loop,sp,pv,op")
    assert len(rows) > 5
    assert all(r.split(",")[1].endswith("Z") for r in rows[1:])    # real time: UTC stamped
    ops = [float(r.split(",")[5]) for r in rows[1:]]
    # cold start in AUTO at SP 1 from rest: the law starts bumplessly from OP 0 and moves the
    # output towards the set point
    assert ops[0] == pytest.approx(0.0, abs=1e-12) and ops[-1] > 0.01
    from runtime.retain import RetainStore
    state = RetainStore(tmp_path / "retain.json").load()
    assert state["loops"]["tic1"]["mode"] == "auto"
    assert state["loops"]["tic1"]["sp"] == 1.0


def test_run_with_duration_exits_zero(capsys, tmp_path):
    rc, _, err = run_inprocess(capsys, "run", "config/examples/paper-4.2-tdsmc.yaml",
                               "--duration", "0.3", "--status-every", "0")
    assert rc == 0


SIM_ONLY = [p for p in CONFIGS
            if all(d.kind == "sim" for d in load_config(p).drivers.values())]


@pytest.mark.parametrize("path", SIM_ONLY, ids=[p.stem for p in SIM_ONLY])
def test_every_simulated_example_runs_in_sim(path, capsys):
    """Every example on the built-in simulated plant runs as shipped (the SIL and CANopen
    examples, which need a peer, run in test_examples_sil.py)."""
    rc, out, err = run_inprocess(capsys, "sim", str(path.relative_to(REPO)), "--duration", "5",
                                 "--json")
    assert rc == 0, err
    res = json.loads(out)
    assert set(res["loops"]) == set(load_config(path).loops)
    assert all(loop["final"]["quality"] == "good" for loop in res["loops"].values())
