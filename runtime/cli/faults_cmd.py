"""``smcrt faults CATALOGUE``: run a fault catalogue in SIL and check the runtime's handling.

Serves the catalogue's plants in this process (Modbus TCP on an ephemeral port of 127.0.0.1,
the CAN node on a python-can virtual bus), runs the runtime of its ``runtime_config`` in real
time through every fault, one after the other, and prints one row per fault: PV quality and
reason, the action (fallback latched), the alarms raised, the recovery time, whether the other
loops were disturbed, and pass or FAIL against the catalogue's ``expect``
(:mod:`sim_plant.fault_catalogue`; ``config/examples/fault-catalogue.faults.yaml``,
``docs/fault-catalogue.md``).

Exit 0 when every fault passes, 1 when one fails, 2 for a catalogue that does not parse.
"""

from __future__ import annotations

import argparse
import json
import sys


def _faults(args: argparse.Namespace) -> int:
    from runtime.config.loader import ConfigError
    from sim_plant.fault_catalogue import load_catalogue, markdown_table, run_catalogue

    try:
        cat = load_catalogue(args.catalogue, args.only or ())
    except (ConfigError, ValueError, OSError) as exc:
        print(f"faults: {exc}", file=sys.stderr)
        return 2
    results = run_catalogue(cat, progress=lambda s: print(f"faults: {s}", file=sys.stderr))
    table = markdown_table(results)
    if args.markdown:
        with open(args.markdown, "w", encoding="utf-8") as fh:
            fh.write(table)
    if args.json:
        print(json.dumps([r.to_dict() for r in results], indent=2, default=str))
    else:
        print(table, end="")
    failed = [r.name for r in results if not r.passed]
    print(f"faults: {len(results) - len(failed)} of {len(results)} passed"
          + (f"; FAILED: {', '.join(failed)}" if failed else ""), file=sys.stderr)
    return 1 if failed else 0


def register(sub) -> None:
    p = sub.add_parser("faults", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("catalogue", help="fault catalogue file (YAML)")
    p.add_argument("--only", action="append", metavar="NAME",
                   help="run only the fault of this name (repeatable)")
    p.add_argument("--markdown", metavar="FILE", help="also write the results table to FILE")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.set_defaults(func=_faults)
