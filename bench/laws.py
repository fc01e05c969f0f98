"""Cost of one control-law sample against simple-pid's call, in the same process.

For each law, two figures, each divided by the time of one ``simple_pid.PID.__call__(pv, dt)``
measured in the same run:

* ``update`` (the goal's figure): one ``update(sp, pv)`` alone, which also closes the last
  sample with its request: what the loop block does per sample whose output is not limited
  (it calls ``track`` only when the law's share of the applied output differs from the
  request, or no ``update`` ran: ``runtime/block.py``);
* ``update_track``: ``update(sp, pv)`` then ``track(u)``, the sample closed by ``track`` (what
  the block does per limited sample, without the back-calculation of a differing output).

Reported as ratios (the figure that transfers between machines) and nanoseconds (which do
not). Goals (issue 17): every law <= 1.0x, the PID <= 0.5x.

Method: each candidate runs a closed loop against a cheap first-order plant (so the law sees
changing inputs, not a constant that a branch predictor would love), in ``--rounds`` rounds
interleaved with the baseline; the best round per candidate is kept (the usual estimator for
CPU cost on a shared machine: noise only adds time). Many short rounds (default 35 x 20,000
samples, about 15 ms each) rather than a few long ones: on a loaded machine a 100 ms round
rarely escapes a preemption, a 15 ms one often does. The plant's own cost is measured the
same way and subtracted from every figure.

The figures of a law include the base class's protocol (the calls from the loop and into the
law, the open-sample and transfer-bias bookkeeping); it is measured on its own as
``protocol``, a law that computes only ``sp - pv``: the floor under every law.

    python bench/laws.py [--samples N] [--rounds R] [--json]
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import platform
import sys
import time

from simple_pid import PID as SimplePID

from runtime.laws import create_law
from runtime.laws.base import ControlLaw
from runtime.models import FOPTD, IFOPTD

TS = 0.1

CASES = {
    "pid": ("foptd", dict(kc=0.3, ti=1.3, td=0.4)),
    "imsmc": ("foptd", dict(lam=0.10, kd=0.90, delta=0.69)),
    "tdsmc": ("foptd", dict(ks=1.07, kd=0.145, delta=0.695)),
    "spsmc": ("ifoptd", dict(lam1=1.172, lam0=0.172, kd=0.09, delta=0.139, ko=0.033,
                             tau_d=8.77)),
    "smc": ("foptd", None),
    "imc": ("foptd", None),
    "smith_pid": ("foptd", None),
    "mm99": ("ifoptd", None),
}


class _Protocol(ControlLaw):
    """The base class's update/track protocol around a law that computes only ``sp - pv``."""

    kind = "protocol"

    def _compute(self, sp: float, pv: float) -> float:
        return sp - pv

    def _initialize(self, sp: float, pv: float, u: float) -> float:
        return u

    def _reset(self) -> None:
        pass


def _model(kind: str):
    return FOPTD(1.0, 1.3, 5.68) if kind == "foptd" else IFOPTD(1.0, 1.28, 20.64)


def _make(name: str):
    from runtime.tuning import tune

    kind, params = CASES[name]
    model = _model(kind)
    if params is None:
        params = tune(name, model).params
    try:
        return create_law(name, model, TS, **params)
    except TypeError:
        # parameter names of a law under development differ from the ones above: use its tuner
        return create_law(name, model, TS, **tune(name, model).params)


def _loop_plant_only(n: int) -> float:
    a, b = math.exp(-TS / 1.3), 1.0 - math.exp(-TS / 1.3)
    y = 0.0
    u = 0.5
    t0 = time.perf_counter_ns()
    for _ in range(n):
        y = a * y + b * u
        u = 1.0 - y
    return (time.perf_counter_ns() - t0) / n


def _loop_simple_pid(n: int) -> float:
    pid = SimplePID(0.3, 0.3 / 1.3, 0.3 * 0.4, setpoint=1.0, sample_time=None)
    a, b = math.exp(-TS / 1.3), 1.0 - math.exp(-TS / 1.3)
    y = 0.0
    t0 = time.perf_counter_ns()
    for _ in range(n):
        u = pid(y, dt=TS)
        y = a * y + b * u
    return (time.perf_counter_ns() - t0) / n


