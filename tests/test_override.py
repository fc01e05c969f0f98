"""Override selection (runtime/selector.py, issue 18): a low select of two loops' outputs onto
one valve with external reset feedback. The shipped example (a flow controller limited by a
pressure override) takes over and hands back without a bump, and holds the pressure where a
selector without reset feedback lets it overshoot; every law behind it; a bad PV excludes its
loop (alarmed), all bad puts the output at its safe value; a MANUAL member tracks the
selected output; determinism; status; the configuration's errors at their lines."""

from __future__ import annotations

import math

import pytest

from drivers.quality import Quality
from runtime.alarms import AlarmSet
from runtime.block import LawSpec, LoopBlock, LoopConfig, Mode
from runtime.clock import VirtualClock
from runtime.config import load_config
from runtime.config.build import build
from runtime.laws import known_kinds
from runtime.models import FOPTD
from runtime.scan import Command
from runtime.selector import Selector, SelectorConfig
from runtime.tuning import tune
from tests.config.cli import EXAMPLES, line_of, run_inprocess, validate_edited

GOOD, BAD = Quality.GOOD, Quality.BAD


class NoResetSelector(Selector):
    """The comparison: a low select whose loops each close their law's sample with their
    own output (no external reset feedback, no tracking of the excluded)."""

    def apply(self, t: float) -> float:
        best = min(self.blocks, key=lambda b: b.op)
        self.selected, self.value = best.name, best.op
        self._image[self.config.output] = best.op
        for b in self.blocks:
            b.reset_from(b.op)
        return best.op


def _run_example(path=EXAMPLES / "override.yaml", naive: bool = False, law: str | None = None):
    """The example's scenario (flow SP 55 at 20 s, a pressure load of +25 % from 100 s to
    350 s) in lockstep; per scan: t, valve, selected, FIC1 op, PIC1 op, flow, pressure."""
    cfg = load_config(path)
    rt = build(cfg, clock=VirtualClock(), use_retain=False, use_config_trend=False,
               use_journal=False)
    ex = rt.executive
    sel = ex.selectors["FV1"]
    if naive:
        sel.__class__ = NoResetSelector
    rt.loads["p1"].set(100.0, 25.0)
    rt.loads["p1"].set(350.0, 0.0)
    f, p = rt.blocks["FIC1"], rt.blocks["PIC1"]
    rows = []
    ex.add_housekeeping(lambda ex, t: rows.append((t, sel.value, sel.selected, f.op, p.op,
                                                   f.pv, p.pv)))
    ex.run(duration=20.0, report=False)
    ex.submit(Command("FIC1", "sp", 55.0))
    ex.run(duration=580.0, report=False)
    return rt, rows


def _switches(rows):
    return [(r[0], q[2], r[2], r[1] - q[1]) for q, r in zip(rows, rows[1:]) if r[2] != q[2]]


def test_the_override_takes_over_and_hands_back_without_a_bump():
    """PIC1 takes over when the restriction comes (about 103 s) and hands back when it goes
    (about 354 s); the valve's step at each switch is no larger than its steps in the second
    around it (the laws' own moves), and the pressure stays within 0.1 bar of its limit."""
    rt, rows = _run_example()
    sw = [s for s in _switches(rows) if s[0] > 50.0]
    assert [(a, b) for _, a, b, _ in sw] == [("FIC1", "PIC1"), ("PIC1", "FIC1")], sw
    assert 100.0 < sw[0][0] < 110.0 and 350.0 < sw[1][0] < 360.0
    steps = [abs(r[1] - q[1]) for q, r in zip(rows, rows[1:])]
    for t, _, _, step in sw:
        k = next(i for i, r in enumerate(rows) if r[0] == t) - 1
        around = steps[k - 4:k] + steps[k + 1:k + 5]
        assert abs(step) <= max(around) + 1e-9, (t, step, around)
    load = [r for r in rows if 100.0 <= r[0] < 350.0]
    assert max(r[6] for r in load) < 6.1
    assert rows[-1][5] == pytest.approx(55.0, abs=1e-3) and rows[-1][2] == "FIC1"
    st = rt.executive.status()
    assert st["selectors"]["FV1"]["selected"] == "FIC1"
    assert st["loops"]["FIC1"]["selected"] is True and st["loops"]["PIC1"]["selected"] is False
    assert st["loops"]["PIC1"]["selector"] == "FV1"


