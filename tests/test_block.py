"""Loop block behaviour, run in lockstep through the executive and the in-process sim driver."""

from __future__ import annotations

import math

import pytest

from drivers.quality import Quality
from runtime.block import AlarmLimits, LawSpec, LoopBlock, LoopConfig, Mode
from runtime.models import FOPTD, IFOPTD
from runtime.scan import Command
from sim_plant.plants import PAPER_PLANTS
from tests.sil import IMSMC_41, rig

T = 0.05


def cfg(**kw):
    base = dict(name="tic1", op_low=-2.0, op_high=3.0, initial_mode="auto", initial_sp=1.0)
    base.update(kw)
    return LoopConfig(**base)


def cmd(r, action, value=None, loop="tic1"):
    c = r.executive.submit(Command(loop, action, value, source="test"))
    r.executive.run(scans=1, open_drivers=False)
    assert c.done.is_set()
    return c


# -- determinism -----------------------------------------------------------------------------

def test_lockstep_runs_are_bit_identical():
    trends = []
    for _ in range(2):
        r = rig(load=lambda t: 0.1 if t >= 60.0 else 0.0)
        r.run(40.0)
        cmd(r, "sp", 1.5)
        r.run(80.0)
        trends.append(r.trend)
    assert trends[0] == trends[1]
    assert len(trends[0]) == int(120.0 / T) + 1


def test_auto_loop_reaches_set_point_and_rejects_load():
    r = rig(load=lambda t: 0.1 if t >= 100.0 else 0.0)
    r.run(200.0)
    assert r.block.pv == pytest.approx(1.0, abs=1e-3)
    assert r.block.op == pytest.approx(0.9, abs=1e-3)


# -- bumpless transfers ----------------------------------------------------------------------

LAWS = {
    "imsmc": (IMSMC_41, PAPER_PLANTS["eq36"]),
    "tdsmc": (LawSpec("tdsmc", FOPTD(1, 1.3, 5.68), dict(ks=1.0, kd=0.2, delta=0.7)),
              PAPER_PLANTS["eq36"]),
    "spsmc": (LawSpec("spsmc", IFOPTD(1, 1.28, 20.64),
                      dict(lam1=1.172, lam0=0.172, kd=0.09, delta=1.385, ko=0.033, tau_d=8.77)),
              PAPER_PLANTS["eq40"]),
    "pid": (LawSpec("pid", FOPTD(1, 1.3, 5.68), dict(kc=0.3, ti=1.3)), PAPER_PLANTS["eq36"]),
}


@pytest.mark.parametrize("name", sorted(LAWS))
@pytest.mark.parametrize("track_sp", [False, True])
def test_manual_to_auto_is_bumpless(name, track_sp):
    law, plant = LAWS[name]
    r = rig(cfg(initial_mode="manual", initial_output=0.3, sp_track_pv_in_manual=track_sp),
            law=law, plant=plant)
    r.run(30.0)
    cmd(r, "output", 0.05)
    r.run(10.0)
    op_manual = r.block.op
    cmd(r, "mode", "auto")
    assert r.block.mode is Mode.AUTO
    assert abs(r.block.op - op_manual) < 1e-9          # first AUTO output = last manual one
    r.run(5.0)
    ops = [row[3] for row in r.trend[-101:]]
    assert max(abs(b - a) for a, b in zip(ops, ops[1:])) < 0.5   # no kick afterwards either


def test_auto_to_manual_holds_the_last_output():
    r = rig()
    r.run(20.0)
    op = r.block.op
    cmd(r, "mode", "manual")
    assert r.block.mode is Mode.MANUAL and r.block.op == op and r.block.manual_op == op
    r.run(5.0)
    assert r.block.op == op


def test_tuning_change_in_auto_is_bumpless():
    r = rig()
    r.run(20.0)
    op = r.block.op
    c = cmd(r, "tuning", {"lam": 0.05, "kd": 0.6})
    assert c.ok, c.message
    # the first output of the new law continues from the last output of the old one
    ops = [row[3] for row in r.trend[-2:]]
    assert abs(ops[1] - op) < 1e-6 + abs(ops[1] - ops[0])
    assert r.block.law.kd == 0.6


def test_refused_tuning_keeps_the_old_law():
    r = rig()
    r.run(2.0)
    c = cmd(r, "tuning", {"delta": -1.0})
    assert not c.ok and "delta" in c.message
    assert r.block.law.delta == 0.69


