"""Ratio station (runtime/ratio.py, issue 18): in the block, the ratio SP in CASCADE, the
ratio tracking the SP outside it (AUTO -> CASCADE without an SP step), hand-back, the ratio
command and its refusals, a bad wild flow shedding to AUTO with an alarm, no windup behind an
unreachable ratio SP, retained state; every law behind it; the shipped example (ratio error
IAE of the ratio loop against a fixed SP), bit-identical reruns; the configuration; the
control socket and ``smcrt set --ratio``."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import subprocess
import sys
import threading

import pytest

from drivers.quality import Quality
from runtime.block import LawSpec, LoopBlock, LoopConfig, Mode
from runtime.models import FOPTD, IFOPTD
from runtime.ratio import RatioConfig
from runtime.tuning import tune
from tests.config.cli import EXAMPLES, run_inprocess

TS = 0.5
GOOD, BAD = Quality.GOOD, Quality.BAD
FO = FOPTD(gain=0.8, tau=10.0, dead_time=4.0)
IFO = IFOPTD(gain=1.0, tau=1.28, dead_time=20.64)        # the paper's integrating plant
LAWS = {"imsmc": FO, "tdsmc": FO, "spsmc": IFO, "smc": FO, "imc": FO, "smith_pid": FO,
        "mm99": IFO, "pid": FO}
RATIO = RatioConfig("FW", initial=0.5, limits=(0.5, 2.0))


def _block(law: str = "imsmc", ratio: RatioConfig | None = RATIO, **kw) -> LoopBlock:
    model = LAWS[law]
    kw = {"sp_low": 0.0, "sp_high": 100.0, **kw}
    cfg = LoopConfig("FIC1", op_low=0.0, op_high=100.0, initial_mode=Mode.AUTO,
                     initial_sp=20.0, initial_output=50.0, ratio=ratio, **kw)
    return LoopBlock(cfg, LawSpec(law, model, dict(tune(law, model).params)), TS)


class Plant:
    """The FOPTD (or IFOPTD) of a law's model, exact ZOH, around OP 50 / PV 20."""

    def __init__(self, model, pv0: float = 20.0, op0: float = 50.0):
        self.m, self.y, self.op0 = model, pv0, op0
        self.x = 0.0
        self.buf = [op0] * int(round(model.dead_time / TS))   # u[k - n] after the append

    def step(self, op: float) -> float:
        self.buf.append(op)
        u = self.buf.pop(0) - self.op0
        a = math.exp(-TS / self.m.tau)
        if self.m.kind == "ifoptd":     # integrator behind the lag
            self.x = a * self.x + (1 - a) * u
            self.y += TS * self.m.gain * self.x
        else:
            self.y = a * self.y + (1 - a) * (20.0 + self.m.gain * u)
        return self.y


def _run(block: LoopBlock, plant: Plant | None, n: int, wild: float | None = 40.0,
         q: Quality = GOOD, pv: float = 20.0, sample: str = "ratio_sample") -> list[float]:
    """``n`` executions, the block's ``sample`` (a per-scan input sample) at ``(wild, q)``
    (``None``: NaN), the PV the plant's (or ``pv`` without a plant); the outputs."""
    out = []
    for _ in range(n):
        setattr(block, sample, (math.nan if wild is None else wild, q))
        y = plant.y if plant is not None else pv
        op = block.execute(block.executions * TS, y, GOOD)
        if plant is not None:
            plant.step(op)
        out.append(op)
    return out


# ------------------------------------------------------------------------------ the block
def test_auto_tracks_the_ratio_and_closing_the_cascade_does_not_move_the_sp():
    b = _block()
    _run(b, None, 10, wild=32.0)
    assert b.ratio.ratio == pytest.approx(20.0 / 32.0)        # back-calculated from SP 20
    assert b.status()["ratio"]["sp"] == pytest.approx(20.0)
    before = _run(b, None, 1, wild=32.0)
    assert b.set_mode(Mode.CASCADE)[0]
    after = _run(b, None, 5, wild=32.0)
    assert b.mode is Mode.CASCADE and b.sp_target == pytest.approx(20.0, abs=1e-12)
    assert after[0] == pytest.approx(before[0], abs=1e-9)