def test_without_reset_feedback_the_deselected_loops_wind_up_and_the_pressure_overshoots():
    """The same plant and laws with each law closing its sample with its own output: while
    deselected PIC1 winds up to its limit 100 %, so it takes over only after unwinding (later)
    and the pressure overshoots its limit by about 0.8 bar (with reset feedback: < 0.1)."""
    _, rows = _run_example(naive=True)
    assert max(r[4] for r in rows if 50.0 < r[0] < 100.0) == 100.0     # PIC1 wound up
    sw = [s for s in _switches(rows) if s[0] > 50.0]
    assert sw[0][0] > 108.0
    load = [r for r in rows if 100.0 <= r[0] < 350.0]
    assert max(r[6] for r in load) > 6.5


def test_two_runs_are_bit_identical():
    assert _run_example()[1] == _run_example()[1]


LAWS = known_kinds()


@pytest.mark.parametrize("law", LAWS)
def test_every_law_behind_the_override_limits_the_pressure_without_creep(tmp_path, law):
    """Every law as both loops' law (the IFOPTD laws on IFOPTD models of the same valve): the
    valve stays finite and inside its limits; PIC1 holds it during the restriction (at 300 s)
    and the pressure stays below 7.5 bar (its limit 6; 8 at this flow without the override;
    IM-SMC peaks at 7.04, classical SMC at 6.73, the others below 6.45); the deselected
    FIC1's candidate does not creep while PIC1 holds the valve (250-350 s: it moves by less
    than 2 % of the valve's range). How each law hands back is in docs/control-laws.md ("Override selection"): not every law does it as
    cleanly as IMC and PID."""
    text = (EXAMPLES / "override.yaml").read_text().replace("law: imc", f"law: {law}")
    if law in ("spsmc", "mm99"):
        text = text.replace("model: {kind: foptd, gain: 1.0, tau: 4.0",
                            "model: {kind: ifoptd, gain: 0.25, tau: 1.0")
        text = text.replace("model: {kind: foptd, gain: 0.1, tau: 15.0",
                            "model: {kind: ifoptd, gain: 0.0067, tau: 1.0")
    text = text.replace("scenario: override.scenario.yaml",
                        f"scenario: {EXAMPLES / 'override.scenario.yaml'}")
    path = tmp_path / f"override-{law}.yaml"
    path.write_text(text)
    _, rows = _run_example(path)
    assert all(math.isfinite(r[1]) and 0.0 <= r[1] <= 100.0 for r in rows)
    assert next(r for r in rows if r[0] == 300.0)[2] == "PIC1", law
    assert max(r[6] for r in rows if 100.0 <= r[0] < 350.0) < 7.5, law
    held = [r[3] for r in rows if 250.0 <= r[0] < 350.0]
    assert max(held) - min(held) < 2.0, (law, min(held), max(held))


@pytest.mark.parametrize("law", ["imc", "pid"])
def test_imc_and_pid_hand_back_to_the_flow_set_point_without_a_bump(tmp_path, law):
    text = (EXAMPLES / "override.yaml").read_text().replace("law: imc", f"law: {law}")
    path = tmp_path / f"override-{law}.yaml"
    path.write_text(text.replace("scenario: override.scenario.yaml",
                                 f"scenario: {EXAMPLES / 'override.scenario.yaml'}"))
    _, rows = _run_example(path)
    assert rows[-1][2] == "FIC1" and rows[-1][5] == pytest.approx(55.0, abs=0.01)
    steps = [abs(r[1] - q[1]) for q, r in zip(rows, rows[1:])]
    for t, _, _, step in _switches(rows):
        if t < 50.0:        # the end of the set-point ramp (the law's own kick)
            continue
        k = next(i for i, r in enumerate(rows) if r[0] == t) - 1
        assert abs(step) <= max(steps[max(0, k - 4):k] + steps[k + 1:k + 5]) + 1e-9, (law, t)


