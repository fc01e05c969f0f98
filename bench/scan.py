"""Benchmark of the real-time scan executive against the operating system's floor (issue 3).

For each base period (``--periods``, ms) and number of loops (``--loops``) the real-time
:class:`~runtime.scan.Executive` (:class:`~runtime.clock.RealTimeClock`: absolute deadlines,
sleep then a short spin) runs for ``--seconds`` seconds. Every loop is an IM-SMC
:class:`~runtime.block.LoopBlock` (the case 4.1 law and tuning of ``tests/sil.py``) in AUTO on
its own simulated FOPTD plant ``e^{-5.68 s}/(1.3 s + 1)``; all plants sit behind one in-process
:class:`~sim_plant.driver.SimDriver` (one point per loop), wired as ``tests/sil.py`` wires one loop.

Reported per configuration:

* start latency (lateness of the scan start against its absolute deadline) and execution time
  per scan, p50/p99/p99.9/max, from :meth:`Executive.status`;
* overruns and skipped periods;
* CPU per loop per scan: process CPU time (``time.process_time_ns``) over the run divided by
  loops x scans, the same without the plant simulation (the simulated device is timed and its
  time subtracted: in the field that work is done by the plant, not by this process), and the
  executive's own ``cpu_per_loop_us`` (wall time inside ``LoopBlock.execute``, law included);
* the 1-minute load average before and after (other jobs may share the machine).

The floor: Debian's ``cyclictest`` (package ``rt-tests``) at the same period, one thread, for
the same duration. Floor and configurations alternate in ``--rounds`` rounds (default 3): each
round runs ``cyclictest`` and then every configuration at that period for ``--seconds``, so
both see the same state of a shared machine; the samples of the rounds are pooled (the
histograms summed, the executive's start latencies concatenated) and we report the ratio of
our pooled p99 and max start latency to the floor's pooled p99 and max, with the spread of the
per-round ratios beside it. ``cyclictest`` runs with
``--default-system`` (it does not write ``/dev/cpu_dma_latency`` itself; with
``--cpu-dma-latency US`` this process holds it, as ``scan.realtime.cpu_dma_latency`` does, for
the floor's runs too) and with the same scheduling policy as us: SCHED_OTHER, or SCHED_FIFO at
``--priority N``. Without ``cyclictest`` (or with ``--no-cyclictest``) the floor is reported as
unavailable; nothing fails.

Note on the comparison: ``cyclictest`` measures the kernel's wake-up latency from
``clock_nanosleep(TIMER_ABSTIME)``; the executive sleeps to ``spin`` before the deadline and
then spins, so its lateness is the part of the wake-up latency beyond the spin margin plus
the interpreter's own delay. ``--spin-us 0`` shows the plain sleep.

Loops per core: from the configurations at 10 ms, a straight-line fit of the runtime's CPU per
scan (without the plant) against the number of loops gives a fixed cost per scan and a cost per
loop; the number of loops that fit in 50 % of one core at 10 ms is extrapolated and then
verified by running the goal's 1000 loops (or the extrapolated count, when smaller) at 10 ms
for ``--verify-seconds`` on cheap pure-Python
plants (:class:`FastPlantDevice`, so the simulator does not eat the budget), reporting CPU %
and overruns.

Goals (reported, never asserted): p99 ratio <= 2 at 10 ms; >= 1000 loops per core at 10 ms under
50 % CPU (issue 17; issue 3 asked for 500).

    python bench/scan.py [--periods 10,1] [--loops 1,16,100] [--seconds 5] [--rounds 3] [--json]
                         [--no-cyclictest] [--priority N] [--verify-seconds 5] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import json
import logging
import math
import os
import pstats
import re
import shutil
import subprocess
import sys
import tempfile
import time
from array import array
from pathlib import Path

# The simulated plants (sim_plant) step with small numpy products; OpenBLAS then wakes its
# worker thread, which busy-waits after each call: about 6 % of a core at 100 Hz with a single
# 1x1 plant, charged to this process although neither the runtime nor a law uses numpy. One
# BLAS thread removes that artefact (run with OPENBLAS_NUM_THREADS=2 to see it).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._common import histogram_percentiles, loadavg1, machine_facts  # noqa: E402
from drivers.base import AnalogInput, AnalogOutput  # noqa: E402
from sim_plant.driver import SimDriver  # noqa: E402
from runtime.block import LoopBlock, LoopConfig  # noqa: E402
from runtime.clock import (  # noqa: E402
    RealTimeClock,
    RealtimeOptions,
    VirtualClock,
    apply_realtime_options,
)
from runtime.models import LagZOH  # noqa: E402
from runtime.scan import Executive, LoopBinding, RingSnapshot  # noqa: E402
from sim_plant.device import Channel, PlantDevice  # noqa: E402
from sim_plant.plants import lags  # noqa: E402
from tests.sil import IMSMC_41  # noqa: E402

GOAL_P99_RATIO = 2.0
OVERRUN_TOLERANCE = 0.01
"""Overruns in at most this fraction of the scans still count as keeping up (preemption)."""
GOAL_LOOPS_PER_CORE = 1000   # issue 17 (issue 3's goal was 500)
GOAL_CPU_FRACTION = 0.5
#: the FOPTD plant of every loop: the model of the case 4.1 law (K = 1, tau = 1.3 s, L = 5.68 s)
PLANT_GAIN, PLANT_TAU, PLANT_DEAD = 1.0, 1.3, 5.68


# ------------------------------------------------------------------------------------------
# The rig
# ------------------------------------------------------------------------------------------
class FastPlantDevice:
    """Cheap simulated device: one plain-float exact-ZOH FOPTD per channel.

    Uses :class:`runtime.models.LagZOH` (the law-side realisation, no numpy) instead of
    :class:`sim_plant.plants.LTIPlant` (numpy, about 10 us per step), so that hundreds of
    plants do not dominate the scan when the budget of the runtime itself is measured.
    Same duck-typed interface as :class:`sim_plant.device.PlantDevice`; integer steps of ``dt``
    from the first :meth:`advance_to`.
    """

    def __init__(self, n: int, dt: float):
        self.dt = dt
        self._plants = [LagZOH(PLANT_GAIN, PLANT_TAU, dt, PLANT_DEAD) for _ in range(n)]
        self._u = [0.0] * n
        self._y = [0.0] * n
        self._index = {f"u{i}": i for i in range(n)}
        self._names = [f"y{i}" for i in range(n)]
        self.steps = 0
        self.origin: float | None = None

    def advance_to(self, t: float) -> None:
        if self.origin is None:
            self.origin = t
        target = int(math.floor((t - self.origin) / self.dt + 1e-9))
        plants, u, y = self._plants, self._u, self._y
        while self.steps < target:
            for i, p in enumerate(plants):
                y[i] = p.step(u[i])
            self.steps += 1

    def read(self, names):
        return dict(zip(self._names, self._y))

    def write(self, values):
        idx, u = self._index, self._u
        for name, v in values.items():
            u[idx[name]] = v


class TimedDevice:
    """Wraps a simulated device and accumulates the wall time spent in it (ns)."""

    def __init__(self, device):
        self.device = device
        self.ns = 0

    def advance_to(self, t):
        t0 = time.perf_counter_ns()
        self.device.advance_to(t)
        self.ns += time.perf_counter_ns() - t0

    def read(self, names):
        t0 = time.perf_counter_ns()
        v = self.device.read(names)
        self.ns += time.perf_counter_ns() - t0
        return v

    def write(self, values):
        t0 = time.perf_counter_ns()
        self.device.write(values)
        self.ns += time.perf_counter_ns() - t0


def build(n_loops: int, period: float, clock, plant: str = "sim_plant"):
    """An executive with ``n_loops`` IM-SMC loops, each on its own FOPTD plant.

    Returns ``(executive, timed_device, driver)``; the driver is open.
    """
    if plant == "sim_plant":
        tf = lags(PLANT_GAIN, [PLANT_TAU], PLANT_DEAD)
        device = PlantDevice([Channel(tf, f"u{i}", f"y{i}") for i in range(n_loops)], period)
    elif plant == "fast":
        device = FastPlantDevice(n_loops, period)
    else:
        raise ValueError(f"plant must be 'sim_plant' or 'fast', got {plant!r}")
    timed = TimedDevice(device)
    drv = SimDriver(timed, [AnalogInput(f"y{i}") for i in range(n_loops)],
                    [AnalogOutput(f"u{i}", safe_value=0.0) for i in range(n_loops)],
                    clock=clock.now_s)
    drv.open()
    loops = []
    for i in range(n_loops):
        cfg = LoopConfig(f"tic{i}", op_low=-2.0, op_high=3.0, initial_mode="auto",
                         initial_sp=1.0 + 0.001 * i)
        loops.append(LoopBinding(LoopBlock(cfg, IMSMC_41, period), f"y{i}", f"u{i}"))
    ex = Executive(period, {"sim": drv}, loops, clock=clock)
    return ex, timed, drv


class _CountingHandler(logging.Handler):
    """Counts the executive's log records (overrun warnings) instead of printing them."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.counts: dict[str, int] = {}

    def emit(self, record):
        self.counts[record.levelname] = self.counts.get(record.levelname, 0) + 1


