"""``smcrt identify``: reaction-curve identification from a recorded step test.

    smcrt identify FILE.csv --kind fopdt|ifopdt [--smoothing N] [--refine] [--method M] [--json]

The CSV needs a header with columns ``t`` (s), ``u`` (controller output) and ``y``
(measurement); other columns are ignored.  Row ``k``: ``u[k]`` is applied from ``t[k]``, ``y[k]``
is measured at ``t[k]`` (see :mod:`runtime.identify`).  ``foptd``/``ifoptd`` spellings are
accepted.  Prints the model, the fit quality and the warnings; ``--json`` prints
:meth:`runtime.identify.IdentificationResult.to_dict`.  Exit codes: 0 ok, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import sys

from runtime.identify import (
    IFOPTD_METHODS,
    KIND_ALIASES,
    IdentificationResult,
    identify,
    load_step_csv,
)


def format_result(r: IdentificationResult) -> str:
    m = r.model
    gain_unit = "PV/OP/s" if m.integrating else "PV/OP"
    lines = [f"{m.kind.upper()} model ({r.method}):",
             f"  gain K     = {m.gain:.6g} {gain_unit}",
             f"  tau        = {m.tau:.6g} s",
             f"  dead time  = {m.dead_time:.6g} s",
             f"fit: NRMSE = {100 * r.nrmse:.3g} % of the response change, R^2 = {r.r_squared:.6f}",
             f"step: du = {r.details['du']:.6g} at t = {r.details['t_step']:.6g} s, "
             f"noise std = {r.details['noise_std']:.3g}"]
    if r.warnings:
        lines += ["warnings:"] + [f"  - {w}" for w in r.warnings]
    lines.append(f"next: smcrt tune LAW --kind {m.kind} --gain {m.gain:.6g} --tau {m.tau:.6g} "
                 f"--dead-time {m.dead_time:.6g}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    kind = KIND_ALIASES[args.kind]
    options: dict = {}
    if kind == "foptd":
        if args.method:
            print("smcrt identify: error: --method applies to ifopdt only", file=sys.stderr)
            return 2
        options = {"smoothing": args.smoothing, "refine": args.refine}
    else:
        if args.smoothing is not None or args.refine:
            print("smcrt identify: error: --smoothing and --refine apply to fopdt only",
                  file=sys.stderr)
            return 2
        options = {"method": args.method or "least_squares"}
    try:
        t, u, y = load_step_csv(args.file)
        result = identify(t, u, y, args.kind, **options)
    except ValueError as exc:
        print(f"smcrt identify: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result.to_dict(), indent=2) if args.json else format_result(result))
    return 0


def register(sub) -> None:
    p = sub.add_parser("identify", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE.csv", help="step test with header t,u,y")
    p.add_argument("--kind", required=True, choices=sorted(KIND_ALIASES),
                   help="fopdt (self-regulating) or ifopdt (integrating)")
    p.add_argument("--smoothing", type=int, metavar="N",
                   help="fopdt: moving-average length in samples (default: from the noise)")
    p.add_argument("--refine", action="store_true",
                   help="fopdt: refine Smith's estimate by least squares")
    p.add_argument("--method", choices=IFOPTD_METHODS,
                   help="ifopdt: least_squares (default: fit of the exact response), "
                        "derivative (Smith's two points on dy/dt; reproduces eq 41 from eq 40), "
                        "graphical (asymptote + e^-1 point)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)