# ------------------------------------------------------------------- bad input, MANUAL
MODEL = FOPTD(1.0, 10.0, 2.0)


def _pair(safe: float | None = 5.0):
    def block(name, sp):
        cfg = LoopConfig(name, op_low=0.0, op_high=100.0, initial_mode=Mode.AUTO,
                         initial_sp=sp, initial_output=40.0)
        return LoopBlock(cfg, LawSpec("pid", MODEL, dict(tune("pid", MODEL).params)), 0.5)
    a, b = block("FIC1", 50.0), block("PIC1", 50.0)
    image: dict[str, float] = {}
    alarms = AlarmSet("runtime")
    sel = Selector(SelectorConfig("FV1", "low", ("FIC1", "PIC1"), "fv1", safe), [a, b], image,
                   alarms, 40.0)
    return a, b, sel, image, alarms


def _scan(a, b, sel, pv_a, pv_b, q_a=GOOD, q_b=GOOD):
    t = a.executions * 0.5
    a.execute(t, pv_a, q_a)
    b.execute(t, pv_b, q_b)
    return sel.apply(t)


def test_a_loop_with_a_bad_pv_is_excluded_and_cannot_win_by_its_held_output():
    """PIC1 (PV below SP: it wants to open) is deselected; its PV goes bad while FIC1 asks
    for less and less: PIC1's held output would be the lowest, but it is excluded (candidate
    None, alarms bad_pv and fallback) and FIC1 keeps the valve; PIC1's output tracks it."""
    a, b, sel, image, _ = _pair()
    for _ in range(20):
        _scan(a, b, sel, 50.0, 45.0)
    assert sel.selected == "FIC1"
    for _ in range(40):
        v = _scan(a, b, sel, 52.0, math.nan, q_b=BAD)      # FIC1 closes the valve
    assert sel.selected == "FIC1" and sel.candidates["PIC1"] is None
    assert v == a.op == image["fv1"] and v < 40.0
    assert {"bad_pv", "fallback"} <= set(b.alarms.active)
    assert b.op == pytest.approx(v, abs=2.0)                  # tracks the valve


def test_when_every_pv_is_bad_the_output_goes_to_its_safe_value_with_an_alarm():
    a, b, sel, image, alarms = _pair(safe=5.0)
    for _ in range(10):
        _scan(a, b, sel, 50.0, 45.0)
    v = _scan(a, b, sel, math.nan, math.nan, BAD, BAD)
    assert v == image["fv1"] == 5.0 and sel.selected is None
    assert "selector:FV1" in alarms.active
    assert "no loop can be selected" in alarms.alarms["selector:FV1"].message
    assert alarms.alarms["selector:FV1"].priority.value == "high"
    for loop in (a, b):                 # good again, the operator returns them to AUTO
        loop.execute(a.executions * 0.5, 50.0, GOOD)
        assert loop.set_mode(Mode.AUTO)[0]
    first = _scan(a, b, sel, 50.0, 45.0)
    assert first == pytest.approx(5.0, abs=1.0)                # from the safe value, no bump
    assert "selector:FV1" not in alarms.active and sel.selected is not None


def test_without_a_safe_output_the_selector_holds():
    a, b, sel, _, _ = _pair(safe=None)
    for _ in range(10):
        held = _scan(a, b, sel, 50.0, 45.0)
    assert _scan(a, b, sel, math.nan, math.nan, BAD, BAD) == held


def test_a_manual_member_tracks_the_selected_output_and_returns_bumplessly():
    a, b, sel, _, _ = _pair()
    for _ in range(10):
        _scan(a, b, sel, 50.0, 45.0)
    assert b.set_mode(Mode.MANUAL)[0]
    for _ in range(20):
        v = _scan(a, b, sel, 51.0, 45.0)
    assert sel.candidates["PIC1"] is None
    assert b.manual_op == pytest.approx(v, abs=1e-9) or b.op == pytest.approx(v, abs=0.5)
    assert b.set_mode(Mode.AUTO)[0]
    before = v
    after = _scan(a, b, sel, 51.0, 45.0)
    assert abs(after - before) < 1.0


