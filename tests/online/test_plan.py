"""Reloads inside this process (the runtime built by ``build``, its executive scanning in real
time in a thread), where the test can see what ``status`` does not show: point scaling and safe
values swapped in the drivers, trend and retain settings, all or nothing."""

from __future__ import annotations

import threading

import pytest

from runtime.clock import RealTimeClock
from runtime.config.build import build
from runtime.config.validate import load_config
from runtime.online_change import Reloader
from tests.online.plant import PLANT, edit, write


@pytest.fixture
def live(tmp_path):
    rt = build(load_config(write(tmp_path)), clock=RealTimeClock(), cold_start=True)
    rt.open()
    t = threading.Thread(target=lambda: rt.executive.run(open_drivers=False), daemon=True)
    t.start()
    yield rt, Reloader(rt), tmp_path
    rt.executive.stop()
    t.join(5)
    rt.shutdown()


def test_points_trend_and_retain_settings_change_online(live):
    rt, reloader, d = live
    text = edit(PLANT, period="period: 0.02", flush_every="flush_every: 0.5",
                min_interval="min_interval: 0.2", op_interval="op_interval: 0.3")
    text = text.replace("- {name: y, unit: degC}",
                        "- {name: y, unit: K, scaling: {type: linear, raw: [0, 100], "
                        "eu: [0, 200]}}")
    text = text.replace("    initial_output: 10.0\n",
                        "    initial_output: 10.0\n    safe_output: 2.0\n")
    ans = reloader.reload(write(d, text, "b.yaml"), source="test")
    assert ans["ok"] and ans["applied"], ans
    drv = rt.drivers["plant"]
    y = drv.inputs["y"]
    assert y.unit == "K" and y.scaling.to_eu(50.0)[0] == pytest.approx(100.0)
    assert drv.outputs["u"].safe_value == 2.0         # the loop's safe output is the point's
    b = rt.blocks["tic1"]
    assert b.config.pv_unit == "K" and b.config.pv_range == (0.0, 200.0)
    assert b.config.safe_output == 2.0
    assert rt.trend.recorder.flush_every_s == 0.5
    assert (rt.retain.min_interval, rt.retain.op_interval) == (0.2, 0.3)
    assert rt.config.path.endswith("b.yaml")
    log = [e for e in rt.executive.command_log if e["action"] == "config"]
    assert {e["value"]["path"] for e in log} >= {"drivers.plant.inputs.y.unit",
                                                 "drivers.plant.inputs.y.scaling",
                                                 "trend.flush_every", "loops.tic1.safe_output"}
    assert all(e["source"] == "test" and " -> " in e["message"] for e in log)


def test_a_part_that_cannot_be_built_refuses_the_whole_reload(live):
    """With --partial, a law kind changed (offline) and its new tuning (online): the tuning
    cannot be the old law's, so nothing of the reload applies, not the OP limit either."""
    rt, reloader, d = live
    b = rt.blocks["tic1"]
    law, cfg = b.law, b.config
    text = edit(PLANT, law="law: pid", tuning="tuning: {kc: 1.0, ti: 1.0}",
                op_high="op_high: 18.0")
    ans = reloader.reload(write(d, text, "b.yaml"), partial=True, source="test")
    assert not ans["ok"] and not ans["applied"]
    assert "the law refuses the new model/tuning" in ans["message"]
    assert b.law is law and b.config is cfg and rt.config.path.endswith("plant.yaml")


def test_a_reload_the_scan_does_not_take_is_withdrawn(live):
    rt, reloader, d = live
    rt.executive.stop()
    import time
    time.sleep(0.2)
    reloader.timeout = 0.3
    ans = reloader.reload(write(d, edit(PLANT, op_high="op_high: 18.0"), "b.yaml"))
    assert not ans["ok"] and "nothing changed" in ans["message"]
    assert rt.blocks["tic1"].config.op_high == 20.0


def test_a_loop_safe_output_becomes_its_output_point_safe_value(live):
    rt, reloader, d = live
    text = PLANT.replace("    initial_output: 10.0\n",
                         "    initial_output: 10.0\n    safe_output: 3.0\n")
    ans = reloader.reload(write(d, text, "b.yaml"), source="test")
    assert ans["applied"] and [c["path"] for c in ans["changes"]] == ["loops.tic1.safe_output"]
    assert rt.drivers["plant"].outputs["u"].safe_value == 3.0
    assert rt.blocks["tic1"].config.safe_output == 3.0
