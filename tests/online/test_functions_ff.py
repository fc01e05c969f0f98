"""Online change of a loop's feedforward (runtime/function_change.py, issue 18): its gain,
lead, lag and dead time reloaded (and applied as a `smcrt tune ff` fragment) bumplessly, in
lockstep through the real Reloader path, for every law; its input, or adding/removing it, stays
restart-only with the reason; a bad value refused at its key."""

from __future__ import annotations

import pytest

from runtime.laws import LAWS
from tests.online.lockstep import Lockstep, largest_move
from tests.online.plant import edit, write

FF = """\
description: "TIC1 with feedforward from a measured load d, lockstep"
scan:
  period: 0.2
drivers:
  plant:
    kind: sim
    channels:
      - {plant: {name: foptd, gain: 1.0, tau: 5.0, dead_time: 2.0}, actuator: u, sensor: y,
         u0: 50.0, y0: 50.0, loads: [[1.0, 10.0]], load_sensor: d}
    inputs: [{name: y, unit: degC}, {name: d, unit: "%"}]
    outputs: [{name: u, unit: "%"}]
loops:
  TIC1:
    law: imsmc
    model: {kind: foptd, gain: 1.0, tau: 5.0, dead_time: 2.0}
    tuning: auto
    pv: y
    op: u
    initial_mode: auto
    initial_sp: 50.0
    initial_output: 50.0
    op_low: 0.0
    op_high: 100.0
    ff: {input: d, gain: -0.5}
"""

NEW_FF = "ff: {input: d, gain: -1.0, lead: 1.0, lag: 2.0, dead_time: 0.6}"


@pytest.fixture
def ls(tmp_path):
    s = Lockstep(write(tmp_path, FF))
    yield s
    s.close()


def test_a_feedforward_reload_is_bumpless_and_journaled(ls, tmp_path):
    ls.run(200.0)                      # the load (10 % at 1 s) taken up: a steady state
    b = ls.rt.blocks["TIC1"]
    assert b.ff_term == pytest.approx(-5.0)
    ans = ls.reload(write(tmp_path, edit(FF, ff=NEW_FF), "b.yaml"))
    assert ans["ok"] and ans["applied"], ans
    assert {c["path"] for c in ans["changes"]} == {"loops.TIC1.ff.gain", "loops.TIC1.ff.lead",
                                                   "loops.TIC1.ff.lag", "loops.TIC1.ff.dead_time"}
    assert all(c["action"] == "function" for c in ans["changes"])
    t_reload = ans["scan_time"]
    assert b.config.ff.gain == -1.0 and b._ff.gain == -1.0 and b._ff.delay == 3
    ls.run(20.0)
    t, op = ls.ops("TIC1")
    before = largest_move(t, op, t_reload - 10.0, t_reload)
    after = largest_move(t, op, t_reload, t_reload + 20.0)
    # the term stepped by -5 % of OP; the applied output did not (the law took the +5 %)
    assert b.ff_term == pytest.approx(-10.0)
    assert after <= max(before, 1e-9) + 1e-6, (before, after)
    assert after < 0.01
    assert abs(b.op - op[t.index(t_reload) - 1]) < 0.01
    log = [e for e in ls.ex.command_log if e["action"] == "config"]
    assert {e["value"]["path"] for e in log} == {c["path"] for c in ans["changes"]}
    assert any(e["message"] == "loops.TIC1.ff.gain: -0.5 -> -1.0" for e in log)


def test_the_feedforward_still_acts_after_the_change(ls, tmp_path):
    """The new filter runs on the live input: a second load step is met by the new gain."""
    ls.run(40.0)
    ans = ls.reload(write(tmp_path, edit(FF, ff="ff: {input: d, gain: -1.0}"), "b.yaml"))
    assert ans["applied"], ans
    ls.rt.devices["plant"].load(ls.rows[-1][0], "y", 15.0)      # d: 10 + 15
    ls.run(1.0)
    assert ls.rt.blocks["TIC1"].ff_term == pytest.approx(-25.0)