# ---------------------------------------------------------------------------- the config
def _validate(capsys, tmp_path, old: str, new: str) -> str:
    return validate_edited(capsys, tmp_path, "override", [(old, new)])


def test_a_selector_naming_an_unknown_loop_is_refused_at_its_line(capsys, tmp_path):
    old = "    loops: [FIC1, PIC1]"
    err = _validate(capsys, tmp_path, old, "    loops: [FIC1, PIC2]")
    assert f"bad.yaml:{line_of('override', old)}:" in err and "selectors.FV1.loops[1]: unknown loop 'PIC2'" in err


def test_a_selector_output_written_by_a_loop_is_refused_at_its_line(capsys, tmp_path):
    text_old = "    pv: p1\n"
    err = _validate(capsys, tmp_path, text_old, "    pv: p1\n    op: fv1\n")
    assert "loops.PIC1.op: not given for a loop of selector 'FV1'" in err
    assert "selectors.FV1.output: output 'fv1' is already written by loop 'PIC1'" in err


@pytest.mark.parametrize("old, new, message", [
    ("    output: fv1\n", "    output: f1\n",
     "selectors.FV1.output: 'f1' is an input of driver 'plant'; it must be an output"),
    ("    select: low\n", "    select: lowest\n", "selectors.FV1.select: must be one of"),
    ("    loops: [FIC1, PIC1]", "    loops: [FIC1]", "selectors.FV1.loops: needs at least 2"),
    ("    pv: p1\n", "    pv: p1\n    track: {input: f1}\n",
     "loops.PIC1.track: not given for a loop of selector 'FV1'"),
    ("    pv: f1\n", "    pv: f1\n    task: slow\n",
     "selectors.FV1.loops: the loops of a selector run in one task"),
    ("    pv: f1\n", "    pv: f1\n    op: fv1\n", "loops.FIC1.op: not given for a loop of selector"),
    ("  FV1:\n    select: low", "  FIC1:\n    select: low",
     "selectors.FIC1: selector name 'FIC1' is a loop's name"),
])
def test_bad_selector_settings_are_refused_at_their_key(capsys, tmp_path, old, new, message):
    if "task: slow" in new:
        new_scan = "scan:\n  period: 0.25              # s\n  tasks: {main: {}, slow: {divisor: 2}}\n"
        text_old = "scan:\n  period: 0.25              # s\n"
        err = validate_edited(capsys, tmp_path, "override", [(old, new), (text_old, new_scan)])
    else:
        err = _validate(capsys, tmp_path, old, new)
    assert message in err, err


def test_a_loop_in_two_selectors_is_refused(capsys, tmp_path):
    err = _validate(capsys, tmp_path, "sim:\n", "  FV2: {select: high, loops: [PIC1, FIC1], "
                    "output: fv1}\n\nsim:\n".replace("  FV2", "  FV2"))
    assert "selectors.FV2.loops[0]: loop 'PIC1' is already in selector 'FV1'" in err


def test_the_selection_is_in_the_trend_and_the_interfaces_snapshot(tmp_path):
    """Trend: a row per execution under the selector's name (op its output, mode the selected
    loop); the interfaces' snapshot (light_status): ``selectors`` and each member's
    ``selected``."""
    from runtime.interfaces import light_status
    from runtime.trend import read_trend

    cfg = load_config(EXAMPLES / "override.yaml")
    rt = build(cfg, clock=VirtualClock(), trend_path=tmp_path / "t.csv", use_retain=False,
               use_config_trend=False, use_journal=False)
    rt.loads["p1"].set(10.0, 40.0)      # the pressure override takes over at once
    ex = rt.executive
    ex.run(duration=60.0, report=False)
    rt.trend.close()
    snap = light_status(ex, 60.0)
    assert snap["selectors"]["FV1"]["selected"] == "PIC1"
    assert snap["loops"]["PIC1"]["selected"] is True and snap["loops"]["FIC1"]["selected"] is False
    text = (tmp_path / "t.csv").read_text().splitlines()
    rows = [r.split(",") for r in text[1:] if r.split(",")[2] == "FV1"]
    assert len(rows) == 240
    assert rows[0][6] == "FIC1" and rows[-1][6] == "PIC1"
    assert float(rows[-1][5]) == ex.selectors["FV1"].value
    back = read_trend(tmp_path / "t.csv")["FV1"]
    assert back["mode"][-1] == "PIC1" and math.isnan(back["sp"][-1])


