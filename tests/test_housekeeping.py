"""Trend and statistics hooks on the executive."""

from __future__ import annotations

import logging

from runtime.housekeeping import StatsLogger, TrendHook
from runtime.scan import Command
from runtime.trend import TrendRecorder, read_trend
from tests.sil import rig
from tests.test_scan import two_loop_setup
from runtime.clock import VirtualClock


def _trend_run(path):
    r = rig(load=lambda t: 0.1 if t >= 30.0 else 0.0)
    hook = TrendHook(TrendRecorder(path, max_bytes=0))
    r.executive.housekeeping.append(hook)
    r.run(20.0)
    r.executive.submit(Command("tic1", "sp", 1.3))
    r.run(40.0)
    hook.close()
    return path.read_bytes()


def test_trend_files_of_two_lockstep_runs_are_byte_identical(tmp_path):
    a = _trend_run(tmp_path / "a.csv")
    b = _trend_run(tmp_path / "b.csv")
    assert a == b and len(a) > 1000
    tr = read_trend(tmp_path / "a.csv")["tic1"]
    assert len(tr["t"]) == 1200
    assert tr["sp"][-1] == 1.3 and abs(tr["pv"][-1] - 1.3) < 0.05


def test_each_loop_is_trended_at_its_own_period(tmp_path):
    ex, b1, b2, _ = two_loop_setup(VirtualClock())
    hook = TrendHook(TrendRecorder(tmp_path / "t.csv", max_bytes=0))
    ex.housekeeping.append(hook)
    ex.run(scans=40, open_drivers=False)
    hook.close()
    tr = read_trend(tmp_path / "t.csv")
    assert len(tr["a"]["t"]) == 40 and len(tr["b"]["t"]) == 10
    assert tr["b"]["t"][:3] == [0.05, 0.25, 0.45]


def test_build_trends_each_loop_once_per_execution_in_the_trend_format(tmp_path):
    """build() wires the same TrendHook: a loop on a task of divisor 4 has one row per
    execution, not per scan; labels are the enum names (AUTO, GOOD)."""
    from runtime.config.build import build
    from runtime.config.validate import load_config
    cfg = load_config("config/examples/paper-4.1-imsmc.yaml",
                      ["scan.tasks.slow.divisor=4", "loops.tic1.task=slow"])
    rt = build(cfg, clock=VirtualClock(), trend_path=tmp_path / "t.csv", trend_append=False)
    rt.open()
    rt.executive.run(scans=40, open_drivers=False)
    rt.shutdown()
    rows = (tmp_path / "t.csv").read_text().splitlines()
    assert rows[0] == "t,utc,loop,sp,pv,op,mode,quality,limited,fallback,pv_unit,op_unit"
    assert len(rows) == 1 + 10 and rows[2].startswith("0.2,,tic1,")   # lockstep: no UTC
    assert all(r.split(",")[6:8] == ["AUTO", "GOOD"] for r in rows[1:])


def test_stats_logger_logs_a_line_per_period(caplog):
    r = rig()
    r.executive.housekeeping.append(StatsLogger(10.0))
    with caplog.at_level(logging.INFO, logger="runtime.housekeeping"):
        r.run(35.0)
    lines = [m for m in caplog.messages if "task main" in m]
    assert len(lines) == 3 and "overruns" in lines[0]


def test_the_trend_shows_a_latched_fallback(tmp_path):
    """A bad PV with ``bad_pv_action: safe``: the rows say ``safe`` while it is latched (the
    mode column alone would say AUTO), empty again once the operator returns the loop."""
    import math

    from runtime.block import LoopConfig
    r = rig(LoopConfig("tic1", op_low=-2.0, op_high=3.0, initial_mode="auto", initial_sp=1.0,
                       bad_pv_action="safe", safe_output=0.0))
    hook = TrendHook(TrendRecorder(tmp_path / "t.csv"))
    r.executive.housekeeping.append(hook)
    r.run(1.0)
    r.device.override["y"] = math.nan
    r.run(0.5)
    r.device.override.clear()
    r.run(0.5)
    r.executive.submit(Command("tic1", "mode", "auto", source="test"))
    r.run(0.5)
    hook.close()
    tr = read_trend(tmp_path / "t.csv")["tic1"]
    states = [(m, f) for m, f in zip(tr["mode"], tr["fallback"])]
    assert states[0] == ("AUTO", "") and ("AUTO", "safe") in states
    first = states.index(("AUTO", "safe"))
    assert all(f == "safe" for _, f in states[first:first + 15])     # latched while PV good
    assert states[-1] == ("AUTO", "")
