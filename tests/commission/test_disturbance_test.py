"""The bump test of a disturbance step (``smcrt bumptest --disturbance``, issue 18's ff bullet).

On the simulated plant of config/examples/feedforward.yaml (loop TIC1FF, its load measured by
the sim channel's ``load_sensor`` d2; the load enters at the plant input, so the disturbance
path is the process itself, 1 e^(-20 s)/(10 s + 1)): the scenario (SIL, lockstep) or the
plant's own load schedule (live, real time, a runtime in a process of its own) steps the load
during the test; the test holds the loop, identifies the path within tolerance, proposes the
ff section and restores the loop. Aborts: no step before the timeout, a bad PV, a bad
disturbance input, an operator taking the loop.
"""

from __future__ import annotations

import json
import math
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from runtime.clock import VirtualClock
from runtime.commission.disturbance_test import (DisturbanceRecord,
                                                 DisturbanceTestOptions)
from runtime.commission.live import LiveBumpTests
from runtime.config.build import build
from runtime.config.validate import load_config
from runtime.control import request
from runtime.scan import Command
from tests.commission.helpers import REPO, run, runtime_process, smcrt_argv

EXAMPLE = REPO / "config" / "examples" / "feedforward.yaml"


def _example(tmp_path: Path, events: list[dict], duration: float = 600.0) -> tuple[Path, Path]:
    """The example beside a bump-test scenario of device events only (the test drives the
    loop itself): (config, scenario)."""
    cfg = tmp_path / "feedforward.yaml"
    cfg.write_text(EXAMPLE.read_text(encoding="utf-8"), encoding="utf-8")
    (tmp_path / "feedforward.scenario.yaml").write_text(
        (EXAMPLE.parent / "feedforward.scenario.yaml").read_text(encoding="utf-8"),
        encoding="utf-8")
    scen = tmp_path / "dstep.yaml"
    scen.write_text(yaml.safe_dump({"description": "device events for the bump test",
                                    "duration": duration, "events": events}), encoding="utf-8")
    return cfg, scen


def test_sil_load_step_gives_the_plants_disturbance_model_and_an_ff_proposal(tmp_path, capsys):
    cfg, scen = _example(tmp_path, [{"at": 60, "sensor": "y2", "load": 7.5}])
    rc, doc, err = run(capsys, str(cfg), "--loop", "TIC1FF", "--disturbance", "--lockstep",
                       "--scenario", str(scen), "--record", str(tmp_path / "d.csv"), "--json")
    assert rc == 0, err
    rec = doc["record"]
    assert rec["status"] == "ok" and rec["restored"]["ok"]
    assert rec["restored"]["mode"] == "auto" and rec["restored"]["op"] == 50.0
    assert rec["t_step"] == pytest.approx(60.0) and rec["d_step"] == pytest.approx(7.5)
    m = doc["identification"]["model"]                # the plant: 1 e^(-20 s)/(10 s + 1)
    assert m["gain"] == pytest.approx(1.0, rel=0.01)
    assert m["tau"] == pytest.approx(10.0, rel=0.03)
    assert m["dead_time"] == pytest.approx(20.0, abs=0.5)
    ff = doc["ff"]                                    # -Gd/Gp with Gp the configured model
    assert ff["input"] == "d2" and ff["gain"] == pytest.approx(-1.0, rel=0.01)
    assert ff["lead"] == 10.0 and ff["lag"] == pytest.approx(10.0, rel=0.03)
    assert ff["dead_time"] == pytest.approx(0.0, abs=0.5)
    # the fragment beside the config, merged into it, validates and carries the ff section
    prop = Path(doc["proposal"]["path"])
    assert prop == tmp_path / "feedforward.TIC1FF.ff.proposal.yaml"
    frag = yaml.safe_load(prop.read_text(encoding="utf-8"))
    assert set(frag) == {"loops"} and set(frag["loops"]) == {"TIC1FF"}
    assert frag["loops"]["TIC1FF"]["ff"]["gain"] == pytest.approx(ff["gain"], rel=1e-5)
    text = prop.read_text(encoding="utf-8")
    assert "was: ff: {input: d2, gain: -1.0" in text
    # the record reads back for smcrt tune ff --disturbance-record (output column held)
    from runtime.disturbance_id import load_disturbance_csv
    cols = load_disturbance_csv(tmp_path / "d.csv")
    assert cols["op"].min() == cols["op"].max() == 50.0 and cols["d"].max() == 7.5