def test_the_control_sockets_status_shows_the_selection(tmp_path):
    """The control socket's status (ControlServer.snapshot: what ``smcrt status`` gets),
    taken while the example runs in lockstep: ``selectors`` and each member's ``selected``."""
    import threading

    from runtime.control import ControlServer

    rt = build(load_config(EXAMPLES / "override.yaml"), clock=VirtualClock(), use_retain=False,
               use_config_trend=False, use_journal=False)
    ex = rt.executive
    got = {}
    rt.open()
    try:
        with ControlServer(ex, tmp_path / "control.sock") as server:
            ex.run(duration=10.0, open_drivers=False, report=False)
            reader = threading.Thread(target=lambda: got.update(server.snapshot(timeout=30.0)))
            reader.start()
            while reader.is_alive():
                ex.run(scans=1, open_drivers=False, report=False)
            reader.join()
    finally:
        for d in rt.drivers.values():
            d.close()
    assert got["loops"]["FIC1"]["quality"] == "good"
    assert got["selectors"]["FV1"]["selected"] == "FIC1"
    assert got["loops"]["FIC1"]["selected"] is True and got["loops"]["PIC1"]["selector"] == "FV1"


def test_the_status_table_shows_the_selection(capsys):
    import json

    from runtime.cli.control_cmds import _print_status

    rt, _ = _run_example()
    capsys.readouterr()
    _print_status(json.loads(json.dumps(rt.executive.status(), default=str)))
    out = capsys.readouterr().out
    assert "selector FV1 (low select of FIC1, PIC1): FIC1 selected, fv1 = 55" in out
    assert "55 (selected)" in out and "(deselected)" in out


def test_an_online_reload_keeps_the_selector_outputs_safe_value(tmp_path):
    """A reload changing a member's online settings (sp_ramp) leaves the selector's output
    point its safe value (the selector's safe_output)."""
    import threading

    from runtime.clock import RealTimeClock
    from runtime.online_change import Reloader

    text = (EXAMPLES / "override.yaml").read_text().replace(
        "scenario: override.scenario.yaml", f"scenario: {EXAMPLES / 'override.scenario.yaml'}")
    (tmp_path / "a.yaml").write_text(text)
    rt = build(load_config(tmp_path / "a.yaml"), clock=RealTimeClock(), use_retain=False,
               use_config_trend=False, use_journal=False)
    assert rt.drivers["plant"].outputs["fv1"].safe_value == 0.0
    rt.open()
    t = threading.Thread(target=lambda: rt.executive.run(open_drivers=False), daemon=True)
    t.start()
    try:
        (tmp_path / "b.yaml").write_text(text.replace("sp_ramp: 1.0", "sp_ramp: 2.0"))
        ans = Reloader(rt).reload(tmp_path / "b.yaml", source="test")
        assert ans["ok"] and ans["applied"], ans
    finally:
        rt.executive.stop()
        t.join(5)
        rt.shutdown()
    assert rt.blocks["FIC1"].config.sp_ramp == 2.0
    assert rt.drivers["plant"].outputs["fv1"].safe_value == 0.0


def test_a_bump_test_of_a_selectors_loop_is_refused():
    """In MANUAL a member is out of the select (its output tracks the selector's): a bump test
    of it would record a step that never reached the valve."""
    from runtime.commission.bumptest import BumpTest, BumpTestOptions

    rt = build(load_config(EXAMPLES / "override.yaml"), clock=VirtualClock(), use_retain=False,
               use_config_trend=False, use_journal=False)
    with pytest.raises(ValueError, match="loop FIC1 is in selector FV1: in MANUAL it is out"):
        BumpTest(rt, BumpTestOptions("FIC1", 5.0, 20.0, 60.0, 60.0))