# -- anti-windup through the block -----------------------------------------------------------

class _NoTrack:
    """A law wrapper that ignores track(): the windup reference."""

    def __init__(self, law):
        self._law = law

    def __getattr__(self, item):
        return getattr(self._law, item)

    def track(self, u):
        pass


def _windup_iae(wrap: bool) -> float:
    r = rig(cfg(op_low=-0.5, op_high=1.5), load=lambda t: -1.5 if 50.0 <= t < 250.0 else 0.0)
    if wrap:
        r.block.law = _NoTrack(r.block.law)
    r.run(250.0)
    r.trend.clear()
    r.run(300.0)
    return sum(abs(row[2] - 1.0) for row in r.trend) * T


def test_block_anti_windup_bounds_recovery():
    with_track = _windup_iae(False)
    without = _windup_iae(True)
    assert with_track < 30.0
    assert without > 4.0 * with_track


def test_output_limits_and_rate_limit_set_the_limited_flag():
    r = rig(cfg(op_high=0.8, op_rate=0.05))
    r.run(1.0)
    ops = [row[3] for row in r.trend]
    assert max(abs(b - a) for a, b in zip(ops, ops[1:])) <= 0.05 * T + 1e-12
    assert r.block.limited
    r.run(100.0)
    assert r.block.op == 0.8 and r.block.limited
    assert "output_limited" in r.block.alarms.active_names()


def test_set_point_ramp_and_limits():
    r = rig(cfg(sp_ramp=0.1, sp_low=0.0, sp_high=2.0, initial_sp=0.0))
    r.run(1.0)
    c = cmd(r, "sp", 5.0)
    assert not c.ok and "outside" in c.message
    cmd(r, "sp", 1.0)
    r.run(5.0)
    assert r.block.sp == pytest.approx(0.1 * (5.0 + T), abs=1e-9)
    r.run(10.0)
    assert r.block.sp == 1.0


# -- bad PV ----------------------------------------------------------------------------------

@pytest.mark.parametrize("fault", ["nan", "none"])
@pytest.mark.parametrize("action", ["hold", "safe", "manual"])
def test_bad_pv_takes_the_configured_action_within_one_scan(fault, action):
    r = rig(cfg(bad_pv_action=action, safe_output=-0.25))
    r.run(20.0)
    op = r.block.op
    r.device.override["y"] = math.nan if fault == "nan" else None
    r.run(T)                                     # exactly one scan
    b = r.block
    assert b.pv_quality is Quality.BAD
    assert "bad_pv" in b.alarms.active_names()
    if action == "hold":
        assert b.op == op and b.fallback.value == "hold" and b.mode is Mode.AUTO
    elif action == "safe":
        assert b.op == -0.25 and b.fallback.value == "safe"
    else:
        assert b.mode is Mode.MANUAL and b.op == op
    assert all(math.isfinite(row[3]) for row in r.trend)
    # still latched after the PV comes back, until the operator says so
    r.device.override.clear()
    r.run(5.0)
    assert not b.automatic
    c = cmd(r, "mode", "auto")
    assert c.ok and b.automatic
    assert abs(r.trend[-1][3] - r.trend[-2][3]) < 1e-9      # bumpless return


def test_stale_pv_takes_the_action():
    r = rig(cfg(bad_pv_action="hold"), max_age=0.5)
    r.run(20.0)
    frozen_at = r.plant.t
    r.device.override["y"] = (r.plant.read(["y"])["y"], frozen_at)   # transmitter freezes
    r.run(0.5)
    assert r.block.pv_quality is Quality.GOOD
    r.run(2 * T)
    assert r.block.pv_quality is Quality.STALE and r.block.fallback is not None


def test_auto_return_after_good_pv_for_the_configured_time():
    r = rig(cfg(bad_pv_action="safe", safe_output=0.0, auto_return=2.0))
    r.run(20.0)
    r.device.override["y"] = math.nan
    r.run(1.0)
    assert r.block.op == 0.0
    r.device.override.clear()
    r.run(1.9)
    assert r.block.fallback is not None
    r.run(0.2)
    assert r.block.fallback is None and r.block.automatic
    ops = [row[3] for row in r.trend[-6:]]
    assert max(abs(b - a) for a, b in zip(ops, ops[1:])) < 0.2


