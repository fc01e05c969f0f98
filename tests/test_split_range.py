"""Split range (runtime/split_range.py, issue 18): the mapping of one loop output onto several
outputs; the derived OP limits (anti-windup sees the combined range); in the executive, every
output written from the loop output every scan, the status, safe values; every law behind a
heat/cool split on a simulated two-input process (no windup while every output is
saturated), bumpless MANUAL -> AUTO; a bad PV's safe output mapped to every output;
determinism; the shipped example; the configuration's errors at their lines."""

from __future__ import annotations

import json
import math

import pytest

from runtime.clock import VirtualClock
from runtime.config import load_config
from runtime.config.build import build
from runtime.laws import known_kinds
from runtime.scan import Command
from runtime.split_range import SplitOutput, live_op_range
from tests.config.cli import EXAMPLES, line_of, run_inprocess, validate_edited

COOL = SplitOutput("cool", (0.0, 49.0), (100.0, 0.0))
HEAT = SplitOutput("heat", (51.0, 100.0), (0.0, 100.0), out_limits=(0.0, 80.0))


# ---------------------------------------------------------------------------- the mapping
def test_each_output_is_linear_over_its_range_flat_outside_and_clamped():
    assert [COOL.value(x) for x in (-5.0, 0.0, 24.5, 49.0, 50.0, 100.0)] == \
        [100.0, 100.0, 50.0, 0.0, 0.0, 0.0]
    assert [HEAT.value(x) for x in (0.0, 51.0, 75.5, 90.2, 100.0)] == \
        [0.0, 0.0, 50.0, 80.0, 80.0]                   # 80 = out_limits' high


def test_the_loop_limits_are_where_some_output_still_moves():
    """The heater's limit 80 % is reached at loop OP 51 + 0.8 * 49 = 90.2: above it no output
    moves, so the loop's OP high limit is 90.2 (the law sees the combined limits)."""
    assert COOL.live_range() == (0.0, 49.0)
    assert HEAT.live_range() == pytest.approx((51.0, 90.2))
    assert live_op_range((COOL, HEAT)) == pytest.approx((0.0, 90.2))
    overlap = SplitOutput("v2", (40.0, 100.0), (0.0, 100.0))
    assert live_op_range((SplitOutput("v1", (0.0, 60.0), (0.0, 100.0)), overlap)) == (0.0, 100.0)


@pytest.mark.parametrize("kw, message", [
    ({"op_range": (50.0, 50.0)}, "op_range must be \\[low, high\\] with low < high"),
    ({"out_range": (30.0, 30.0)}, "does not move the output"),
    ({"out_limits": (120.0, 150.0)}, "leave no part of out_range"),
    ({"out_limits": (80.0, 20.0)}, "out_limits must be \\[low, high\\]"),
    ({"op_range": (0.0, math.inf)}, "must be finite")])
def test_settings_that_cannot_move_the_output_are_refused(kw, message):
    with pytest.raises(ValueError, match=message):
        SplitOutput("v", **{"op_range": (0.0, 50.0), "out_range": (0.0, 100.0), **kw})


# ------------------------------------------------------------------- a heat/cool process
def _config(tmp_path, law: str = "imc", *, kind: str = "foptd", op0: float = 65.0,
            extra: str = "") -> str:
    """Heater (+g) and cooler (-g) on one PV (the cooler's channel adds_to it); TIC splits
    0-50 % cooler 100 -> 0, 50-100 % heater 0 -> 100 (no gap: the loop sees gain 2 g)."""
    g, tau, theta = (1.0, 20.0, 4.0) if kind == "foptd" else (0.05, 5.0, 4.0)
    text = f"""
scan: {{period: 0.5}}
drivers:
  plant:
    kind: sim
    channels:
      - {{plant: {{name: {kind}, gain: {g}, tau: {tau}, dead_time: {theta}}}, actuator: heat,
         sensor: t, u0: 30.0, y0: 50.0}}
      - {{plant: {{name: {kind}, gain: {-g}, tau: {tau}, dead_time: {theta}}}, actuator: cool,
         sensor: c, u0: 0.0, adds_to: t}}
    outputs: [{{name: heat}}, {{name: cool}}]
loops:
  TIC:
    law: {law}
    model: {{kind: {kind}, gain: {2 * g}, tau: {tau}, dead_time: {theta}}}
    tuning: auto
    pv: t
    split:
      - {{output: cool, op_range: [0.0, 50.0], out_range: [100.0, 0.0]}}
      - {{output: heat, op_range: [50.0, 100.0], out_range: [0.0, 100.0]}}
    initial_mode: auto
    initial_sp: 50.0
    initial_output: {op0}
    safe_output: 50.0
{extra}"""
    path = tmp_path / f"split-{law}.yaml"
    path.write_text(text)
    return str(path)


