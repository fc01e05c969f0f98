"""``smcrt alarms CONFIG [--last N] [--json]``: the alarm journal of a configuration.

Reads the file of the config's ``alarm_journal`` section (and its rotated files, oldest
first) and prints the last ``N`` events (default 50), one a line: UTC time, source, alarm,
what happened, priority, message, who. Exit codes: 0 printed; 2 invalid config, no
``alarm_journal`` section, or no journal file yet. See docs/alarms.md.
"""

from __future__ import annotations

import argparse
import json
import sys


def _run(args: argparse.Namespace) -> int:
    from runtime.alarm_journal import read_journal
    from runtime.config.loader import ConfigError
    from runtime.config.validate import load_config

    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        for issue in exc.issues:
            print(issue, file=sys.stderr)
        return 2
    section = cfg.schema.alarm_journal
    if section is None:
        print(f"smcrt alarms: {args.config} has no alarm_journal section", file=sys.stderr)
        return 2
    path = cfg.resolve(("alarm_journal", "path"), section.path)
    try:
        events = read_journal(path)
    except FileNotFoundError:
        print(f"smcrt alarms: no alarm journal at {path} yet", file=sys.stderr)
        return 2
    events = events[-args.last:] if args.last else events
    if args.json:
        print(json.dumps(events, indent=2))
        return 0
    for e in events:
        who = f" by {e['by']}" if e.get("by") else ""
        print(f"{e['utc']}  {e['source']:<12} {e['alarm']:<18} {e['kind']:<12} "
              f"{e['priority']:<8} {e['message']}{who}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("alarms", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", metavar="CONFIG")
    p.add_argument("--last", type=int, default=50, metavar="N",
                   help="the last N events (default 50; 0: all)")
    p.add_argument("--json", action="store_true", help="print the events as JSON")
    p.set_defaults(func=_run)