@pytest.mark.parametrize("action", ["hold", "safe", "manual"])
def test_a_latched_fallback_is_an_active_alarm_until_back_in_normal_control(action):
    r = rig(cfg(bad_pv_action=action, safe_output=-0.25, auto_return=1.0))
    r.run(20.0)
    b = r.block
    assert "fallback" not in b.alarms.active_names()
    r.device.override["y"] = math.nan
    r.run(T)
    assert {"bad_pv", "fallback"} <= set(b.alarms.active_names())
    r.device.override.clear()
    r.run(0.5)                                   # PV good again, the fallback still latched
    assert b.alarms.active_names() == ["fallback"]
    msg = b.alarms.alarms["fallback"].message
    if action == "manual":                       # no auto-return from MANUAL: the operator's
        assert msg == "bad PV: manual latched: an operator must return the loop to automatic"
        r.run(5.0)
        assert "fallback" in b.alarms.active_names()
        assert cmd(r, "mode", "auto").ok
    else:
        assert msg == f"bad PV: {action} latched, auto_return after 1 s of good PV"
        r.run(1.0)
        assert b.fallback is None and b.automatic
    r.run(T)
    assert "fallback" not in b.alarms.active_names()


def test_a_blip_shorter_than_bad_pv_delay_holds_and_warns_not_the_fallback():
    r = rig(cfg(bad_pv_action="safe", safe_output=-0.25, bad_pv_delay=0.5))
    r.run(20.0)
    b = r.block
    op = b.op
    r.device.override["y"] = math.nan
    r.run(0.4)                                   # 8 scans of a bad PV: held, warned
    assert b.op == op and b.fallback is None and b.automatic and not b.awaiting_pv
    assert b.alarms.active_names() == ["bad_pv"]
    assert "bad_pv_delay 0.5 s" in b.alarms.alarms["bad_pv"].message
    r.device.override.clear()
    r.run(T)
    assert b.alarms.active_names() == [] and b.fallback is None
    ops = [row[3] for row in r.trend[-3:]]
    assert max(abs(y - x) for x, y in zip(ops, ops[1:])) < 0.05   # the law resumed smoothly
    # longer than the delay: the action once the PV has been bad for 0.5 s (the 11th scan)
    r.run(5.0)
    r.device.override["y"] = math.nan
    r.run(0.5)
    assert b.fallback is None
    r.run(T)
    assert b.fallback is not None and b.op == -0.25
    assert {"bad_pv", "fallback"} <= set(b.alarms.active_names())


# -- start-up grace ---------------------------------------------------------------------------

def test_startup_grace_holds_until_the_first_good_pv_then_starts_bumplessly():
    """A node's first frame 0.3 s after start: AUTO with initial output 0.4 holds 0.4, no
    fallback, no alarm, then the law takes over from 0.4 (first automatic output = 0.4)."""
    r = rig(cfg(initial_output=0.4, startup_grace=1.0))
    r.device.override["y"] = None                    # no value yet
    r.run(0.3)
    b = r.block
    assert b.fallback is None and b.mode is Mode.AUTO and b.awaiting_pv
    assert b.status()["awaiting_pv"] is True
    assert "bad_pv" not in b.alarms.active_names()
    assert [row[3] for row in r.trend] == [0.4] * 6
    r.device.override.clear()
    r.run(T)
    assert b.automatic and not b.awaiting_pv
    assert abs(r.trend[-1][3] - 0.4) < 0.05           # bumpless: from the held output
    r.run(60.0)
    assert b.pv == pytest.approx(1.0, abs=5e-3)       # and the loop controls


def test_startup_grace_runs_out_into_the_bad_pv_action():
    r = rig(cfg(initial_output=0.4, startup_grace=0.5, bad_pv_action="safe", safe_output=-0.25))
    r.device.override["y"] = None
    r.run(0.5)                                        # 10 executions: the grace
    b = r.block
    assert b.fallback is None and b.op == 0.4 and "bad_pv" not in b.alarms.active_names()
    r.run(T)                                          # the 11th: the grace is over
    assert b.fallback is not None and b.op == -0.25 and "bad_pv" in b.alarms.active_names()
    assert not b.awaiting_pv


def test_startup_grace_is_for_start_up_only():
    """A PV that was GOOD once and goes bad takes the action in the same scan, grace or not."""
    r = rig(cfg(startup_grace=10.0, bad_pv_action="hold"))
    r.run(1.0)
    r.device.override["y"] = math.nan
    r.run(T)
    b = r.block
    assert b.fallback is not None and "bad_pv" in b.alarms.active_names() and not b.awaiting_pv


