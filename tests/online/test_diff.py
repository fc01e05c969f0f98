"""The classification of online changes (runtime.online_change): every row of the ONLINE and
OFFLINE tables, the "not in the table" default, entities added and removed, the diff of two
validated configurations, and LoopBlock.reconfigure keeping the loop's state."""

from __future__ import annotations

import math

import pytest

from runtime.block import LawSpec, LoopBlock, LoopConfig
from runtime.config.validate import load_config
from runtime.models import ProcessModel
from runtime.online_change import MISSING, OFFLINE, ONLINE, classify, diff
from tests.online.plant import PLANT, edit, write


def _concrete(pattern: str) -> tuple:
    return tuple("x" if p == "*" else p for p in pattern.split("."))


@pytest.mark.parametrize("pattern", list(ONLINE))
def test_every_online_row_is_online_with_its_action(pattern):
    path = _concrete(pattern)
    assert classify(path, 1.0, 2.0) == (True, ONLINE[pattern])
    assert classify(path + ("deeper",), 1.0, 2.0) == (True, ONLINE[pattern])   # below it too


@pytest.mark.parametrize("pattern", list(OFFLINE))
def test_every_offline_row_needs_a_restart_with_its_reason(pattern):
    online, reason = classify(_concrete(pattern) + ("y",), 1.0, 2.0)
    assert not online and reason == f"{OFFLINE[pattern]}: restart"


@pytest.mark.parametrize("path", [
    ("drivers", "plant", "outputs", "u", "comm_timeout"),  # no such key: not in the table
    ("loops", "tic1", "track"),                            # a new input: a restart
    ("heartbeat", "plc"),
    ("a_section_added_later",),
])
def test_a_setting_not_in_the_table_needs_a_restart(path):
    """(``on_stop`` is in the table: a point setting, applied with the point)."""
    online, reason = classify(path, "safe", "hold")
    assert not online and "restart" in reason


@pytest.mark.parametrize("path, what", [
    (("loops", "tic2"), "loop"), (("drivers", "plc2"), "driver"),
    (("drivers", "plant", "inputs", "y2"), "point"), (("scan", "tasks", "slow"), "task"),
    (("trend",), "trend section"), (("retain",), "retain section"),
])
def test_entities_added_or_removed_need_a_restart(path, what):
    online, reason = classify(path, MISSING, {"any": 1})
    assert not online and reason.startswith(f"{what} added:") and reason.endswith("restart")
    online, reason = classify(path, {"any": 1}, MISSING)
    assert not online and reason.startswith(f"{what} removed:")


def test_a_scaling_added_to_a_point_is_online():
    assert classify(("drivers", "plant", "inputs", "y", "scaling"), MISSING, {"eu": [0, 1]}) \
        == (True, "point")


def test_diff_of_two_configurations(tmp_path):
    old = load_config(write(tmp_path, PLANT, "a.yaml"))
    text = edit(PLANT, op_high="op_high: 15.0", tuning="tuning: {lam: 0.9, kd: 0.7, delta: 0.7}",
                period="period: 0.04", alarms="alarms: {pv_high: 75.0}")
    new = load_config(write(tmp_path, text, "b.yaml"))
    got = {c.dotted: c for c in diff(old, new)}
    assert set(got) == {"scan.period", "loops.tic1.tuning.lam", "loops.tic1.op_high",
                        "loops.tic1.alarms.pv_high"}
    assert not got["scan.period"].online and "sample time" in got["scan.period"].reason
    assert (got["loops.tic1.tuning.lam"].old, got["loops.tic1.tuning.lam"].new) == (0.6, 0.9)
    assert got["loops.tic1.op_high"].online and got["loops.tic1.op_high"].action == "loop"
    assert got["loops.tic1.alarms.pv_high"].to_dict() == {
        "path": "loops.tic1.alarms.pv_high", "old": 80.0, "new": 75.0, "online": True,
        "action": "loop"}
    assert diff(old, old) == []