def _run(path: str, loads, duration: float):
    """Lockstep run with heat loads ``[(t, level)]`` on t; per scan: t, PV, loop OP and the
    written outputs."""
    rt = build(load_config(path), clock=VirtualClock(), use_retain=False,
               use_config_trend=False, use_journal=False)
    ex, block = rt.executive, rt.blocks["TIC"]
    for at, level in loads:
        rt.loads["t"].set(at, level)
    rows = []
    ex.add_housekeeping(lambda ex, t: rows.append((t, block.pv, block.op, ex.outputs["cool"],
                                                   ex.outputs["heat"])))
    ex.run(duration=duration, report=False)
    return rt, rows


LAWS = known_kinds()


@pytest.mark.parametrize("law", LAWS)
def test_every_law_rides_through_a_saturated_split_without_windup(tmp_path, law):
    """A heat load beyond the cooler's capacity (150 % of a valve against 100 %) from the
    start to 300 s, the loop starting with the cooler open and the heater shut (OP 0): the
    loop OP sits at its combined low limit 0 (never below: the law is told the clamped
    output) while the PV stays far above SP. When the load goes the PV falls through SP and
    the loop output leaves the limit within a few dead times of the PV's crossing (a wound-up
    law would hold it there for about the length of the saturation). Every scan, each output
    is exactly its mapping of the loop output."""
    kind = "ifoptd" if law in ("spsmc", "mm99") else "foptd"
    _, rows = _run(_config(tmp_path, law, kind=kind, op0=0.0), [(0.0, 150.0), (300.0, 0.0)],
                   700.0)
    for t, pv, op, cool, heat in rows:
        assert 0.0 <= op <= 100.0
        assert (cool, heat) == (COOL_OF(op), HEAT_OF(op))
    saturated = [r for r in rows if r[0] < 300.0]
    assert all(r[2] == 0.0 and r[3] == 100.0 and r[4] == 0.0 for r in saturated), law
    assert all(r[1] > 50.0 for r in saturated if r[0] > 10.0)
    cross = next(t for t, pv, *_ in rows if t > 300.0 and pv < 50.0)
    leave = next(t for t, pv, op, *_ in rows if t > 300.0 and op > 0.0)
    assert leave <= cross + 3 * 4.0, (law, cross, leave)


def COOL_OF(op):
    return SplitOutput("cool", (0.0, 50.0), (100.0, 0.0)).value(op)


def HEAT_OF(op):
    return SplitOutput("heat", (50.0, 100.0), (0.0, 100.0)).value(op)


def test_a_heat_load_is_rejected_by_cooling_and_the_status_shows_each_output(tmp_path):
    """A load of 36 % of the heater needs -6 % of heating: the loop moves into the cooling
    range (OP < 50), the PV returns to SP; status has each output's value."""
    rt, rows = _run(_config(tmp_path), [(50.0, 36.0)], 500.0)
    t, pv, op, cool, heat = rows[-1]
    assert pv == pytest.approx(50.0, abs=0.01)
    assert op < 50.0 and heat == 0.0 and cool == pytest.approx(6.0, abs=0.05)
    st = rt.executive.status()["loops"]["TIC"]
    assert st["split"] == [{"output": "cool", "value": cool}, {"output": "heat", "value": heat}]
    assert st["op_limits"] == [0.0, 100.0]


def test_two_runs_are_bit_identical(tmp_path):
    path = _config(tmp_path, "imsmc")
    assert _run(path, [(50.0, 36.0)], 300.0)[1] == _run(path, [(50.0, 36.0)], 300.0)[1]


def test_the_safe_output_is_mapped_to_each_outputs_safe_value_and_the_watchdog_uses_it(tmp_path):
    """safe_output 50 shuts both (the cooler at the end of its range, the heater at its
    start): each output point gets that as its safe_value; a watchdog trip writes them."""
    rt, _ = _run(_config(tmp_path), [], 20.0)
    outs = rt.drivers["plant"].outputs
    assert (outs["cool"].safe_value, outs["heat"].safe_value) == (0.0, 0.0)
    ex = rt.executive
    ex._trip_requested = True       # what the watchdog thread does on a trip
    ex.run(scans=1, report=False)
    assert (ex.outputs["cool"], ex.outputs["heat"]) == (0.0, 0.0)
    assert rt.blocks["TIC"].mode.value == "manual"


