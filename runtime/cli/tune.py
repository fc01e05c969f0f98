"""``smcrt tune``: tuning of a law from a reduced process model.

    smcrt tune LAW --gain K --tau T --dead-time L [--kind foptd|ifoptd] [-o NAME=VALUE ...]
               [--ts SECONDS] [--json]
    smcrt tune ff --gain K --tau T --dead-time L --disturbance KD,TD,LD [--input NAME] [--json]
    smcrt tune ff --gain K --tau T --dead-time L --disturbance-record FILE.csv [--input NAME]

Prints, per parameter, the value, its unit and the equation (or rule) behind it, then the
notes and, when the model is one of the paper's, the differences from the printed tables.
``--json`` prints :meth:`runtime.tuning.TuningResult.to_dict`.  ``-o`` passes a free choice to
the tuner (e.g. ``-o lam=0.10 -o kd=0.90`` for IM-SMC, ``-o kp=0.0713`` for TDSMC,
``-o delta=0.139`` for SPSMC).  ``--ts``: the loop's sample period, as a loop's ``tuning:
auto`` passes it (TDSMC's ``ks`` and the Smith PID's ``n`` are bounded by it:
:mod:`runtime.tuning.sampled`).  ``ff``: the feedforward that cancels a measured disturbance,
from the process model and the disturbance path's FOPTD model (gain, tau s, dead time s; both
from a step test: ``smcrt identify``), printed as the loop's ``ff`` section
(:func:`runtime.feedforward.ideal_feedforward`).  ``--disturbance-record``: the disturbance
model identified from a recorded step in the disturbance with the loop in MANUAL (CSV columns
``t``, ``d``, ``y``, optional ``op`` and ``mode``; :mod:`runtime.disturbance_id`), printed
with its fit, then the ``ff`` section.  Exit codes: 0 ok, 2 bad input (message on stderr).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from runtime.models import ProcessModel
from runtime.laws import LAWS
from runtime.tuning import TuningResult, tune, tuning_rule

# Units for parameters of tuners that publish none (module attribute PARAM_UNITS).
_GENERIC_UNITS = {"kc": "OP/PV", "kp": "OP/PV", "ti": "s", "td": "s", "tau_f": "s",
                  "tau_d": "s", "tf": "s", "tr": "s", "form": ""}

KIND_ALIASES = {"foptd": "foptd", "fopdt": "foptd", "ifoptd": "ifoptd", "ifopdt": "ifoptd"}


def _units(law: str) -> dict[str, str]:
    module = importlib.import_module(tuning_rule(law).__module__)
    return {**_GENERIC_UNITS, **getattr(module, "PARAM_UNITS", {}).get(law, {})}


def _option(text: str) -> tuple[str, float | str]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name.strip(), float(value)
    except ValueError:
        return name.strip(), value.strip()


def _fmt(v) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def format_result(result: TuningResult, units: dict[str, str]) -> str:
    """Plain aligned text: header, one row per parameter, notes, table differences."""
    m = result.model
    lines = [f"{result.law} tuning for {m.kind.upper()} model: K = {m.gain:g}, "
             f"tau = {m.tau:g} s, theta = {m.dead_time:g} s", ""]
    rows = [("parameter", "value", "unit", "source")]
    rows += [(p, _fmt(v), units.get(p, ""), result.sources.get(p, ""))
             for p, v in result.params.items()]
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    for r in rows:
        lines.append(f"{r[0]:<{w[0]}}  {r[1]:>{w[1]}}  {r[2]:<{w[2]}}  {r[3]}".rstrip())
    if result.notes:
        lines += ["", "notes:"] + [f"  - {n}" for n in result.notes]
    if result.table_differences:
        lines += ["", "differences from the paper's tables:"]
        for d in result.table_differences:
            lines.append(f"  - {d.table} {d.param}: printed {d.printed:g}, computed "
                         f"{d.computed:.4g}: {d.explanation}")
    return "\n".join(lines)


def _feedforward(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from runtime.feedforward import ideal_feedforward
    from runtime.models import FOPTD

    identified = None
    try:
        if args.disturbance_record is not None:
            from runtime.disturbance_id import identify_disturbance, load_disturbance_csv
            if args.disturbance is not None:
                raise ValueError("give --disturbance or --disturbance-record, not both")
            rec = load_disturbance_csv(args.disturbance_record)
            identified = identify_disturbance(rec["t"], rec["d"], rec["y"], rec.get("op"))
            m = identified.model
            args.disturbance = (m.gain, m.tau, m.dead_time)
        if args.disturbance is None:
            raise ValueError("ff needs --disturbance KD,TD,LD (the disturbance path's model) "
                             "or --disturbance-record FILE.csv (a step in it, loop in MANUAL)")
        kd, td, ld = args.disturbance
        cfg, notes = ideal_feedforward(FOPTD(args.gain, args.tau, args.dead_time),
                                       FOPTD(kd, td, ld), args.input)
    except (ValueError, TypeError) as exc:
        print(f"smcrt tune: error: {exc}", file=sys.stderr)
        return 2
    d = asdict(cfg)
    if args.json:
        out = {"ff": d, "notes": notes}
        if identified is not None:
            out["disturbance"] = identified.to_dict()
        print(json.dumps(out, indent=2))
        return 0
    if identified is not None:
        r = identified
        print(f"disturbance path identified from {args.disturbance_record} ({r.method}): "
              f"Kd = {kd:.6g}, tau = {td:.6g} s, theta = {ld:.6g} s; fit NRMSE "
              f"{100 * r.nrmse:.3g} %, R^2 {r.r_squared:.6f}")
        for w in r.warnings:
            print(f"warning: {w}")
    print(f"feedforward for process K = {args.gain:g}, tau = {args.tau:g} s, theta = "
          f"{args.dead_time:g} s and disturbance K = {kd:g}, tau = {td:g} s, theta = {ld:g} s")
    print("Gff = -Gd/Gp: gain -Kd/Kp, lead tau_p, lag tau_d, dead time theta_d - theta_p")
    print("ff: {" + ", ".join(f"{k}: {v if isinstance(v, str) else f'{v:.6g}'}"
                              for k, v in d.items()) + "}")
    for n in notes:
        print(f"note: {n}")
    return 0


def _triple(text: str) -> tuple[float, float, float]:
    try:
        parts = tuple(float(x) for x in text.split(","))
    except ValueError:
        parts = ()
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected KD,TD,LD (three numbers), got {text!r}")
    return parts  # type: ignore[return-value]


def run(args: argparse.Namespace) -> int:
    if args.law == "ff":
        return _feedforward(args)
    kind = KIND_ALIASES[args.kind] if args.kind else ("ifoptd" if args.law == "spsmc" else "foptd")
    options = dict(args.option or [])
    try:
        model = ProcessModel(kind, args.gain, args.tau, args.dead_time)
        result = tune(args.law, model, ts=args.ts, **options)
    except (ValueError, TypeError) as exc:
        print(f"smcrt tune: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print(format_result(result, _units(args.law)))
    return 0


def register(sub) -> None:
    p = sub.add_parser("tune", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("law", metavar="LAW",
                   help="law kind: " + ", ".join(LAWS) + " (or a plug-in law with a tuning "
                        "rule), or ff for a feedforward")
    p.add_argument("--gain", type=float, required=True,
                   help="process gain K, PV units per OP unit (IFOPTD: per OP unit per second); "
                        "negative for a reverse-acting process")
    p.add_argument("--tau", type=float, required=True, help="time constant tau, s")
    p.add_argument("--dead-time", type=float, required=True, help="dead time theta, s")
    p.add_argument("--kind", choices=sorted(KIND_ALIASES),
                   help="model kind (default: ifoptd for spsmc, foptd otherwise)")
    p.add_argument("-o", "--option", type=_option, action="append", metavar="NAME=VALUE",
                   help="free choice passed to the tuner (repeatable), e.g. lam=0.10")
    p.add_argument("--ts", type=float, metavar="SECONDS",
                   help="the loop's sample period, s: the rules' bounds of it apply (as for a "
                        "loop's tuning: auto); default none (continuous-time rules)")
    p.add_argument("--disturbance", type=_triple, metavar="KD,TD,LD",
                   help="ff: the disturbance path's gain (PV per disturbance unit), time "
                        "constant and dead time (s)")
    p.add_argument("--disturbance-record", metavar="FILE.csv",
                   help="ff: identify the disturbance path from a recorded step in it, loop in "
                        "MANUAL (columns t, d, y; optional op, mode)")
    p.add_argument("--input", default="d", help="ff: the disturbance input's name (default d)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)
