"""Online change of a ratio station's limits and bias and of a gain schedule's sets and
hysteresis (runtime/function_change.py, issue 18), in lockstep through the real Reloader path
on the shipped examples: the ratio clamped into new limits with an event and the SP ramped to
the new ratio SP; the active set's law re-installed bumplessly (or carried when it did not
change); the wild flow, the scheduling variable, a function added or removed restart-only
with the reason; bad values refused at their key."""

from __future__ import annotations

import pytest

from runtime.block import Mode
from tests.config.cli import EXAMPLES
from tests.online.lockstep import Lockstep, largest_move
from tests.online.plant import edit, write

RATIO = (EXAMPLES / "ratio.yaml").read_text(encoding="utf-8").replace(
    "sim:\n  scenario: ratio.scenario.yaml\n", "")
SCHEDULE = (EXAMPLES / "gain-schedule.yaml").read_text(encoding="utf-8").replace(
    "sim:\n  scenario: gain-schedule.scenario.yaml\n", "")
SETS = """\
        - {below: 42.0, model: {kind: foptd, gain: 0.5333, tau: 33.33, dead_time: 33.33}}
        - {below: 50.0, model: {kind: foptd, gain: 0.4152, tau: 29.41, dead_time: 29.41}}
        - {model: {kind: foptd, gain: 0.192, tau: 20.0, dead_time: 20.0}}
"""


def _run(tmp_path, text: str) -> Lockstep:
    return Lockstep(write(tmp_path, text))


def _events(b, kind: str) -> list[str]:
    return [e.message for e in b.alarms.events if e.kind == kind]


# ------------------------------------------------------------------------------ ratio
def test_new_ratio_limits_clamp_the_ratio_with_an_event_and_the_sp_ramps(tmp_path):
    text = edit(RATIO, initial_mode="initial_mode: cascade",
                ratio="ratio: {input: FW, initial: 0.5, limits: [0.2, 1.0]}\n    sp_ramp: 0.5")
    s = _run(tmp_path, text)
    try:
        b = s.rt.blocks["FIC1"]
        s.run(60.0)
        assert b.mode is Mode.CASCADE and b.set_ratio(0.9)[0]
        s.run(120.0)                                     # SP 0.9 x FW 40 = 36, reached
        assert b.sp == pytest.approx(36.0, abs=0.01)
        ans = s.reload(write(tmp_path, edit(text, ratio="ratio: {input: FW, initial: 0.5, "
                                                        "limits: [0.2, 0.7], bias: 1.0}"),
                             "b.yaml"))
        assert ans["applied"], ans
        assert {c["path"] for c in ans["changes"]} == {"loops.FIC1.ratio.limits",
                                                       "loops.FIC1.ratio.bias"}
        assert "FIC1: ratio 0.9 outside the new ratio limits [0.2, 0.7]: clamped to 0.7" \
            in ans["message"]
        assert _events(b, "ratio") == ["FIC1: ratio 0.9 outside the new ratio limits "
                                       "[0.2, 0.7]: clamped to 0.7"]
        assert b.ratio.ratio == 0.7 and b.mode is Mode.CASCADE
        s.run(60.0)
        t = [r[0] for r in s.rows]
        i = t.index(ans["scan_time"])
        assert b.sp_target == pytest.approx(0.7 * b.ratio.wild + 1.0)    # 29 at FW 40
        # the working SP ramped down at sp_ramp (0.5/s x 0.5 s), never stepped
        sp = s.sps("FIC1")
        assert max(abs(sp[k] - sp[k - 1]) for k in range(i, len(sp))) <= 0.25 + 1e-9
        assert sp[i] < sp[i - 1] and sp[-1] == pytest.approx(b.sp_target)
    finally:
        s.close()


def test_a_bias_change_outside_cascade_moves_nothing(tmp_path):
    s = _run(tmp_path, RATIO)
    try:
        b = s.rt.blocks["FIC1"]
        s.run(120.0)
        sp, ratio = b.sp_target, b.ratio.ratio
        ans = s.reload(write(tmp_path, edit(RATIO, ratio="ratio: {input: FW, initial: 0.5, "
                                                         "limits: [0.2, 1.0], bias: 2.0}"),
                             "b.yaml"))
        assert ans["applied"], ans
        s.run(20.0)
        assert b.sp_target == sp and b.mode is Mode.AUTO
        assert b.ratio.ratio == pytest.approx((sp - 2.0) / b.ratio.wild) and b.ratio.ratio != ratio
        t, op = s.ops("FIC1")
        i = t.index(ans["scan_time"])
        assert largest_move(t, op, t[i], t[-1] + 1) <= max(largest_move(t, op, t[i] - 20, t[i]),
                                                           1e-9)
        assert _events(b, "ratio") == []
    finally:
        s.close()