def test_an_outputs_own_safe_value_is_kept(tmp_path):
    path = _config(tmp_path)
    text = open(path).read().replace("outputs: [{name: heat}, {name: cool}]",
                                     "outputs: [{name: heat, safe_value: 5.0}, {name: cool}]")
    open(path, "w").write(text)
    rt = build(load_config(path), use_retain=False, use_config_trend=False, use_journal=False)
    assert rt.drivers["plant"].outputs["heat"].safe_value == 5.0
    assert rt.drivers["plant"].outputs["cool"].safe_value == 0.0


# ---------------------------------------------------------------------------- the example
def test_the_shipped_example_holds_sp_under_a_load_the_heater_alone_cannot(capsys):
    rc, out, err = run_inprocess(capsys, "sim", "config/examples/split-range.yaml", "--json")
    assert rc == 0, err
    loops = json.loads(out)["loops"]
    load = {n: next(p for p in loops[n]["phases"] if p["t_start"] == 200.0)
            for n in ("TIC1", "TIC2")}
    assert load["TIC2"]["iae"] <= 0.5 * load["TIC1"]["iae"], load
    assert load["TIC1"]["settling_time"] is None          # an offset: the heater is shut
    assert load["TIC2"]["settling_time"] is not None


# ---------------------------------------------------------------------------- the config
def _validate(capsys, tmp_path, old: str, new: str) -> str:
    return validate_edited(capsys, tmp_path, "split-range", [(old, new)])


def test_an_output_claimed_by_another_loop_is_refused_at_its_line(capsys, tmp_path):
    old = "{output: heat2, op_range"
    err = _validate(capsys, tmp_path, old, "{output: heat1, op_range")
    assert (f"bad.yaml:{line_of('split-range', old)}:" in err and "loops.TIC2.split[1].output: output "
            "'heat1' is already written by loop 'TIC1': one writer per signal" in err), err


def test_the_same_output_twice_in_a_split_is_refused(capsys, tmp_path):
    err = _validate(capsys, tmp_path, "{output: heat2, op_range", "{output: cool2, op_range")
    assert "loops.TIC2.split[1].output: output 'cool2' is already split entry 0" in err


@pytest.mark.parametrize("old, new, message", [
    ("    pv: t2\n    split:", "    pv: t2\n    op: heat2\n    split:",
     "loops.TIC2.op: give op or split, not both"),
    ("    pv: t2\n    split:", "    pv: t2\n    op_high: 90.0\n    split:",
     "loops.TIC2.op_high: not given with split"),
    ("out_range: [0.0, 100.0]}", "out_range: [0.0, 100.0], out_limits: [200.0, 300.0]}",
     "loops.TIC2.split[1].out_limits: out_limits [200, 300] leave no part"),
    ("op_range: [51.0, 100.0]", "op_range: [51.0]", "loops.TIC2.split[1].op_range: needs at least 2"),
    ("op_range: [51.0, 100.0]", "op_range: [51.0, 100.0], gain: 2",
     "loops.TIC2.split[1].gain: unknown key"),
    ("    safe_output: 50.0 ", "    safe_output: 150.0 ",
     "loops.TIC2.safe_output: must be inside [op_low, op_high] = [0, 100]"),
    ("    pv: t2\n    split:\n      - {output: cool2, op_range: [0.0, 49.0], out_range: [100.0, 0.0]}\n"
     "      - {output: heat2, op_range: [51.0, 100.0], out_range: [0.0, 100.0]}\n",
     "    pv: t2\n", "loops.TIC2: a loop needs op (its output point) or split"),
    ("{output: heat2, op_range", "{output: t1, op_range",
     "loops.TIC2.split[1].output: 't1' is an input of driver 'plant'; it must be an output"),
])
def test_bad_split_settings_are_refused_at_their_key(capsys, tmp_path, old, new, message):
    assert message in _validate(capsys, tmp_path, old, new)


@pytest.mark.parametrize("law", LAWS)
def test_manual_to_auto_is_bumpless_on_every_output(tmp_path, law):
    """MANUAL at 30 % of the loop output (the cooler at 40 %), then AUTO: the first automatic
    scan writes the same outputs (the law starts from the loop output)."""
    kind = "ifoptd" if law in ("spsmc", "mm99") else "foptd"
    rt = build(load_config(_config(tmp_path, law, kind=kind)), clock=VirtualClock(),
               use_retain=False, use_config_trend=False, use_journal=False)
    ex, block = rt.executive, rt.blocks["TIC"]
    ex.run(duration=20.0, report=False)
    ex.submit(Command("TIC", "mode", "manual"))
    ex.submit(Command("TIC", "output", 30.0))
    ex.run(duration=20.0, report=False)
    assert (ex.outputs["cool"], ex.outputs["heat"]) == (40.0, 0.0)
    ex.submit(Command("TIC", "mode", "auto"))
    ex.run(scans=1, report=False)
    assert block.mode.value == "auto"
    assert block.op == pytest.approx(30.0, abs=1e-6)
    assert ex.outputs["cool"] == pytest.approx(40.0, abs=1e-5) and ex.outputs["heat"] == 0.0