def test_without_grace_the_first_scan_latches_the_fallback():
    r = rig(cfg(initial_output=0.4))
    r.device.override["y"] = None
    r.run(T)
    assert r.block.fallback is not None and "bad_pv" in r.block.alarms.active_names()


# -- model changes and warm starts ------------------------------------------------------------

def test_model_command_replaces_model_and_tuning_bumplessly():
    r = rig()
    r.run(30.0)
    value = {"model": {"kind": "foptd", "gain": 1.1, "tau": 1.5, "dead_time": 5.0},
             "tuning": {"lam": 0.12, "kd": 0.8, "delta": 0.7}}
    c = cmd(r, "model", value)
    assert c.ok and "in service" in c.message
    b = r.block
    assert b.law_spec.model.to_dict() == value["model"] and b.law_spec.tuning == value["tuning"]
    assert b.status()["model"] == value["model"]
    assert abs(r.trend[-1][3] - r.trend[-2][3]) < 1e-6              # bumpless
    r.run(60.0)
    assert b.pv == pytest.approx(1.0, abs=1e-2)


@pytest.mark.parametrize("value,word", [
    ({"model": {"kind": "foptd", "gain": 0.0, "tau": 1.0, "dead_time": 1.0}, "tuning": {}}, "gain"),
    ({"model": {"kind": "soptd", "gain": 1.0, "tau": 1.0, "dead_time": 1.0}, "tuning": {}}, "kind"),
    ({"model": {"kind": "foptd", "gain": 1.0, "tau": 1.0, "dead_time": 1.0, "x": 1}, "tuning": {}},
     "unknown model keys"),
    ({"model": {"kind": "foptd", "gain": 1.0, "tau": 1.0, "dead_time": 1.0},
      "tuning": {"lam": -1.0, "kd": 0.9, "delta": 0.7}}, "refused"),
    ({"model": {"kind": "foptd"}}, "model needs a mapping"),
    ("fast", "model needs a mapping"),
])
def test_bad_model_commands_are_refused_and_change_nothing(value, word):
    r = rig()
    r.run(1.0)
    before = r.block.law_spec
    c = cmd(r, "model", value)
    assert not c.ok and word in c.message
    assert r.block.law_spec is before


def _warm(state: dict, **law_kw):
    """A fresh block (case 4.1 law unless ``law_kw`` changes it) restored from ``state``."""
    import json
    spec = IMSMC_41 if not law_kw else LawSpec("imsmc", law_kw.get("model", IMSMC_41.model),
                                                law_kw.get("tuning", IMSMC_41.tuning))
    b = LoopBlock(cfg(), spec, T)
    return b, b.restore(json.loads(json.dumps(state)))


def test_online_tuning_change_survives_a_warm_start():
    r = rig()
    r.run(1.0)
    assert cmd(r, "tuning", {"kd": 0.7}).ok
    b, notes = _warm(r.block.retained())
    assert b.law_spec.tuning["kd"] == 0.7 and not notes


def test_online_model_change_survives_a_warm_start():
    r = rig()
    r.run(1.0)
    value = {"model": {"kind": "foptd", "gain": 1.1, "tau": 1.5, "dead_time": 5.0},
             "tuning": {"lam": 0.12, "kd": 0.8, "delta": 0.7}}
    assert cmd(r, "model", value).ok
    b, notes = _warm(r.block.retained())
    assert b.law_spec.model.to_dict() == value["model"] and b.law_spec.tuning == value["tuning"]
    assert not notes


def test_an_edited_configuration_wins_over_the_retained_tuning():
    """The engineer changed the configured tuning (say with bumptest --write) after the state
    was saved: the warm start takes the configuration's tuning and says so."""
    r = rig()
    r.run(1.0)
    assert cmd(r, "tuning", {"kd": 0.7}).ok           # an online change of the old config
    new_tuning = {**IMSMC_41.tuning, "lam": 0.2}
    b, notes = _warm(r.block.retained(), tuning=new_tuning)
    assert b.law_spec.tuning == new_tuning
    assert len(notes) == 1 and "configured model/tuning changed" in notes[0]


def test_a_state_saved_before_the_configured_fingerprint_still_restores_tuning():
    r = rig()
    r.run(1.0)
    assert cmd(r, "tuning", {"kd": 0.7}).ok
    old = {k: v for k, v in r.block.retained().items() if k not in ("configured", "model")}
    b, notes = _warm(old)
    assert b.law_spec.tuning["kd"] == 0.7 and not notes


