"""The scan executive: tasks, wiring checks, overruns, watchdog, commands, real-time options."""

from __future__ import annotations

import math
import os
import random
import struct
import threading
import time

import pytest

from drivers.base import AnalogInput, AnalogOutput
from sim_plant.driver import SimDriver
from runtime.block import LoopBlock, LoopConfig, Mode
import runtime.clock as clock_module
from runtime.clock import (
    CPU_DMA_LATENCY,
    RealtimeError,
    RealtimeOptions,
    RealTimeClock,
    VirtualClock,
    apply_realtime_options,
    release_cpu_dma_latency,
)
from runtime.scan import Command, Executive, LoopBinding, Ring, Task, summarize_status
from sim_plant.device import Channel, PlantDevice
from sim_plant.plants import PAPER_PLANTS
from tests.sil import IMSMC_41, rig


def two_loop_setup(clock, period=0.05, tasks=(Task("fast"), Task("slow", 4, 1))):
    dev = PlantDevice([Channel(PAPER_PLANTS["eq36"], "u1", "y1"),
                       Channel(PAPER_PLANTS["eq36"], "u2", "y2")], period)
    drv = SimDriver(dev, [AnalogInput("y1"), AnalogInput("y2")],
                    [AnalogOutput("u1"), AnalogOutput("u2")], clock=lambda: clock.now_ns() / 1e9)
    drv.open()
    task_period = {t.name: t.divisor * period for t in tasks}
    b1 = LoopBlock(LoopConfig("a", initial_mode="auto", initial_sp=1.0), IMSMC_41,
                   task_period["fast"])
    b2 = LoopBlock(LoopConfig("b", initial_mode="auto", initial_sp=1.0), IMSMC_41,
                   task_period["slow"])
    ex = Executive(period, {"sim": drv}, [LoopBinding(b1, "y1", "u1", task="fast"),
                                          LoopBinding(b2, "y2", "u2", task="slow")],
                   tasks=tasks, clock=clock)
    return ex, b1, b2, dev


def test_multi_rate_task_is_phase_locked():
    ex, b1, b2, _ = two_loop_setup(VirtualClock())
    seen = []
    ex.housekeeping.append(lambda e, t: seen.append((e.k, b2.executions)))
    ex.run(scans=20, open_drivers=False)
    assert b1.executions == 20 and b2.executions == 5
    ran = [k for (k, n), (_, n_prev) in zip(seen, [(None, 0)] + seen) if n != n_prev]
    assert ran == [1, 5, 9, 13, 17]                    # k % 4 == 1
    assert ex.stats["slow"].executions == 5


def test_slow_loop_settles_at_its_own_sample_period():
    ex, b1, b2, _ = two_loop_setup(VirtualClock())
    ex.run(duration=100.0, open_drivers=False)
    assert b2.pv == pytest.approx(1.0, abs=1e-3) and b1.pv == pytest.approx(1.0, abs=1e-3)


def test_block_period_must_match_its_task():
    clock = VirtualClock()
    ex, b1, b2, dev = two_loop_setup(clock)
    drv = ex.drivers["sim"]
    with pytest.raises(ValueError, match="does not match task"):
        Executive(0.05, {"sim": drv}, [LoopBinding(b2, "y2", "u2", task="main")])


@pytest.mark.parametrize("change,word", [
    (dict(pv="nope"), "not an input"),
    (dict(op="nope"), "not an output"),
    (dict(sp_source="loop:zz"), "not a loop"),
    (dict(sp_source="loop:a"), "loop itself"),
    (dict(sp_source="nope"), "not an input"),
    (dict(task="nope"), "unknown task"),
])
def test_wiring_errors_are_specific(change, word):
    clock = VirtualClock()
    ex, b1, _, _ = two_loop_setup(clock)
    args = dict(block=b1, pv="y1", op="u1", task="fast")
    args.update(change)
    with pytest.raises(ValueError, match=word):
        Executive(0.05, ex.drivers, [LoopBinding(**args)], tasks=ex.tasks.values(), clock=clock)