def test_in_cascade_the_sp_is_ratio_times_wild_plus_bias_clamped_to_the_sp_limits():
    b = _block(ratio=RatioConfig("FW", 1.0, (0.5, 2.0), bias=2.0), sp_high=60.0)
    _run(b, None, 2, wild=18.0)                               # ratio tracks: (20 - 2) / 18
    assert b.set_mode(Mode.CASCADE)[0]
    _run(b, None, 1, wild=25.0)
    assert b.sp_target == pytest.approx(1.0 * 25.0 + 2.0)
    assert b.set_ratio(1.5)[0]
    _run(b, None, 1, wild=25.0)
    assert b.sp_target == pytest.approx(1.5 * 25.0 + 2.0)
    _run(b, None, 1, wild=50.0)                               # 77: above sp_high 60
    assert b.sp_target == 60.0
    st = b.status()["ratio"]
    assert st == {"input": "FW", "ratio": 1.5, "wild": 50.0, "sp": 77.0, "good": True,
                  "limits": [0.5, 2.0], "bias": 2.0}


def test_a_back_calculated_ratio_at_its_limit_steps_the_sp_and_sp_ramp_ramps_it():
    b = _block(sp_ramp=1.0)                                   # 1 PV unit/s: 0.5 per execution
    _run(b, None, 4, wild=50.0)                               # 20 / 50 = 0.4 < 0.5: held at 0.5
    assert b.ratio.ratio == 0.5
    assert b.set_mode(Mode.CASCADE)[0]
    _run(b, None, 1, wild=50.0)
    assert b.sp_target == 25.0 and b.sp == 20.5              # the working SP ramps to 25


@pytest.mark.parametrize("value, message", [
    (3.0, "ratio 3.0 outside [0.5, 2]"), (0.1, "ratio 0.1 outside [0.5, 2]"),
    ("1", "ratio must be a number, got '1'"), (True, "ratio must be a number"),
    (math.nan, "ratio must be finite"), (10 ** 400, "ratio must be finite")])
def test_an_operator_ratio_outside_the_limits_or_not_a_number_is_refused(value, message):
    b = _block()
    _run(b, None, 2)
    assert b.set_mode(Mode.CASCADE)[0]
    ok, msg = b.set_ratio(value)
    assert not ok and message in msg
    assert b.ratio.ratio == 0.5


def test_the_ratio_command_outside_cascade_and_without_a_station_is_refused():
    b = _block()
    _run(b, None, 2)
    ok, msg = b.set_ratio(1.0)
    assert not ok and "follows the set point outside CASCADE" in msg
    ok, msg = _block(ratio=None).set_ratio(1.0)
    assert not ok and msg == "loop FIC1 has no ratio station"


def test_a_bad_wild_flow_sheds_to_auto_at_the_last_sp_with_an_alarm_then_recloses():
    b = _block()
    _run(b, None, 4, wild=40.0)
    assert b.set_mode(Mode.CASCADE)[0] and b.set_ratio(0.6)[0]
    good = _run(b, None, 4, wild=40.0)
    assert b.sp_target == pytest.approx(24.0)
    bad = _run(b, None, 1, wild=55.0, q=BAD)
    assert b.mode is Mode.AUTO and b.sp_target == pytest.approx(24.0)
    assert abs(bad[0] - good[-1]) < 5.0                       # the law goes on, no jump
    alarm = b.alarms.alarms["cascade_source_bad"]
    assert alarm.active and "wild flow FW is bad" in alarm.message \
        and "shed to AUTO at SP 24" in alarm.message
    _run(b, None, 3, wild=None)                               # NaN: bad too; ratio held
    assert b.ratio.ratio == pytest.approx(0.6) and not b.status()["ratio"]["good"]
    _run(b, None, 2, wild=48.0)                               # good again, in AUTO: tracks
    assert b.ratio.ratio == pytest.approx(0.5)
    assert b.set_mode(Mode.CASCADE)[0]
    _run(b, None, 2, wild=48.0)
    assert b.mode is Mode.CASCADE and "cascade_source_bad" not in b.alarms.active
    assert b.sp_target == pytest.approx(24.0)


def test_hand_back_to_auto_keeps_the_ratio_sp_and_the_output():
    b = _block()
    plant = Plant(FO)
    _run(b, plant, 4, wild=40.0)
    assert b.set_mode(Mode.CASCADE)[0]
    _run(b, plant, 100, wild=50.0)
    last = _run(b, plant, 1, wild=50.0)
    assert b.set_mode(Mode.AUTO)[0]
    auto = _run(b, plant, 3, wild=30.0)                       # the wild flow no longer counts
    assert b.sp_target == pytest.approx(25.0)
    assert abs(auto[0] - last[0]) < 0.5


