"""``smcrt run --check-restart CONFIG``: what a stop and a restart would do to each output.

Nothing is written: no output, no trend, no retained state (the retained file is read with
:meth:`runtime.retain.RetainStore.peek`, which renames nothing). Only the drivers that can read
their outputs back (:attr:`drivers.base.Driver.reads_back`) and own a loop's output are opened,
read once and closed; the others are not opened at all (a CANopen master would start its
nodes). Per output it prints what a planned stop does (``on_stop``) and, for a loop's output,
the start :func:`runtime.restart.plan_start` decides (value, source, mode, and why each source
before it gave nothing): the same decision ``smcrt run`` applies at start.

Exit 0; 1 when something could not be read (a driver that does not open, a read-back that is
not GOOD, a retained file that cannot be read), each said on stderr; 2 for an invalid config
(before this module is reached).
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["check_restart"]


def _retained(cfg, cold: bool, problems: list[str]) -> tuple[dict | None, str]:
    """The retained ``loops`` (read only) and a line saying where they came from."""
    from runtime.housekeeping import retained_loops_of
    from runtime.retain import RetainStore

    rcfg = cfg.schema.retain
    if rcfg is None:
        return None, "no retained state configured (no 'retain' section)"
    if cold:
        return None, "cold start: retained state and read-back not used"
    path = cfg.resolve(("retain", "path"), rcfg.path)
    try:
        record = RetainStore(path, backup=rcfg.backup, fsync=rcfg.fsync).peek()
    except (ValueError, OSError) as exc:
        problems.append(f"retained state {path}: {exc}")
        return None, f"retained state {path} cannot be read"
    if record is None:
        return None, f"no valid retained state in {path}"
    loops = retained_loops_of(record)
    if loops is None:
        return None, f"retained state {record.source} has another format: not used"
    return loops, f"retained state from {record.source}"


def check_restart(args: argparse.Namespace, cfg) -> int:
    from drivers.quality import Quality
    from runtime.config.build import build
    from runtime.restart import plan_start

    try:
        rt = build(cfg, use_retain=False, use_config_trend=False, use_journal=False)
    except Exception as exc:       # as 'run': a driver refusing its section
        print(f"check-restart: cannot build the runtime: {exc}", file=sys.stderr)
        return 1
    rcfg = cfg.schema.retain
    cold = bool(args.cold_start or (rcfg is not None and rcfg.cold_start))
    problems: list[str] = []
    retained, where = _retained(cfg, cold, problems)
    loop_outputs = {b.op for b in rt.executive.loops}
    opened = []
    try:
        if not cold:
            for name, d in rt.drivers.items():
                if d.reads_back and loop_outputs & set(d.outputs):
                    try:
                        d.open()
                        opened.append(d)
                    except Exception as exc:
                        problems.append(f"driver {name}: cannot open: {exc}")
        facts = rt.restart_facts(retained, read_back=not cold)
    finally:
        for d in opened:
            d.close()
    plans = {f.output: plan_start(f) for f in facts}
    for f in facts:
        rb = f.read_back
        if rb is not None and rb.quality is Quality.BAD and rt.drivers[f.driver] in opened:
            problems.append(f"driver {f.driver}: read-back of {f.output} is bad "
                            f"({rb.reason.value})")
    print(f"check-restart {args.config}: {where}; nothing is written")
    for name, d in rt.drivers.items():
        how = ("reads its outputs back" if d.reads_back
               else "cannot read its outputs back")
        print(f"driver {name} ({cfg.drivers[name].kind}, {how}):")
        for out, point in d.outputs.items():
            if point.on_stop == "hold":
                stop = "hold (a planned stop leaves the device at its last value)"
            elif point.safe_value is None:
                stop = "safe, but no safe_value: left as it is"
            else:
                stop = f"safe (a planned stop writes {point.safe_value:g})"
            print(f"  {out}: on stop {stop}")
            p = plans.get(out)
            if p is None:
                print("    start: not a loop's output (not written by the runtime at start)")
                continue
            print(f"    start: loop {p.loop} in {p.mode.value}, output {p.value:.6g} from "
                  f"{p.source}")
            for src, why in p.skipped:
                print(f"      not from {src}: {why}")
    for msg in problems:
        print(f"check-restart: {msg}", file=sys.stderr)
    return 1 if problems else 0
