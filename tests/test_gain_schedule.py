"""Gain scheduling (runtime/gain_schedule.py, issue 18): the selection with hysteresis; in the
block, a switch puts the set's prebuilt law in service without a bump (every law), is in
status, the log and the events; a bad scheduling signal holds the set with an alarm; no
chatter on a boundary; no windup across a switch; bit-identical reruns; the shipped example
(scheduled vs fixed tuning on a plant whose gain moves with the operating point); the
configuration, refused with positions."""

from __future__ import annotations

import json
import logging
import math

import pytest

from drivers.quality import Quality
from runtime.block import LawSpec, LoopBlock, LoopConfig, Mode
from runtime.gain_schedule import GainSchedule, ScheduleConfig, ScheduleSet
from runtime.models import ProcessModel
from runtime.tuning import tune
from tests.config.cli import EXAMPLES, run_inprocess
from tests.test_ratio import LAWS, TS, Plant
from tests.test_ratio import _run as drive

GOOD, BAD = Quality.GOOD, Quality.BAD


def _spec(law: str, model: ProcessModel) -> LawSpec:
    return LawSpec(law, model, dict(tune(law, model).params))


def _sets(law: str, variable: str = "s", hysteresis: float = 1.0,
          bounds=(10.0,)) -> ScheduleConfig:
    """Sets on the law's own model with the gain scaled ..., 2, 1.5, 1 (one per range: the
    last set's model is the test plant's)."""
    m = LAWS[law]
    n = len(bounds)
    models = [ProcessModel(m.kind, m.gain * (1 + 0.5 * (n - i)), m.tau, m.dead_time)
              for i in range(n + 1)]
    belows = list(bounds) + [None]
    return ScheduleConfig(variable, tuple(ScheduleSet(_spec(law, mm), b)
                                          for mm, b in zip(models, belows)), hysteresis)


def _block(law: str = "imsmc", schedule: ScheduleConfig | None = None, **kw) -> LoopBlock:
    cfg = LoopConfig("TIC1", op_low=0.0, op_high=100.0, initial_mode=Mode.AUTO,
                     initial_sp=20.0, initial_output=50.0,
                     schedule=schedule or _sets(law), **kw)
    return LoopBlock(cfg, _spec(law, LAWS[law]), TS)


def _run(block: LoopBlock, plant: Plant | None, n: int, s: float | None = 5.0,
         q: Quality = GOOD, pv: float = 20.0) -> list[float]:
    return drive(block, plant, n, s, q, pv, sample="schedule_sample")


# ------------------------------------------------------------------------- the selection
def test_the_selection_moves_past_a_boundary_by_the_hysteresis_only():
    g = GainSchedule(_sets("pid", bounds=(10.0, 20.0)), TS)
    assert g.select(5.0) == 0                     # the first: the plain range
    assert [g.select(v) for v in (10.5, 10.99, 11.0)] == [None, None, 1]
    assert [g.select(v) for v in (9.5, 9.01, 8.99)] == [None, None, 0]
    assert g.select(25.0) == 2 and g.switches == 3   # two ranges at once
    assert g.select(9.0) == 1 and g.select(8.5) == 0     # 9: within the hysteresis of 10
    g2 = GainSchedule(_sets("pid", bounds=(10.0, 20.0)), TS)
    assert g2.select(15.0) == 1 and g2.switches == 0


@pytest.mark.parametrize("kw, message", [
    ({"bounds": (10.0, 11.5)}, r"more than 2 x hysteresis \(2\) apart"),
    ({"bounds": (10.0, 5.0)}, "in increasing order"),
    ({"hysteresis": -1.0}, "hysteresis must be >= 0")])
def test_bad_schedules_are_refused(kw, message):
    with pytest.raises(ValueError, match=message):
        _sets("pid", **kw)


def test_a_last_set_with_a_boundary_or_a_single_set_is_refused():
    spec = _spec("pid", LAWS["pid"])
    with pytest.raises(ValueError, match="at least two sets"):
        ScheduleConfig("pv", (ScheduleSet(spec),))
    with pytest.raises(ValueError, match="the last set of a schedule has no 'below'"):
        ScheduleConfig("pv", (ScheduleSet(spec, 1.0), ScheduleSet(spec, 2.0)))