INTEGRATING = ("{name: ifoptd, gain: 1.0, tau: 1.28, dead_time: 20.64}",
               "model: {kind: ifoptd, gain: 1.0, tau: 1.28, dead_time: 20.64}")


@pytest.mark.parametrize("law", sorted(LAWS))
def test_every_law_takes_a_feedforward_change_without_a_bump(tmp_path, law):
    """The first output after the change is the one before (within the loop's own move at
    rest); what follows is the law's own return from its re-initialization (classical SMC's
    transfer bias ramps out: about 0.25 % of OP per scan here, as on any engagement with an
    error its boundary layer cannot carry; tests/test_smc_classic_engagement.py)."""
    from runtime.laws import law_class

    text, settle = edit(FF, law=f"law: {law}"), 60.0
    if "foptd" not in law_class(law).model_kinds:        # an integrating plant and model
        plant, model = INTEGRATING
        text = edit(text.replace("{name: foptd, gain: 1.0, tau: 5.0, dead_time: 2.0}", plant),
                    model=model)
        settle = 600.0
    s = Lockstep(write(tmp_path, text))
    try:
        s.run(settle)
        ans = s.reload(write(tmp_path, edit(text, ff=NEW_FF), "b.yaml"))
        assert ans["applied"], ans
        s.run(10.0)
        t, op = s.ops("TIC1")
        i = t.index(ans["scan_time"])
        before = largest_move(t, op, t[i] - 10.0, t[i])
        assert before < 1e-3, (law, before)                 # at rest before the change
        assert abs(op[i] - op[i - 1]) <= max(before, 1e-6), (law, before, op[i] - op[i - 1])
        assert s.rt.blocks["TIC1"].ff_term == pytest.approx(-10.0)    # a 5 % term step
    finally:
        s.close()


@pytest.mark.parametrize("new, path, reason", [
    ("ff: {input: y, gain: -1.0}", "loops.TIC1.ff.input", "disturbance input is wired"),
    (None, "loops.TIC1.ff", "feedforward added or removed"),
])
def test_an_input_change_or_removal_needs_a_restart(ls, tmp_path, new, path, reason):
    text = FF.replace("    ff: {input: d, gain: -0.5}\n", "") if new is None else edit(FF, ff=new)
    ans = ls.reload(write(tmp_path, text, "b.yaml"))
    assert not ans["ok"] and not ans["applied"]
    assert [(c["path"], reason in c["reason"]) for c in ans["restart"]] == [(path, True)]
    assert ls.rt.blocks["TIC1"].config.ff.gain == -0.5


def test_a_bad_value_is_refused_at_its_key(ls, tmp_path):
    cfg = write(tmp_path, edit(FF, ff="ff: {input: d, gain: -1.0, lead: 2.0}"), "b.yaml")
    ans = ls.reload(cfg)
    assert not ans["ok"] and not ans["applied"]
    assert any("loops.TIC1.ff" in i and "lag" in i for i in ans["issues"]), ans["issues"]
    b = ls.rt.blocks["TIC1"]
    assert b.config.ff.gain == -0.5 and b._ff.gain == -0.5


def test_apply_of_a_tune_ff_fragment_puts_it_in_service(ls, tmp_path):
    """What `smcrt tune ff` / `bumptest --disturbance` propose: a fragment with the loop's whole
    ``ff``; `smcrt apply` writes it into the file and reloads it online."""
    ls.run(40.0)
    prop = tmp_path / "plant.TIC1.ff.proposal.yaml"
    prop.write_text("loops:\n  TIC1:\n    ff: {input: d, gain: -1.0, lead: 5.0, lag: 5.0, "
                    "dead_time: 0.0}\n", encoding="utf-8")
    ans = ls.apply(prop)
    assert ans["ok"] and ans["applied"], ans
    assert "ff: {input: d, gain: -1.0, lead: 5.0, lag: 5.0" in (tmp_path / "plant.yaml").read_text()
    assert ls.rt.blocks["TIC1"].config.ff.gain == -1.0
    prop.write_text("loops:\n  TIC1:\n    ff: {input: y, gain: -1.0}\n", encoding="utf-8")
    ans = ls.apply(prop)
    assert not ans["ok"] and "the file was not written" in ans["message"]
    assert [c["path"] for c in ans["restart"]] == ["loops.TIC1.ff.input"]