def _loop_law_update(law, n: int) -> float:
    a, b = math.exp(-TS / 1.3), 1.0 - math.exp(-TS / 1.3)
    update = law.update
    y = 0.0
    t0 = time.perf_counter_ns()
    for _ in range(n):
        u = update(1.0, y)
        y = a * y + b * u
    return (time.perf_counter_ns() - t0) / n


def _loop_law_update_track(law, n: int) -> float:
    a, b = math.exp(-TS / 1.3), 1.0 - math.exp(-TS / 1.3)
    update, track = law.update, law.track
    y = 0.0
    t0 = time.perf_counter_ns()
    for _ in range(n):
        u = update(1.0, y)
        track(u)
        y = a * y + b * u
    return (time.perf_counter_ns() - t0) / n


def run(samples: int, rounds: int) -> dict:
    laws = {}
    skipped = {}
    for name in CASES:
        try:
            laws[name] = _make(name)
        except Exception as exc:  # report, never hide, a law that is not available
            skipped[name] = f"{type(exc).__name__}: {exc}"
    laws["protocol"] = _Protocol(_model("foptd"), TS)
    best = {name: math.inf for name in ["plant", "simple_pid", *laws]}
    best_track = dict.fromkeys(laws, math.inf)
    gc.disable()
    try:
        for _ in range(rounds):
            best["plant"] = min(best["plant"], _loop_plant_only(samples))
            best["simple_pid"] = min(best["simple_pid"], _loop_simple_pid(samples))
            for name, law in laws.items():
                law.reset()
                best[name] = min(best[name], _loop_law_update(law, samples))
                law.reset()
                best_track[name] = min(best_track[name], _loop_law_update_track(law, samples))
    finally:
        gc.enable()
    plant = best["plant"]
    base = best["simple_pid"] - plant

    def figure(ns: float) -> dict:
        return {"ns_per_sample": round(ns - plant, 1),
                "ratio_to_simple_pid": round((ns - plant) / base, 3)}

    results = {name: {**figure(best[name]), "update_track": figure(best_track[name])}
               for name in laws}
    protocol = results.pop("protocol")
    goals = {name: (0.5 if name == "pid" else 1.0) for name in CASES}
    return {
        "benchmark": "laws",
        "python": platform.python_version(),
        "machine": platform.machine(),
        "samples_per_round": samples,
        "rounds": rounds,
        "simple_pid_ns_per_call": round(base, 1),
        "laws": results,
        "protocol": protocol,
        "goals": {k: {"max_ratio": v,
                      "met": (results[k]["ratio_to_simple_pid"] <= v) if k in results else None}
                  for k, v in goals.items()},
        "skipped": skipped,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--samples", type=int, default=20_000)
    p.add_argument("--rounds", type=int, default=35)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = p.parse_args(argv)
    r = run(args.samples, args.rounds)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    print(f"simple-pid call: {r['simple_pid_ns_per_call']:.0f} ns "
          f"(Python {r['python']}, {r['machine']}, best of {r['rounds']} x {r['samples_per_round']})")
    print("update: a sample the block does not limit (update alone, the last sample's close "
          "included); update+track: a limited one")
    print(f"{'law':<10} {'ns/sample':>10} {'x simple-pid':>13}  {'goal':<16} "
          f"{'update+track ns':>15} {'x simple-pid':>13}")

    def row(name: str, v: dict, goal: str) -> None:
        t = v["update_track"]
        print(f"{name:<10} {v['ns_per_sample']:>10.0f} {v['ratio_to_simple_pid']:>13.2f}  "
              f"{goal:<16} {t['ns_per_sample']:>15.0f} {t['ratio_to_simple_pid']:>13.2f}")

    for name, v in r["laws"].items():
        g = r["goals"].get(name)
        row(name, v, "" if g is None else
            f"<= {g['max_ratio']:.1f}x {'met' if g['met'] else 'NOT met'}")
    row("protocol", r["protocol"], "(sp - pv only)")
    for name, why in r["skipped"].items():
        print(f"{name:<10} skipped: {why}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