# ----------------------------------------------------------------------------- the block
@pytest.mark.parametrize("law", sorted(LAWS))
def test_every_law_switches_sets_without_a_bump_and_controls_with_the_new_one(law, caplog):
    """At a steady state the scheduling signal crosses the boundary: the set's own law
    (built with the block) is in service from that execution, the output does not move; an SP
    step after it is then answered by the new set, and the PV settles on the SP."""
    b = _block(law)
    plant = Plant(LAWS[law])
    before = _run(b, plant, 40, s=5.0)
    assert b.schedule.active == 0 and b.law is b.schedule.laws[0]
    with caplog.at_level(logging.INFO, logger="runtime.block"):
        after = _run(b, plant, 5, s=12.0)
    assert b.schedule.active == 1 and b.law is b.schedule.laws[1]
    assert b.law_spec is b.config.schedule.sets[1].law
    assert after[0] == pytest.approx(before[-1], abs=1e-6)
    assert max(abs(x - before[-1]) for x in after) < 1e-6
    st = b.status()["schedule"]
    assert st["active"] == 1 and st["switches"] == 1 and st["value"] == 12.0
    assert b.status()["model"]["gain"] == pytest.approx(LAWS[law].gain)    # the plant's
    ev = [e for e in b.alarms.events if e.kind == "schedule"]
    assert len(ev) == 1 and "set 0 -> 1 (s 12)" in ev[0].message
    assert any("schedule: set 0 -> 1" in r.getMessage() for r in caplog.records)
    assert b.set_sp(22.0)[0]
    _run(b, plant, 1200, s=12.0)
    assert plant.y == pytest.approx(22.0, abs=0.05)


def test_a_bad_scheduling_signal_holds_the_set_with_an_alarm():
    b = _block("pid")
    _run(b, None, 4, s=12.0)
    assert b.schedule.active == 1
    _run(b, None, 3, s=2.0, q=BAD)
    assert b.schedule.active == 1
    alarm = b.alarms.alarms["schedule_bad"]
    assert alarm.active and "scheduling signal s is bad" in alarm.message \
        and "set 1 held" in alarm.message
    _run(b, None, 1, s=None)                      # NaN, GOOD: bad too
    assert b.schedule.active == 1
    _run(b, None, 1, s=2.0)
    assert b.schedule.active == 0 and "schedule_bad" not in b.alarms.active


def test_no_chatter_on_a_boundary_inside_the_hysteresis():
    b = _block("pid", schedule=_sets("pid", variable="pv", hysteresis=0.5, bounds=(20.0,)))
    for k in range(200):
        _run(b, None, 1, pv=20.0 + 0.4 * math.sin(k / 3.0))
    assert b.schedule.switches == 0
    assert "schedule_bad" not in b.alarms.alarms           # the loop's own PV: no such alarm


def test_the_loops_own_sp_and_op_schedule_too():
    b = _block("pid", schedule=_sets("pid", variable="sp", bounds=(21.0,)))
    _run(b, None, 2)
    assert b.schedule.active == 0
    assert b.set_sp(25.0)[0]
    _run(b, None, 1)
    assert b.schedule.active == 1
    b = _block("pid", schedule=_sets("pid", variable="op", bounds=(60.0,)))
    _run(b, None, 2)
    assert b.schedule.active == 0
    assert b.set_mode(Mode.MANUAL)[0] and b.set_output(70.0)[0]
    _run(b, None, 2)
    assert b.schedule.active == 1                 # in MANUAL too: AUTO then starts with it


def test_no_windup_across_a_switch_while_saturated():
    """PI at the output limit (SP 90 unreachable: PV 60 at most) for 100 s, the set changing
    meanwhile; when the SP comes back the output leaves the limit within 5 s."""
    b = _block("pid")
    plant = Plant(LAWS["pid"])
    _run(b, plant, 20, s=5.0)
    assert b.set_sp(90.0)[0]
    _run(b, plant, 100, s=5.0)
    sat = _run(b, plant, 100, s=15.0)
    assert set(sat[-50:]) == {100.0} and b.schedule.active == 1
    assert b.set_sp(20.0)[0]
    back = _run(b, plant, 10, s=15.0)
    assert min(back) < 100.0


