"""Cost of a robustness cell against a hand-written loop, and cells per second.

1. ``ratio_to_floor``: per simulated step, the time of one cell of ``smcrt robustness``
   (:func:`runtime.robustness.cell.simulate`: the real loop block, the exact plant, the
   recording) over the time of a hand-written loop of the same law object and plant in the
   same run (``u = law.update(r, y)``, the output limits, ``law.track(u)``,
   ``plant.step(u, load)``, y and u stored). Both include building the law and the plant
   (once per cell either way). Best of ``--rounds`` interleaved rounds (noise only adds
   time). Goal: <= 3.
2. ``cells_per_s``: a ``--cells``-cell map of case 4.1 (``config/examples/paper-4.1-imsmc.yaml``,
   IM-SMC, 200 s per cell, a gain x tau x dead-time grid) on the local process pool (every
   CPU) and on a two-worker ``distributed.LocalCluster`` on 127.0.0.1 (skipped without the
   ``dask`` extra); the wall time includes starting the pool, not the cluster.

    python bench/sweep.py [--rounds R] [--cells N] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import loadavg1, machine_facts  # noqa: E402

from runtime.config import load_config  # noqa: E402
from runtime.laws import create_law  # noqa: E402
from runtime.robustness.cell import simulate, sp_sample  # noqa: E402
from runtime.robustness.executors import default_workers, run_dask, run_local  # noqa: E402
from runtime.robustness.study import build_study  # noqa: E402
from sim_plant.plants import LTIPlant  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "config" / "examples" / "paper-4.1-imsmc.yaml"


def floor(spec) -> int:
    """The hand-written loop of the cell's law and plant; returns the steps run."""
    ts, sc, lc = spec.period, spec.scenario, spec.loop
    n = int(math.floor(sc.duration / ts + 1e-9))
    law = create_law(spec.kind, spec.model, ts, **spec.tuning)
    plant = LTIPlant(spec.plant, ts)
    k_sp = sp_sample(sc.sp_time, ts)
    k_load = int(math.ceil(sc.load_time / ts - 1e-9))
    lo, hi = lc.op_low, lc.op_high
    ys, us = [0.0] * n, [0.0] * n
    r, load, y0, u0 = lc.initial_sp, sc.load, spec.y0, spec.u0
    for k in range(n):
        if k == k_sp:
            r = sc.sp
        y = y0 + plant.y
        u = law.update(r, y)
        u = hi if u > hi else lo if u < lo else u
        law.track(u)
        ys[k], us[k] = y, u
        plant.step(u - u0, load if k >= k_load else 0.0)
    return n


def per_step(laws: list[str], rounds: int) -> dict:
    study = build_study(load_config(CONFIG), "tic1", laws=laws)
    out = {}
    for spec in study.specs:
        n = int(math.floor(spec.scenario.duration / spec.period + 1e-9))
        best_cell = best_floor = math.inf
        for _ in range(rounds):
            t0 = time.perf_counter()
            simulate(spec)
            t1 = time.perf_counter()
            floor(spec)
            t2 = time.perf_counter()
            best_cell, best_floor = min(best_cell, t1 - t0), min(best_floor, t2 - t1)
        out[spec.law] = {"ratio_to_floor": round(best_cell / best_floor, 3),
                         "cell_us_per_step": round(best_cell / n * 1e6, 3),
                         "floor_us_per_step": round(best_floor / n * 1e6, 3), "steps": n}
    return out


def _grid(cells: int) -> tuple:
    side = max(2, round(cells ** (1 / 3)))
    f = tuple(round(0.6 + i * 0.8 / (side - 1), 6) for i in range(side))
    return f, f, f


def throughput(cells: int) -> dict:
    g, t, d = _grid(cells)
    study = build_study(load_config(CONFIG), "tic1", laws=["imsmc"], gain=g, tau=t,
                        dead_time=d)
    specs = study.specs
    out = {"cells": len(specs), "simulated_s_per_cell": specs[0].scenario.duration}
    load0 = loadavg1()
    t0 = time.perf_counter()
    local = run_local(specs)
    wall = time.perf_counter() - t0
    out["local"] = {"workers": default_workers(), "wall_s": round(wall, 2),
                    "cells_per_s": round(len(specs) / wall, 1), "load1_before": load0}
    try:
        from distributed import LocalCluster
    except ImportError:
        out["dask_local_cluster"] = "skipped: the dask extra (distributed) is not installed"
        return out
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, protocol="tcp") as cluster:
        run_dask(specs[:4], cluster.scheduler_address)        # workers import the modules
        load0 = loadavg1()
        t0 = time.perf_counter()
        remote = run_dask(specs, cluster.scheduler_address)
        wall = time.perf_counter() - t0
    out["dask_local_cluster"] = {"workers": 2, "wall_s": round(wall, 2),
                                 "cells_per_s": round(len(specs) / wall, 1),
                                 "load1_before": load0, "identical_to_local": remote == local}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--cells", type=int, default=1000)
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    result = {"benchmark": "sweep", "machine": machine_facts(), "goal": "ratio_to_floor <= 3",
              "per_step": per_step(["imsmc", "imc", "pid"], a.rounds),
              "throughput": throughput(a.cells)}
    result["machine_load1_after"] = loadavg1()
    if a.json:
        print(json.dumps(result, indent=1))
        return 0
    for law, r in result["per_step"].items():
        print(f"{law:8s} ratio_to_floor {r['ratio_to_floor']:.2f}  (cell {r['cell_us_per_step']:.2f} "
              f"us/step, floor {r['floor_us_per_step']:.2f} us/step)")
    tp = result["throughput"]
    print(f"{tp['cells']} cells of {tp['simulated_s_per_cell']:g} s: local {tp['local']}")
    print(f"dask: {tp['dask_local_cluster']}")
    print(f"load: {result['machine']['loadavg_1_5_15']} before, {result['machine_load1_after']} after")
    return 0


if __name__ == "__main__":
    sys.exit(main())