def test_a_bad_pv_takes_every_output_to_its_mapped_safe_value(tmp_path):
    """bad_pv_action safe: a NaN from the temperature sensor (a sim fault at 10 s) takes the
    loop output to safe_output 50 (in the middle: both shut); each output written is its
    mapping of it, with the loop's fallback alarm."""
    from runtime.scenario_format import ScenarioEvent

    path = _config(tmp_path)
    text = open(path).read().replace("    safe_output: 50.0", "    safe_output: 50.0\n"
                                     "    bad_pv_action: safe")
    open(path, "w").write(text)
    rt = build(load_config(path), clock=VirtualClock(), use_retain=False,
               use_config_trend=False, use_journal=False)
    rt.devices["plant"].schedule([ScenarioEvent(0, 10.0, "fault", "t", "nan", domain="sensor")])
    ex, block = rt.executive, rt.blocks["TIC"]
    ex.run(duration=9.0, report=False)
    assert ex.outputs["heat"] == pytest.approx(30.0, abs=1e-6)
    ex.run(duration=3.0, report=False)
    assert block.op == 50.0 and block.fallback_state == "safe"
    assert (ex.outputs["cool"], ex.outputs["heat"]) == (0.0, 0.0)
    assert [s["value"] for s in block.status()["split"]] == [0.0, 0.0]
    assert "fallback" in block.alarms.active


def test_an_online_reload_keeps_the_mapped_safe_values_and_the_derived_limits(tmp_path):
    """A reload that changes an online key of the split loop (its gap) and of a driver point
    (a unit): the split outputs keep the safe values mapped from the loop's safe_output, the
    loop its derived OP limits (the running executive, real time, in a thread)."""
    import threading

    from runtime.clock import RealTimeClock
    from runtime.online_change import Reloader

    path = _config(tmp_path)
    rt = build(load_config(path), clock=RealTimeClock(), use_retain=False,
               use_config_trend=False, use_journal=False)
    outs = rt.drivers["plant"].outputs
    assert (outs["cool"].safe_value, outs["heat"].safe_value) == (0.0, 0.0)
    rt.open()
    t = threading.Thread(target=lambda: rt.executive.run(open_drivers=False), daemon=True)
    t.start()
    try:
        new = tmp_path / "b.yaml"
        new.write_text(open(path).read().replace("    safe_output: 50.0", "    safe_output: 20.0"
                                                 "\n    gap: 0.5").replace(
            "outputs: [{name: heat}, {name: cool}]",
            "outputs: [{name: heat, unit: '%'}, {name: cool}]"))
        ans = Reloader(rt).reload(new, source="test")
        assert ans["ok"] and ans["applied"], ans
    finally:
        rt.executive.stop()
        t.join(5)
        rt.shutdown()
    outs = rt.drivers["plant"].outputs
    assert outs["heat"].unit == "%"
    assert (outs["cool"].safe_value, outs["heat"].safe_value) == (60.0, 0.0)   # at OP 20
    cfg = rt.blocks["TIC"].config
    assert (cfg.op_low, cfg.op_high, cfg.gap, cfg.safe_output) == (0.0, 100.0, 0.5, 20.0)


def test_the_loop_output_of_split_outputs_read_back():
    """runtime.split_range.loop_op_of (a restart's read-back): on a moving part the exact
    inverse, in a gap its middle, in an overlap the one output that gives both; outputs no
    loop output gives are refused with their values."""
    from runtime.split_range import loop_op_of

    heat_cool = (SplitOutput("cool", (0, 45), (100, 0)), SplitOutput("heat", (55, 100), (0, 100)))
    assert loop_op_of(heat_cool, {"cool": 0.0, "heat": 100 * 15 / 45})[0] == pytest.approx(70.0)
    assert loop_op_of(heat_cool, {"cool": 0.0, "heat": 0.0})[0] == pytest.approx(50.0)
    assert loop_op_of(heat_cool, {"cool": 50.0, "heat": 0.0})[0] == pytest.approx(22.5)
    op, why = loop_op_of(heat_cool, {"cool": 50.0, "heat": 10.0})
    assert op is None and why == ("the outputs read back (cool 50, heat 10) are given by no "
                                  "one loop output in [0, 100]")
    overlap = (SplitOutput("a", (0, 60), (0, 100)), SplitOutput("b", (40, 100), (0, 100)))
    assert loop_op_of(overlap, {"a": 100 * 50 / 60, "b": 100 * 10 / 60})[0] == pytest.approx(50.0)