def test_two_runs_are_bit_identical():
    def run():
        b = _block("imsmc")
        plant = Plant(LAWS["imsmc"])
        out = []
        for k in range(400):
            out += _run(b, plant, 1, s=5.0 + 10.0 * math.sin(k / 40.0))
        return out, b.schedule.switches
    (a, na), (c, nc) = run(), run()
    assert a == c and na == nc > 0


# ------------------------------------------------------------------------- the example
def _sim(capsys, path=None, *args) -> dict:
    rc, out, err = run_inprocess(capsys, "sim", str(path or EXAMPLES / "gain-schedule.yaml"),
                                 "--json", *args)
    assert rc == 0, err
    return json.loads(out)["loops"]


def test_the_example_scheduled_loop_beats_the_fixed_one(capsys):
    """The figures of docs/control-laws.md "Gain scheduling": the low-region step's IAE at
    most a quarter of the fixed loop's, the step into the high region no worse, the sum of
    the three steps lower; the fixed loop overshoots by more than 100 % on the way down, the
    scheduled one not at all."""
    loops = _sim(capsys)

    s = {p["t_start"]: p for p in loops["TIC1S"]["phases"]}
    f = {p["t_start"]: p for p in loops["TIC1F"]["phases"]}
    low, high, down = sorted(t for t in s if t > 0)
    assert s[low]["iae"] <= 0.25 * f[low]["iae"]
    assert s[high]["iae"] <= f[high]["iae"]
    assert sum(s[t]["iae"] for t in (low, high, down)) < sum(f[t]["iae"] for t in (low, high, down))
    assert f[down]["overshoot_pct"] > 100.0 and s[down]["overshoot_pct"] < 1.0


def test_the_example_reruns_bit_identically(capsys, tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    for p in (a, b):
        rc, _, err = run_inprocess(capsys, "sim", str(EXAMPLES / "gain-schedule.yaml"),
                                   "--out", str(p))
        assert rc == 0, err
    assert a.read_bytes() == b.read_bytes()


# -------------------------------------------------------------------------- the config
SETS = """        - {below: 42.0, model: {kind: foptd, gain: 0.5333, tau: 33.33, dead_time: 33.33}}
        - {below: 50.0, model: {kind: foptd, gain: 0.4152, tau: 29.41, dead_time: 29.41}}
        - {model: {kind: foptd, gain: 0.192, tau: 20.0, dead_time: 20.0}}"""


@pytest.mark.parametrize("old, new, message", [
    ("below: 50.0", "below: 42.5",
     "loops.TIC1S.schedule.sets[1].below: must be above the previous boundary 42 by more than "
     "2 x hysteresis 1 (got 42.5)"),
    ("        - {model: {kind: foptd, gain: 0.192,", "        - {below: 60, model: {kind: foptd, gain: 0.192,",
     "loops.TIC1S.schedule.sets[2].below: the last set holds above the last boundary"),
    ("{below: 42.0, model", "{model",
     "loops.TIC1S.schedule.sets[0]: needs 'below'"),
    ("gain: 0.4152, tau: 29.41, dead_time: 29.41}}",
     "gain: 0.4152, tau: 29.41, dead_time: 29.41}, tuning: {lam: 0.1, kd: 1, delt: 0.5}}",
     "loops.TIC1S.schedule.sets[1].tuning.delt: not a parameter of law imsmc"),
    ("{kind: foptd, gain: 0.5333", "{kind: ifoptd, gain: 0.5333",
     "loops.TIC1S.schedule.sets[0].model.kind: law imsmc needs an FOPTD model"),
    ("      variable: sp", "      variable: u2",
     "loops.TIC1S.schedule.variable: 'u2' is an output of driver 'plant'; it must be an input"),
    ("      variable: sp", "      variable: T9",
     "loops.TIC1S.schedule.variable: no driver has an input named 'T9'"),
])
def test_bad_schedule_settings_are_refused_at_their_position(capsys, tmp_path, old, new,
                                                             message):
    text = (EXAMPLES / "gain-schedule.yaml").read_text()
    assert SETS in text and old in text
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text.replace(old, new, 1).replace(
        "scenario: gain-schedule.scenario.yaml",
        f"scenario: {EXAMPLES / 'gain-schedule.scenario.yaml'}"))
    rc, _, err = run_inprocess(capsys, "validate", str(cfg))
    assert rc == 2 and message in err, err


