"""Bump tests inside a running runtime (``smcrt bumptest --live``, runtime.commission.live).

The end-to-end test starts ``smcrt run`` as a process of its own (real time, sim driver,
control socket) and runs ``smcrt bumptest --live`` against it: the model comes out of the
running runtime's loop while its other loop goes on, and the loop is restored. The state
machine's live behaviour (someone else changing the loop, one test at a time, the request
checks) is tested on a lockstep executive, scan by scan.
"""

from __future__ import annotations

import json
import math

import pytest

from runtime.commission.bumptest import BumpTestOptions
from runtime.commission.live import LiveBumpTests
from runtime.control import request
from runtime.scan import Command
from tests.commission.helpers import run, write
from tests.commission.helpers import runtime_process as served_process
from tests.sil import rig

LIVE_PLANT = """\
description: "two loops on fast FOPTD plants; tic1 gets a live bump test"
scan:
  period: 0.02
drivers:
  plant:
    kind: sim
    channels:
      - plant: {num: [2.0], den: [0.6, 1.0], dead_time: 0.8}   # K 2, tau 0.6 s, theta 0.8 s
        actuator: u
        sensor: y
        u0: 10.0
        y0: 50.0
      - plant: {num: [1.0], den: [1.0, 1.0], dead_time: 0.5}
        actuator: u2
        sensor: y2
loops:
  tic1:
    law: imsmc
    model: {kind: foptd, gain: 1.0, tau: 1.0, dead_time: 1.0}   # a first guess
    tuning: auto
    initial_mode: auto        # at rest: SP 50 = PV, OP 10
    initial_sp: 50.0
    initial_output: 10.0
    pv: y
    op: u
    op_low: 0.0
    op_high: 20.0
  fic2:
    law: pid
    model: {kind: foptd, gain: 1.0, tau: 1.0, dead_time: 0.5}
    tuning: auto
    pv: y2
    op: u2
    op_low: -5.0
    op_high: 5.0
    initial_mode: auto
    initial_sp: 0.0
interfaces:
  control_socket: {path: ctl/control.sock}
"""


@pytest.fixture
def runtime_process(tmp_path):
    """``smcrt run`` of LIVE_PLANT in its own process, until its control socket answers."""
    cfg = write(tmp_path, LIVE_PLANT)
    sock = tmp_path / "ctl" / "control.sock"
    with served_process(cfg, sock):
        yield cfg, sock


def test_live_bump_test_identifies_the_running_loop_and_restores_it(runtime_process, capsys):
    cfg, sock = runtime_process
    before = request(sock, {"op": "status"})["status"]
    rc, doc, err = run(capsys, str(cfg), "--loop", "tic1", "--live", "--step", "10",
                       "--settle-window", "1.5", "--apply", "--json")
    assert rc == 0, err
    assert doc["clock"] == "live, real time"
    m = doc["identification"]["model"]
    assert m["gain"] == pytest.approx(2.0, rel=0.05)
    assert m["tau"] == pytest.approx(0.6, rel=0.15)
    assert m["dead_time"] == pytest.approx(0.8, abs=0.06)
    rec = doc["record"]
    assert rec["status"] == "ok" and rec["restored"]["ok"]
    assert rec["u0"] == pytest.approx(10.0, abs=1e-6) and rec["du"] == pytest.approx(2.0)
    # the proposal beside the config validates; the config itself is unchanged
    assert doc["proposal"]["valid"] and cfg.with_name("plant.tic1.proposal.yaml").exists()
    after = request(sock, {"op": "status"})["status"]
    assert after["scans"] > before["scans"]
    tic1, fic2 = after["loops"]["tic1"], after["loops"]["fic2"]
    assert tic1["mode"] == "auto" and tic1["fallback"] is None
    assert fic2["mode"] == "auto" and fic2["quality"] == "good"   # the other loop went on
    assert "bumptest tic1 in the runtime at" in err and "restored" in err
    # --apply: the identified model and its tuning are in service in the running loop
    assert doc["applied"]["ok"] and "in service" in doc["applied"]["message"]
    assert tic1["model"]["kind"] == "foptd"
    assert [tic1["model"][k] for k in ("gain", "tau", "dead_time")] == pytest.approx(
        [m[k] for k in ("gain", "tau", "dead_time")], rel=1e-5)        # as the proposal rounds
    assert tic1["tuning"] == pytest.approx(doc["tuning"]["imsmc"]["params"])


def test_live_without_a_runtime_says_so(tmp_path, capsys):
    cfg = write(tmp_path, LIVE_PLANT)
    rc, out, err = run(capsys, str(cfg), "--loop", "tic1", "--live", "--step", "10")
    assert rc == 1
    assert "cannot reach the runtime's control socket" in err and "ctl/control.sock" in err


