"""``smcrt robustness``: which law for this loop, measured over model mismatch.

    smcrt robustness CONFIG --loop NAME [--laws a,b,...] [--gain-error LIST]
        [--tau-error LIST] [--dead-time-error LIST] [--noise SD] [--seed N] [--duration S]
        [--scenario FILE] [--plant auto|model] [--bound X] [--workers N | --dask ADDRESS]
        [--out DIR] [--json]

Each law (default: the loop's, then every law with a tuning rule for the model's kind;
``kind:key=value`` overrides a tuning key) is tuned on the loop's configured model and run, in
lockstep with the real loop block (limits, rate limit, ramps, anti-windup as configured),
against a true plant whose gain, time constants and dead time are the nominal ones times the
factors of a grid cell. LIST is ``0.8,1,1.25`` or ``lo:hi:n``. The nominal true plant is the
loop's simulated plant (its ``sim`` channel), else its model (``--plant model``: always).
The scenario is the file's (default: the configuration's ``sim.scenario``) set-point step
and load step, else (or with ``--scenario default``) a generated one (docs/robustness.md).

Per cell: IAE of the set-point and load windows, overshoot, settling time, TV(u), peak
output and the stability verdict (converged, decaying, limit_cycle, growing; criterion in
docs/robustness.md). Output: the summary table (or ``--json``: the whole document: cells,
ranking, the criterion) on stdout; with ``--out DIR`` also ``DIR/robustness.json`` and PNG
heat maps per law and metric. Progress on stderr. The same input gives the same output bit
for bit with any ``--workers`` and on a Dask cluster (``--dask HOST:PORT``, optional extra
``dask``).

Exit codes: 0 done; 2 bad usage, an invalid configuration, scenario or factor list, an
unreachable cluster (message on stderr).
"""

from __future__ import annotations

import argparse
import sys

from runtime.cli.argtypes import nonnegative, positive, whole

DEFAULT_GAIN = "0.8,1,1.25"
DEFAULT_TAU = "0.8,1,1.25"
DEFAULT_DEAD_TIME = "0.8,1,1.2,1.4"


def _bound(text: str) -> float:
    v = positive(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1 (x the best nominal IAE), got {text!r}")
    return v


def _error(msg: str) -> int:
    print(f"smcrt robustness: error: {msg}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    from runtime.config import ConfigError, load_config
    from runtime.robustness.executors import ExecutorError, run_cells
    from runtime.robustness.grid import GridError, parse_factors
    from runtime.robustness.ranking import rank
    from runtime.robustness.report import document, dumps, heat_maps, table
    from runtime.robustness.study import StudyError, build_study

    try:
        gain = parse_factors("--gain-error", args.gain_error)
        tau = parse_factors("--tau-error", args.tau_error)
        dead = parse_factors("--dead-time-error", args.dead_time_error)
    except GridError as exc:
        return _error(str(exc))
    laws = None
    if args.laws is not None:
        laws = [x.strip() for x in args.laws.split(",")]
        if not all(laws):
            return _error(f"--laws: an empty name in {args.laws!r}")
    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"smcrt robustness: {args.config}: invalid configuration:\n{exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        return _error(str(exc))
    try:
        generated = args.scenario == "default"
        study = build_study(cfg, args.loop, laws=laws, gain=gain, tau=tau, dead_time=dead,
                            scenario=None if generated else args.scenario,
                            duration=args.duration, noise_sd=args.noise, seed=args.seed,
                            plant=args.plant, config_scenario=not generated)
    except ConfigError as exc:
        print(f"smcrt robustness: {args.scenario}: invalid scenario:\n{exc}", file=sys.stderr)
        return 2
    except StudyError as exc:
        return _error(str(exc))
    n = len(study.specs)
    print(f"robustness: {n} cells ({len(study.laws)} laws), "
          + (f"dask {args.dask}" if args.dask else f"{args.workers or 'all'} workers"),
          file=sys.stderr)
    step = max(1, n // 20)
    last = [0]

    def progress(done: int, total: int) -> None:
        if done - last[0] >= step or done == total:
            last[0] = done
            print(f"robustness: {done}/{total} cells", file=sys.stderr)

    try:
        cells = run_cells(study.specs, workers=args.workers, dask=args.dask, progress=progress)
    except ExecutorError as exc:
        return _error(str(exc))
    ranking = rank(cells, [lv.label for lv in study.laws], args.bound)
    doc = document(study, cells, ranking)
    text = dumps(doc)
    if args.out:
        from pathlib import Path

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "robustness.json").write_text(text + "\n", encoding="utf-8")
        paths = heat_maps(study, cells, out)
        print(f"robustness: wrote {out / 'robustness.json'} and {len(paths)} PNG maps",
              file=sys.stderr)
    print(text if args.json else table(study, ranking))
    return 0


def register(sub) -> None:
    p = sub.add_parser("robustness", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", metavar="CONFIG", help="configuration YAML")
    p.add_argument("--loop", required=True, help="the loop to study")
    p.add_argument("--laws", metavar="A,B,...",
                   help="law kinds, each optionally kind:key=value[:key=value] (default: the "
                        "loop's law, then every law with a tuning rule for its model's kind)")
    p.add_argument("--gain-error", default=DEFAULT_GAIN, metavar="LIST",
                   help=f"true-plant gain factors, 'a,b,c' or 'lo:hi:n' (default {DEFAULT_GAIN})")
    p.add_argument("--tau-error", default=DEFAULT_TAU, metavar="LIST",
                   help=f"true-plant time-constant factors (default {DEFAULT_TAU})")
    p.add_argument("--dead-time-error", default=DEFAULT_DEAD_TIME, metavar="LIST",
                   help=f"true-plant dead-time factors (default {DEFAULT_DEAD_TIME})")
    p.add_argument("--noise", type=nonnegative, default=0.0, metavar="SD",
                   help="measurement noise SD on the PV, PV units (default 0)")
    p.add_argument("--seed", type=whole(0), default=0, help="noise seed (default 0)")
    p.add_argument("--duration", type=positive, metavar="S",
                   help="run length per cell, s (default: the scenario's)")
    p.add_argument("--scenario", metavar="FILE",
                   help="scenario YAML: one sp event for the loop, at most one load event on "
                        "its PV (default: the configuration's sim.scenario, else generated; "
                        "'default': the generated one)")
    p.add_argument("--plant", choices=("auto", "model"), default="auto",
                   help="nominal true plant: the loop's sim channel when there is one "
                        "(auto, default) or its model")
    p.add_argument("--bound", type=_bound, default=2.0, metavar="X",
                   help="acceptable: stable and IAE total <= X x the best nominal (default 2)")
    ex = p.add_mutually_exclusive_group()
    ex.add_argument("--workers", type=whole(1), metavar="N",
                    help="local worker processes (default: every CPU; 1: in this process)")
    ex.add_argument("--dask", metavar="ADDRESS",
                    help="run on the Dask scheduler at ADDRESS (tcp://HOST:PORT)")
    p.add_argument("--out", metavar="DIR", help="write robustness.json and the PNG maps here")
    p.add_argument("--json", action="store_true", help="print the JSON document")
    p.set_defaults(func=run)
