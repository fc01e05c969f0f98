"""``smcrt reload | diff | apply``: online change of a running runtime, over its control socket.

    smcrt reload [CONFIG] [--socket PATH] [--partial] [--dry-run] [--json]
    smcrt diff CONFIG [--socket PATH] [--json]
    smcrt apply PROPOSAL.yaml [--socket PATH] [--dry-run] [--json]

The runtime loads and validates the file itself (``reload`` without CONFIG: the file it runs,
as SIGHUP does), diffs it against what runs and applies the online changes at one scan
boundary (:mod:`runtime.online_change`); ``diff`` and ``--dry-run`` apply nothing. ``apply``
writes a reviewed proposal (``smcrt bumptest``'s, or a fragment ``loops: {NAME: {...}}``) over
the running config file, then reloads it.

Exit codes: 0 applied (or, for ``diff``/``--dry-run``, the answer printed), 1 refused (an
invalid file, changes that need a restart without ``--partial``), 2 bad usage, 3 no runtime
listening on the socket.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from runtime.cli.control_cmds import _add_socket, _call


def _value(v) -> str:
    if v is None:
        return "absent"
    s = json.dumps(v) if isinstance(v, (dict, list)) else repr(v)
    return s if len(s) <= 70 else s[:67] + "..."


def _print(reply: dict, what: str) -> None:
    for issue in reply.get("issues", []):
        print(issue)
    for c in reply.get("changes", []):
        how = f"online ({c['action']})" if c["online"] else f"RESTART: {c['reason']}"
        print(f"{c['path']}: {_value(c['old'])} -> {_value(c['new'])}  [{how}]")
    pending = reply.get("restart_pending") or []
    if pending:
        print("awaiting a restart from earlier --partial reloads: "
              + ", ".join(c["path"] for c in pending))
    print(f"{what}: {reply.get('message') or reply.get('error')}")


def _online(args, obj: dict, what: str, refused_if_not_applied: bool) -> int:
    rc, reply = _call(args, obj)
    if reply is None:
        return rc
    if args.json:
        print(json.dumps(reply, indent=2))
    else:
        _print(reply, what)
    if not reply.get("ok"):
        return 1
    return 1 if refused_if_not_applied and not reply.get("applied") and reply.get("changes") \
        else 0


def _abs(path: str | None) -> str | None:
    return str(Path(path).resolve()) if path else None


def _reload(args) -> int:
    return _online(args, {"op": "reload", "config": _abs(args.config), "partial": args.partial,
                          "dry_run": args.dry_run}, "reload", not args.dry_run)


def _diff(args) -> int:
    return _online(args, {"op": "diff", "config": _abs(args.config)}, "diff", False)


def _apply(args) -> int:
    if not Path(args.proposal).is_file():
        print(f"smcrt apply: error: {args.proposal}: no such file", file=sys.stderr)
        return 2
    return _online(args, {"op": "apply", "proposal": _abs(args.proposal),
                          "dry_run": args.dry_run}, "apply", not args.dry_run)


def register(sub) -> None:
    p = sub.add_parser("reload", description=__doc__.split("\n\n")[1],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", metavar="CONFIG", nargs="?", default=None,
                   help="edited configuration (default: the file the runtime runs)")
    p.add_argument("--partial", action="store_true",
                   help="apply the online changes even when others need a restart")
    p.add_argument("--dry-run", action="store_true", help="show what would change, apply nothing")
    p.add_argument("--json", action="store_true", help="the runtime's answer as JSON")
    _add_socket(p)
    p.set_defaults(func=_reload)

    p = sub.add_parser("diff", description="What `smcrt reload CONFIG` would change in the "
                                           "running runtime, applied nothing.")
    p.add_argument("config", metavar="CONFIG", help="edited configuration")
    p.add_argument("--json", action="store_true", help="the runtime's answer as JSON")
    _add_socket(p)
    p.set_defaults(func=_diff)

    p = sub.add_parser("apply", description="Put a reviewed proposal in service without a "
                                            "restart: a whole configuration (smcrt bumptest's "
                                            "proposal) or a fragment {loops: {NAME: {...}}} of "
                                            "one loop's online settings; written over the "
                                            "running config file (numbered backup), then "
                                            "reloaded.")
    p.add_argument("proposal", metavar="PROPOSAL.yaml")
    p.add_argument("--dry-run", action="store_true",
                   help="review: what it would change (or why it is refused), apply nothing")
    p.add_argument("--json", action="store_true", help="the runtime's answer as JSON")
    _add_socket(p)
    p.set_defaults(func=_apply)
