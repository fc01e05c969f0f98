"""The runtime side of the PLC hand-over, in process: a loop's external output tracking
(LoopBlock.track_output, runtime.track), the heartbeat's values, and the executive writing the
heartbeat in the same driver call as the loop outputs and starting a loop from its track
input. The real link and processes: tests/sil_wire/test_plc_handover.py."""

from __future__ import annotations

import math

import pytest

from drivers.quality import Quality
from runtime.block import LawSpec, LoopBlock, LoopConfig, Mode
from runtime.config import load_config
from runtime.config.build import build
from runtime.heartbeat import Heartbeat
from runtime.models import FOPTD

T = 0.1
PI = LawSpec("pid", FOPTD(1.0, 2.0, 0.2), {"kc": 2.0, "ti": 2.0})


def block(**kw) -> LoopBlock:
    base = dict(name="tic1", op_low=0.0, op_high=100.0, initial_mode="auto", initial_sp=40.0)
    return LoopBlock(LoopConfig(**{**base, **kw}), PI, T)


@pytest.mark.parametrize("mode", ["auto", "manual"])
def test_tracking_follows_the_element_in_every_mode_and_releases_bumplessly(mode):
    b = block(initial_mode=mode)
    for k in range(20):
        b.track_output = 30.0 + 0.1 * k          # the PLC's output, moving
        op = b.execute(k * T, 39.0, Quality.GOOD)
        assert op == pytest.approx(30.0 + 0.1 * k)
        assert not b.automatic and b.status()["track_active"]
    b.track_output = 250.0                      # outside the limits: clamped
    assert b.execute(2.0, 39.0, Quality.GOOD) == 100.0
    b.track_output = 31.9
    b.execute(2.1, 39.0, Quality.GOOD)
    b.track_output = None                       # hand-back
    first = b.execute(2.2, 39.0, Quality.GOOD)
    assert b.mode is Mode(mode)
    if mode == "manual":
        assert first == 31.9                    # the manual output followed the element
    else:
        # the law starts from the tracked output: its first move is kc * Ts/ti * e = 0.1
        assert abs(first - 31.9) <= 2.0 * T / 2.0 * 1.0 + 1e-9


def test_a_watchdog_trip_wins_over_tracking():
    b = block(safe_output=0.0)
    b.trip_watchdog(0.0)
    b.track_output = 50.0
    assert b.execute(0.1, 39.0, Quality.GOOD) == 0.0


def test_the_track_input_is_the_first_start_source_when_good_and_within_limits():
    from drivers.base import Sample
    from drivers.quality import Reason
    from runtime.restart import StartFacts, plan_start

    c = LoopConfig(name="tic1", op_low=0.0, op_high=100.0)
    good = Sample(42.5, Quality.GOOD, Reason.NONE, 0.0)
    back = Sample(30.0, Quality.GOOD, Reason.NONE, 0.0)
    assert plan_start(StartFacts("tic1", "u", "io", c, None, back, good)).source == "track"
    for bad in (Sample(math.nan, Quality.BAD, Reason.TIMEOUT, 0.0),
                Sample(140.0, Quality.GOOD, Reason.NONE, 0.0)):
        p = plan_start(StartFacts("tic1", "u", "io", c, None, back, bad))
        assert (p.source, p.value) == ("read-back", 30.0) and p.skipped[0][0] == "track"


def test_heartbeat_counter_wraps_and_toggle_alternates():
    hb = Heartbeat("io", "hb", "counter", every=2, modulo=3)
    assert [hb.next_value() for _ in range(8)] == [0, 1, 1, 2, 2, 0, 0, 1]
    tg = Heartbeat("io", "hb", "toggle")
    assert [tg.next_value() for _ in range(4)] == [1, 0, 1, 0]


CONFIG = """\
scan: {period: 0.1}
drivers:
  plant:
    kind: sim
    channels:
      - {plant: {name: foptd, gain: 1.0, tau: 2.0}, actuator: u, sensor: y}
      - {plant: {name: foptd, gain: 1.0, tau: 0.1}, actuator: hb, sensor: hb_seen}
      - {plant: {name: foptd, gain: 1.0, tau: 0.1}, actuator: spare, sensor: track, y0: 7.0}
heartbeat:
  plant: {output: hb}
loops:
  tic1:
    law: pid
    model: {kind: foptd, gain: 1.0, tau: 2.0, dead_time: 0.0}
    tuning: {kc: 2.0, ti: 2.0}
    pv: y
    op: u
    op_high: 100.0
    op_low: 0.0
    initial_mode: auto
    initial_sp: 10.0
    track: {input: track}
"""


def test_the_heartbeat_goes_out_in_the_loop_outputs_call_and_the_loop_starts_from_track(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(CONFIG)
    rt = build(load_config(path))
    drv = rt.drivers["plant"]
    calls = []
    write = drv.write_outputs
    drv.write_outputs = lambda values, budget=None: (calls.append(dict(values)),
                                                     write(values, budget))[1]
    rt.open()
    try:
        (plan,) = rt.start_outputs()
        assert (plan.source, plan.value) == ("track", 7.0)
        rt.executive.run(scans=5, open_drivers=False)
    finally:
        rt.shutdown()
    assert [sorted(c) for c in calls][:5] == [["hb", "u"]] * 5      # one call: both
    assert [c["hb"] for c in calls[:5]] == [1.0, 2.0, 3.0, 4.0, 5.0]
    assert rt.executive.write_results["hb"].quality is Quality.GOOD
    hbs = rt.executive.status()["heartbeats"]["hb"]
    assert hbs["writes"] == 5 and hbs["failures"] == 0
    # started from the track input's 7 (its y0: the element's actual output) (not initial_output 0); the law continues from there
    assert calls[0]["u"] == pytest.approx(7.0, abs=1e-9)     # initialize: exactly the start
    assert all("hb" not in c for c in calls[5:]), "the stop path does not write the heartbeat"


def test_a_failing_heartbeat_write_is_visible_rate_limited_and_leaves_the_loop_alone(
        tmp_path, caplog):
    """The example's Modbus driver on a loopback port nobody listens on: every write fails."""
    import logging
    import socket

    with socket.socket() as s:              # a free port, closed again: connection refused
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    from tests.config.cli import EXAMPLES
    cfg = load_config(EXAMPLES / "plc-handover.yaml", [f"drivers.plc.port={port}"])
    rt = build(cfg)
    rt.open()
    caplog.set_level(logging.WARNING, logger="runtime.heartbeat")
    try:
        rt.executive.run(scans=15, open_drivers=False)
    finally:
        rt.shutdown()
    hb = rt.executive.status()["heartbeats"]["hb"]
    assert hb["failures"] == 15 and hb["writes"] == 0 and hb["quality"] == "bad"
    assert rt.executive.write_results["hb"].quality is Quality.BAD
    lines = [r.getMessage() for r in caplog.records if r.name == "runtime.heartbeat"]
    assert len(lines) == 1 and "heartbeat plc.hb: write failed" in lines[0], lines
    b = rt.blocks["tic1"]
    assert not b.watchdog_tripped and b.mode is Mode.AUTO     # the loop is not faulted by it