def test_diff_resolves_tuning_auto(tmp_path):
    """``tuning: auto`` and the numbers it computes are the same tuning: no change."""
    auto = load_config(write(tmp_path, edit(PLANT, tuning="tuning: auto"), "a.yaml"))
    t = auto.loops["tic1"].tuning
    numbers = edit(PLANT, tuning="tuning: {" + ", ".join(f"{k}: {v!r}" for k, v in t.items())
                   + "}")
    assert diff(auto, load_config(write(tmp_path, numbers, "b.yaml"))) == []


def _block(**kw) -> LoopBlock:
    cfg = LoopConfig("tic1", op_low=0.0, op_high=20.0, initial_mode="auto", initial_sp=55.0,
                     initial_output=10.0, **kw)
    return LoopBlock(cfg, LawSpec("imsmc", ProcessModel("foptd", 2.0, 0.6, 0.8),
                                  {"lam": 0.6, "kd": 0.7, "delta": 0.7}), 0.02)


def test_reconfigure_keeps_the_state_and_recomputes_the_steps():
    from drivers.quality import Quality
    b = _block()
    for k in range(50):
        b.execute(k * 0.02, 50.0 + 0.01 * k, Quality.GOOD)
    law, mode, op, sp = b.law, b.mode, b.op, b.sp
    assert b.reconfigure(LoopConfig("tic1", op_low=0.0, op_high=30.0, op_rate=5.0,
                                    pv_filter=1.0)) == []
    assert (b.law, b.mode, b.op, b.sp) == (law, mode, op, sp)
    assert b._op_step == pytest.approx(0.1) and b._pv_filter_a == pytest.approx(math.exp(-0.02))
    assert not b._needs_init                       # the law continues as it was


def test_the_next_execution_follows_the_new_limits_gap_and_alarm_limits():
    """What an execution reads of the configuration (OP limits, control gap, PV alarm limits)
    acts from the first execution after an online change: the block keeps it in its own
    slots, refreshed by ``reconfigure``."""
    from dataclasses import replace

    from drivers.quality import Quality
    from runtime.block import AlarmLimits
    b = _block()
    for k in range(20):                            # SP 55 over PV 50: the output rises
        b.execute(k * 0.02, 50.0, Quality.GOOD)
    assert 10.5 < b.op and not b.limited and "pv_high" not in b.alarms.active
    b.reconfigure(replace(b.config, op_high=10.5, alarms=AlarmLimits(pv_high=40.0)))
    assert b.execute(20 * 0.02, 50.0, Quality.GOOD) == 10.5     # clamped: the law starts here
    assert b.execute(21 * 0.02, 50.0, Quality.GOOD) == 10.5 and b.limited
    assert "pv_high" in b.alarms.active
    b.reconfigure(replace(b.config, op_high=20.0, gap=6.0))     # |SP - PV| = 5 inside the gap
    assert b.execute(22 * 0.02, 50.0, Quality.GOOD) == 10.5 and b.in_gap and not b.limited
    b.reconfigure(replace(b.config, gap=0.0, alarms=AlarmLimits()))
    assert b.execute(23 * 0.02, 50.0, Quality.GOOD) == 10.5 and not b.in_gap   # bumpless
    assert b.execute(24 * 0.02, 50.0, Quality.GOOD) > 10.5                        # and rising
    assert "pv_high" in b.alarms.active        # a limit removed: no check clears it (as before)


def test_reconfigure_clamps_an_output_outside_the_new_limits_and_says_so():
    b = _block()
    b.op = b.manual_op = 18.0
    notes = b.reconfigure(LoopConfig("tic1", op_low=0.0, op_high=15.0, sp_low=0.0, sp_high=50.0))
    assert b.op == 15.0 and b.sp_target == 50.0 and b._needs_init
    assert len(notes) == 3 and "outside the new OP limits" in notes[0]
    with pytest.raises(ValueError):
        b.reconfigure(LoopConfig("other"))
