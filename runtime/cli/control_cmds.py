"""``smcrt status | set | mode | output | ack | shelve | unshelve``: talk to a running runtime's control socket.

Exit codes: 0 applied / status read, 1 refused by the runtime, 2 bad usage, 3 no runtime
listening on the socket.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

from runtime.control_client import default_socket_path, request


def _add_socket(p: argparse.ArgumentParser) -> None:
    p.add_argument("--socket", default=None,
                   help=f"control socket path (default: {default_socket_path()}; "
                        "env SMCRT_SOCKET)")


def _call(args, obj: dict) -> tuple[int, dict | None]:
    path = args.socket or default_socket_path()
    try:
        return 0, request(path, obj)
    except (FileNotFoundError, ConnectionRefusedError):
        print(f"smcrt: no runtime is listening on {path}", file=sys.stderr)
    except PermissionError:
        print(f"smcrt: permission denied on {path} (the socket is owner-only)", file=sys.stderr)
    except (OSError, ValueError) as exc:
        print(f"smcrt: {path}: {exc}", file=sys.stderr)
    return 3, None


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def _print_status(st: dict) -> None:
    print(f"time {st['time']:.3f} s, period {st['period'] * 1e3:.3f} ms, scans {st['scans']}, "
          f"{'lockstep' if st.get('virtual_clock') else 'real time'}, "
          f"watchdog trips {st.get('watchdog_trips', 0)}")
    for name, a in st.get("alarms", {}).items():        # runtime-level alarms
        if a["active"]:
            print(f"ALARM {name}: {a['message']}")
    cols = ["loop", "mode", "sp", "pv", "pv age s", "op", "quality", "limited", "alarms"]
    rows = [[name, lp["mode"] + (f" ({lp['fallback']})" if lp.get("fallback") else "")
             + (" (awaiting PV)" if lp.get("awaiting_pv") else ""),
             _fmt(lp["sp"]), _fmt(lp["pv"]), _fmt(lp.get("pv_age")),
             _fmt(lp["op"]) + ("" if "selected" not in lp else
                               " (selected)" if lp["selected"] else " (deselected)"),
             lp["quality"] + (f" ({lp['pv_reason']})"
                              if lp.get("pv_reason") not in (None, "none") else ""),
             "yes" if lp["limited"] else "", ",".join(lp["alarms"])]
            for name, lp in st["loops"].items()]
    widths = [max(len(c), *(len(r[i]) for r in rows)) if rows else len(c)
              for i, c in enumerate(cols)]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths)))
    for r in rows:
        print("  ".join(v.ljust(w) for v, w in zip(r, widths)))
    for name, lp in st["loops"].items():        # ratio stations and gain schedules
        r, g = lp.get("ratio"), lp.get("schedule")
        if r:
            print(f"loop {name} ratio {_fmt(r['ratio'])} x wild flow {r['input']} "
                  f"{_fmt(r['wild'])}{'' if r['good'] else ' (bad)'} + {_fmt(r['bias'])} = "
                  f"ratio SP {_fmt(r['sp'])} (limits {_fmt(r['limits'][0])}, "
                  f"{_fmt(r['limits'][1])})")
        if g:
            print(f"loop {name} schedule on {g['variable']} {_fmt(g['value'])}: set "
                  f"{_fmt(g['active'])} (boundaries {', '.join(map(_fmt, g['bounds']))}, "
                  f"hysteresis {_fmt(g['hysteresis'])}), switches {g['switches']}")
    for name, sel in st.get("selectors", {}).items():
        print(f"selector {name} ({sel['select']} select of {', '.join(sel['loops'])}): "
              f"{sel['selected'] or 'NO LOOP'} selected, {sel['output']} = {_fmt(sel['value'])}")
    for name, t in st["tasks"].items():
        lat, ex = t["start_latency"], t["execution_time"]
        print(f"task {name} (every {t['divisor']} scan(s)): executions {t['executions']}, "
              f"overruns {t['overruns']}, latency p99 {_fmt(lat['p99_us'])} us "
              f"max {_fmt(lat['max_us'])} us, execution p99 {_fmt(ex['p99_us'])} us")
    links = st.get("links", {})
    for name, d in st.get("drivers", {}).items():
        link = links.get(name)
        state = "" if link is None else (
            f"link up, outages {link['outages']}, " if link["up"] else
            f"LINK DOWN since t={link['since']:.3f} s ({link['reason']}), ")
        print(f"driver {name}: {state}requests {d.get('requests')}, errors {d.get('errors')}, "
              f"reconnects {d.get('reconnects')}")


def _status(args) -> int:
    rc, reply = _call(args, {"op": "status"})
    if reply is None:
        return rc
    if not reply.get("ok"):
        print(f"smcrt: {reply.get('error')}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(reply["status"], indent=2))
    else:
        _print_status(reply["status"])
    return 0


def _command(args, loop, action, value) -> int:
    rc, reply = _call(args, {"op": "command", "loop": loop, "action": action, "value": value})
    if reply is None:
        return rc
    msg = reply.get("message") or reply.get("error") or ""
    if reply.get("ok"):
        print(msg)
        return 0
    print(f"smcrt: refused: {msg}", file=sys.stderr)
    return 1


def register(sub) -> None:
    p = sub.add_parser("status")
    _add_socket(p)
    p.add_argument("--json", action="store_true", help="print the status as JSON")
    p.set_defaults(func=_status)

    p = sub.add_parser("set")
    _add_socket(p)
    p.add_argument("loop")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--sp", type=float, help="new set point (PV units)")
    what.add_argument("--ratio", type=float, help="new ratio of the loop's ratio station "
                                                  "(PV units per wild-flow unit; CASCADE only)")
    p.set_defaults(func=lambda a: _command(a, a.loop, *(("sp", a.sp) if a.ratio is None
                                                        else ("ratio", a.ratio))))

    p = sub.add_parser("mode")
    _add_socket(p)
    p.add_argument("loop")
    p.add_argument("mode", choices=["auto", "manual", "cascade"])
    p.set_defaults(func=lambda a: _command(a, a.loop, "mode", a.mode))

    p = sub.add_parser("output")
    _add_socket(p)
    p.add_argument("loop")
    p.add_argument("value", type=float, help="output (OP units)")
    p.set_defaults(func=lambda a: _command(a, a.loop, "output", a.value))

    p = sub.add_parser("ack")
    _add_socket(p)
    p.add_argument("loop", nargs="?", default=None)
    p.add_argument("--alarm", default=None, help="only this alarm")
    p.set_defaults(func=lambda a: _command(a, a.loop, "ack", a.alarm))

    p = sub.add_parser("shelve")
    _add_socket(p)
    p.add_argument("loop", help="the loop, or - for a runtime alarm (comms:DRIVER, ...)")
    p.add_argument("alarm")
    p.add_argument("seconds", type=float, help="how long (at most the loop's max_shelve)")
    p.set_defaults(func=lambda a: _command(a, None if a.loop == "-" else a.loop, "shelve",
                                           {"alarm": a.alarm, "duration": a.seconds}))

    p = sub.add_parser("unshelve")
    _add_socket(p)
    p.add_argument("loop", help="the loop, or - for a runtime alarm")
    p.add_argument("alarm")
    p.set_defaults(func=lambda a: _command(a, None if a.loop == "-" else a.loop, "unshelve",
                                           a.alarm))