def test_manual_to_cascade_is_bumpless():
    b = _block()
    _run(b, None, 4, wild=40.0)
    assert b.set_mode(Mode.MANUAL)[0] and b.set_output(61.0)[0]
    _run(b, None, 10, wild=36.0)
    assert b.set_mode(Mode.CASCADE)[0]
    out = _run(b, None, 1, wild=36.0)
    assert out[0] == pytest.approx(61.0, abs=1e-6)
    assert b.sp_target == pytest.approx(20.0)


def test_no_windup_behind_an_unreachable_ratio_sp():
    """PI in CASCADE; the wild flow asks for SP 90, above what OP 100 gives (PV 60): the
    output sits at 100 for 100 s. When the wild flow comes back to 40 (SP 20) the output
    leaves the limit within 5 s: the law tracked the applied output, it did not integrate
    the unreachable error."""
    b = _block("pid", ratio=RatioConfig("FW", 0.5, (0.2, 2.0)))
    plant = Plant(FO)
    _run(b, plant, 4, wild=40.0)
    assert b.set_mode(Mode.CASCADE)[0]
    sat = _run(b, plant, 200, wild=180.0)
    assert set(sat[-100:]) == {100.0}
    back = _run(b, plant, 10, wild=40.0)
    assert min(back) < 100.0, back


def test_retained_ratio_survives_a_restart_and_a_bad_one_is_refused():
    b = _block()
    _run(b, None, 2)
    assert b.set_mode(Mode.CASCADE)[0]
    key0 = b.retained_key()
    assert b.set_ratio(1.25)[0]
    assert b.retained_key() != key0                           # the save after the change
    state = b.retained()
    assert state["ratio"] == 1.25 and state["mode"] == "cascade"
    fresh = _block()
    assert fresh.restore(json.loads(json.dumps(state))) == []
    assert fresh.ratio.ratio == 1.25 and fresh.mode is Mode.CASCADE
    _run(fresh, None, 1, wild=40.0)
    assert fresh.sp_target == pytest.approx(50.0)
    other = _block()
    warnings = other.restore({**state, "ratio": 7.0})
    assert other.ratio.ratio == 0.5 and "retained ratio 7.0 is not a number within [0.5, 2]" \
        in warnings[0]


def test_the_ratio_survives_a_restart_of_the_runtime(tmp_path):
    """The example built with a retained-state file: the operator's ratio 0.8 in CASCADE,
    an orderly shutdown, a new build warm-starts with it (and the SP it gives)."""
    from runtime.clock import VirtualClock
    from runtime.config import build, load_config
    from runtime.scan import Command

    def runtime():
        cfg = load_config(EXAMPLES / "ratio.yaml", [f"retain.path={tmp_path / 'retain.json'}",
                                                    "loops.FIC1.initial_mode=cascade"])
        rt = build(cfg, clock=VirtualClock(), use_config_trend=False, use_journal=False)
        rt.open()
        return rt

    rt = runtime()
    rt.executive.run(scans=4, open_drivers=False)
    cmd = rt.executive.submit(Command("FIC1", "ratio", 0.8))
    rt.executive.run(scans=20, open_drivers=False)
    assert cmd.ok, cmd.message
    rt.shutdown()
    rt = runtime()
    assert any(n.startswith("retain: warm start") for n in rt.notes), rt.notes
    b = rt.blocks["FIC1"]
    assert b.ratio.ratio == 0.8 and b.mode is Mode.CASCADE
    rt.executive.run(scans=2, open_drivers=False)
    assert b.sp_target == pytest.approx(0.8 * 40.0)
    rt.shutdown()


@pytest.mark.parametrize("law", sorted(LAWS))
def test_every_law_follows_the_wild_flow_behind_a_ratio_station(law):
    """Each law in CASCADE behind the station on its own model as the plant: the SP
    follows a wild-flow step (20 -> 25) and the PV settles on it; AUTO -> CASCADE is
    bumpless; an unreachable ratio SP saturates the output, and it leaves the limit soon
    after the SP is reachable again (no windup)."""
    b = _block(law, ratio=RatioConfig("FW", 0.5, (0.2, 3.0)))
    plant = Plant(LAWS[law])
    before = _run(b, plant, 20, wild=40.0)
    assert b.set_mode(Mode.CASCADE)[0]
    first = _run(b, plant, 1, wild=40.0)
    assert first[0] == pytest.approx(before[-1], abs=1e-6)
    _run(b, plant, 1200, wild=50.0)
    assert b.sp_target == pytest.approx(25.0) and plant.y == pytest.approx(25.0, abs=0.05)
    assert "cascade_source_bad" not in b.alarms.active
    sat = _run(b, plant, 600, wild=140.0)                     # SP 70: PV 20 + 0.8 * 50 = 60 max
    assert max(sat[-100:]) == 100.0 or LAWS[law].kind == "ifoptd"   # an integrator reaches it
    back = _run(b, plant, 60, wild=50.0)
    assert min(back) < 99.0, (law, back[:10])