def test_partial_applies_the_gain_and_keeps_the_input_for_a_restart(ls, tmp_path):
    """``--partial`` with the input and the gain changed: the loop keeps its running input
    (listed in restart_pending) and takes the new gain bumplessly; the other settings too."""
    ls.run(200.0)
    b = ls.rt.blocks["TIC1"]
    text = edit(FF, ff="ff: {input: y, gain: -1.0}", op_high="op_high: 90.0")
    ans = ls.reload(write(tmp_path, text, "b.yaml"), partial=True)
    assert ans["ok"] and ans["applied"], ans
    assert [c["path"] for c in ans["restart_pending"]] == ["loops.TIC1.ff.input"]
    assert b.config.ff.input == "d" and b.config.ff.gain == -1.0 and b._ff.gain == -1.0
    assert b.config.op_high == 90.0
    ls.run(2.0)
    t, op = ls.ops("TIC1")
    i = t.index(ans["scan_time"])
    assert abs(op[i] - op[i - 1]) <= 1e-6 and b.ff_term == pytest.approx(-10.0)


def test_partial_keeps_a_split_as_it_runs(tmp_path):
    """A split changed under ``--partial`` stays as the scan plan wired it (with its OP
    limits): the block's configuration never mixes a new split with the old outputs."""
    from runtime.split_range import SplitOutput

    text = FF.replace("    op: u\n", "    split:\n      - {output: u, op_range: [0, 50], "
                                     "out_range: [0, 100]}\n      - {output: u2, op_range: "
                                     "[50, 100], out_range: [0, 100]}\n")
    text = text.replace("    op_low: 0.0\n    op_high: 100.0\n", "")
    text = text.replace('outputs: [{name: u, unit: "%"}]',
                        'outputs: [{name: u, unit: "%"}, {name: u2, unit: "%"}]').replace(
        "load_sensor: d}\n", "load_sensor: d}\n      - {plant: {name: foptd, gain: 1.0, tau: "
                             "5.0}, actuator: u2, sensor: y2}\n")
    s = Lockstep(write(tmp_path, text))
    try:
        s.run(5.0)
        b = s.rt.blocks["TIC1"]
        new = text.replace("op_range: [0, 50]", "op_range: [0, 40]").replace(
            "ff: {input: d, gain: -0.5}", "ff: {input: d, gain: -0.8}")
        ans = s.reload(write(tmp_path, new, "b.yaml"), partial=True)
        assert ans["applied"], ans
        assert [c["path"] for c in ans["restart_pending"]] == ["loops.TIC1.split"]
        assert b.config.split[0] == SplitOutput("u", (0.0, 50.0), (0.0, 100.0))
        assert (b.config.op_low, b.config.op_high) == (0.0, 100.0) and b.config.ff.gain == -0.8
    finally:
        s.close()


def test_inside_the_control_gap_a_feedforward_change_does_not_step_the_output(tmp_path):
    """In the gap the law's share is held and only the term's change is applied: the new
    term counts from its own steady state, so the change itself moves nothing."""
    s = Lockstep(write(tmp_path, FF.replace("    ff: {input: d, gain: -0.5}\n",
                                            "    ff: {input: d, gain: -0.5}\n    gap: 5.0\n")))
    try:
        s.run(200.0)
        b = s.rt.blocks["TIC1"]
        assert b.in_gap
        ans = s.reload(write(tmp_path, edit(FF, ff=NEW_FF).replace(
            "    ff: {input", "    gap: 5.0\n    ff: {input"), "b.yaml"))
        assert ans["applied"], ans
        s.run(5.0)
        t, op = s.ops("TIC1")
        i = t.index(ans["scan_time"])
        assert b.in_gap and b.ff_term == pytest.approx(-10.0)
        assert max(abs(op[k] - op[k - 1]) for k in range(i, len(op))) == 0.0
    finally:
        s.close()
