"""Start-up time of ``smcrt`` commands against ``python -c pass``, measured in the same run.

Each command runs in a fresh interpreter of this environment (the ``smcrt`` console script
beside ``sys.executable``, or ``python -m runtime.cli.main`` without one) with its output
discarded; its wall time from ``fork`` to exit, divided by that of ``python -c pass`` (the
interpreter's own start-up with this environment's ``site``), is the figure that transfers
between machines. Rounds are interleaved (baseline, then each command once); the best round
per command is kept (noise only adds time on a shared machine) and the median is printed
beside it. Goal (issue 11): ``smcrt --help`` and ``smcrt status --help`` at most 8x.

    python bench/startup.py [--rounds R] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench._common import loadavg1, machine_facts  # noqa: E402

COMMANDS = {
    "smcrt --help": ["--help"],
    "smcrt status --help": ["status", "--help"],
    "smcrt validate --help": ["validate", "--help"],
}
GOAL = {"smcrt --help": 8.0, "smcrt status --help": 8.0}
"""Largest ratio to ``python -c pass`` allowed (best rounds)."""


def _smcrt() -> list[str]:
    script = Path(sys.executable).with_name("smcrt")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "runtime.cli.main"]


def _wall(argv: list[str]) -> float:
    """Seconds from start to exit of ``argv`` (stdout and stderr discarded; must exit 0)."""
    t0 = time.perf_counter()
    rc = subprocess.run(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                        check=False).returncode
    dt = time.perf_counter() - t0
    if rc != 0:
        raise SystemExit(f"bench/startup.py: {' '.join(argv)} exited {rc}")
    return dt


def run(rounds: int) -> dict:
    smcrt = _smcrt()
    baseline = [sys.executable, "-c", "pass"]
    times: dict[str, list[float]] = {"python -c pass": [], **{name: [] for name in COMMANDS}}
    load0 = loadavg1()
    _wall(baseline)                      # warm the page cache before the first round
    for _ in range(rounds):
        times["python -c pass"].append(_wall(baseline))
        for name, args in COMMANDS.items():
            times[name].append(_wall(smcrt + args))
    base_best = min(times["python -c pass"])
    base_median = statistics.median(times["python -c pass"])
    out = {
        "benchmark": "startup",
        "machine": machine_facts(),
        "rounds": rounds,
        "smcrt": " ".join(smcrt),
        "loadavg1_before": load0,
        "loadavg1_after": loadavg1(),
        "baseline": {"command": "python -c pass", "best_ms": 1e3 * base_best,
                     "median_ms": 1e3 * base_median},
        "commands": {},
    }
    for name in COMMANDS:
        best, median = min(times[name]), statistics.median(times[name])
        row = {"best_ms": 1e3 * best, "median_ms": 1e3 * median,
               "ratio_best": best / base_best, "ratio_median": median / base_median}
        if name in GOAL:
            row["goal_max_ratio"] = GOAL[name]
            row["goal_met"] = row["ratio_best"] <= GOAL[name]
        out["commands"][name] = row
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=15, help="interleaved rounds (default 15)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = p.parse_args(argv)
    if args.rounds < 1:
        p.error("--rounds must be >= 1")
    r = run(args.rounds)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    b = r["baseline"]
    print(f"python -c pass: best {b['best_ms']:.1f} ms, median {b['median_ms']:.1f} ms "
          f"(Python {r['machine']['python']}, best of {r['rounds']}, load "
          f"{r['loadavg1_before']} -> {r['loadavg1_after']}; smcrt = {r['smcrt']})")
    print(f"{'command':<22} {'best ms':>8} {'x pass':>7} {'median ms':>10} {'x pass':>7}  goal")
    for name, v in r["commands"].items():
        goal = ("" if "goal_max_ratio" not in v else
                f"<= {v['goal_max_ratio']:g}x {'met' if v['goal_met'] else 'NOT met'}")
        print(f"{name:<22} {v['best_ms']:>8.1f} {v['ratio_best']:>7.2f} {v['median_ms']:>10.1f} "
              f"{v['ratio_median']:>7.2f}  {goal}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
