"""Lockstep SIL speed: simulated seconds per wall second, case 4.1 with IM-SMC at Ts = 0.1.

Three set-ups of the same run (unit set-point step at 0, +0.1 load at 100 s, ``tests/sil.py``'s
loop), each ``--seconds`` of simulated time, ``--repeat`` times:

* ``in_process``: the executive on :class:`sim_plant.driver.SimDriver` bound to the plant;
* ``virtual_can``: the real CAN driver and the simulator's CAN node
  (:mod:`sim_plant.serve_can`) on the python-can ``virtual`` bus, in one process (two threads),
  lockstep protocol version 2 (tick and ack embedded: two frames per scan), the process pinned
  to one CPU for the run (:func:`one_cpu`, the set-up docs/sil.md recommends for in-process
  SIL: the two threads take turns under one GIL anyway, and a hand-off between threads on one
  CPU is a context switch instead of a cross-CPU wake-up, on this 2-core VM ~17 us each);
* ``virtual_can_2cpu``: the same on every CPU of the affinity the bench was started with;
* ``virtual_can_v1``: as ``virtual_can`` with protocol version 1 (tick and ack frames: four per
  scan);
* ``modbus_tcp``: the real Modbus driver against ``python -m sim_plant`` in a subprocess
  on 127.0.0.1.

Goals (reported, never asserted): >= 10,000x (issue 17; issue 5 asked 2000x), >= 500x and
>= 100x real time (``virtual_can_2cpu``
and ``virtual_can_v1`` are reported against the CAN goal too). Each figure is the median of the repeats (best and
worst printed too); the wall time covers the scans only (not process start-up); ``cpu/scan``
is the process CPU time per scan (all threads: on a loaded machine the wall figure moves with
the load, the CPU figure much less). Every wire trend is compared with the in-process one
(``identical``; ``None`` when ``in_process`` is not among ``--setups``).

``--loops 1,10,100,1000`` adds the growth of the in-process lockstep cost with the number of
loops: ``bench/scan.py``'s rig (one IM-SMC loop per plain-float FOPTD plant,
:class:`bench.scan.FastPlantDevice`, so that the simulator does not hide the runtime's cost) on
a virtual clock, process CPU per scan (best of ``--repeat``), and the marginal cost per loop
between consecutive counts (``(cpu(N) - cpu(M)) / (N - M)``); the goal: the marginal cost at
the largest count within 1.2x of that at 100. ``--setups`` runs a subset of the set-ups.

``--long 200,20000`` adds the cost per scan of long runs: the 4.1 example through ``smcrt
sim``'s path (:func:`runtime.config.scenario.run_scenario`, the history on, the collector
frozen) for each simulated duration; the goal (issue 17): the longest within 1.1x of the
shortest, per scan.

``--handoff`` adds the floor of a two-thread exchange on the virtual bus: one 16-byte frame
each way between two threads (send, the other thread's ``recv`` wakes and answers), the
minimum any lockstep scan over the virtual bus pays on top of its own work, on one CPU and on
all of them.

    .venv/bin/python bench/sil.py [--seconds 200] [--repeat 3] [--json] [--setups in_process,...]
                                  [--loops 1,10,100,1000] [--long 200,20000] [--handoff]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

# OpenBLAS's worker threads spin for a while after each call (here: the plants' expm at
# construction), taking a core of this 2-core machine from the runs; no BLAS runs per scan.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench._common import loadavg1, machine_facts  # noqa: E402
from sim_plant.device import StepLoads  # noqa: E402
from sim_plant.device import Channel, PlantDevice  # noqa: E402
from sim_plant.plants import PAPER_PLANTS  # noqa: E402
from sim_plant.serve_can import CanPlantNode  # noqa: E402
from tests.sil import rig  # noqa: E402
from tests.sil_wire.rig import (  # noqa: E402
    PERIOD,
    SimProcess,
    can_io,
    can_runtime,
    device_spec,
    modbus_io,
    modbus_runtime,
)

LOADS = [[100.0, 0.1]]
SETUPS = ("in_process", "virtual_can", "virtual_can_2cpu", "virtual_can_v1", "modbus_tcp")
GOAL_MARGINAL_RATIO = 1.2
GOAL_LONG_RATIO = 1.1       # issue 17: a 20,000 s run costs per scan within 10 % of a 200 s one
GOALS = {"in_process": 10000.0,   # issue 17 (issue 5 asked for 2000x)
         "virtual_can": 500.0, "virtual_can_2cpu": 500.0, "virtual_can_v1": 500.0,
         "modbus_tcp": 100.0}


@contextlib.contextmanager
def one_cpu():
    """Pin the calling thread, and so the threads it starts in the block (Linux: a new thread
    inherits its creator's affinity), to the lowest CPU of its affinity, then restore the
    affinity; yields the CPU (``None`` where affinity cannot be set: the block runs unpinned)."""
    try:
        before = os.sched_getaffinity(0)
        cpu = min(before)
        os.sched_setaffinity(0, {cpu})
    except (AttributeError, OSError, ValueError):
        yield None
        return
    try:
        yield cpu
    finally:
        os.sched_setaffinity(0, before)


def _timed(run, seconds: float) -> tuple[float, float]:
    """(wall s, process CPU s) of ``run.run(seconds)``."""
    c0, t0 = time.process_time(), time.perf_counter()
    run.run(seconds)
    return time.perf_counter() - t0, time.process_time() - c0


def in_process(seconds: float):
    r = rig(period=PERIOD, load=StepLoads(LOADS))
    return _timed(r, seconds), r.trend


def virtual_can(seconds: float, index: int, embed: bool = True):
    io = can_io("virtual", f"bench-sil-{index}-{int(embed)}", embed=embed)
    node = CanPlantNode(PlantDevice([Channel(PAPER_PLANTS["eq36"], "u", "y", load=StepLoads(LOADS))], PERIOD), io)
    node.start()
    run = can_runtime(io)
    try:
        return _timed(run, seconds), run.trend
    finally:
        run.driver.close()
        node.stop()


def modbus_tcp(seconds: float, workdir: Path, index: int):
    spec = {"device": device_spec("eq36", PERIOD, LOADS), "modbus": {**modbus_io(), "host": "127.0.0.1"}}
    sim = SimProcess(spec, workdir / f"spec{index}.json", ["--modbus", "127.0.0.1:0"]).start()
    run = modbus_runtime(sim.modbus_port)
    try:
        return _timed(run, seconds), run.trend
    finally:
        run.driver.close()
        sim.stop()


def handoff(rounds: int = 5000, frame_class=None) -> dict:
    """The floor of a lockstep exchange: mean round trip (us) of one 16-byte CAN FD frame each way between two
    threads on the virtual bus; ``frame_class``: the message class (default ``can.Message``; the CAN driver
    sends ``drivers.can._Msg``, whose deep copy on the virtual bus is cheaper)."""
    import threading

    import can

    a = can.Bus(interface="virtual", channel="bench-handoff")
    b = can.Bus(interface="virtual", channel="bench-handoff")
    msg = (frame_class or can.Message)(arbitration_id=0x101, data=bytes(16), is_fd=True)

    def echo() -> None:
        for _ in range(rounds):
            if b.recv(2.0) is not None:
                b.send(msg)

    t = threading.Thread(target=echo, daemon=True)
    t.start()
    t0 = time.perf_counter()
    for _ in range(rounds):
        a.send(msg)
        a.recv(2.0)
    wall = time.perf_counter() - t0
    t.join(5.0)
    a.shutdown()
    b.shutdown()
    return {"round_trip_us": wall / rounds * 1e6, "rounds": rounds}


def scaling(counts: list[int], scans: int, repeat: int, freeze_gc: bool = False) -> dict:
    """Process CPU per lockstep scan with ``n`` loops for each ``n`` in ``counts`` (best of
    ``repeat`` runs of ``scans`` scans after 10 warm-up scans; us), and the marginal cost per
    loop from each count to the next. ``freeze_gc``: ``gc.freeze()`` after the build (what
    ``smcrt run`` does by default), undone after the run."""
    import gc

    from bench.scan import build
    from runtime.clock import VirtualClock

    cpu: dict[int, float] = {}
    for n in counts:
        best = float("inf")
        for _ in range(repeat):
            ex, _, drv = build(n, PERIOD, VirtualClock(), "fast")
            ex.run(scans=10, open_drivers=False, report=False)
            if freeze_gc:
                gc.collect()
                gc.freeze()
            try:
                c0 = time.process_time_ns()
                ex.run(scans=scans, open_drivers=False, report=False)
                best = min(best, (time.process_time_ns() - c0) / scans / 1e3)
            finally:
                gc.unfreeze()
            drv.close()
        cpu[n] = best
    marginal = {f"{a}-{b}": (cpu[b] - cpu[a]) / (b - a) for a, b in zip(counts, counts[1:])}
    out = {"scans": scans, "freeze_gc": freeze_gc, "cpu_per_scan_us": cpu,
           "marginal_per_loop_us": marginal}
    to_100 = next((v for k, v in marginal.items() if k.endswith("-100")), None)
    if to_100 is not None and counts[-1] > 100:
        ratio = list(marginal.values())[-1] / to_100
        out.update(marginal_ratio=ratio, goal_ratio=GOAL_MARGINAL_RATIO,
                   goal_met=ratio <= GOAL_MARGINAL_RATIO)
    return out


def long_runs(durations: list[float], repeat: int) -> dict:
    """Cost per scan of ``smcrt sim config/examples/paper-4.1-imsmc.yaml --duration D`` (its
    scenario, the history on, the collector frozen as ``smcrt sim`` does) for each ``D``: the
    scans' wall time as :func:`run_scenario` measures it (metrics excluded) and the process CPU
    of the whole call, best of ``repeat``; the goal: the longest within 1.1x of the shortest."""
    import gc

    from runtime.clock import VirtualClock
    from runtime.config.build import build
    from runtime.config.scenario import load_scenario, run_scenario
    from runtime.config.validate import load_config

    path = ROOT / "config" / "examples" / "paper-4.1-imsmc.yaml"
    cfg = load_config(str(path))
    scenario = load_scenario(str(cfg.resolve(("sim", "scenario"), cfg.schema.sim.scenario)), cfg)
    out: dict = {"config": str(path.relative_to(ROOT)), "runs": {}}
    for d in durations:
        walls, cpus, scans = [], [], 0
        for _ in range(repeat):
            rt = build(cfg, clock=VirtualClock(), trend_path=None, trend_append=False,
                       use_retain=False, history=True, use_config_trend=False, use_journal=False)
            rt.open()
            gc.collect()
            gc.freeze()
            try:
                c0 = time.process_time()
                res = run_scenario(rt, scenario, d)
                cpus.append(time.process_time() - c0)
            finally:
                gc.unfreeze()
                rt.shutdown()
            walls.append(res.wall_s)
            scans = res.scans
        out["runs"][f"{d:g}"] = {"scans": scans, "wall_per_scan_us": min(walls) / scans * 1e6,
                                 "cpu_per_scan_us": min(cpus) / scans * 1e6}
    runs = list(out["runs"].values())
    if len(runs) >= 2:
        ratio = runs[-1]["wall_per_scan_us"] / runs[0]["wall_per_scan_us"]
        out.update(ratio=ratio, goal_ratio=GOAL_LONG_RATIO, goal_met=ratio <= GOAL_LONG_RATIO)
    return out


def measure(seconds: float, repeat: int, setups=SETUPS) -> dict:
    results: dict = {}
    reference = None
    with tempfile.TemporaryDirectory() as tmp:
        for name in setups:
            walls, cpus, identical = [], [], True
            for i in range(repeat):
                if name == "in_process":
                    (wall, cpu), trend = in_process(seconds)
                    reference = reference or trend
                elif name == "virtual_can":
                    with one_cpu():
                        (wall, cpu), trend = virtual_can(seconds, i)
                elif name == "virtual_can_2cpu":
                    (wall, cpu), trend = virtual_can(seconds, i)
                elif name == "virtual_can_v1":
                    with one_cpu():
                        (wall, cpu), trend = virtual_can(seconds, i, embed=False)
                else:
                    (wall, cpu), trend = modbus_tcp(seconds, Path(tmp), i)
                # None: no in_process run to compare with
                identical = None if reference is None else (identical and trend == reference)
                walls.append(wall)
                cpus.append(cpu)
            scans = int(round(seconds / PERIOD))
            speeds = sorted(seconds / w for w in walls)
            med = statistics.median(speeds)
            results[name] = {
                "speed_x_real_time": med,
                "best_x": speeds[-1],
                "worst_x": speeds[0],
                "wall_per_scan_us": statistics.median(walls) / scans * 1e6,
                "cpu_per_scan_us": statistics.median(cpus) / scans * 1e6,
                "scans": scans,
                "goal_x": GOALS[name],
                "goal_met": med >= GOALS[name],
                "identical_to_in_process": identical,
            }
    return results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=200.0, help="simulated seconds per run (default 200)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per set-up (default 3)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--handoff", action="store_true",
                    help="also measure the two-thread round trip on the virtual bus")
    ap.add_argument("--setups", default=",".join(SETUPS),
                    help=f"comma-separated set-ups to run (default all: {','.join(SETUPS)})")
    ap.add_argument("--loops", default="",
                    help="also measure the in-process cost per scan for these loop counts, "
                         "e.g. 1,10,100,1000")
    ap.add_argument("--long", default="",
                    help="also measure the cost per scan of the 4.1 example run through smcrt "
                         "sim's path for these simulated durations, e.g. 200,20000")
    ap.add_argument("--scaling-scans", type=int, default=200,
                    help="scans per --loops run (default 200)")
    args = ap.parse_args(argv)
    setups = [s for s in args.setups.split(",") if s]
    unknown = sorted(set(setups) - set(SETUPS))
    if unknown:
        ap.error(f"unknown set-up(s) {', '.join(unknown)}; choose from {', '.join(SETUPS)}")
    try:
        counts = sorted({int(c) for c in args.loops.split(",") if c.strip()})
    except ValueError:
        ap.error(f"--loops takes comma-separated loop counts, got {args.loops!r}")
    if any(c < 1 for c in counts):
        ap.error("--loops: every count must be >= 1")
    try:
        longs = sorted({float(d) for d in args.long.split(",") if d.strip()})
    except ValueError:
        ap.error(f"--long takes comma-separated durations in s, got {args.long!r}")
    if any(not d > 0 for d in longs):
        ap.error("--long: every duration must be > 0 s")
    load_before = loadavg1()
    results = measure(args.seconds, args.repeat, setups)
    out = {"case": "4.1 IM-SMC, Ts = 0.1 s, lockstep", "seconds": args.seconds, "repeat": args.repeat,
           "results": results, "loadavg1_before": load_before, "loadavg1_after": loadavg1(),
           "machine": machine_facts()}
    if counts:
        out["scaling"] = scaling(counts, args.scaling_scans, args.repeat)
        out["scaling_gc_frozen"] = scaling(counts, args.scaling_scans, args.repeat, freeze_gc=True)
    if longs:
        out["long_runs"] = long_runs(longs, args.repeat)
    if args.handoff:
        from drivers.can import _Msg

        out["virtual_bus_handoff"] = handoff()
        out["virtual_bus_handoff_driver_frames"] = handoff(frame_class=_Msg)
        with one_cpu():
            out["virtual_bus_handoff_driver_frames_one_cpu"] = handoff(frame_class=_Msg)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"lockstep SIL, case 4.1 IM-SMC, Ts = {PERIOD} s, {args.seconds:g} s simulated x {args.repeat}")
    print(f"{'set-up':<17} {'x real time':>12} {'best':>9} {'worst':>9} {'us/scan':>9} {'cpu/scan':>9} "
          f"{'goal':>7}  identical")
    for name, r in results.items():
        mark = "met" if r["goal_met"] else "MISSED"
        print(f"{name:<17} {r['speed_x_real_time']:>12.0f} {r['best_x']:>9.0f} {r['worst_x']:>9.0f} "
              f"{r['wall_per_scan_us']:>9.1f} {r['cpu_per_scan_us']:>9.1f} {r['goal_x']:>6.0f}x  "
              f"{r['identical_to_in_process']}  ({mark})")
    for key, how in (("scaling", "collector as is"), ("scaling_gc_frozen", "gc.freeze() after the build")):
        sc = out.get(key)
        if not sc:
            continue
        print(f"in-process lockstep, N loops on plain-float plants, {how}, process CPU per scan "
              f"(best of {args.repeat} x {sc['scans']} scans):")
        print("  " + ", ".join(f"{n} loops {v:.1f} us" for n, v in sc["cpu_per_scan_us"].items()))
        print("  marginal per loop: " + ", ".join(f"{k}: {v:.2f} us"
                                                  for k, v in sc["marginal_per_loop_us"].items()))
        if "marginal_ratio" in sc:
            print(f"  marginal at {counts[-1]} / at 100: {sc['marginal_ratio']:.2f} (goal <= "
                  f"{sc['goal_ratio']}: {'met' if sc['goal_met'] else 'MISSED'})")
    lr = out.get("long_runs")
    if lr:
        print(f"{lr['config']} through smcrt sim's path, per scan (best of {args.repeat}; wall: the "
              "scans, metrics excluded; CPU: the whole run_scenario):")
        print("  " + ", ".join(f"{d} s ({r['scans']} scans) {r['wall_per_scan_us']:.1f} us wall, "
                               f"{r['cpu_per_scan_us']:.1f} us CPU" for d, r in lr["runs"].items()))
        if "ratio" in lr:
            print(f"  longest / shortest (wall): {lr['ratio']:.2f} (goal <= {lr['goal_ratio']}: "
                  f"{'met' if lr['goal_met'] else 'MISSED'})")
    if args.handoff:
        print(f"virtual bus, two threads, one 16-byte FD frame each way: "
              f"{out['virtual_bus_handoff']['round_trip_us']:.1f} us per round trip (can.Message), "
              f"{out['virtual_bus_handoff_driver_frames']['round_trip_us']:.1f} us (the driver's frames), "
              f"{out['virtual_bus_handoff_driver_frames_one_cpu']['round_trip_us']:.1f} us (the driver's frames, one CPU)")
    print(f"load average (1 min) before/after: {load_before} / {out['loadavg1_after']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