def test_one_writer_per_output_signal():
    clock = VirtualClock()
    ex, b1, b2, _ = two_loop_setup(clock, tasks=(Task("fast"), Task("slow", 1, 0)))
    with pytest.raises(ValueError, match="one writer per signal"):
        Executive(0.05, ex.drivers, [LoopBinding(b1, "y1", "u1", task="fast"),
                                     LoopBinding(b2, "y2", "u1", task="slow")],
                  tasks=ex.tasks.values(), clock=clock)


def test_cascade_primary_tracks_until_cascade_is_closed_bumplessly():
    clock = VirtualClock()
    period = 0.05
    dev = PlantDevice([Channel(PAPER_PLANTS["eq36"], "u", "y_inner"),
                       Channel(PAPER_PLANTS["eq36"], "u_dummy", "y_outer")], period)
    drv = SimDriver(dev, [AnalogInput("y_inner"), AnalogInput("y_outer")],
                    [AnalogOutput("u"), AnalogOutput("sp_out")],
                    clock=lambda: clock.now_ns() / 1e9)
    drv.open()
    primary = LoopBlock(LoopConfig("outer", initial_mode="auto", initial_sp=2.0,
                                   op_low=-5, op_high=5), IMSMC_41, period)
    secondary = LoopBlock(LoopConfig("inner", initial_mode="auto", initial_sp=0.7),
                          IMSMC_41, period)
    ex = Executive(period, {"sim": drv}, [
        LoopBinding(primary, "y_outer", "sp_out"),
        LoopBinding(secondary, "y_inner", "u", sp_source="loop:outer")], clock=clock)
    ex.run(duration=50.0, open_drivers=False)
    assert primary.op == pytest.approx(0.7)          # tracks the secondary's set point
    assert not primary.automatic
    c = ex.submit(Command("inner", "mode", "cascade"))
    ex.run(scans=1, open_drivers=False)
    assert c.ok and secondary.mode is Mode.CASCADE
    assert secondary.sp_target == pytest.approx(0.7, abs=1e-9)   # bumpless close
    assert primary.automatic
    ex.run(duration=5.0, open_drivers=False)
    assert primary.op != pytest.approx(0.7)          # the primary now drives it


def test_commands_from_many_threads_are_all_applied_and_logged():
    r = rig()
    ex = r.executive
    cmds = []
    lock = threading.Lock()

    def operator(i):
        for j in range(20):
            c = ex.submit(Command("tic1", "sp", 1.0 + 0.001 * (i * 20 + j), source=f"op{i}"))
            with lock:
                cmds.append(c)

    threads = [threading.Thread(target=operator, args=(i,)) for i in range(8)]
    runner = threading.Thread(target=lambda: ex.run(duration=30.0, open_drivers=False))
    runner.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    runner.join()
    ex.run(scans=1, open_drivers=False)            # anything queued after the last scan
    assert len(cmds) == 160 and all(c.done.is_set() and c.ok for c in cmds)
    assert len([e for e in ex.command_log if e["action"] == "sp"]) == 160
    assert {e["source"] for e in ex.command_log} == {f"op{i}" for i in range(8)}


def test_unknown_loop_or_action_is_refused():
    r = rig()
    c1 = r.executive.submit(Command("nope", "sp", 1.0))
    c2 = r.executive.submit(Command("tic1", "explode", 1.0))
    c3 = r.executive.submit(Command("tic1", "sp", "abc"))
    r.run(0.05)
    assert not c1.ok and "unknown loop" in c1.message
    assert not c2.ok and "unknown action" in c2.message
    assert not c3.ok and "must be a number" in c3.message


# -- real time -------------------------------------------------------------------------------

def test_real_time_overruns_are_counted_and_periods_skipped_not_caught_up():
    clock = RealTimeClock()
    r = rig(clock=clock, period=0.005, watchdog_factor=None)
    ex = r.executive
    ex.watchdog = None
    slow_scans = {10, 20, 30}
    ex.housekeeping.append(lambda e, t: time.sleep(0.013) if e.k in slow_scans else None)
    t0 = time.monotonic()
    ex.run(scans=200, open_drivers=False)
    elapsed = time.monotonic() - t0
    st = ex.scan_stats
    assert st.overruns >= 3
    assert st.skipped >= 6                       # each 13 ms stall overlaps 2-3 periods
    assert ex.scans + st.skipped == ex.k        # every period either ran or was skipped
    assert ex.scans < 200 + 1
    assert elapsed >= 0.005 * ex.k * 0.9        # no burst: time kept pace with periods