def test_sil_with_a_noisy_pv(tmp_path, capsys):
    """PV noise 0.05 (std, the channel's sensor model; seeded): the record ends once PV has
    moved by more than 10 noise sigma and settled, the model within 1 % / 2 % / 0.3 s."""
    cfg, scen = _example(tmp_path, [{"at": 60, "sensor": "y2", "load": 10.0}])
    cfg.write_text(cfg.read_text(encoding="utf-8").replace(
        "load_sensor: d2}", "load_sensor: d2, sensor_model: {noise_std: 0.05}}"),
        encoding="utf-8")
    rc, doc, err = run(capsys, str(cfg), "--loop", "TIC1FF", "--disturbance", "--lockstep",
                       "--scenario", str(scen), "--json")
    assert rc == 0, err
    m = doc["identification"]["model"]
    assert m["gain"] == pytest.approx(1.0, rel=0.01)
    assert m["tau"] == pytest.approx(10.0, rel=0.02)
    assert m["dead_time"] == pytest.approx(20.0, abs=0.3)
    assert doc["record"]["response"]["settled"] and doc["record"]["restored"]["ok"]


def test_sil_prints_how_to_apply_the_proposal_online(tmp_path, capsys):
    cfg, scen = _example(tmp_path, [{"at": 40, "sensor": "y2", "load": -5.0}])
    rc, out, err = run(capsys, str(cfg), "--loop", "TIC1FF", "--disturbance", "--lockstep",
                       "--scenario", str(scen), "--min-step", "1.0")
    assert rc == 0, err
    assert "ff: {input: d2, gain: -1" in out and "restart-only" not in out
    assert "put it in service online, without a bump: smcrt apply" in out
    assert "threshold 1" in out
    assert "waiting for a disturbance step in d2" in err


def test_no_step_before_the_timeout_aborts_and_restores(tmp_path, capsys):
    cfg, scen = _example(tmp_path, [{"at": 500, "sensor": "y2", "load": 5.0}])
    rc, doc, err = run(capsys, str(cfg), "--loop", "TIC1FF", "--disturbance", "--lockstep",
                       "--scenario", str(scen), "--timeout", "40", "--json")
    assert rc == 3
    rec = doc["record"]
    assert rec["status"] == "aborted" and "no step in d2" in rec["reason"]
    assert "40 s (timeout)" in rec["reason"]
    assert rec["restored"]["ok"] and rec["restored"]["mode"] == "auto"
    assert not (tmp_path / "feedforward.TIC1FF.ff.proposal.yaml").exists()


@pytest.mark.parametrize("sensor,word", [("y2", "bad PV"), ("y1", "bad disturbance input y1")])
def test_a_bad_pv_or_disturbance_input_aborts_and_restores(tmp_path, capsys, sensor, word):
    """A NaN from the PV's transmitter, or from the disturbance's (here TIC1FF's ff.input is
    made y1, a sensor a scenario can fail: the ideal load_sensor d2 has no fault model)."""
    cfg, scen = _example(tmp_path, [{"at": 30, "sensor": sensor, "fault": "nan", "duration": 5}])
    if sensor == "y1":
        cfg.write_text(cfg.read_text(encoding="utf-8").replace(
            "ff: {input: d2,", "ff: {input: y1,"), encoding="utf-8")
    rc, doc, err = run(capsys, str(cfg), "--loop", "TIC1FF", "--disturbance", "--lockstep",
                       "--scenario", str(scen), "--json")
    assert rc == 3, err
    rec = doc["record"]
    assert rec["status"] == "aborted" and word in rec["reason"]
    assert 30.0 <= rec["t_end"] < 32.0
    assert rec["restored"]["output_ok"] and rec["restored"]["op"] == 50.0