def run_config(period_ms: float, n_loops: int, seconds: float, spin_us: float | None,
               plant: str = "sim_plant", freeze_gc: bool = False) -> dict:
    """Run one configuration in real time; figures as a dict (times in us unless named).

    freeze_gc: ``gc.freeze()`` after the build, as ``smcrt run`` does after building the
    runtime (``scan.realtime.freeze_gc``), so that the loops' objects are out of the
    collector's generations; unfrozen after the run."""
    period = period_ms / 1e3
    clock = RealTimeClock() if spin_us is None else RealTimeClock(spin_ns=int(spin_us * 1e3))
    ex, timed, drv = build(n_loops, period, clock, plant)
    if freeze_gc:
        apply_realtime_options(RealtimeOptions(freeze_gc=True))
    handler = _CountingHandler()
    rt_log = logging.getLogger("runtime")
    rt_log.addHandler(handler)
    saved_propagate = rt_log.propagate
    rt_log.propagate = False
    load0 = loadavg1()
    try:
        c0, th0, w0 = time.process_time_ns(), time.thread_time_ns(), time.monotonic_ns()
        status = ex.run(duration=seconds, open_drivers=False)
        c1, th1, w1 = time.process_time_ns(), time.thread_time_ns(), time.monotonic_ns()
    finally:
        rt_log.removeHandler(handler)
        rt_log.propagate = saved_propagate
        drv.close()
        if freeze_gc:
            gc.unfreeze()
    task = status["tasks"]["main"]
    scans = status["scans"]
    cpu_ns = c1 - c0
    wall_ns = w1 - w0
    runtime_cpu_ns = max(0, cpu_ns - timed.ns)
    per = max(1, n_loops * scans)
    exec_per_loop = [v for v in status["cpu_per_loop_us"].values()]
    return {
        "period_ms": period_ms, "loops": n_loops, "seconds": seconds, "plant": plant,
        "spin_us": clock.spin_ns / 1e3,
        "scans": scans, "expected_scans": int(round(seconds / period)),
        "overruns": task["overruns"], "skipped_periods": task["skipped_periods"],
        "watchdog_trips": status["watchdog_trips"],
        "start_latency_us": task["start_latency"],
        "execution_time_us": task["execution_time"],
        "cpu": {
            "process_cpu_pct_of_one_core": 100.0 * cpu_ns / wall_ns,
            "runtime_cpu_pct_of_one_core": 100.0 * runtime_cpu_ns / wall_ns,
            "scan_thread_cpu_ns": th1 - th0,
            "other_threads_cpu_ns": cpu_ns - (th1 - th0),
            "process_cpu_per_scan_us": cpu_ns / max(1, scans) / 1e3,
            "runtime_cpu_per_scan_us": runtime_cpu_ns / max(1, scans) / 1e3,
            "plant_sim_per_scan_us": timed.ns / max(1, scans) / 1e3,
            "process_cpu_per_loop_scan_us": cpu_ns / per / 1e3,
            "runtime_cpu_per_loop_scan_us": runtime_cpu_ns / per / 1e3,
            "executive_cpu_per_loop_us": (sum(exec_per_loop) / len(exec_per_loop)
                                          if exec_per_loop else math.nan),
        },
        "log_records": handler.counts,
        "loadavg1_before": load0, "loadavg1_after": loadavg1(),
        "_samples": (ex.stats["main"].latency_ns.snapshot(), ex.stats["main"].exec_ns.snapshot()),
    }