def test_watchdog_drives_outputs_safe_during_a_hung_scan():
    clock = RealTimeClock()
    r = rig(clock=clock, period=0.005, watchdog_factor=4.0)
    ex = r.executive
    writes = []
    orig = r.device.write

    def spy(values):
        writes.append((threading.current_thread().name, dict(values)))
        orig(values)

    r.device.write = spy
    ex.housekeeping.append(lambda e, t: time.sleep(0.1) if e.k == 20 else None)
    ex.run(scans=60, open_drivers=False)
    from_watchdog = [w for w in writes if w[0] == "scan-watchdog"]
    assert from_watchdog and from_watchdog[0][1] == {"u": 0.0}    # the point's safe value
    assert ex.watchdog.trips >= 1
    b = r.block
    assert b.watchdog_tripped and b.mode is Mode.MANUAL
    assert "watchdog" in b.alarms.active_names()
    c = ex.submit(Command("tic1", "mode", "auto"))
    ex.run(scans=1, open_drivers=False)
    assert not c.ok and "acknowledge" in c.message
    ex.submit(Command(None, "ack"))
    ex.run(scans=1, open_drivers=False)
    assert not b.watchdog_tripped


def test_statistics_are_reported():
    r = rig()
    r.run(5.0)
    st = r.executive.status()
    main = st["tasks"]["main"]
    assert main["executions"] == 100
    assert main["execution_time"]["p99_us"] >= main["execution_time"]["p50_us"] > 0
    assert st["loops"]["tic1"]["mode"] == "auto"
    assert st["cpu_per_loop_us"]["tic1"] > 0
    assert st["drivers"]["sim"]["requests"] > 0


def test_ring_percentiles():
    r = Ring(8)
    for v in range(1, 21):
        r.push(v)
    assert len(r) == 8 and r.max == 20
    assert r.percentiles((50, 100)) == [16.0, 20.0]   # the last 8 values: 13..20


def test_ring_percentiles_are_exact_nearest_rank_values():
    rnd = random.Random(7)
    values = list(range(1, 1001))
    rnd.shuffle(values)
    r = Ring(1000)
    assert all(math.isnan(x) for x in r.percentiles((50, 99)))
    for v in values:
        r.push(v)
    # rank ceil(q/100 n) of 1..1000 is the value itself (99.9/100 * 1000 is 999.0000000000001
    # in binary floating point: rank 1000, the estimator's figure since it was written)
    assert r.percentiles((50, 99, 99.8, 100, 0)) == [500.0, 990.0, 998.0, 1000.0, 1.0]
    assert r.percentiles((99.9,)) == [1000.0]
    snap = r.snapshot()
    r.push(-5)                          # the snapshot is a copy: later pushes do not move it
    assert snap.percentiles((50, 99.8)) == [500.0, 998.0] and snap.max == 1000
    assert snap.percentiles((50, 99.8)) == [500.0, 998.0]      # asking twice changes nothing
    # a wrapped ring: the last 1000 of 2500 random samples, against a plain sort
    r = Ring(1000)
    pushed = [rnd.randrange(-10 ** 9, 10 ** 12) for _ in range(2500)]
    for v in pushed:
        r.push(v)
    held = sorted(pushed[-1000:])
    qs = (50, 99, 99.9, 12.5)
    assert r.percentiles(qs) == [float(held[math.ceil(q / 100 * 1000) - 1]) for q in qs]
    assert r.max == max(pushed)