# ------------------------------------------------------------------------- the example
def _sim(capsys, tmp_path, name: str = "trend.csv", *args) -> dict[str, list[dict]]:
    trend = tmp_path / name
    rc, out, err = run_inprocess(capsys, "sim", str(EXAMPLES / "ratio.yaml"), "--out",
                                 str(trend), *args)
    assert rc == 0, err
    rows: dict[str, list[dict]] = {}
    with open(trend, newline="") as f:
        for r in csv.DictReader(f):
            rows.setdefault(r["loop"], []).append(r)
    return rows


def ratio_error_iae(rows: dict[str, list[dict]], t0: float, t1: float) -> dict[str, float]:
    """IAE (m3/h s) of |PV - ratio SP| of FIC1 and FIC2 over [t0, t1): the ratio SP is
    FIC1's SP (0.5 FW) while FIC1 is in CASCADE."""
    out = {}
    sp = {r["t"]: float(r["sp"]) for r in rows["FIC1"]}
    for loop in ("FIC1", "FIC2"):
        out[loop] = sum(abs(float(r["pv"]) - sp[r["t"]]) * 0.5 for r in rows[loop]
                        if t0 <= float(r["t"]) < t1)
    return out


def test_the_example_ratio_loop_follows_the_wild_flow_and_the_fixed_sp_does_not(capsys,
                                                                                 tmp_path):
    rows = _sim(capsys, tmp_path)
    f1 = {float(r["t"]): r for r in rows["FIC1"]}
    assert f1[49.5]["mode"] == "AUTO" and f1[50.5]["mode"] == "CASCADE"
    assert float(f1[50.5]["sp"]) == pytest.approx(20.0, abs=1e-9)   # no SP step at the switch
    assert float(f1[299.5]["sp"]) == pytest.approx(25.0, abs=1e-3)  # 0.5 x 50
    assert float(f1[399.5]["sp"]) == pytest.approx(15.0, abs=1e-3)  # 0.5 x 30
    assert float(f1[499.5]["sp"]) == pytest.approx(18.0, abs=1e-3)  # 0.6 x 30
    iae = ratio_error_iae(rows, 100.0, 400.0)
    assert iae["FIC1"] <= 0.2 * iae["FIC2"], iae


def test_the_example_reruns_bit_identically(capsys, tmp_path):
    rows_a = _sim(capsys, tmp_path, "a.csv")
    rows_b = _sim(capsys, tmp_path, "b.csv")
    assert rows_a == rows_b
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


# ---------------------------------------------------------------------------- the config
def _validate(capsys, tmp_path, old: str, new: str) -> str:
    text = (EXAMPLES / "ratio.yaml").read_text()
    assert old in text
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text.replace(old, new).replace(
        "scenario: ratio.scenario.yaml", f"scenario: {EXAMPLES / 'ratio.scenario.yaml'}"))
    rc, _, err = run_inprocess(capsys, "validate", str(cfg))
    assert rc == 2
    return err


@pytest.mark.parametrize("new, message", [
    ("ratio: {input: FW, initial: 0.5, limits: [1.0, 0.2]}",
     "loops.FIC1.ratio.limits: must be [low, high] with low < high (got [1, 0.2])"),
    ("ratio: {input: FW, initial: 1.5, limits: [0.2, 1.0]}",
     "loops.FIC1.ratio.initial: must be inside limits [0.2, 1] (got 1.5)"),
    ("ratio: {input: u2, initial: 0.5, limits: [0.2, 1.0]}",
     "loops.FIC1.ratio.input: 'u2' is an output of driver 'plant'; it must be an input"),
    ("ratio: {input: FW, initial: 0.5, limits: [0.2]}", "loops.FIC1.ratio.limits"),
    ("ratio: {input: FW, initial: 0.5, limits: [0.2, 1.0], gain: 2}", "loops.FIC1.ratio.gain"),
    ("ratio: {input: FW, initial: 0.5, limits: [0.2, 1.0]}\n    sp_source: F2",
     "loops.FIC1.ratio: a ratio station is the loop's cascade SP source: remove sp_source"),
])
def test_bad_ratio_settings_are_refused_at_their_line(capsys, tmp_path, new, message):
    err = _validate(capsys, tmp_path, "ratio: {input: FW, initial: 0.5, limits: [0.2, 1.0]}",
                    new)
    assert message in err, err
    assert "ratio.yaml" not in err or ":" in err