def pool_rounds(rounds: list[dict]) -> dict:
    """One configuration's rounds as one run: latency and execution samples pooled, counts
    summed, CPU figures weighted by scans; ``rounds`` keeps each round's p99, max, overruns."""
    out = {k: v for k, v in rounds[0].items() if k != "_samples"}
    scans = [r["scans"] for r in rounds]
    for k in ("seconds", "scans", "expected_scans", "overruns", "skipped_periods",
              "watchdog_trips"):
        out[k] = sum(r[k] for r in rounds)
    out["cpu"] = {k: (sum(r["cpu"][k] for r in rounds) if k.endswith("_ns") else
                      sum(r["cpu"][k] * n for r, n in zip(rounds, scans)) / max(1, sum(scans)))
                  for k in rounds[0]["cpu"]}
    out["log_records"] = {}
    for r in rounds:
        for k, v in r["log_records"].items():
            out["log_records"][k] = out["log_records"].get(k, 0) + v
    out["loadavg1_after"] = rounds[-1]["loadavg1_after"]

    def pooled(i: int) -> dict:
        snaps = [r["_samples"][i] for r in rounds]
        samples = array("q")
        for sn in snaps:
            samples.extend(sn.samples)
        snap = RingSnapshot(samples, max(sn.max for sn in snaps))
        p50, p99, p999 = snap.percentiles((50, 99, 99.9))
        return {"p50_us": p50 / 1e3, "p99_us": p99 / 1e3, "p99_9_us": p999 / 1e3,
                "max_us": snap.max / 1e3}
    out["start_latency_us"], out["execution_time_us"] = pooled(0), pooled(1)
    out["rounds"] = [{"p99_us": r["start_latency_us"]["p99_us"],
                      "max_us": r["start_latency_us"]["max_us"], "overruns": r["overruns"],
                      "loadavg1_after": r["loadavg1_after"]} for r in rounds]
    return out


# ------------------------------------------------------------------------------------------
# cyclictest
# ------------------------------------------------------------------------------------------
_SUMMARY = re.compile(r"^# (Total|Min Latencies|Avg Latencies|Max Latencies|"
                      r"Histogram Overflows):\s*([0-9.]+)")