@pytest.mark.parametrize("extra,word", [
    (["--step", "5"], "--step do not apply"),
    (["--write"], "--write do not apply"),
    (["--settle-timeout", "9"], "--settle-timeout do not apply"),
])
def test_options_that_do_not_apply_are_refused(tmp_path, capsys, extra, word):
    cfg, _ = _example(tmp_path, [])
    rc, _, err = run(capsys, str(cfg), "--loop", "TIC1FF", "--disturbance", *extra)
    assert rc == 2 and word in err


def test_a_loop_without_ff_is_refused(tmp_path, capsys):
    cfg, _ = _example(tmp_path, [])
    rc, _, err = run(capsys, str(cfg), "--loop", "TIC1", "--disturbance", "--lockstep")
    assert rc == 2 and "no ff section" in err and "ff.input" in err
    rc, _, err = run(capsys, str(cfg), "--loop", "TIC1", "--min-step", "1", "--lockstep")
    assert rc == 2 and "--disturbance only" in err


# -- the live state machine on a lockstep runtime of the example -----------------------------

def _lockstep(tmp_path):
    cfg, _ = _example(tmp_path, [])
    rt = build(load_config(cfg), clock=VirtualClock(), use_retain=False,
               use_config_trend=False, use_journal=False)
    rt.open()
    return rt


def _scan_until(rt, live, tid, phase: str, limit: int = 5000) -> dict:
    for _ in range(limit):
        rt.executive.run(scans=1, open_drivers=False, report=False)
        st = live.handle({"action": "status", "id": tid}, "test")
        if st["phase"] == phase or st["done"]:
            return st
    raise AssertionError(f"phase {phase} not reached")


def _opts(**kw) -> dict:
    return DisturbanceTestOptions(**{"loop": "TIC1FF", "window": 30.0, "settle_timeout": 300.0,
                                     "record_timeout": 300.0, **kw}).to_dict()


def test_live_progress_phases_and_an_operator_taking_the_loop(tmp_path):
    rt = _lockstep(tmp_path)
    try:
        live = LiveBumpTests(rt.executive)
        tid = live.handle({"action": "start", "test": "disturbance", "options": _opts()},
                          "uid=0")["id"]
        st = _scan_until(rt, live, tid, "wait_step")
        block = rt.blocks["TIC1FF"]
        assert block.mode.value == "manual"
        assert rt.executive.bumptest.progress()["phase"] == "wait_step"
        assert "waiting for a disturbance step" in rt.executive.bumptest.progress()["last_event"]
        rt.devices["plant"].load(rt.executive.k * 0.5 + 20.0, "y2", 5.0)
        st = _scan_until(rt, live, tid, "record")
        assert st["phase"] == "record" and "recording" in st["events"][-1]["message"]
        rt.executive.submit(Command("TIC1FF", "mode", "auto", source="operator"))
        st = _scan_until(rt, live, tid, "done", limit=5)
        res = live.handle({"action": "result", "id": tid}, "uid=0")["record"]
        assert res["status"] == "aborted" and "changed during the test" in res["reason"]
        assert res["restored"]["ok"] is False and len(res["d"]) == len(res["t"])
        rt.executive.run(scans=5, open_drivers=False, report=False)
        assert block.mode.value == "auto"          # left as the operator set it
    finally:
        rt.shutdown()


def test_live_requests_for_a_disturbance_test_are_checked(tmp_path):
    rt = _lockstep(tmp_path)
    try:
        live = LiveBumpTests(rt.executive)
        r = live.handle({"action": "start", "test": "disturbance",
                         "options": {**_opts(), "loop": "TIC1"}}, "uid=0")
        assert not r["ok"] and "has no feedforward" in r["error"]
        r = live.handle({"action": "start", "test": "disturbance",
                         "options": {**_opts(), "min_step": -1.0}}, "uid=0")
        assert not r["ok"] and "min_step must be > 0" in r["error"]
        r = live.handle({"action": "start", "test": "load", "options": _opts()}, "uid=0")
        assert not r["ok"] and "unknown bump test 'load'" in r["error"]
    finally:
        rt.shutdown()


