"""``smcrt bench [NAME ...] [--json] [-- ARGS]``: run the benchmarks in ``bench/`` of this
checkout.

Each benchmark prints its own figures (ratios against a baseline measured in the same run);
``--json`` is passed through. The benchmarks are never part of the test suite.
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

BENCHES = {
    "laws": "cost of one law sample against simple-pid's call",
    "io": "per-scan I/O time over Modbus TCP (grouped vs naive), CAN frames/s",
    "scan": "real-time executive latency vs cyclictest, loops per core",
    "sil": "lockstep SIL speed in-process, over virtual CAN, over Modbus TCP",
    "startup": "start-up of smcrt --help, status --help, validate --help vs python -c pass",
    "interfaces": "the scan under hostile OPC UA / Modbus clients vs idle (smcrt run)",
    "sweep": "robustness cell vs a hand-written loop per step, cells/s local and on Dask",
}


def _bench_dir() -> Path | None:
    d = Path(__file__).resolve().parents[2] / "bench"
    return d if (d / "laws.py").is_file() else None


def _run(args) -> int:
    d = _bench_dir()
    if d is None:
        print("smcrt bench: the bench/ folder is not here (installed without the source "
              "checkout?): run it from a clone", file=sys.stderr)
        return 2
    names, extra = list(args.names) or list(BENCHES), list(args.extra)
    unknown = [n for n in names if n not in BENCHES]
    if unknown:
        print(f"smcrt bench: unknown benchmark(s) {unknown}; known: {', '.join(BENCHES)}",
              file=sys.stderr)
        return 2
    rc = 0
    for name in names:
        print(f"== bench/{name}.py: {BENCHES[name]}", file=sys.stderr)
        argv = [str(d / f"{name}.py")] + (["--json"] if args.json else []) + extra
        old = sys.argv
        sys.argv = argv
        sys.path.insert(0, str(d.parent))
        try:
            runpy.run_path(argv[0], run_name="__main__")
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            rc = rc or code
        finally:
            sys.argv = old
            sys.path.remove(str(d.parent))
    return rc


def register(sub) -> None:
    p = sub.add_parser("bench", description=__doc__.split("\n\n")[0])
    p.add_argument("names", nargs="*", metavar="NAME",
                   help=f"any of: {', '.join(BENCHES)} (default: all); after '--', arguments "
                        "for the benchmark, e.g. smcrt bench laws -- --rounds 3")
    p.add_argument("--json", action="store_true", help="each benchmark prints JSON")
    p.set_defaults(func=_run, accepts_extra=True)
