"""``smcrt bumptest CONFIG --loop NAME --disturbance``: the feedforward from a disturbance step.

    smcrt bumptest CONFIG --loop NAME --disturbance [--min-step X] [--timeout S]
                   [--record-timeout S] [--settle-window S] [--settle-tolerance PV]
                   [--band LO:HI] [--out FRAGMENT.yaml] [--record FILE.csv] [--json]
                   [--live [--socket PATH] | --lockstep [--scenario FILE] [--trend T.csv]]

The loop must have ``ff.input`` (the measured disturbance). The test holds the loop in MANUAL
at its output, waits for a step in that input (made by the operator or the plant; in SIL by
the scenario: ``--lockstep --scenario`` with a ``load`` event), records until PV settles,
restores the loop and identifies the disturbance path ``Kd e^(-Ld s)/(Td s + 1)``
(:mod:`runtime.commission.disturbance_test`, :mod:`runtime.disturbance_id`); with the loop's
configured process model it gives the ``ff`` section that cancels the disturbance
(:func:`runtime.feedforward.ideal_feedforward`), written as a fragment
``{loops: {LOOP: {ff: {...}}}}`` (default ``CONFIG_STEM.LOOP.ff.proposal.yaml`` beside the
config), validated merged into the config. The proposal keeps the loop's ``ff`` input, so it
goes in service online: ``smcrt apply PROPOSAL`` (gain, lead, lag and dead time change
bumplessly, :mod:`runtime.function_change`). Exit codes as
the process test's (0 proposal written, 1 no model, 2 usage, 3 aborted, 130 interrupted).
"""

from __future__ import annotations

import datetime
import sys
from pathlib import Path

from runtime.cli import bumptest as bt

#: the longest wait for the step and the longest record, in settling windows (defaults)
WAIT_WINDOWS = 30.0

_NOT_HERE = (("step", "--step"), ("step_eu", "--step-eu"), ("step_back", "--step-back"),
             ("kind", "--kind"), ("refine", "--refine"), ("method", "--method"),
             ("write", "--write"), ("apply", "--apply"), ("settle_timeout", "--settle-timeout"))


def _describe(o) -> str:
    band = o.band
    return (f"disturbance step: threshold "
            f"{'from the noise' if o.min_step is None else f'{o.min_step:g}'}, settling window "
            f"{o.window:g} s, wait {o.settle_timeout:g} s, record {o.record_timeout:g} s"
            + (f", band [{band[0]:g}, {band[1]:g}]" if band else ""))


def cmd_disturbance(args, cfg, spec) -> int:
    from runtime.commission.disturbance_test import (DisturbanceRecord, DisturbanceTest,
                                                     DisturbanceTestOptions)

    given = [flag for key, flag in _NOT_HERE if getattr(args, key, None)]
    if given:
        return bt._usage(f"--disturbance does not step the output: {', '.join(given)} do not "
                         f"apply (--timeout is the wait for the step; the proposal goes in "
                         f"service by 'smcrt apply')")
    if spec.schema.ff is None:
        return bt._usage(f"loop {args.loop} has no ff section: a disturbance bump test needs "
                         f"the measured disturbance as its ff.input (e.g. ff: {{input: d1, "
                         f"gain: 0.0}})")
    if spec.model.kind != "foptd":
        return bt._usage(f"loop {args.loop}'s model is {spec.model.kind.upper()}: the "
                         f"feedforward design needs an FOPTD process model")
    window = bt.rec_window(args, spec)
    try:
        options = DisturbanceTestOptions(
            loop=args.loop, window=window,
            settle_timeout=args.timeout or WAIT_WINDOWS * window,
            record_timeout=args.record_timeout or bt.RECORD_TIMEOUT_WINDOWS * window,
            min_step=args.min_step, tolerance=args.settle_tolerance, band=bt.pv_band(args, spec))
    except ValueError as exc:
        return bt._usage(str(exc))
    if args.live:
        if bt.live_clash(args):
            return bt._usage(bt.live_clash(args))
        rec = bt._run_live(args, cfg, options, "disturbance", _describe, DisturbanceRecord)
        clock = "live, real time"
    else:
        rec = bt._run_here(args, cfg, options, DisturbanceTest, _describe)
        clock = "lockstep simulation" if args.lockstep else "real time"
    if isinstance(rec, int):
        return rec
    doc: dict = {"config": args.config, "loop": args.loop, "clock": clock, "test": "disturbance",
                 "record": rec.to_dict()}
    if args.record:
        _write_record(rec, args.record)
        doc["record_file"] = args.record
    if not rec.ok:
        return bt._not_ok(args, doc, rec)
    return _analyse(args, cfg, spec, rec, window, clock, doc)


def _write_record(rec, path: str) -> None:
    """CSV ``t,d,y,op`` (what ``smcrt tune ff --disturbance-record`` reads)."""
    with open(path, "w", encoding="utf-8") as f:
        f.write("t,d,y,op\n")
        for t, d, y, u in zip(rec.t, rec.d, rec.y, rec.u):
            f.write(f"{t!r},{d!r},{y!r},{u!r}\n")