@pytest.mark.parametrize("extra,word", [
    (["--live", "--lockstep"], "--lockstep do not apply"),
    (["--live", "--trend", "t.csv"], "--trend do not apply"),
    (["--socket", "x.sock"], "--socket needs --live"),
    (["--apply"], "--apply needs --live"),
])
def test_live_option_clashes(tmp_path, capsys, extra, word):
    cfg = write(tmp_path, LIVE_PLANT)
    rc, _, err = run(capsys, str(cfg), "--loop", "tic1", "--step", "10", *extra)
    assert rc == 2 and word in err


# -- the live state machine on a lockstep executive ------------------------------------------

def _options(**kw) -> dict:
    base = dict(loop="tic1", step=0.5, window=2.0, settle_timeout=20.0, record_timeout=60.0,
                expected_gain=1.0)
    return BumpTestOptions(**{**base, **kw}).to_dict()


def _scan_until(r, live, tid, phase: str, limit: int = 5000) -> dict:
    for _ in range(limit):
        r.executive.scan_once()
        st = live.handle({"action": "status", "id": tid}, "test")
        if st["phase"] == phase or st["done"]:
            return st
    raise AssertionError(f"phase {phase} not reached")


def test_someone_else_changing_the_loop_ends_the_test_without_restoring():
    """An operator puts the loop back in AUTO during the record: the test stops, and leaves
    the loop in AUTO (the operator's choice), not in MANUAL at u0."""
    r = rig()
    r.run(30.0)                                   # case 4.1 at rest in AUTO
    live = LiveBumpTests(r.executive)
    tid = live.handle({"action": "start", "options": _options()}, "uid=0")["id"]
    _scan_until(r, live, tid, "record")
    assert r.block.mode.value == "manual" and not r.block.automatic
    r.executive.submit(Command("tic1", "mode", "auto", source="operator"))
    st = _scan_until(r, live, tid, "done", limit=5)
    assert st["done"] and st["status"] == "aborted"
    res = live.handle({"action": "result", "id": tid}, "uid=0")["record"]
    assert "changed during the test" in res["reason"] and "mode auto" in res["reason"]
    assert res["restored"]["ok"] is False
    for _ in range(20):
        r.executive.scan_once()
    assert r.block.automatic                     # left as the operator set it
    sources = {e["source"] for e in r.executive.command_log}
    assert sources == {"bumptest:uid=0", "operator"}


def test_live_test_runs_to_the_end_and_restores_the_loop():
    r = rig()
    r.run(30.0)
    op0 = r.block.op
    live = LiveBumpTests(r.executive)
    tid = live.handle({"action": "start", "options": _options(step_back=True)}, "uid=0")["id"]
    second = live.handle({"action": "start", "options": _options()}, "uid=0")
    assert not second["ok"] and "running (id 1" in second["error"]
    early = live.handle({"action": "result", "id": tid}, "uid=0")
    assert not early["ok"] and "still running" in early["error"]
    st = _scan_until(r, live, tid, "done", limit=20000)
    assert st["status"] == "ok"
    res = live.handle({"action": "result", "id": tid}, "uid=0")["record"]
    assert len(res["t"]) == len(res["u"]) == len(res["y"]) == st["samples"] > 100
    u0 = res["u0"]
    assert u0 == pytest.approx(op0, abs=1e-3)
    assert res["t_back"] is not None and max(res["u"]) == u0 + 0.5
    assert res["restored"]["op"] == u0 and r.block.automatic
    # the executive still runs (the test never stops it) and its hook is gone once done
    k = r.executive.k
    r.executive.scan_once()
    assert r.executive.k == k + 1
    assert not any(getattr(h, "__self__", None) is live._test for h in r.executive.housekeeping)


@pytest.mark.parametrize("req,word", [
    ({"action": "start", "options": {"loop": "tic1"}}, "bump-test options"),
    ({"action": "start", "options": {**_options(), "colour": 1}}, "unknown bump-test options"),
    ({"action": "start", "options": {**_options(), "step": "big"}}, "step must be a number"),
    ({"action": "start", "options": {**_options(), "step": 0.0}}, "non-zero"),
    ({"action": "start", "options": {**_options(), "loop": "nope"}}, "no loop named 'nope'"),
    ({"action": "start", "options": [1, 2]}, "must be a mapping"),
    ({"action": "status", "id": 7}, "no bump test with id 7"),
    ({"action": "explode"}, "unknown bumptest action"),
])
def test_live_requests_are_checked(req, word):
    r = rig()
    reply = LiveBumpTests(r.executive).handle(req, "uid=0")
    assert reply["ok"] is False and word in reply["error"]


def test_options_round_trip_through_json():
    o = BumpTestOptions("tic1", 1.5, 2.0, 20.0, 60.0, tolerance=0.01, band=(-math.inf, 3.0),
                        integrating=True, expected_gain=0.2)
    assert BumpTestOptions.from_dict(json.loads(json.dumps(o.to_dict()))) == o