def run_cyclictest(period_us: int, seconds: float, priority: int | None) -> dict:
    """``cyclictest`` at ``period_us``, one thread, ``seconds`` long; latencies in us.

    Returns ``{"available": False, "reason": ...}`` when it is absent or fails.
    """
    exe = shutil.which("cyclictest")
    if exe is None:
        return {"available": False,
                "reason": "cyclictest not found (Debian package rt-tests; .ci/bench-packages.sh)"}
    loops = max(1, int(round(seconds * 1e6 / period_us)))
    hist_us = max(period_us, 1000)
    with tempfile.TemporaryDirectory() as tmp:
        hist_file = os.path.join(tmp, "hist.txt")
        cmd = [exe, "--quiet", f"--interval={period_us}", f"--loops={loops}", "--threads=1",
               f"--histogram={hist_us}", f"--histfile={hist_file}", "--default-system"]
        may_lock = os.geteuid() == 0 or _memlock_unlimited()
        if may_lock:
            cmd.append("--mlockall")
        if priority is not None:
            cmd += [f"--priority={priority}", "--policy=fifo"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True,
                                  timeout=seconds * 3 + 30)
        except (OSError, subprocess.TimeoutExpired) as exc:
            return {"available": False, "reason": f"cyclictest failed: {exc}",
                    "command": " ".join(cmd)}
        text = Path(hist_file).read_text() if os.path.exists(hist_file) else ""
    if proc.returncode != 0 or not text:
        return {"available": False, "command": " ".join(cmd),
                "reason": f"cyclictest exit {proc.returncode}: "
                          f"{(proc.stderr or proc.stdout).strip()[-500:]}"}
    hist: dict[int, int] = {}
    summary: dict[str, float] = {}
    for line in text.splitlines():
        m = _SUMMARY.match(line)
        if m:
            summary[m.group(1)] = float(m.group(2))
            continue
        parts = line.split()
        if len(parts) >= 2 and parts[0].isdigit() and parts[1].isdigit():
            c = int(parts[1])
            if c:
                hist[int(parts[0])] = c
    total = int(summary.get("Total", sum(hist.values())))
    p50, p99, p999 = histogram_percentiles(hist, total, (50, 99, 99.9))
    return {
        "available": True, "command": " ".join(cmd), "cycles": total,
        "min_us": summary.get("Min Latencies"), "avg_us": summary.get("Avg Latencies"),
        "p50_us": p50, "p99_us": p99, "p99_9_us": p999, "max_us": summary.get("Max Latencies"),
        "histogram_overflows": int(summary.get("Histogram Overflows", 0)),
        "histogram_range_us": hist_us, "mlockall": may_lock,
        "policy": f"SCHED_FIFO {priority}" if priority is not None else "SCHED_OTHER",
        "stderr": proc.stderr.strip()[-500:], "_histogram": hist,
    }


def pool_cyclictest(rounds: list[dict]) -> dict:
    """The floor of several rounds as one run: histograms summed, percentiles recomputed;
    unavailable when any round was."""
    bad = [r for r in rounds if not r["available"]]
    if bad:
        return bad[0]
    hist: dict[int, int] = {}
    for r in rounds:
        for us, c in r["_histogram"].items():
            hist[us] = hist.get(us, 0) + c
    total = sum(r["cycles"] for r in rounds)
    p50, p99, p999 = histogram_percentiles(hist, total, (50, 99, 99.9))
    out = {k: v for k, v in rounds[0].items() if k != "_histogram"}
    out.update(cycles=total, p50_us=p50, p99_us=p99, p99_9_us=p999,
               min_us=min(r["min_us"] for r in rounds), max_us=max(r["max_us"] for r in rounds),
               avg_us=sum(r["avg_us"] * r["cycles"] for r in rounds) / max(1, total),
               histogram_overflows=sum(r["histogram_overflows"] for r in rounds),
               rounds=[{"p99_us": r["p99_us"], "max_us": r["max_us"]} for r in rounds])
    return out


def _memlock_unlimited() -> bool:
    try:
        import resource
        soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
        return soft == resource.RLIM_INFINITY
    except (ImportError, OSError, ValueError):
        return False


# ------------------------------------------------------------------------------------------
# Loops per core
# ------------------------------------------------------------------------------------------
def _fit(points: list[tuple[float, float]]) -> tuple[float, float]:
    """Least-squares line ``y = a + b x``; returns ``(a, b)``."""
    n = len(points)
    mx = sum(x for x, _ in points) / n
    my = sum(y for _, y in points) / n
    sxx = sum((x - mx) ** 2 for x, _ in points)
    sxy = sum((x - mx) * (y - my) for x, y in points)
    b = sxy / sxx
    return my - b * mx, b


