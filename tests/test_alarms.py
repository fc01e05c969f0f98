"""Alarm management after ISA-18.2 (runtime/alarms.py): priorities, on/off delays, HH/H/L/LL
limits, shelving with expiry, suppression in MANUAL, acknowledgement with its author; on a
loop block in lockstep and through the executive's command path."""

from __future__ import annotations

import math

import pytest

from runtime.alarms import AlarmSet, AlarmSpec, Priority
from runtime.block import AlarmLimits, LoopConfig
from runtime.scan import Command
from tests.sil import rig
from tests.test_block import cmd

T = 0.05


def test_on_delay_needs_the_condition_to_last_and_a_gap_restarts_it():
    a = AlarmSet("tic1", period=0.1, specs={"pv_high": AlarmSpec("high", on_delay=0.5)})
    for k in range(4):                                # 0.0 .. 0.3: 0.3 s, not yet
        a.set("pv_high", True, k * 0.1, "x > 1")
    assert not a.is_active("pv_high")
    # the condition ends for a scan (its caller then reports nothing), then returns
    for k in range(6, 11):                            # 0.6 .. 1.0: 0.4 s since it returned
        a.set("pv_high", True, k * 0.1, "x > 1")
    assert not a.is_active("pv_high")
    a.set("pv_high", True, 1.1, "x > 1")              # 0.5 s
    assert a.is_active("pv_high") and a.active_names() == ["pv_high"]
    ev = a.events[-1]
    assert (ev.kind, ev.priority, ev.time) == ("active", "high", 1.1)


def test_off_delay_holds_the_alarm_until_the_condition_has_been_gone():
    a = AlarmSet("tic1", period=0.1, specs={"bad_pv": AlarmSpec("high", off_delay=0.3)})
    a.set("bad_pv", True, 0.0, "bad")
    a.set("bad_pv", False, 0.1)
    a.set("bad_pv", False, 0.2)
    a.set("bad_pv", False, 0.3)
    assert a.is_active("bad_pv")                      # gone for 0.2 s
    a.set("bad_pv", False, 0.4)
    assert not a.is_active("bad_pv")                  # gone for 0.3 s
    assert [e.kind for e in a.events] == ["active", "cleared"]


def test_delays_without_a_period_are_refused():
    with pytest.raises(ValueError, match="period"):
        AlarmSet("x", specs={"pv_high": AlarmSpec(on_delay=1.0)})
    with pytest.raises(ValueError, match="on_delay"):
        AlarmSpec(on_delay=-1.0)


def test_shelving_hides_until_it_expires_and_is_bounded():
    a = AlarmSet("tic1", period=0.1, max_shelve=60.0)
    a.set("deviation", True, 0.0, "far")
    assert a.shelve("deviation", 120.0, 1.0) == (False, "shelve duration 120 s outside (0, 60] s "
                                                        "(max_shelve)")
    assert a.shelve("nothing", 10.0, 1.0)[0] is False
    ok, msg = a.shelve("deviation", 10.0, 1.0, by="socket:uid=0")
    assert ok and msg == "deviation shelved for 10 s"
    assert a.is_active("deviation") and a.active_names() == []      # kept, not annunciated
    st = a.to_dict()["deviation"]
    assert st["shelved_until"] == 11.0 and st["shelved_by"] == "socket:uid=0"
    assert not st["annunciated"]
    a.tick(10.9, manual=False)
    assert a.active_names() == []
    a.tick(11.0, manual=False)                       # the shelving ran out by itself
    assert a.active_names() == ["deviation"]
    assert [(e.kind, e.by) for e in a.events][-2:] == [("shelved", "socket:uid=0"),
                                                       ("unshelved", "")]
    assert a.events[-1].message == "shelving expired"
    assert a.shelve("deviation", 5.0, 12.0)[0] and a.unshelve("deviation", 13.0, "op")[0]
    assert a.unshelve("deviation", 13.0)[0] is False