def test_a_scenario_ratio_outside_the_limits_is_refused(capsys, tmp_path):
    sc = tmp_path / "bad.scenario.yaml"
    sc.write_text((EXAMPLES / "ratio.scenario.yaml").read_text().replace("ratio: 0.6",
                                                                          "ratio: 3"))
    rc, _, err = run_inprocess(capsys, "sim", str(EXAMPLES / "ratio.yaml"), "--scenario",
                               str(sc))
    assert rc == 2 and "outside the loop's ratio limits [0.2, 1] (got 3)" in err, err


def test_ratio_limits_change_online_its_wild_flow_needs_a_restart():
    """(The online change itself: tests/online/test_functions_ratio_schedule.py.)"""
    from runtime.online_change import classify

    assert classify(("loops", "FIC1", "ratio", "limits")) == (True, "function")
    online, why = classify(("loops", "FIC1", "ratio", "input"))
    assert not online and "wired into the scan plan when the loop is built" in why


# ----------------------------------------------------------------- the control socket
@contextlib.contextmanager
def served(tmp_path, example: str, *overrides: str):
    """``example`` built on the real-time clock with ``overrides``, running in a thread with
    the control socket served; yields ``(runtime, smcrt)``, ``smcrt(*args)`` running the real
    CLI against that socket in a subprocess."""
    from runtime.clock import RealTimeClock
    from runtime.config import build, load_config
    from runtime.control import ControlServer

    cfg = load_config(EXAMPLES / example, overrides=list(overrides))
    rt = build(cfg, clock=RealTimeClock(), use_retain=False, use_config_trend=False,
               use_journal=False)
    sock = tmp_path / "ctl" / "control.sock"
    server = ControlServer(rt.executive, sock)
    server.start()
    th = threading.Thread(target=lambda: rt.executive.run(), daemon=True)
    th.start()

    def smcrt(*args):
        return subprocess.run([sys.executable, "-m", "runtime.cli.main", *args,
                               "--socket", str(sock)], capture_output=True, text=True,
                              timeout=60, cwd=os.getcwd())
    try:
        yield rt, smcrt
    finally:
        rt.executive.stop()
        th.join(10)
        server.stop()


def test_status_and_set_ratio_through_the_control_socket(tmp_path):
    """The example built on the real-time clock (period 0.05 s), with the control socket
    served; `smcrt status --json` shows the ratio, `smcrt set --ratio` sets it (and refuses
    one outside the limits with the block's words)."""
    with served(tmp_path, "ratio.yaml", "scan.period=0.05",
                "loops.FIC1.initial_mode=cascade") as (rt, smcrt):
        out = smcrt("status", "--json")
        assert out.returncode == 0, out.stderr
        st = json.loads(out.stdout)["loops"]["FIC1"]
        assert st["mode"] == "cascade" and st["ratio"]["ratio"] == 0.5
        assert st["ratio"]["input"] == "FW" and st["ratio"]["wild"] == pytest.approx(40.0)
        table = smcrt("status")
        assert table.returncode == 0, table.stderr
        assert "loop FIC1 ratio 0.5 x wild flow FW 40 + 0 = ratio SP 20 (limits 0.2, 1)" \
            in table.stdout, table.stdout
        out = smcrt("set", "FIC1", "--ratio", "0.75")
        assert out.returncode == 0 and "ratio 0.75" in out.stdout, out.stderr
        assert rt.blocks["FIC1"].ratio.ratio == 0.75
        out = smcrt("set", "FIC1", "--ratio", "3")
        assert out.returncode == 1 and "ratio 3.0 outside [0.2, 1]" in out.stderr
        out = smcrt("set", "FIC2", "--ratio", "0.5")
        assert out.returncode == 1 and "loop FIC2 has no ratio station" in out.stderr
        log = [e for e in rt.executive.command_log if e["action"] == "ratio"]
        assert [e["ok"] for e in log] == [True, False, False]
        assert log[0]["source"].startswith("socket:uid=")