def test_status_capture_finished_elsewhere_is_the_status():
    r = rig()
    ex = r.executive
    for _ in range(40):                 # execution times; scan_once pushes no start latency
        ex.scan_once()
    for v in range(1, 101):             # known start latencies: 1..100 us
        ex.stats["main"].latency_ns.push(v * 1000)
    captured = ex.status_capture()
    got = summarize_status(captured)
    assert got == ex.status()
    assert got["tasks"]["main"]["start_latency"] == {"p50_us": 50.0, "p99_us": 99.0,
                                                     "p99_9_us": 100.0, "max_us": 100.0}
    assert set(got["tasks"]["main"]) == {"divisor", "phase", "executions", "overruns",
                                         "skipped_periods", "start_latency", "execution_time"}
    assert summarize_status(captured) == got             # the capture is not consumed


# -- real-time options -----------------------------------------------------------------------

def test_realtime_options_are_reported_not_silently_ignored():
    res = apply_realtime_options(RealtimeOptions(cpus=(0,), freeze_gc=True))
    assert {r.option for r in res} == {"cpus", "freeze_gc"}
    assert all(r.ok for r in res)
    os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
    import gc
    gc.unfreeze()


def test_refused_required_option_raises():
    with pytest.raises(RealtimeError, match="CPU affinity refused"):
        apply_realtime_options(RealtimeOptions(cpus=(4096,), required=True))
    res = apply_realtime_options(RealtimeOptions(cpus=(4096,)))
    assert not res[0].ok and "refused" in res[0].message


@pytest.mark.skipif(not os.access(CPU_DMA_LATENCY, os.W_OK),
                    reason=f"{CPU_DMA_LATENCY} not writable here (needs root)")
def test_cpu_dma_latency_is_held_while_the_process_runs_and_released():
    def current() -> int:
        with open(CPU_DMA_LATENCY, "rb") as f:       # the kernel's aggregate: the lowest request
            return struct.unpack("i", f.read(4))[0]

    try:
        res = apply_realtime_options(RealtimeOptions(cpu_dma_latency=3))
        assert [(r.option, r.ok) for r in res] == [("cpu_dma_latency", True)]
        assert current() <= 3
    finally:
        release_cpu_dma_latency()


def test_cpu_dma_latency_refused_is_reported_and_raises_when_required(monkeypatch, tmp_path):
    monkeypatch.setattr(clock_module, "CPU_DMA_LATENCY", str(tmp_path / "no-such-device"))
    res = apply_realtime_options(RealtimeOptions(cpu_dma_latency=0))
    assert not res[0].ok and res[0].option == "cpu_dma_latency"
    assert "no-such-device: No such file or directory" in res[0].message
    with pytest.raises(RealtimeError, match="cpu_dma_latency 0 us refused"):
        apply_realtime_options(RealtimeOptions(cpu_dma_latency=0, required=True))


class _SlowLaw:
    """Wraps a law so that chosen executions take ``seconds`` (an injected slow block)."""

    def __init__(self, law, slow_at: set[int], seconds: float):
        self._law, self.slow_at, self.seconds, self.n = law, slow_at, seconds, 0

    def __getattr__(self, item):
        return getattr(self._law, item)

    def update(self, sp, pv):
        self.n += 1
        if self.n in self.slow_at:
            time.sleep(self.seconds)
        return self._law.update(sp, pv)


def test_injected_slow_block_counts_overruns_then_trips_the_watchdog():
    r = rig(clock=RealTimeClock(), period=0.005, watchdog_factor=8.0)
    ex = r.executive
    r.block.law = _SlowLaw(r.block.law, {20, 40}, 0.012)   # overruns, below the watchdog
    r.block.law.slow_at |= {80}
    ex.run(scans=60, open_drivers=False)
    assert ex.scan_stats.overruns >= 2 and not r.block.watchdog_tripped
    r.block.law.seconds = 0.08                              # 80 ms > 8 x 5 ms
    ex.run(scans=60, open_drivers=False)
    assert ex.watchdog.trips >= 1 and r.block.watchdog_tripped
    assert r.block.op == 0.0 or r.block.config.safe_output is None