@pytest.mark.parametrize("new, key, message", [
    ("ratio: {input: FW, initial: 0.5, limits: [0.9, 0.3]}", "loops.FIC1.ratio.limits",
     "low < high"),
    ("ratio: {input: FW, initial: 0.5, limits: [0.6, 0.9]}", "loops.FIC1.ratio.initial",
     "inside limits"),
])
def test_bad_ratio_values_are_refused_at_their_key(tmp_path, new, key, message):
    s = _run(tmp_path, RATIO)
    try:
        ans = s.reload(write(tmp_path, edit(RATIO, ratio=new), "b.yaml"))
        assert not ans["ok"] and not ans["applied"]
        assert any(f": {key}: " in i and message in i for i in ans["issues"]), ans["issues"]
        assert s.rt.blocks["FIC1"].ratio.config.limits == (0.2, 1.0)
    finally:
        s.close()


def test_the_wild_flow_needs_a_restart(tmp_path):
    s = _run(tmp_path, RATIO)
    try:
        ans = s.reload(write(tmp_path, edit(RATIO, ratio="ratio: {input: F2, initial: 0.5, "
                                                         "limits: [0.2, 1.0]}"), "b.yaml"))
        assert not ans["applied"]
        assert [c["path"] for c in ans["restart"]] == ["loops.FIC1.ratio.input"]
        assert "wild flow is wired" in ans["restart"][0]["reason"]
    finally:
        s.close()


# --------------------------------------------------------------------------- schedule
def _schedule(tmp_path, sets: str = SETS, hysteresis: str = "hysteresis: 1.0") -> Lockstep:
    s = _run(tmp_path, SCHEDULE)
    s.run(300.0)                                        # SP 40: set 0, at rest
    b = s.rt.blocks["TIC1S"]
    assert b.schedule.active == 0
    s.law_before = b.law
    s.ans = s.reload(write(tmp_path, edit(SCHEDULE.replace(SETS, sets), hysteresis=hysteresis),
                           "b.yaml"))
    s.run(30.0)
    return s


def _first_moves(s: Lockstep, loop: str) -> tuple[float, float]:
    t, op = s.ops(loop)
    i = t.index(s.ans["scan_time"])
    return largest_move(t, op, t[i] - 30.0, t[i]), abs(op[i] - op[i - 1])


def test_the_active_sets_new_model_goes_in_service_bumplessly(tmp_path):
    sets = SETS.replace("gain: 0.5333", "gain: 0.6")
    s = _schedule(tmp_path, sets)
    try:
        b = s.rt.blocks["TIC1S"]
        assert s.ans["applied"], s.ans
        assert [c["path"] for c in s.ans["changes"]] == ["loops.TIC1S.schedule.sets"]
        assert b.schedule.active == 0 and b.law_spec.model.gain == 0.6
        assert b.law is b.schedule.laws[0] and b.law is not s.law_before
        before, first = _first_moves(s, "TIC1S")
        assert first <= max(before, 1e-9), (before, first)
        ev = _events(b, "schedule")
        assert len(ev) == 1 and "set 0 -> 0 (reload, sp 40)" in ev[0] and "K 0.6" in ev[0]
        assert b.schedule.status()["switches"] == 0
    finally:
        s.close()


def test_a_change_of_another_set_keeps_the_law_in_service(tmp_path):
    s = _schedule(tmp_path, SETS.replace("gain: 0.192", "gain: 0.2"))
    try:
        b = s.rt.blocks["TIC1S"]
        assert s.ans["applied"], s.ans
        assert b.law is s.law_before and b.schedule.laws[0] is s.law_before
        assert b.schedule.config.sets[2].law.model.gain == 0.2
        assert _events(b, "schedule") == []
    finally:
        s.close()