def loops_per_core(results: list[dict], period_ms: float = 10.0) -> dict:
    """Extrapolate how many loops fit in ``GOAL_CPU_FRACTION`` of one core at ``period_ms``."""
    # a few overruns from preemption on a shared machine leave the CPU per scan valid; a
    # configuration that overruns in more than 1 % of its scans is overloaded and left out
    pts = [(r["loops"], r["cpu"]["runtime_cpu_per_scan_us"]) for r in results
           if r["period_ms"] == period_ms and r["overruns"] <= OVERRUN_TOLERANCE * r["scans"]]
    if len({x for x, _ in pts}) < 2:
        return {"available": False,
                "reason": f"needs runs at >= 2 loop counts at {period_ms} ms with overruns in "
                          "at most 1 % of the scans"}
    fixed_us, per_loop_us = _fit(pts)
    budget_us = GOAL_CPU_FRACTION * period_ms * 1e3
    n = int(math.floor((budget_us - fixed_us) / per_loop_us)) if per_loop_us > 0 else 0
    return {"available": True, "period_ms": period_ms, "fit_points": pts,
            "fixed_cpu_per_scan_us": fixed_us, "cpu_per_loop_per_scan_us": per_loop_us,
            "cpu_fraction_per_loop": per_loop_us / (period_ms * 1e3),
            "budget_us": budget_us, "extrapolated_loops": max(0, n)}


# ------------------------------------------------------------------------------------------
# Profile: where the time goes in one scan
# ------------------------------------------------------------------------------------------
def profile(n_loops: int, period_ms: float, scans: int, rounds: int = 3) -> dict:
    """Split the scan's time into phases (lockstep clock, as fast as possible).

    Two measurements: (1) ``perf_counter_ns`` around the driver read and write, the simulated
    device, and each block's ``execute`` and its law's ``update``/``track`` (wrappers set on
    the instances, runtime code unchanged); the executive's own overhead is the scan's wall time
    minus those; the wrappers' own cost is calibrated and subtracted, and each phase is the
    best of ``rounds`` runs; (2) ``cProfile`` of the same run, top functions by own time.
    """
    period = period_ms / 1e3
    res: dict = {"loops": n_loops, "period_ms": period_ms, "scans": scans}

    def wrap(obj, attr, acc, key):
        f = getattr(obj, attr)

        def w(*a, **k):
            t0 = time.perf_counter_ns()
            try:
                return f(*a, **k)
            finally:
                acc[key] += time.perf_counter_ns() - t0
        setattr(obj, attr, w)

    def timed_rig():
        clock = VirtualClock()
        ex, timed, drv = build(n_loops, period, clock, "sim_plant")
        acc = {"read": 0, "write": 0, "execute": 0, "law_update": 0, "law_track": 0}
        wrap(drv, "read_inputs", acc, "read")
        wrap(drv, "write_outputs", acc, "write")
        for b in ex.loops:
            wrap(b.block, "execute", acc, "execute")
            wrap(b.block.law, "update", acc, "law_update")
            wrap(b.block.law, "track", acc, "law_track")
        return ex, timed, acc

    # the wrapper's own cost (best of 5), to subtract: a wrapped no-op against a bare one
    class _Box:
        def f(self, x):
            return x
    bare, wrapped = _Box(), _Box()
    wrap(wrapped, "f", {"x": 0}, "x")
    n_cal = 100_000
    wrap_ns = math.inf
    for _ in range(5):
        t0 = time.perf_counter_ns()
        for _ in range(n_cal):
            wrapped.f(1.0)
        t1 = time.perf_counter_ns()
        for _ in range(n_cal):
            bare.f(1.0)
        t2 = time.perf_counter_ns()
        wrap_ns = min(wrap_ns, ((t1 - t0) - (t2 - t1)) / n_cal)

    # best of `rounds` per phase: on a shared machine, noise only adds time
    best: dict[str, float] = {}
    for _ in range(rounds):
        ex, timed, acc = timed_rig()
        ex.run(scans=10, open_drivers=False)      # warm up (law initialisation, allocations)
        for k in acc:
            acc[k] = 0
        timed.ns = 0
        w0 = time.perf_counter_ns()
        ex.run(scans=scans, open_drivers=False)
        wall = time.perf_counter_ns() - w0
        per_scan = {k: v / scans / 1e3 for k, v in acc.items()}
        plant = timed.ns / scans / 1e3
        law = per_scan["law_update"] + per_scan["law_track"]
        w_us = wrap_ns / 1e3
        phases = {
            "plant_simulation": plant,
            "driver_read_excl_plant": per_scan["read"] - plant,
            "driver_write": per_scan["write"],
            "law_update_track": law,
            # the two law wrappers run inside execute's window
            "block_excl_law": per_scan["execute"] - law - 2 * n_loops * w_us,
            # the read, write and execute wrappers run inside the scan's window
            "executive_overhead": wall / scans / 1e3 - per_scan["read"] - per_scan["write"]
            - per_scan["execute"] - (2 + n_loops) * w_us,
        }
        phases["total_excl_wrappers"] = wall / scans / 1e3 - (2 + 3 * n_loops) * w_us
        for k, v in phases.items():
            best[k] = min(best.get(k, math.inf), v)
    phases = best
    res["wrapper_cost_ns_per_call"] = wrap_ns
    res["wrapped_calls_per_scan"] = 2 + 3 * n_loops
    res["rounds"] = rounds
    res["phases_us_per_scan"] = phases
    res["phases_us_per_loop"] = {k: v / n_loops for k, v in phases.items()}

    ex, _, _ = build(n_loops, period, VirtualClock(), "sim_plant")
    ex.run(scans=10, open_drivers=False)
    prof = cProfile.Profile()
    prof.enable()
    ex.run(scans=scans, open_drivers=False)
    prof.disable()
    st = pstats.Stats(prof)
    rows = []
    for (file, line, func), (cc, nc, tt, ct, _) in st.stats.items():
        rows.append((tt, ct, nc, f"{Path(file).name}:{line}({func})"))
    rows.sort(reverse=True)
    total = sum(r[0] for r in rows)
    res["cprofile_top"] = [
        {"function": name, "own_pct": 100.0 * tt / total, "own_us_per_scan": tt / scans * 1e6,
         "cum_us_per_scan": ct / scans * 1e6, "calls_per_scan": nc / scans}
        for tt, ct, nc, name in rows[:25]]
    return res