def test_schedule_sets_change_online_its_variable_needs_a_restart():
    """(The online change itself: tests/online/test_functions_ratio_schedule.py.)"""
    from runtime.online_change import classify

    assert classify(("loops", "TIC1S", "schedule", "sets", 0, "below")) == (True, "function")
    online, why = classify(("loops", "TIC1S", "schedule", "variable"))
    assert not online and "wired into the scan plan when the loop is built" in why


def test_a_signal_bad_from_the_start_keeps_the_configured_law_with_an_alarm():
    b = _block("pid")
    configured = b.law
    _run(b, None, 3, s=None)
    assert b.schedule.active is None and b.law is configured
    assert "the loop's configured model and tuning kept" in \
        b.alarms.alarms["schedule_bad"].message
    _run(b, None, 1, s=12.0)
    assert b.schedule.active == 1 and b.schedule.switches == 0     # a first choice
    assert not [e for e in b.alarms.events if e.kind == "schedule"]


def test_the_active_set_is_in_the_status_of_the_control_socket(tmp_path):
    """The example in real time (period 0.05 s) with the control socket: `smcrt status`
    shows the schedule; an SP command into the high region switches the set."""
    from tests.test_ratio import served

    with served(tmp_path, "gain-schedule.yaml", "scan.period=0.05") as (rt, smcrt):
        table = smcrt("status")
        assert table.returncode == 0, table.stderr
        assert "loop TIC1S schedule on sp 40: set 0 (boundaries 42, 50, hysteresis 1), " \
               "switches 0" in table.stdout, table.stdout
        assert smcrt("set", "TIC1S", "--sp", "56").returncode == 0
        st = json.loads(smcrt("status", "--json").stdout)["loops"]["TIC1S"]
        assert st["schedule"]["active"] == 2 and st["schedule"]["switches"] == 1
        assert st["model"]["gain"] == 0.192


def test_the_trend_shows_the_active_set(capsys, tmp_path):
    """The example's trend (smcrt sim --out): per execution of TIC1S a row TIC1S:schedule,
    ``mode`` SET<i> and ``op`` i of the set in service, ``pv`` the variable (its SP); the
    sets follow the SP steps 40 -> 36 -> 56 -> 44 (sets 0, 0, 2, 1): two switches, at the
    steps to 56 and to 44; the fixed loop has no such row."""
    from runtime.trend import read_trend

    out = tmp_path / "t.csv"
    rc, _, err = run_inprocess(capsys, "sim", str(EXAMPLES / "gain-schedule.yaml"),
                               "--out", str(out))
    assert rc == 0, err
    tr = read_trend(out)
    assert "TIC1F:schedule" not in tr
    row, loop = tr["TIC1S:schedule"], tr["TIC1S"]
    assert row["t"] == loop["t"]                          # one row per execution
    assert row["pv"] == loop["sp"]                        # the variable: the working SP
    at = {t: (m, op) for t, m, op in zip(row["t"], row["mode"], row["op"])}
    assert at[40.0] == ("SET0", 0.0) and at[700.0] == ("SET0", 0.0)
    assert at[1500.0] == ("SET2", 2.0) and at[2300.0] == ("SET1", 1.0)
    assert set(row["quality"]) == {"GOOD"} and all(x != x for x in row["sp"])
    switches = [t for t, a, b in zip(row["t"][1:], row["mode"], row["mode"][1:]) if a != b]
    assert len(switches) == 2 and 800.0 <= switches[0] < 805.0 and 1600.0 <= switches[1] < 1605.0