def test_hh_h_l_ll_with_their_priorities_on_a_loop(caplog):
    alarms = AlarmLimits(pv_high_high=1.6, pv_high=1.2, pv_low=0.3, pv_low_low=0.1,
                         priority={"pv_high": "low"})
    r = rig(LoopConfig("tic1", op_low=-2.0, op_high=3.0, initial_mode="manual",
                       initial_output=0.0, alarms=alarms))
    b = r.block
    r.run(1.0)                       # PV at rest (0): below L and LL
    assert b.alarms.active_names() == ["pv_low", "pv_low_low"]
    assert cmd(r, "output", 2.0).ok   # in MANUAL the plant goes to 2 x gain
    r.run(60.0)
    assert b.alarms.active_names() == ["pv_high", "pv_high_high"]
    st = b.alarms.to_dict()
    assert (st["pv_high"]["priority"], st["pv_high_high"]["priority"],
            st["pv_low_low"]["priority"]) == ("low", "high", "high")


def test_deviation_is_suppressed_in_manual_and_annunciated_again_in_auto():
    r = rig(LoopConfig("tic1", op_low=-2.0, op_high=3.0, initial_mode="auto", initial_sp=1.0,
                       alarms=AlarmLimits(deviation=0.2)))
    b = r.block
    r.run(T)
    assert b.alarms.active_names() == ["deviation"]        # SP step: far from SP at first
    assert cmd(r, "mode", "manual").ok
    r.run(T)
    assert b.alarms.active_names() == [] and b.alarms.to_dict()["deviation"]["suppressed"]
    kinds = [e.kind for e in b.alarms.events if e.alarm == "deviation"]
    assert kinds[-1] == "suppressed"


def test_shelve_and_ack_through_the_command_path_name_their_source():
    r = rig(LoopConfig("tic1", op_low=-2.0, op_high=3.0, initial_mode="auto", initial_sp=1.0,
                       alarms=AlarmLimits(deviation=0.2)))
    b = r.block
    r.run(T)
    c = cmd(r, "shelve", {"alarm": "deviation", "duration": 30})
    assert c.ok and b.alarms.active_names() == []
    assert not cmd(r, "shelve", {"alarm": "deviation", "duration": math.inf}).ok
    assert not cmd(r, "shelve", "deviation").ok
    assert cmd(r, "unshelve", "deviation").ok and b.alarms.active_names() == ["deviation"]
    assert cmd(r, "ack", "deviation").ok
    ev = [e for e in b.alarms.events if e.kind in ("shelved", "unshelved", "acknowledged")]
    assert [(e.kind, e.by) for e in ev] == [("shelved", "test"), ("unshelved", "test"),
                                            ("acknowledged", "test")]
    c = r.executive.submit(Command(None, "shelve", {"alarm": "comms:io", "duration": 5},
                                   source="test"))
    r.executive.run(scans=1, open_drivers=False)
    assert c.ok is False and "no alarm 'comms:io' on runtime" in c.message


def test_config_alarm_keys_are_checked_at_their_line(tmp_path):
    from runtime.config.loader import ConfigError
    from runtime.config.validate import load_config
    src = open("config/examples/paper-4.1-imsmc.yaml").read()
    path = tmp_path / "c.yaml"
    path.write_text(src.replace("    law: imsmc\n", "    law: imsmc\n    alarms: {pv_high: 2.0, "
                                "pv_high_high: 1.5, priority: {pv_high: urgent}, "
                                "on_delay: {pv_hihg: 1}}\n", 1))
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    text = "\n".join(str(i) for i in exc.value.issues)
    assert "alarms.priority.pv_high" in text and "alarms.on_delay" in text
    path.write_text(src.replace("    law: imsmc\n", "    law: imsmc\n    alarms: {pv_high: 2.0, "
                                "pv_high_high: 1.5}\n", 1))
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    assert "alarms.pv_high_high: must be > pv_high 2 (got 1.5)" in str(exc.value.issues[0])


def test_priority_names_are_the_four_of_the_standard():
    assert [p.value for p in Priority] == ["critical", "high", "medium", "low"]