# ------------------------------------------------------------------------------------------
# Output
# ------------------------------------------------------------------------------------------
def _f(x, nd=1) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    if isinstance(x, float) and math.isinf(x):
        return "overflow"
    return f"{x:.{nd}f}"


def print_report(out: dict) -> None:
    m = out["machine"]
    print(f"machine: {m['nproc']} CPUs ({m['cpu_model']}), kernel {m['kernel']}, "
          f"Python {m['python']}, load average {m['loadavg_1_5_15']} at start")
    for r in out["realtime_options"]:
        print(f"real-time option {r['option']}: {'ok' if r['ok'] else 'REFUSED'}: {r['message']}")
    print()
    for p, ct in out["cyclictest"].items():
        if ct["available"]:
            print(f"cyclictest {p} ms ({ct['policy']}, {ct['cycles']} cycles): "
                  f"p50 {_f(ct['p50_us'], 0)}  p99 {_f(ct['p99_us'], 0)}  "
                  f"p99.9 {_f(ct['p99_9_us'], 0)}  max {_f(ct['max_us'], 0)} us"
                  f"  (overflows > {ct['histogram_range_us']} us: {ct['histogram_overflows']})")
        else:
            print(f"cyclictest {p} ms: unavailable: {ct['reason']}")
    print()
    hdr = (f"{'T ms':>5} {'loops':>5} {'scans':>6} {'ovr':>5} {'skip':>5} "
           f"{'lat p50':>8} {'p99':>7} {'p99.9':>7} {'max':>7} "
           f"{'exec p50':>8} {'p99':>7} {'max':>7} "
           f"{'CPU%':>6} {'rtCPU%':>6} {'us/loop':>7} {'rt/loop':>7} {'blk/loop':>8} "
           f"{'p99/ct':>6} {'max/ct':>6} {'wd':>3} {'load':>5}")
    print("start latency and execution time in us; CPU% of one core; us/loop: process CPU per "
          "loop per scan;")
    print("rt/loop: the same without the plant simulation; blk/loop: executive's "
          "cpu_per_loop_us (LoopBlock.execute);")
    print("p99/ct, max/ct: our start latency over cyclictest's at the same period; wd: watchdog "
          "trips; load: 1-min load average after the run")
    print(hdr)
    for r in out["configs"]:
        lat, ex, cpu = r["start_latency_us"], r["execution_time_us"], r["cpu"]
        ratio = r.get("ratio_to_cyclictest", {})
        print(f"{_f(r['period_ms'], 0):>5} {r['loops']:>5} {r['scans']:>6} {r['overruns']:>5} "
              f"{r['skipped_periods']:>5} "
              f"{_f(lat['p50_us']):>8} {_f(lat['p99_us']):>7} {_f(lat['p99_9_us']):>7} "
              f"{_f(lat['max_us']):>7} "
              f"{_f(ex['p50_us']):>8} {_f(ex['p99_us']):>7} {_f(ex['max_us']):>7} "
              f"{_f(cpu['process_cpu_pct_of_one_core']):>6} "
              f"{_f(cpu['runtime_cpu_pct_of_one_core']):>6} "
              f"{_f(cpu['process_cpu_per_loop_scan_us'], 2):>7} "
              f"{_f(cpu['runtime_cpu_per_loop_scan_us'], 2):>7} "
              f"{_f(cpu['executive_cpu_per_loop_us'], 2):>8} "
              f"{_f(ratio.get('p99'), 2):>6} {_f(ratio.get('max'), 2):>6} "
              f"{r['watchdog_trips']:>3} {_f(r['loadavg1_after'], 2):>5}")
    print()
    for r in out["configs"]:
        ratio = r.get("ratio_to_cyclictest", {})
        if len(r.get("rounds", ())) > 1:
            per = ", ".join(_f(x, 2) for x in ratio.get("p99_per_round", ()))
            print(f"{_f(r['period_ms'], 0)} ms, {r['loops']} loops: p99 per round "
                  f"{', '.join(_f(x['p99_us']) for x in r['rounds'])} us; p99/ct per round: "
                  f"{per or '-'}")
    print()
    lp = out["loops_per_core"]
    if lp["available"]:
        print(f"loops per core at {lp['period_ms']:g} ms: fixed {lp['fixed_cpu_per_scan_us']:.1f} us"
              f"/scan + {lp['cpu_per_loop_per_scan_us']:.2f} us/loop/scan "
              f"({100 * lp['cpu_fraction_per_loop']:.3f} % of a core per loop) -> "
              f"{lp['extrapolated_loops']} loops in {100 * GOAL_CPU_FRACTION:.0f} % of a core")
    else:
        print(f"loops per core: unavailable: {lp['reason']}")
    v = out.get("verification")
    if v:
        c = v["cpu"]
        print(f"verification: {v['loops']} loops at {v['period_ms']:g} ms for {v['seconds']:g} s "
              f"({v['plant']} plants): process CPU {c['process_cpu_pct_of_one_core']:.1f} %, "
              f"without plants {c['runtime_cpu_pct_of_one_core']:.1f} %, overruns "
              f"{v['overruns']}, skipped {v['skipped_periods']}, start latency p99 "
              f"{_f(v['start_latency_us']['p99_us'])} us, max "
              f"{_f(v['start_latency_us']['max_us'])} us")
    print()
    for g in out["goals"]:
        print(f"goal {g['goal']}: measured {g['measured']} -> {g['verdict']}")
    prof = out.get("profile")
    if prof:
        print()
        print(f"profile ({prof['loops']} loops, lockstep, {prof['scans']} scans, best of "
              f"{prof['rounds']} per phase; wrapper cost "
              f"{prof['wrapper_cost_ns_per_call']:.0f} ns x {prof['wrapped_calls_per_scan']} "
              "calls per scan subtracted):")
        for k, val in prof["phases_us_per_scan"].items():
            print(f"  {k:<24} {val:9.1f} us/scan {prof['phases_us_per_loop'][k]:7.2f} us/loop")
        print("  cProfile, top functions by own time:")
        for row in prof["cprofile_top"][:15]:
            print(f"    {row['own_pct']:5.1f} %  {row['own_us_per_scan']:8.1f} us/scan  "
                  f"{row['calls_per_scan']:7.1f} calls/scan  {row['function']}")