def test_a_hung_driver_call_trips_the_watchdog():
    r = rig(clock=RealTimeClock(), period=0.005, watchdog_factor=6.0)
    orig = r.device.read
    calls = {"n": 0}

    def hanging_read(names):
        calls["n"] += 1
        if calls["n"] == 30:
            time.sleep(0.1)                                  # the device stops answering
        return orig(names)

    r.device.read = hanging_read
    r.executive.run(scans=50, open_drivers=False)
    assert r.executive.watchdog.trips >= 1
    assert "watchdog" in r.block.alarms.active_names()


def test_ring_cleared_then_wrapped_holds_the_newest_samples():
    r = Ring(4)
    for v in range(1, 7):
        r.push(v)
    r.clear()
    assert len(r) == 0 and r.max == 0 and r.pushed == 6 and r.since(0) == (b"", 6)
    for v in (10, 20, 30):
        r.push(v)
    assert len(r) == 3 and sorted(r.snapshot().samples) == [10, 20, 30]
    for v in (40, 50, 60):                # wraps: the newest 4 only
        r.push(v)
    assert len(r) == 4 and sorted(r.snapshot().samples) == [30, 40, 50, 60] and r.max == 60
    data, count = r.since(9)              # the 3 pushed after the ninth
    assert count == 12 and list(memoryview(data).cast("q")) == [40, 50, 60]


def test_multirate_tasks_counted_at_their_own_phases():
    """The due tasks, cached per phase of the divisors' cycle (2 x 3 = 6), are the tasks whose
    ``k % divisor == phase`` at every scan, over several cycles."""
    r = rig(period=0.1)
    ex = Executive(0.1, {"sim": r.driver}, [LoopBinding(r.block, "y", "u")],
                   tasks=(Task(), Task("slow", 2, 1), Task("slower", 3, 0)),
                   clock=r.executive.clock)
    ex.run(scans=25, open_drivers=False, report=False)
    assert ex.stats["main"].executions == 25
    assert ex.stats["slow"].executions == len([k for k in range(25) if k % 2 == 1])
    assert ex.stats["slower"].executions == len([k for k in range(25) if k % 3 == 0])
    assert len(ex.stats["slower"].latency_ns) == ex.stats["slower"].executions


def test_drivers_with_a_service_of_their_own_are_serviced_every_scan():
    class Serviced(SimDriver):
        calls = 0

        def service(self):
            type(self).calls += 1

    r = rig(period=0.1)
    plant3 = PlantDevice([Channel(PAPER_PLANTS["eq36"], "u3", "y3")], 0.1)
    drv = Serviced(plant3, [AnalogInput("y3")], [AnalogOutput("u3")], clock=r.driver.clock)
    drv.open()
    patched = []
    r.driver.service = lambda: patched.append(1)         # set on the instance: serviced too
    plant2 = PlantDevice([Channel(PAPER_PLANTS["eq36"], "u2", "y2")], 0.1)
    plain = SimDriver(plant2, [AnalogInput("y2")], [AnalogOutput("u2")], clock=r.driver.clock)
    plain.open()
    ex = Executive(0.1, {"a": drv, "b": r.driver, "c": plain},
                   [LoopBinding(r.block, "y", "u")], clock=r.executive.clock)
    ex.run(scans=7, open_drivers=False, report=False)
    assert Serviced.calls == 7 and len(patched) == 7
    assert ex._serviced == [drv, r.driver]


def test_now_s_is_now_ns_in_seconds_on_both_clocks():
    """The drivers' clock (``now_s``) is the same float as ``now_ns() / 1e9``: the virtual
    clock's after every jump (its cached value follows ``sleep_until`` and ``advance``), the
    real-time clock's within the time between two reads."""
    c = VirtualClock(start_ns=7)
    assert c.now_s() == 7 / 1e9
    for step in (100_000_000, 1, 333_333_333, 999_999_999_999):
        c.sleep_until(c.now_ns() + step)
        assert c.now_s() == c.now_ns() / 1e9
        c.advance(step // 3)
        assert c.now_s() == c.now_ns() / 1e9
    c.sleep_until(0)                    # in the past: no jump back
    assert c.now_s() == c.now_ns() / 1e9 > 0
    rt = RealTimeClock()
    a = rt.now_ns() / 1e9
    s = rt.now_s()
    b = rt.now_ns() / 1e9
    assert a <= s <= b