def test_new_boundaries_and_fewer_sets_switch_with_the_hysteresis(tmp_path):
    """Two sets, the boundary moved to 38 with hysteresis 1.5: SP 40 is above 38 + 1.5, so
    the set in service moves up to set 1 (the old set 2's model), bumplessly."""
    sets = ("        - {below: 38.0, model: {kind: foptd, gain: 0.5333, tau: 33.33, "
            "dead_time: 33.33}}\n"
            "        - {model: {kind: foptd, gain: 0.192, tau: 20.0, dead_time: 20.0}}\n")
    s = _schedule(tmp_path, sets, "hysteresis: 1.5")
    try:
        b = s.rt.blocks["TIC1S"]
        assert s.ans["applied"], s.ans
        assert {c["path"] for c in s.ans["changes"]} == {"loops.TIC1S.schedule.sets",
                                                         "loops.TIC1S.schedule.hysteresis"}
        assert b.schedule.active == 1 and b.law_spec.model.gain == 0.192
        assert b.schedule.status()["switches"] == 1 and b.schedule.status()["bounds"] == [38.0]
        before, first = _first_moves(s, "TIC1S")
        assert first <= max(before, 1e-9), (before, first)
        assert "set 0 -> 1 (reload, sp 40)" in _events(b, "schedule")[0]
    finally:
        s.close()


def test_inside_the_new_hysteresis_the_set_holds(tmp_path):
    """The boundary moved to 39.5 with hysteresis 1: SP 40 is below 39.5 + 1, so set 0 holds
    (with its law, unchanged, carried)."""
    s = _schedule(tmp_path, SETS.replace("below: 42.0", "below: 39.5"))
    try:
        b = s.rt.blocks["TIC1S"]
        assert s.ans["applied"], s.ans
        assert b.schedule.active == 0 and b.law is s.law_before
    finally:
        s.close()


@pytest.mark.parametrize("edit_, key, message", [
    ({"variable": "variable: pv"}, "loops.TIC1S.schedule.variable", "scheduling variable"),
])
def test_the_scheduling_variable_needs_a_restart(tmp_path, edit_, key, message):
    s = _run(tmp_path, SCHEDULE)
    try:
        ans = s.reload(write(tmp_path, edit(SCHEDULE, **edit_), "b.yaml"))
        assert not ans["applied"] and [c["path"] for c in ans["restart"]] == [key]
        assert message in ans["restart"][0]["reason"]
    finally:
        s.close()


def test_bad_boundaries_are_refused_at_their_key(tmp_path):
    s = _run(tmp_path, SCHEDULE)
    try:
        ans = s.reload(write(tmp_path, SCHEDULE.replace("below: 50.0", "below: 41.0"), "b.yaml"))
        assert not ans["ok"] and not ans["applied"]
        assert any(": loops.TIC1S.schedule.sets[1].below: must be above the previous boundary 42"
                   in i for i in ans["issues"]), ans["issues"]
        assert s.rt.blocks["TIC1S"].schedule.config.bounds == [42.0, 50.0]
    finally:
        s.close()


def test_a_loop_model_reload_keeps_the_scheduled_set_in_service(tmp_path):
    """The loop-level model of a scheduled loop is its law before the first selection: a
    reload of it while a set is in service keeps that set's law (with a note), and becomes
    the configured law (the retained fingerprint)."""
    s = _run(tmp_path, SCHEDULE)
    try:
        s.run(100.0)
        b = s.rt.blocks["TIC1S"]
        law = b.law
        assert b.schedule.active == 0 and law is b.schedule.laws[0]
        text = SCHEDULE.replace("    model: {kind: foptd, gain: 0.192, tau: 20.0, dead_time: 20.0}",
                                "    model: {kind: foptd, gain: 0.3, tau: 20.0, dead_time: 20.0}",
                                1)
        ans = s.reload(write(tmp_path, text, "b.yaml"))
        assert ans["applied"] and [c["path"] for c in ans["changes"]] == [
            "loops.TIC1S.model.gain", "loops.TIC1S.tuning.kd"]        # tuning: auto
        assert "TIC1S: gain-scheduled, set 0 in service" in ans["message"]
        assert b.law is law and b.law_spec.model.gain == 0.5333
        assert b.configured_law.model.gain == 0.3
    finally:
        s.close()