def test_a_watchdog_trip_in_a_fallback_leaves_manual_without_the_fallback():
    r = rig(cfg(bad_pv_action="safe", safe_output=-0.25))
    r.run(5.0)
    r.device.override["y"] = None
    r.run(T)
    b = r.block
    assert b.fallback is not None
    b.trip_watchdog(5.05)
    st = b.status()
    assert st["mode"] == "manual" and st["fallback"] is None and st["watchdog_tripped"]
    assert b.op == -0.25


def test_switch_to_auto_with_bad_pv_is_refused():
    r = rig(cfg(initial_mode="manual"))
    r.run(1.0)
    r.device.override["y"] = None
    r.run(T)
    c = cmd(r, "mode", "auto")
    assert not c.ok and "PV is bad" in c.message


def test_non_finite_law_output_never_reaches_the_output():
    r = rig()
    r.run(5.0)
    op = r.block.op

    class Broken:
        ts = T
        def update(self, sp, pv): return math.inf
        def track(self, u): self.tracked = u
        def initialize(self, *a): pass

    r.block.law = Broken()
    r.run(1.0)
    assert r.block.op == op and "law_fault" in r.block.alarms.active_names()


def test_manual_output_commands_are_checked():
    r = rig(cfg(initial_mode="manual"))
    r.run(1.0)
    assert not cmd(r, "output", 10.0).ok
    assert not cmd(r, "output", math.nan).ok
    assert not cmd(r, "mode", "sideways").ok
    cmd(r, "mode", "auto")
    assert not cmd(r, "output", 1.0).ok            # AUTO: the law owns the output


# -- alarms ----------------------------------------------------------------------------------

def test_pv_high_alarm_uses_its_deadband():
    r = rig(cfg(initial_mode="manual", initial_output=0.0,
                alarms=AlarmLimits(pv_high=0.5, deadband=0.1)))
    r.run(1.0)
    cmd(r, "output", 0.55)
    r.run(60.0)
    assert r.block.alarms.is_active("pv_high")
    cmd(r, "output", 0.45)                          # PV settles at 0.45: inside the deadband
    r.run(60.0)
    assert r.block.alarms.is_active("pv_high")
    cmd(r, "output", 0.35)
    r.run(60.0)
    assert not r.block.alarms.is_active("pv_high")
    names = [e.alarm for e in r.executive.events]
    assert names.count("pv_high") == 2             # raised once, cleared once


# -- configuration checks --------------------------------------------------------------------

@pytest.mark.parametrize("kw,word", [
    (dict(op_low=1.0, op_high=0.0), "op_low"),
    (dict(sp_low=1.0, sp_high=0.0), "sp_low"),
    (dict(bad_pv_action="safe"), "safe_output"),
    (dict(safe_output=99.0), "safe_output"),
    (dict(op_rate=0.0), "op_rate"),
    (dict(bad_pv_action="explode"), "explode"),
    (dict(startup_grace=-1.0), "startup_grace"),
    (dict(startup_grace=math.inf), "startup_grace"),
])
def test_invalid_loop_config(kw, word):
    with pytest.raises(ValueError, match=word):
        cfg(**kw)


def test_block_period_must_be_positive():
    with pytest.raises(ValueError, match="period"):
        LoopBlock(cfg(), IMSMC_41, 0.0)


def test_deviation_alarm_in_auto_with_deadband_and_output_limited_alongside():
    r = rig(cfg(initial_sp=0.0, op_high=1.2, alarms=AlarmLimits(deviation=0.3, deadband=0.05)))
    r.run(30.0)
    assert not r.block.alarms.is_active("deviation")
    cmd(r, "sp", 1.0)                       # the dead time keeps |SP - PV| large for a while
    assert r.block.alarms.is_active("deviation")
    assert r.block.alarms.is_active("output_limited") or r.block.op <= 1.2
    r.run(60.0)
    assert not r.block.alarms.is_active("deviation")
    events = [(e.alarm, e.active) for e in r.executive.events if e.alarm == "deviation"]
    assert events == [("deviation", True), ("deviation", False)]
    cmd(r, "mode", "manual")
    cmd(r, "sp", 0.0)
    r.run(1.0)
    assert not r.block.alarms.is_active("deviation")      # only raised in automatic
