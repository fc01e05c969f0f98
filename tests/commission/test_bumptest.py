"""``smcrt bumptest`` against the simulator: identification within 5 %, a proposal that
validates and runs, the abort paths (band, bad PV, step outside the limits, SIGINT) restoring
the output and mode, ``--write`` with a backup, and the command end to end in a subprocess.

The restore is checked on the trend the runtime itself wrote (``--trend``), not only on the
command's own report."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess

import pytest

from runtime.cli.main import main as smcrt_main
from runtime.config import load_config
from runtime.trend import read_trend
from tests.commission.helpers import (
    EQ36_PLANT, FOPTD_PLANT, REPO, run, smcrt, smcrt_argv, write,
)


def rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


def last(trend, loop="tic1"):
    c = trend[loop]
    return {k: c[k][-1] for k in ("t", "op", "mode")}


def test_foptd_plant_recovered_within_5_percent_and_proposal_validates_and_runs(tmp_path,
                                                                                capsys):
    cfg = write(tmp_path, FOPTD_PLANT)
    before = cfg.read_text()
    trend = tmp_path / "trend.csv"
    rc, doc, err = run(capsys, str(cfg), "--loop", "tic1", "--lockstep", "--step", "10",
                       "--trend", str(trend), "--json")
    assert rc == 0, err
    m = doc["identification"]["model"]
    assert rel(m["gain"], 2.0) < 0.05
    assert rel(m["tau"], 3.0) < 0.05
    assert rel(m["dead_time"], 4.0) < 0.05
    assert doc["identification"]["r_squared"] > 0.999
    rec = doc["record"]
    assert rec["status"] == "ok" and rec["du"] == pytest.approx(2.0)   # 10 % of [0, 20]
    assert rec["restored"] == {**rec["restored"], "op": 10.0, "mode": "auto", "ok": True}
    # the runtime's own trend: MANUAL during the test, the step, then AUTO at OP 10 again
    tr = read_trend(trend)["tic1"]
    assert "MANUAL" in tr["mode"] and max(tr["op"]) == pytest.approx(12.0)
    assert last(read_trend(trend))["mode"] == "AUTO"
    assert last(read_trend(trend))["op"] == pytest.approx(10.0, abs=1e-9)
    # the proposal: beside the config, the model as identified, the law's tuning
    prop = tmp_path / "plant.tic1.proposal.yaml"
    assert doc["proposal"]["path"] == str(prop)
    assert cfg.read_text() == before                     # never overwritten without --write
    new = load_config(prop)
    pm = new.loops["tic1"].model
    assert pm.gain == pytest.approx(m["gain"], rel=1e-5)
    assert pm.tau == pytest.approx(m["tau"], rel=1e-5)
    assert pm.dead_time == pytest.approx(m["dead_time"], rel=1e-5)
    assert new.loops["tic1"].tuning == pytest.approx(doc["tuning"]["imsmc"]["params"], rel=1e-9)
    text = prop.read_text()
    assert "# a first guess" not in text                 # the old value's comment went
    assert "eq 17" in text and "eq 19" in text and "NRMSE" in text
    assert "tdsmc:" in text and "smith_pid:" in text     # alternatives for an FOPTD model
    # the robustness ranking of the laws on the identified model, in the JSON and the file
    ranking = doc["ranking"]
    assert ranking["nominal"][:1] and set(ranking["nominal"]) == set(ranking["robust"])
    assert {"imsmc", "imc", "pid"} <= set(ranking["nominal"])
    assert all(r["cells"] == 12 for r in ranking["laws"])
    assert "# robustness of the laws on this model" in text
    assert f"#   1. {ranking['robust'][0]}: " in text
    assert "#   by nominal IAE: " + ", ".join(ranking["nominal"]) in text
    assert doc["proposal"]["diff"].startswith(f"--- {cfg}")
    rc = smcrt_main(["validate", str(prop)])
    assert rc == 0
    capsys.readouterr()
    rc = smcrt_main(["sim", str(prop), "--duration", "20", "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["loops"]["tic1"]["final"]["mode"] == "auto"


def test_eq36_gives_eq37_within_5_percent(tmp_path, capsys):
    cfg = write(tmp_path, EQ36_PLANT)
    rc, doc, err = run(capsys, str(cfg), "--loop", "tic1", "--lockstep", "--step", "10",
                       "--json")
    assert rc == 0, err
    m = doc["identification"]["model"]
    assert rel(m["gain"], 1.0) < 0.05
    assert rel(m["tau"], 1.3) < 0.05          # eq 37
    assert rel(m["dead_time"], 5.68) < 0.05


def test_step_back_is_identified_as_a_check(tmp_path, capsys):
    cfg = write(tmp_path, FOPTD_PLANT)
    trend = tmp_path / "t.csv"
    rc, doc, err = run(capsys, str(cfg), "--loop", "tic1", "--lockstep", "--step", "-10",
                       "--step-back", "--trend", str(trend), "--json")
    assert rc == 0, err
    rec = doc["record"]
    assert rec["t_back"] > rec["t_step"]
    for d in (doc["identification"], doc["step_back_check"]):
        assert rel(d["model"]["gain"], 2.0) < 0.05
        assert rel(d["model"]["tau"], 3.0) < 0.05
        assert rel(d["model"]["dead_time"], 4.0) < 0.05
    tr = read_trend(trend)["tic1"]
    assert min(tr["op"]) == pytest.approx(8.0)
    assert last(read_trend(trend))["op"] == pytest.approx(10.0, abs=1e-9)


def test_pv_leaving_the_band_aborts_and_restores(tmp_path, capsys):
    cfg = write(tmp_path, FOPTD_PLANT)
    trend = tmp_path / "t.csv"
    # +2 OP moves PV by +4: the band's top at 51 is crossed a few seconds after the dead time
    rc, doc, err = run(capsys, str(cfg), "--loop", "tic1", "--lockstep", "--step", "10",
                       "--band", "49:51", "--trend", str(trend), "--json")
    assert rc == 3
    rec = doc["record"]
    assert rec["status"] == "aborted" and "left the band [49, 51]" in rec["reason"]
    assert "left the band" in err and "output restored to 10" in err
    assert rec["restored"]["op"] == 10.0 and rec["restored"]["mode"] == "auto"
    tr = read_trend(trend)["tic1"]
    assert max(tr["pv"]) > 51.0            # it did leave the band
    assert max(tr["pv"]) < 51.5            # and the abort came within a scan or so
    end = last(read_trend(trend))
    assert end["op"] == pytest.approx(10.0, abs=1e-9) and end["mode"] == "AUTO"
    assert "identification" not in doc
    assert not (tmp_path / "plant.tic1.proposal.yaml").exists()


def test_bad_pv_during_the_record_aborts_and_restores_the_output(tmp_path, capsys):
    cfg = write(tmp_path, FOPTD_PLANT)
    scen = write(tmp_path, "duration: 100\nevents:\n  - {at: 12, sensor: y, fault: nan}\n",
                 "faults.scenario.yaml")
    trend = tmp_path / "t.csv"
    rc, doc, err = run(capsys, str(cfg), "--loop", "tic1", "--lockstep", "--step", "10",
                       "--scenario", str(scen), "--trend", str(trend), "--json")
    assert rc == 3
    rec = doc["record"]
    assert rec["t_step"] is not None and rec["t_step"] < 12.0
    assert rec["reason"].startswith("bad PV")
    r = rec["restored"]
    assert r["op"] == 10.0 and r["output_ok"]
    # AUTO is refused while the PV is bad: the loop stays in MANUAL at the original output
    assert r["mode"] == "manual"
    assert any("refused" in m and "MANUAL" in m for m in r["messages"])
    end = last(read_trend(trend))
    assert end["op"] == pytest.approx(10.0, abs=1e-9) and end["mode"] == "MANUAL"
    assert end["t"] < 13.0


def test_a_step_outside_the_output_limits_is_refused_before_stepping(tmp_path, capsys):
    cfg = write(tmp_path, FOPTD_PLANT)
    trend = tmp_path / "t.csv"
    rc, doc, err = run(capsys, str(cfg), "--loop", "tic1", "--lockstep", "--step-eu", "15",
                       "--trend", str(trend), "--json")
    assert rc == 3
    assert "outside [op_low, op_high] = [0, 20]" in doc["record"]["reason"]
    assert "outside [op_low, op_high] = [0, 20]" in " ".join(err.split())   # the progress line too
    tr = read_trend(trend)["tic1"]
    assert max(tr["op"]) == pytest.approx(10.0)
    assert last(read_trend(trend))["mode"] == "AUTO"


def test_write_replaces_the_config_after_a_numbered_backup(tmp_path, capsys):
    cfg = write(tmp_path, FOPTD_PLANT)
    original = cfg.read_text()
    rc, doc, err = run(capsys, str(cfg), "--loop", "tic1", "--lockstep", "--write", "--json")
    assert rc == 0, err
    assert doc["written"] == {"config": str(cfg), "backup": str(tmp_path / "plant.yaml.bak")}
    assert (tmp_path / "plant.yaml.bak").read_text() == original
    first = cfg.read_text()
    assert first == (tmp_path / "plant.tic1.proposal.yaml").read_text()
    assert rel(load_config(cfg).loops["tic1"].model.dead_time, 4.0) < 0.05
    # a second --write keeps the first backup and adds the next one
    rc, doc, err = run(capsys, str(cfg), "--loop", "tic1", "--lockstep", "--write", "--json")
    assert rc == 0, err
    assert doc["written"]["backup"] == str(tmp_path / "plant.yaml.bak.1")
    assert (tmp_path / "plant.yaml.bak").read_text() == original
    assert (tmp_path / "plant.yaml.bak.1").read_text() == first
    load_config(cfg)


def test_integrating_loop_with_anchor_pins_the_loop_that_merges_it(tmp_path, capsys):
    """Paper case 4.3 (eq 40, model eq 41): lic2 merges lic1's keys, so the new model of lic1
    must not leak into lic2."""
    for name in ("paper-4.3-spsmc.yaml", "paper-4.3-spsmc.scenario.yaml"):
        shutil.copy(REPO / "config" / "examples" / name, tmp_path / name)
    cfg = tmp_path / "paper-4.3-spsmc.yaml"
    rc, doc, err = run(capsys, str(cfg), "--loop", "lic1", "--lockstep", "--step", "10",
                       "--step-back", "--method", "derivative", "--json")
    assert rc == 0, err
    m = doc["identification"]["model"]
    assert m["kind"] == "ifoptd"
    assert rel(m["gain"], 1.0) < 0.05 and rel(m["tau"], 1.28) < 0.05      # eq 41
    assert rel(m["dead_time"], 20.64) < 0.05
    assert set(doc["tuning"]) == {"spsmc", "mm99"}
    assert doc["proposal"]["pinned"] == ["lic2"]
    new = load_config(doc["proposal"]["path"])
    old = load_config(cfg)
    assert new.loops["lic2"].model == old.loops["lic2"].model
    assert new.loops["lic2"].tuning == old.loops["lic2"].tuning
    assert new.loops["lic1"].model.tau == pytest.approx(m["tau"], rel=1e-5)


def test_usage_errors_exit_2_and_start_nothing(tmp_path, capsys):
    cfg = write(tmp_path, FOPTD_PLANT)
    rc, _, err = run(capsys, str(cfg), "--loop", "nope", "--lockstep")
    assert rc == 2 and "no loop named 'nope'" in err and "tic1" in err
    scen = write(tmp_path, "events:\n  - {at: 1, loop: tic1, sp: 51.0}\n", "s.yaml")
    rc, _, err = run(capsys, str(cfg), "--loop", "tic1", "--lockstep", "--scenario", str(scen))
    assert rc == 2 and "load and fault events only" in err
    rc, _, err = run(capsys, str(cfg), "--loop", "tic1", "--scenario", str(scen))
    assert rc == 2 and "--scenario needs --lockstep" in err
    bad = write(tmp_path, FOPTD_PLANT.replace("op_high: 20.0", "op_hihg: 20.0"), "bad.yaml")
    rc, _, err = run(capsys, str(bad), "--loop", "tic1", "--lockstep")
    assert rc == 2 and "loops.tic1.op_hihg: unknown key (did you mean 'op_high'?)" in err
    assert not list(tmp_path.glob("*.proposal.yaml"))


def test_end_to_end_in_a_subprocess(tmp_path):
    cfg = write(tmp_path, FOPTD_PLANT)
    p = smcrt("bumptest", str(cfg), "--loop", "tic1", "--lockstep", "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert "settled" in p.stderr and "restored" in p.stderr
    assert rel(doc["identification"]["model"]["tau"], 3.0) < 0.05
    v = subprocess.run(smcrt_argv("validate", doc["proposal"]["path"])[:1]
                       + ["-m", "runtime.cli.main", "validate", doc["proposal"]["path"]],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert v.returncode == 0, v.stderr
    assert v.stdout.startswith("OK ")


def test_sigint_in_real_time_restores_output_and_mode(tmp_path):
    """Real-time executive on the sim driver: SIGINT after the step -> exit 130, restored."""
    cfg = write(tmp_path, FOPTD_PLANT)
    trend = tmp_path / "t.csv"
    proc = subprocess.Popen(smcrt_argv("bumptest", str(cfg), "--loop", "tic1",
                                       "--settle-window", "1.0", "--step", "10",
                                       "--trend", str(trend), "--json"),
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    try:
        for line in proc.stderr:
            lines.append(line)
            if " step " in line and "recording" in line:
                proc.send_signal(signal.SIGINT)
                break
        out, rest = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = "".join(lines) + rest
    assert proc.returncode == 130, err
    assert "interrupted by the operator (SIGINT)" in err
    rec = json.loads(out)["record"]
    assert rec["status"] == "interrupted"
    assert rec["restored"]["op"] == 10.0 and rec["restored"]["mode"] == "auto"
    end = last(read_trend(trend))
    assert end["op"] == pytest.approx(10.0, abs=1e-9) and end["mode"] == "AUTO"
    assert max(read_trend(trend)["tic1"]["op"]) == pytest.approx(12.0)