def _goals(out: dict) -> list[dict]:
    goals = []
    at10 = [r for r in out["configs"] if r["period_ms"] == 10.0 and "ratio_to_cyclictest" in r]
    if at10:
        worst = max(r["ratio_to_cyclictest"]["p99"] for r in at10)
        goals.append({"goal": f"p99 start latency / cyclictest p99 <= {GOAL_P99_RATIO:g} at 10 ms",
                      "measured": f"worst {worst:.2f} over {len(at10)} configurations",
                      "verdict": "met" if worst <= GOAL_P99_RATIO else "NOT met"})
    else:
        goals.append({"goal": f"p99 ratio <= {GOAL_P99_RATIO:g} at 10 ms",
                      "measured": "no cyclictest floor at 10 ms", "verdict": "unavailable"})
    lp, v = out["loops_per_core"], out.get("verification")
    if lp["available"]:
        n = lp["extrapolated_loops"]
        text = f"{n} extrapolated"
        verdict = "met" if n >= GOAL_LOOPS_PER_CORE else "NOT met"
        if v:
            cpu = v["cpu"]["runtime_cpu_pct_of_one_core"]
            text += (f"; verified {v['loops']} loops: runtime CPU {cpu:.1f} %, "
                     f"{v['overruns']} overruns")
            # the same tolerance as the fit: on a shared machine a preemption now and then
            # overruns a scan without the runtime being overloaded
            if n >= GOAL_LOOPS_PER_CORE and (cpu > 100 * GOAL_CPU_FRACTION or
                                              v["overruns"] > OVERRUN_TOLERANCE * v["scans"]):
                verdict = "NOT met in the verification run"
        goals.append({"goal": f">= {GOAL_LOOPS_PER_CORE} loops per core at 10 ms under "
                              f"{100 * GOAL_CPU_FRACTION:.0f} % CPU",
                      "measured": text, "verdict": verdict})
    return goals


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", default="10,1", help="base periods in ms, comma separated")
    ap.add_argument("--loops", default="1,16,100", help="loop counts, comma separated")
    ap.add_argument("--seconds", type=float, default=5.0,
                    help="duration of each configuration (and of the floor) per round")
    ap.add_argument("--rounds", type=int, default=3,
                    help="rounds of floor + configurations per period, pooled (default 3)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--no-cyclictest", action="store_true", help="skip the OS floor")
    ap.add_argument("--priority", type=int, default=None,
                    help="SCHED_FIFO priority for us and cyclictest (refusals are reported)")
    ap.add_argument("--lock-memory", action="store_true", help="mlockall for this process")
    ap.add_argument("--freeze-gc", action="store_true",
                    help="gc.freeze() after each configuration's build (smcrt run's default)")
    ap.add_argument("--cpu-dma-latency", type=int, default=None, metavar="US",
                    help="hold /dev/cpu_dma_latency at US for the whole run, cyclictest's "
                         "included (scan.realtime.cpu_dma_latency; needs root)")
    ap.add_argument("--spin-us", type=float, default=None,
                    help="RealTimeClock spin before each deadline, us (default: the clock's)")
    ap.add_argument("--verify-seconds", type=float, default=5.0,
                    help="duration of the loops-per-core verification run (0: skip it)")
    ap.add_argument("--profile", action="store_true",
                    help="also split a scan's time into phases (lockstep, 100 loops)")
    ap.add_argument("--profile-loops", type=int, default=100)
    args = ap.parse_args(argv)
    try:
        periods = [float(p) for p in args.periods.split(",") if p.strip()]
        loop_counts = [int(n) for n in args.loops.split(",") if n.strip()]
    except ValueError as exc:
        ap.error(f"--periods/--loops: {exc}")
    if any(p <= 0 for p in periods) or any(n < 1 for n in loop_counts):
        ap.error("periods must be > 0 ms and loop counts >= 1")
    if not args.seconds > 0:
        ap.error("--seconds must be > 0")
    if args.rounds < 1:
        ap.error("--rounds must be >= 1")

    out: dict = {"machine": machine_facts(), "args": vars(args),
                 "openblas_num_threads": os.environ.get("OPENBLAS_NUM_THREADS")}
    opts = RealtimeOptions(priority=args.priority, lock_memory=args.lock_memory,
                           freeze_gc=False, cpu_dma_latency=args.cpu_dma_latency)
    out["realtime_options"] = [r.to_dict() for r in apply_realtime_options(opts)]
    try:
        out["sched_policy"] = {os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_OTHER: "SCHED_OTHER"}.get(
            os.sched_getscheduler(0), str(os.sched_getscheduler(0)))
    except (AttributeError, OSError):
        out["sched_policy"] = "unknown"
    fifo_ok = any(r["option"] == "priority" and r["ok"] for r in out["realtime_options"])
    ct_priority = args.priority if args.priority is not None else None
    out["cyclictest"] = {}
    out["configs"] = []
    progress = sys.stderr
    for p in periods:
        key = f"{p:g}"
        if args.no_cyclictest:
            out["cyclictest"][key] = {"available": False, "reason": "--no-cyclictest"}
        elif abs(p * 1e3 - round(p * 1e3)) > 1e-9:
            out["cyclictest"][key] = {"available": False,
                                      "reason": "cyclictest intervals are whole microseconds"}
        floors: list[dict] = []
        runs: dict[int, list[dict]] = {n: [] for n in loop_counts}
        for rnd in range(1, args.rounds + 1):
            if key not in out["cyclictest"]:
                print(f"round {rnd}: cyclictest at {p:g} ms for {args.seconds:g} s ...",
                      file=progress)
                floors.append(run_cyclictest(int(round(p * 1e3)), args.seconds, ct_priority))
            for n in loop_counts:
                print(f"round {rnd}: executive at {p:g} ms, {n} loops, {args.seconds:g} s ...",
                      file=progress)
                runs[n].append(run_config(p, n, args.seconds, args.spin_us,
                                          freeze_gc=args.freeze_gc))
        if floors:
            out["cyclictest"][key] = pool_cyclictest(floors)
        ct = out["cyclictest"][key]
        for n in loop_counts:
            r = pool_rounds(runs[n])
            if ct["available"] and ct["p99_us"] and ct["max_us"]:
                lat = r["start_latency_us"]
                per_round = [x["p99_us"] / f["p99_us"] for x, f in zip(r["rounds"], floors)]
                r["ratio_to_cyclictest"] = {"p99": lat["p99_us"] / ct["p99_us"],
                                            "max": lat["max_us"] / ct["max_us"],
                                            "p99_per_round": per_round}
            out["configs"].append(r)
    out["loops_per_core"] = loops_per_core(out["configs"])
    lp = out["loops_per_core"]
    if lp["available"] and args.verify_seconds > 0 and lp["extrapolated_loops"] > 0:
        # verify the goal itself when the fit says it is within reach, else the fitted count
        n = min(lp["extrapolated_loops"], GOAL_LOOPS_PER_CORE)
        print(f"verification: {n} loops at 10 ms for {args.verify_seconds:g} s ...",
              file=progress)
        out["verification"] = run_config(10.0, n, args.verify_seconds, args.spin_us,
                                         plant="fast", freeze_gc=args.freeze_gc)
        del out["verification"]["_samples"]
    if args.profile:
        print(f"profile: {args.profile_loops} loops ...", file=progress)
        out["profile"] = profile(args.profile_loops, 10.0, 500)
    out["scheduling"] = {"ours": out["sched_policy"], "fifo_granted": fifo_ok}
    out["goals"] = _goals(out)
    out["machine"]["loadavg_1_5_15_at_end"] = machine_facts()["loadavg_1_5_15"]
    if args.json:
        print(json.dumps(out, indent=2, default=str))
    else:
        print_report(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