def test_record_round_trips_through_json():
    rec = DisturbanceRecord("TIC1FF", input="d2", d0=0.0, d_step=5.0, min_step=0.001)
    for k in range(3):
        rec.t.append(k * 0.5)
        rec.u.append(50.0)
        rec.y.append(50.0 + k)
        rec.d.append(math.nan if k == 1 else 5.0)
    back = DisturbanceRecord.from_dict(json.loads(json.dumps(
        {**rec.to_dict(), **{k: [None if isinstance(v, float) and math.isnan(v) else v
                                for v in vs] for k, vs in rec.samples().items()}})))
    assert back.input == "d2" and back.d_step == 5.0 and list(back.y) == list(rec.y)
    assert math.isnan(back.d[1]) and back.d[2] == 5.0


# -- live, real time: smcrt run in its own process, the plant stepping its load ---------------

def _fast_example(tmp_path: Path, load_at: float) -> Path:
    """The example's TIC1FF plant ten times faster (tau 1 s, dead time 2 s, scan 0.05 s), its
    load stepping by +10 at ``load_at`` s of plant time (the channel's own load schedule),
    with a control socket."""
    doc = yaml.safe_load(EXAMPLE.read_text(encoding="utf-8"))
    doc["scan"]["period"] = 0.05
    ch = doc["drivers"]["plant"]["channels"][1]
    ch["plant"].update(tau=1.0, dead_time=2.0)
    ch["loads"] = [[load_at, 10.0]]
    doc["drivers"]["plant"]["channels"] = [ch]
    doc["drivers"]["plant"]["inputs"] = [{"name": "y2"}, {"name": "d2"}]
    doc["drivers"]["plant"]["outputs"] = [{"name": "u2"}]
    loop = doc["loops"]["TIC1FF"]
    loop["model"].update(tau=1.0, dead_time=2.0)
    doc["loops"] = {"TIC1FF": loop}
    doc.pop("sim")
    doc["interfaces"] = {"control_socket": {"path": "ctl/control.sock"}}
    cfg = tmp_path / "fast.yaml"
    cfg.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return cfg


def test_live_disturbance_test_in_a_running_runtime(tmp_path):
    # s of plant time: after the test starts, with room for a slow start of the client on a
    # loaded machine (a step before the test waits for one fails it on the timeout)
    cfg = _fast_example(tmp_path, load_at=35.0)
    sock = tmp_path / "ctl" / "control.sock"
    with runtime_process(cfg, sock):
        client = subprocess.Popen(
            smcrt_argv("bumptest", str(cfg), "--loop", "TIC1FF", "--disturbance", "--live",
                       "--timeout", "90", "--json"),
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        phases = set()
        while client.poll() is None:
            try:        # the progress the client follows (test id 1: the runtime's first)
                st = request(sock, {"op": "bumptest", "action": "status", "id": 1}, timeout=2.0)
            except (OSError, ValueError):
                st = {}
            if st.get("ok"):
                phases.add(st["phase"])
            time.sleep(0.1)
        out, err = client.communicate()
        assert client.returncode == 0, err
        doc = json.loads(out)
        assert doc["clock"] == "live, real time" and doc["test"] == "disturbance"
        m = doc["identification"]["model"]
        assert m["gain"] == pytest.approx(1.0, rel=0.03)
        assert m["tau"] == pytest.approx(1.0, rel=0.15)
        assert m["dead_time"] == pytest.approx(2.0, abs=0.1)
        assert doc["ff"]["gain"] == pytest.approx(-1.0, rel=0.03)
        assert {"wait_step", "record"} <= phases
        rec = doc["record"]
        assert rec["status"] == "ok" and rec["restored"]["ok"]
        after = request(sock, {"op": "status"})["status"]["loops"]["TIC1FF"]
        assert after["mode"] == "auto"
        assert (tmp_path / "fast.TIC1FF.ff.proposal.yaml").exists()