def _analyse(args, cfg, spec, rec, window: float, clock: str, doc: dict) -> int:
    from dataclasses import asdict

    from runtime.commission.disturbance_test import identify_disturbance_record
    from runtime.feedforward import ideal_feedforward

    try:
        ident = identify_disturbance_record(rec, window)
        m = ident.model
        ff, notes = ideal_feedforward(spec.model, m, rec.input)
    except ValueError as exc:
        msg = f"identification failed: {exc} (the loop was restored)"
        print(f"smcrt bumptest: {msg}", file=sys.stderr)
        return bt._finish(args, doc, bt.EXIT_FAILED, msg)
    # seconds to the microsecond: a dead time of 1e-13 s (equal dead times) reads as 0
    ffd = {k: round(v, 6) if k in ("lead", "lag", "dead_time") else v
           for k, v in asdict(ff).items()}
    doc["identification"] = ident.to_dict()
    doc["ff"] = ffd
    doc["notes"] = notes
    p = spec.model
    r = rec.restored
    lines = [
        f"disturbance bump test {args.loop}: {rec.input} {rec.d0:.6g} -> "
        f"{rec.d0 + rec.d_step:.6g} at t = {rec.t_step:g} s (threshold {rec.min_step:.6g}), "
        f"recorded {rec.t_end - rec.t_step:.4g} s with OP held at {rec.u0:.6g}; restored OP "
        f"{r['op']:.6g}, mode {r['mode']}",
        f"disturbance path ({ident.method}): Kd = {m.gain:.6g} PV/{rec.input}, tau = "
        f"{m.tau:.6g} s, theta = {m.dead_time:.6g} s; fit NRMSE {100 * ident.nrmse:.3g} %, "
        f"R^2 {ident.r_squared:.6f}",
        f"process model (configured): K = {p.gain:g}, tau = {p.tau:g} s, theta = "
        f"{p.dead_time:g} s; Gff = -Gd/Gp",
        "ff: " + _flow(ffd),
    ] + [f"note: {n}" for n in notes] + [f"warning: {w}" for w in ident.warnings]
    cfg_path = Path(args.config)
    dest = Path(args.out) if args.out else cfg_path.with_name(
        f"{cfg_path.stem}.{args.loop}.ff.proposal.yaml")
    when = datetime.datetime.now().isoformat(timespec="seconds")
    comments = [f"smcrt bumptest --disturbance {when} ({clock}): {lines[0]}", lines[1],
                lines[2], f"was: ff: {_flow(spec.schema.ff.model_dump())}"] + lines[4:]
    try:
        write_fragment(cfg, cfg_path, args.loop, {"ff": ffd}, dest, comments)
    except ValueError as exc:
        msg = f"no proposal: {exc}"
        print(f"smcrt bumptest: {msg}", file=sys.stderr)
        return bt._finish(args, doc, bt.EXIT_FAILED, "\n".join(lines + [msg]))
    doc["proposal"] = {"path": str(dest), "valid": True, "restart_only": False}
    lines += [f"proposal written to {dest} (validates merged into {cfg_path.name})",
              f"put it in service online, without a bump: smcrt apply {dest} (the ff input "
              f"stays {ffd.get('input')}; its gain, lead, lag and dead time change online)"]
    return bt._finish(args, doc, bt.EXIT_OK, "\n".join(lines))


def _flow(d: dict) -> str:
    from runtime.commission.proposal import flow
    return flow({k: v for k, v in d.items() if v is not None})


def write_fragment(cfg, cfg_path: Path, loop: str, keys: dict, dest: Path,
                   comments: list[str]) -> None:
    """Write ``{loops: {loop: keys}}`` with ``comments`` to ``dest``, after checking that the
    config with those keys merged (:func:`runtime.commission.proposal.edit_loop`) validates
    (``ValueError`` with the issues otherwise; nothing written)."""
    from runtime.commission.proposal import ProposalError, edit_loop, flow
    from runtime.config.loader import ConfigError
    from runtime.config.validate import load_config

    text = cfg_path.read_text(encoding="utf-8")
    tmp = cfg_path.with_name(f".{cfg_path.name}.ff-proposal.tmp")
    try:
        merged = edit_loop(text, str(cfg_path), loop, keys)
        tmp.write_text(merged, encoding="utf-8")
        load_config(tmp)
    except ProposalError as exc:
        raise ValueError(str(exc)) from None
    except ConfigError as exc:
        raise ValueError("the config with it merged does not validate: "
                         + "; ".join(str(i).replace(str(tmp), str(cfg_path))
                                     for i in exc.issues)) from None
    finally:
        if tmp.exists():
            tmp.unlink()
    body = "".join(f"# {c}\n" for c in comments)
    body += "loops:\n  " + loop + ":\n" + "".join(f"    {k}: {flow(v)}\n"
                                                  for k, v in keys.items())
    dest.write_text(body, encoding="utf-8")
