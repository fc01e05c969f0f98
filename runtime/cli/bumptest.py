"""``smcrt bumptest``: open-loop step test of one loop, model, tuning and a config proposal.

    smcrt bumptest CONFIG --loop NAME [--step PCT | --step-eu X] [--settle-window S]
                   [--settle-tolerance PV] [--settle-timeout S] [--record-timeout S]
                   [--step-back] [--band LO:HI] [--kind fopdt|ifopdt] [--refine]
                   [--method M] [--out PROPOSAL.yaml] [--write] [--record FILE.csv]
                   [--trend TREND.csv] [--lockstep [--scenario FILE]] [--json]
                   [--live [--socket PATH]] [--no-ranking]
    smcrt bumptest CONFIG --loop NAME --disturbance [--min-step X] [--timeout S] ...

``--disturbance``: the test of a step in the loop's measured disturbance (``ff.input``) that
the operator or the plant makes, for the ``ff`` section (:mod:`runtime.cli.bumptest_disturbance`).

Runs CONFIG with its drivers (real time; ``--lockstep`` on the virtual clock when every
driver is ``sim``), puts the loop in MANUAL, waits for PV to settle, steps the output, records
until the response has settled, optionally steps back, restores the output and the mode,
identifies an FOPTD or IFOPTD model (:mod:`runtime.identify`), computes the tuning of the
loop's law and of the other laws for that model, and writes a proposal: the config with the
new model and tuning of that loop (default ``CONFIG_STEM.LOOP.proposal.yaml`` beside the
config), validated, with its unified diff against the config on stdout. The config itself is
replaced only with ``--write``, after a backup (``CONFIG.bak``, ``.bak.1``, ...). The proposal
(its comments) and ``--json`` (``ranking``) carry the robustness ranking of every law that
applies, tuned on the identified model, over a small grid of gain and dead-time errors
(:mod:`runtime.commission.law_ranking`; ``--no-ranking`` skips it).

``--live``: the runtime already runs CONFIG (``smcrt run``, with its control socket): the test
runs *inside* it (:mod:`runtime.commission.live`), on that loop only, while the other loops
and the interfaces go on; this command asks for it over the socket (``--socket``, else the
config's ``interfaces.control_socket``, else the default path), follows its progress and does
the identification and the proposal as above. The runtime restores the loop itself at the end
or on an abort, even if this command is killed; Ctrl-C asks it to abort and restore.

Exit codes: 0 proposal written; 1 the test ran and the loop was restored, but no model or no
valid proposal came out of it; 2 invalid config, scenario or usage (nothing started); 3 test
aborted for safety (bad PV, PV outside the band, a refused command, a step outside the output
limits; the output and mode restored where possible, see the message); 130 operator interrupt
(SIGINT/SIGTERM: output and mode restored). Progress on stderr, results on stdout.
See docs/commissioning.md.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import signal
import sys
import threading
from pathlib import Path

from runtime.config.loader import ConfigError
from runtime.cli.argtypes import nonzero, positive

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_ABORTED, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
DEFAULT_STEP_PCT = 5.0
SETTLE_TIMEOUT_WINDOWS = 10.0
RECORD_TIMEOUT_WINDOWS = 30.0


def _usage(msg: str) -> int:
    print(f"smcrt bumptest: error: {msg}", file=sys.stderr)
    return EXIT_USAGE


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


class _Display:
    """Events as lines on stderr (rich); a transient progress bar on a terminal."""

    def __init__(self, quiet: bool = False):
        from rich.console import Console
        # no markup: messages carry brackets ("outside [op_low, op_high] = [0, 100]")
        self.console = Console(stderr=True, highlight=False, markup=False)
        self.quiet = quiet
        self.bar = None
        self.task = None
        self.phase = None

    def event(self, kind: str, message: str, data: dict) -> None:
        if not self.quiet:
            from rich.text import Text
            self.console.print(Text.assemble((f"t={data['t']:9.2f} s", "bold"),
                                             f" {kind:8s} {message}"), soft_wrap=True)

    def progress(self, phase, t, elapsed, limit, pv, op) -> None:
        if self.quiet or not self.console.is_terminal or limit is None:
            return
        from rich.progress import BarColumn, Progress, TextColumn
        if self.bar is None:
            self.bar = Progress(TextColumn("{task.description}"), BarColumn(),
                                TextColumn("{task.completed:.0f}/{task.total:.0f} s"),
                                console=self.console, transient=True)
            self.bar.start()
        if phase != self.phase:
            if self.task is not None:
                self.bar.remove_task(self.task)
            self.task = self.bar.add_task(phase, total=limit)
            self.phase = phase
        self.bar.update(self.task, completed=min(elapsed, limit),
                        description=f"{phase}: PV {pv:.5g} OP {op:.5g}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()
            self.bar = None


def _band(text: str) -> tuple[float, float]:
    lo, sep, hi = text.partition(":")
    try:
        a = float(lo) if lo.strip() else -math.inf
        b = float(hi) if hi.strip() else math.inf
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LOW:HIGH (PV units), got {text!r}") from None
    if not sep or not a < b:
        raise argparse.ArgumentTypeError(f"expected LOW:HIGH with LOW < HIGH, got {text!r}")
    return a, b






def _warm_start(rt, cfg, notes: list[str]) -> None:
    """Real time: start every loop from the retained state (read only: a bump test never
    saves it), as ``smcrt run`` would, so taking over a running plant is bumpless."""
    r = cfg.schema.retain
    if r is None or r.cold_start:
        return
    from runtime.housekeeping import warm_start
    from runtime.retain import RetainStore
    store = RetainStore(cfg.resolve(("retain", "path"), r.path), backup=r.backup, fsync=False)
    notes += warm_start(rt.blocks, store)
    notes.append("retained state read only: a bump test does not save it")


def _schedule(rt, scenario) -> str | None:
    """Schedule a bump-test scenario's device events (loads, faults) on the simulated plant;
    an error message when it holds loop events (the test drives the loop itself)."""
    from runtime.config.scenario import LOOP_ACTIONS, schedule_device_events
    for ev in scenario.events:
        if ev.action in LOOP_ACTIONS:
            return (f"{scenario.file}: a bump-test scenario takes load and fault events only "
                    f"(got a {ev.action} event at {ev.at:g} s: the test drives the loop itself)")
    schedule_device_events(rt, scenario)
    return None


def _equations(result) -> str:
    """The paper's equation numbers behind a tuning (``eq 17; eq 18``), else ``""``."""
    import re
    eqs = [m for p in result.params
           for m in re.findall(r"\beqs? \d+(?:-\d+)?", result.sources.get(p, ""))[:1]]
    return "; ".join(dict.fromkeys(eqs))


def _fmt_params(params: dict) -> str:
    return ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                     for k, v in params.items())


def _fit_lines(rec, ident, check) -> list[str]:
    """Fit quality, the step-back check and the warnings, one line each."""
    lines = [f"fit: NRMSE {100 * ident.nrmse:.3g} % of the change, R^2 {ident.r_squared:.6f}"]
    if check is not None:
        c = check.model
        lines.append(f"step back: K = {c.gain:.6g}, tau = {c.tau:.6g} s, theta = "
                     f"{c.dead_time:.6g} s (NRMSE {100 * check.nrmse:.3g} %)")
    return lines + [f"warning: {w}" for w in ident.warnings + rec.warnings]


def _comments(args, cfg, spec, rec, ident, check, tunings, errors, clock: str):
    m, old = ident.model, spec.model
    unit = "PV/OP/s" if m.integrating else "PV/OP"
    when = datetime.datetime.now().isoformat(timespec="seconds")
    model_c = [
        f"smcrt bumptest {when} ({clock}): OP step {rec.du:+.6g} from {rec.u0:.6g} at "
        f"t = {rec.t_step:g} s, record {rec.t_end - rec.t_step:.4g} s"
        + (" with a step back" if rec.t_back is not None else ""),
        f"{m.kind.upper()} by {ident.method} (runtime.identify): K = {m.gain:.6g} {unit}, "
        f"tau = {m.tau:.6g} s, theta = {m.dead_time:.6g} s",
    ] + _fit_lines(rec, ident, check)
    model_c.append(f"was: {{kind: {old.kind}, gain: {old.gain:g}, tau: {old.tau:g}, "
                   f"dead_time: {old.dead_time:g}}}")
    law = spec.schema.law
    tun_c = []
    if law in tunings:
        r = tunings[law]
        opts = f" with tuner_options {spec.schema.tuner_options}" if spec.schema.tuner_options \
            else ""
        tun_c.append(f"{law} tuning from this model (runtime.tuning){opts}:")
        for k, v in r.params.items():
            val = f"{v:.6g}" if isinstance(v, float) else str(v)
            tun_c.append(f"  {k} = {val}: {r.sources.get(k, '')}")
    alts = [k for k in tunings if k != law]
    if alts:
        from runtime.commission.proposal import flow
        tun_c.append("alternatives for this model (law: tuning):")
        tun_c += [f"  {k}: {flow(tunings[k].params)}" for k in alts]
        tun_c.append(f"  sources: smcrt tune LAW --kind {m.kind} --gain {m.gain:.6g} --tau "
                     f"{m.tau:.6g} --dead-time {m.dead_time:.6g} --ts {spec.period:g}")
    for k, e in errors.items():
        tun_c.append(f"  {k}: no tuning ({e})")
    return model_c, tun_c


def cmd_bumptest(args: argparse.Namespace) -> int:
    from runtime.commission.bumptest import BumpTest, BumpTestOptions
    from runtime.config.validate import load_config
    from runtime.identify import KIND_ALIASES
    from runtime.laws import law_class

    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        from runtime.cli.config_cmds import _errors
        return _errors(exc, args.config)
    if args.loop not in cfg.loops:
        return _usage(f"no loop named {args.loop!r} in {args.config}; loops: "
                      f"{', '.join(cfg.loops) or 'none'}")
    spec = cfg.loops[args.loop]
    if args.disturbance:
        from runtime.cli.bumptest_disturbance import cmd_disturbance
        return cmd_disturbance(args, cfg, spec)
    if args.min_step is not None or args.timeout is not None:
        return _usage("--min-step and --timeout apply to --disturbance only")
    s = spec.schema
    kind = KIND_ALIASES[args.kind] if args.kind else spec.model.kind
    if args.refine and kind != "foptd":
        return _usage("--refine applies to fopdt only")
    if args.method and kind != "ifoptd":
        return _usage("--method applies to ifopdt only")
    lo = -math.inf if s.op_low is None else s.op_low
    hi = math.inf if s.op_high is None else s.op_high
    if args.step_eu is not None:
        du = args.step_eu
    else:
        pct = DEFAULT_STEP_PCT if args.step is None else args.step
        if not (math.isfinite(lo) and math.isfinite(hi)):
            return _usage(f"loop {args.loop} has no finite op_low/op_high: a step in % of the "
                          f"output range needs them; give --step-eu X (OP units)")
        du = pct / 100.0 * (hi - lo)
    window = rec_window(args, spec)
    band = pv_band(args, spec)
    try:
        options = BumpTestOptions(
            loop=args.loop, step=du, window=window,
            settle_timeout=args.settle_timeout or SETTLE_TIMEOUT_WINDOWS * window,
            record_timeout=args.record_timeout or RECORD_TIMEOUT_WINDOWS * window,
            tolerance=args.settle_tolerance, step_back=args.step_back, band=band,
            integrating=kind == "ifoptd", expected_gain=spec.model.gain)
    except ValueError as exc:
        return _usage(str(exc))
    if args.apply and not args.live:
        return _usage("--apply needs --live (it changes the running loop)")
    if args.live:
        if live_clash(args):
            return _usage(live_clash(args))
        rec = _run_live(args, cfg, options)
        if isinstance(rec, int):
            return rec
        return _conclude(args, cfg, spec, rec, kind, "live, real time", law_class)
    rec = _run_here(args, cfg, options, BumpTest, _describe)
    if isinstance(rec, int):
        return rec
    clock_name = "lockstep simulation" if args.lockstep else "real time"
    return _conclude(args, cfg, spec, rec, kind, clock_name, law_class)


def pv_band(args, spec) -> tuple[float, float] | None:
    """``--band``, else the loop's ``pv_low``/``pv_high`` alarms as the PV band."""
    a = spec.schema.alarms
    if args.band is None and (a.pv_low is not None or a.pv_high is not None):
        return (-math.inf if a.pv_low is None else a.pv_low,
                math.inf if a.pv_high is None else a.pv_high)
    return args.band


def live_clash(args) -> str:
    """Why the options do not go with ``--live`` (``""``: they do)."""
    clash = [f for f, on in (("--lockstep", args.lockstep), ("--scenario", args.scenario),
                             ("--trend", args.trend)) if on]
    return (f"--live drives the running runtime: {', '.join(clash)} do not apply (its trend is "
            f"the runtime's own)") if clash else ""


def _run_here(args, cfg, options, test_cls, describe):
    """Run the test (``test_cls(rt, options)``) in this process: lockstep or real time, with
    ``--scenario`` and ``--trend``; the record, or an exit code."""
    from runtime.clock import RealTimeClock, VirtualClock
    from runtime.config.build import build

    if args.socket:
        return _usage("--socket needs --live")
    if args.lockstep:
        others = {n: d.kind for n, d in cfg.drivers.items() if d.kind != "sim"}
        if others:
            return _usage("--lockstep needs every driver to be kind 'sim'; "
                          + ", ".join(f"{n} ({k})" for n, k in others.items())
                          + " talk(s) to a real peer: run without --lockstep")
    elif args.scenario:
        return _usage("--scenario needs --lockstep (it schedules simulated loads and faults)")
    clock_name = "lockstep simulation" if args.lockstep else "real time"
    rt = build(cfg, clock=VirtualClock() if args.lockstep else RealTimeClock(),
               trend_path=args.trend, trend_append=False, use_retain=False,
               use_config_trend=False, use_journal=False)
    notes = list(rt.notes)
    if args.scenario:
        from runtime.config.scenario import load_scenario
        try:
            scen = load_scenario(args.scenario, cfg)
        except ConfigError as exc:
            from runtime.cli.config_cmds import _errors
            return _errors(exc, args.scenario)
        err = _schedule(rt, scen)
        if err:
            return _usage(err)
    if not args.lockstep:
        _warm_start(rt, cfg, notes)
    display = _Display(quiet=False)
    for n in notes:
        display.console.print(f"bumptest: {n}")
    try:
        bt = test_cls(rt, options, on_event=display.event, on_progress=display.progress)
    except ValueError as exc:
        rt.shutdown()
        return _usage(str(exc))
    display.console.print(f"bumptest {args.loop} on {args.config} ({clock_name}): "
                          + describe(options))
    previous = _on_interrupt(
        lambda name: bt.abort(f"interrupted by the operator ({name})", interrupted=True))
    try:
        try:
            rt.open()
        except Exception as exc:
            display.close()
            print(f"smcrt bumptest: error: cannot open the drivers: {exc}", file=sys.stderr)
            rt.shutdown()
            return EXIT_FAILED
        try:
            rec = bt.run()
        finally:
            display.close()
            rt.shutdown()
    finally:
        _restore_signals(previous)
    return rec


def _describe(options) -> str:
    """The test's step, window, timeouts and band, for the first progress line."""
    band = options.band
    return (f"step {options.step:+.6g} OP, settling window {options.window:g} s, timeouts "
            f"{options.settle_timeout:g} s / {options.record_timeout:g} s"
            + (f", band [{band[0]:g}, {band[1]:g}]" if band else ""))


def _on_interrupt(handler) -> dict:
    """Call ``handler(signal name)`` on the first SIGINT/SIGTERM (a second one acts as before:
    it kills); the previous handlers, for :func:`_restore_signals`. Only in the main thread
    (elsewhere no handler can be set: nothing is installed)."""
    previous: dict = {}
    if threading.current_thread() is threading.main_thread():
        def stop(signum, frame):
            handler(signal.Signals(signum).name)
            signal.signal(signum, previous.get(signum, signal.SIG_DFL))
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, stop)
    return previous


def _restore_signals(previous: dict) -> None:
    for sig, h in previous.items():
        signal.signal(sig, h)


def _socket_path(args, cfg) -> Path:
    """``--socket``, else the config's ``interfaces.control_socket.path``, else the default."""
    from runtime.control_client import default_socket_path
    if args.socket:
        return Path(args.socket)
    cs = (cfg.schema.interfaces or {}).get("control_socket")
    if cs is not None and cs.path:
        return Path(cfg.resolve(("interfaces", "control_socket", "path"), cs.path))
    return default_socket_path()


LIVE_POLL = 0.25
"""s between two status requests of a live test."""
LIVE_LOST = 30.0
"""s without a reply from the runtime after which a live test's client gives up (the runtime
goes on and restores the loop by itself)."""


def _run_live(args, cfg, options, test: str = "process", describe=None, record_cls=None):
    """Run the test (``test``: a name of :data:`runtime.commission.live.TESTS`) in the
    runtime behind the control socket; the record (``record_cls``, default
    :class:`~runtime.commission.bumptest.BumpTestRecord`), or an exit code."""
    import time

    from runtime.commission.bumptest import BumpTestRecord
    from runtime.control_client import request

    path = _socket_path(args, cfg)
    display = _Display(quiet=False)
    display.console.print(f"bumptest {args.loop} in the runtime at {path} (live): "
                          + (describe or _describe)(options))

    def call(obj: dict) -> dict:
        return request(path, obj, timeout=10.0)

    try:
        r = call({"op": "bumptest", "action": "start", "test": test,
                  "options": options.to_dict()})
    except (OSError, ValueError) as exc:
        print(f"smcrt bumptest: error: cannot reach the runtime's control socket {path}: {exc} "
              f"(is 'smcrt run' running this config with interfaces.control_socket?)",
              file=sys.stderr)
        return EXIT_FAILED
    if not r.get("ok"):
        return _usage(f"the runtime refused the test: {r.get('error')}")
    tid = r["id"]
    interrupted: list[str] = []
    previous = _on_interrupt(interrupted.append)
    since, aborted, last_reply = 0, False, time.monotonic()
    try:
        while True:
            if interrupted and not aborted:
                try:
                    call({"op": "bumptest", "action": "abort", "id": tid,
                          "reason": f"interrupted by the operator ({interrupted[0]})"})
                    aborted = True
                except (OSError, ValueError):
                    pass
            try:
                st = call({"op": "bumptest", "action": "status", "id": tid, "since": since})
            except (OSError, ValueError) as exc:
                if time.monotonic() - last_reply > LIVE_LOST:
                    print(f"smcrt bumptest: error: no reply from {path} for {LIVE_LOST:g} s "
                          f"({exc}); the runtime restores the loop itself at the end of the "
                          f"test or on its own abort (see its log)", file=sys.stderr)
                    return EXIT_FAILED
                time.sleep(LIVE_POLL)
                continue
            last_reply = time.monotonic()
            if not st.get("ok"):
                print(f"smcrt bumptest: error: {st.get('error')}", file=sys.stderr)
                return EXIT_FAILED
            for ev in st["events"]:
                display.event(ev["kind"], ev["message"], ev)
            since = st["events_total"]
            if st["done"]:
                break
            time.sleep(LIVE_POLL)
        res = call({"op": "bumptest", "action": "result", "id": tid})
    except (OSError, ValueError) as exc:
        print(f"smcrt bumptest: error: {path}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        display.close()
        _restore_signals(previous)
    if not res.get("ok"):
        print(f"smcrt bumptest: error: {res.get('error')}", file=sys.stderr)
        return EXIT_FAILED
    return (record_cls or BumpTestRecord).from_dict(res["record"])


def _conclude(args, cfg, spec, rec, kind, clock_name, law_class) -> int:
    """Report a finished test: the abort, or identification, tuning and proposal."""
    doc: dict = {"config": args.config, "loop": args.loop, "clock": clock_name,
                 "record": rec.to_dict()}
    if args.record:
        _write_record(rec, args.record)
        doc["record_file"] = args.record
    if not rec.ok:
        return _not_ok(args, doc, rec)
    return _analyse(args, cfg, spec, rec, kind, clock_name, doc, law_class)


def _not_ok(args, doc: dict, rec) -> int:
    """Report a test that did not end ``ok``: its status, reason and what was restored."""
    code = EXIT_INTERRUPTED if rec.status == "interrupted" else EXIT_ABORTED
    r = rec.restored
    restored = (f"output restored to {r['op']:.6g}, mode {r.get('mode') or 'manual'}"
                if r.get("output_ok") else "output NOT confirmed restored")
    msg = f"bump test {rec.status}: {rec.reason}; {restored}"
    if r.get("messages"):
        msg += " (" + "; ".join(r["messages"]) + ")"
    print(f"smcrt bumptest: {msg}", file=sys.stderr)
    return _finish(args, doc, code, msg)


def _write_record(rec, path: str) -> None:
    with open(path, "w", encoding="utf-8") as f:
        f.write("t,u,y\n")
        for t, u, y in zip(rec.t, rec.u, rec.y):
            f.write(f"{t!r},{u!r},{y!r}\n")


def _finish(args, doc: dict, code: int, summary: str) -> int:
    doc["exit_code"] = code
    if args.json:
        print(json.dumps(_clean(doc), indent=2, allow_nan=False, default=str))
    elif summary:
        print(summary)
    return code


def _analyse(args, cfg, spec, rec, kind, clock_name, doc, law_class) -> int:
    from runtime.commission.bumptest import identify_record, tune_all
    from runtime.commission.proposal import ProposalError, make_proposal, write_over

    try:
        ident, check = identify_record(rec, kind, window=rec_window(args, spec),
                                       refine=args.refine, method=args.method or "least_squares")
    except ValueError as exc:
        msg = f"identification failed: {exc} (the loop was restored)"
        print(f"smcrt bumptest: {msg}", file=sys.stderr)
        return _finish(args, doc, EXIT_FAILED, msg)
    doc["identification"] = ident.to_dict()
    doc["step_back_check"] = check.to_dict() if check is not None else None
    law = spec.schema.law
    # the tuning is computed from the model as the proposal writes it (6 significant digits),
    # so the values in its comments are exactly those the proposal gives
    from runtime.commission.proposal import number
    from runtime.models import ProcessModel
    m = ident.model
    model = ProcessModel(m.kind, float(number(m.gain)), float(number(m.tau)),
                         float(number(m.dead_time)))
    tunings, errors = tune_all(model, law, spec.schema.tuner_options, ts=spec.period)
    doc["tuning"] = {k: r.to_dict() for k, r in tunings.items()}
    doc["tuning_errors"] = errors
    lines = _report(args, spec, rec, ident, check, tunings, errors)
    if kind not in law_class(law).model_kinds:
        msg = (f"law {law} needs a {'/'.join(law_class(law).model_kinds).upper()} model; the "
               f"test identified {kind.upper()}: choose one of the alternatives above and edit "
               f"the loop by hand; no proposal written")
        lines.append(msg)
        print(f"smcrt bumptest: {msg}", file=sys.stderr)
        return _finish(args, doc, EXIT_FAILED, "\n".join(lines))
    if law not in tunings:
        msg = f"no tuning for law {law}: {errors.get(law)}; no proposal written"
        print(f"smcrt bumptest: {msg}", file=sys.stderr)
        return _finish(args, doc, EXIT_FAILED, "\n".join(lines + [msg]))
    cfg_path = Path(args.config)
    dest = Path(args.out) if args.out else cfg_path.with_name(
        f"{cfg_path.stem}.{args.loop}.proposal.yaml")
    model_c, tun_c = _comments(args, cfg, spec, rec, ident, check, tunings, errors, clock_name)
    try:
        prop = make_proposal(cfg, args.loop, model, tunings[law].params, dest=dest,
                             model_comments=model_c, tuning_comments=tun_c)
    except ProposalError as exc:
        msg = f"no proposal: {exc}"
        print(f"smcrt bumptest: {msg}", file=sys.stderr)
        return _finish(args, doc, EXIT_FAILED, "\n".join(lines + [msg]))
    except ConfigError as exc:
        for issue in exc.issues:
            print(issue, file=sys.stderr)
        msg = f"the proposal {dest} does not validate (left for inspection)"
        if dest.parent.resolve() != cfg_path.parent.resolve():
            msg += ("; it lies in another directory than the config, so relative paths in it "
                    "(!include, sim.scenario, retain/trend paths) resolve elsewhere")
        print(f"smcrt bumptest: {msg}", file=sys.stderr)
        return _finish(args, doc, EXIT_FAILED, "\n".join(lines + [msg]))
    if not args.no_ranking:
        from runtime.commission.law_ranking import rank_loop
        from runtime.robustness.study import StudyError
        try:
            ranking, rank_c = rank_loop(prop.config, args.loop)
        except StudyError as exc:
            doc["ranking"] = None
            lines.append(f"no robustness ranking: {exc}")
        else:
            doc["ranking"] = ranking
            lines += rank_c
            prop = make_proposal(cfg, args.loop, model, tunings[law].params, dest=dest,
                                 model_comments=model_c, tuning_comments=tun_c + rank_c)
    diff = prop.diff(str(dest))
    doc["proposal"] = {"path": str(dest), "valid": True, "pinned": prop.pinned, "diff": diff}
    lines.append(f"proposal written to {dest} (validates)"
                 + (f"; pinned the old model of {', '.join(prop.pinned)} (they merged it "
                    f"from {args.loop})" if prop.pinned else ""))
    if args.write:
        try:
            bak = write_over(prop, cfg_path)
        except (OSError, ConfigError) as exc:
            msg = f"--write failed, {cfg_path} unchanged: {exc}"
            print(f"smcrt bumptest: {msg}", file=sys.stderr)
            return _finish(args, doc, EXIT_FAILED, "\n".join(lines + [msg]))
        doc["written"] = {"config": str(cfg_path), "backup": str(bak)}
        lines.append(f"{cfg_path} replaced by the proposal; backup {bak}")
    else:
        lines.append(f"{cfg_path} unchanged (review, then --write or copy the proposal)")
    if args.apply:
        ok, msg = _apply_live(args, cfg, model, tunings[law].params)
        doc["applied"] = {"ok": ok, "message": msg}
        lines.append(msg)
        if not ok:
            print(f"smcrt bumptest: {msg}", file=sys.stderr)
            return _finish(args, doc, EXIT_FAILED, "\n".join(lines + ["", diff.rstrip("\n")]))
    lines += ["", diff.rstrip("\n")]
    return _finish(args, doc, EXIT_OK, "\n".join(lines))


def _apply_live(args, cfg, model, params: dict) -> tuple[bool, str]:
    """``--apply``: put the new model and tuning in service in the running loop (one
    ``model`` command through the control socket: bumpless, in the command log)."""
    from runtime.control_client import request
    path = _socket_path(args, cfg)
    value = {"model": model.to_dict(), "tuning": dict(params)}
    try:
        r = request(path, {"op": "command", "loop": args.loop, "action": "model", "value": value})
    except (OSError, ValueError) as exc:
        return False, f"--apply: cannot reach {path}: {exc}; the running loop keeps its tuning"
    if not r.get("ok"):
        return False, (f"--apply refused by the runtime: {r.get('message') or r.get('error')}; "
                       f"the running loop keeps its tuning")
    return True, (f"applied to the running loop {args.loop}: {r.get('message')} (kept over a "
                  f"warm restart while the configuration's model and tuning stay as they are; "
                  f"--write puts them in the configuration)")


def rec_window(args, spec) -> float:
    """The settling window: ``--settle-window`` or ``tau + theta`` of the configured model,
    at least 20 executions of the loop."""
    from runtime.commission.bumptest import MIN_WINDOW_SAMPLES
    return max(args.settle_window or spec.model.tau + spec.model.dead_time,
               MIN_WINDOW_SAMPLES * spec.period)


def _report(args, spec, rec, ident, check, tunings, errors) -> list[str]:
    m, old = ident.model, spec.model
    unit = "PV/OP/s" if m.integrating else "PV/OP"
    r = rec.restored
    lines = [
        f"bump test {args.loop}: OP {rec.u0:.6g} -> {rec.u0 + rec.du:.6g} at t = "
        f"{rec.t_step:g} s, recorded {rec.t_end - rec.t_step:.4g} s"
        + (f" (step back at {rec.t_back:g} s)" if rec.t_back is not None else "")
        + f"; restored OP {r['op']:.6g}, mode {r['mode']}",
        f"model {m.kind.upper()} ({ident.method}): K = {m.gain:.6g} {unit}, tau = {m.tau:.6g} s,"
        f" theta = {m.dead_time:.6g} s  (configured: K = {old.gain:g}, tau = {old.tau:g} s, "
        f"theta = {old.dead_time:g} s)",
    ] + _fit_lines(rec, ident, check)
    law = spec.schema.law
    lines.append("tuning (runtime.tuning):")
    for k, t in tunings.items():
        mark = "*" if k == law else " "
        eqs = _equations(t)
        lines.append(f" {mark}{k:10s} {_fmt_params(t.params)}" + (f"  ({eqs})" if eqs else ""))
    for k, e in errors.items():
        lines.append(f"  {k:10s} no tuning: {e}")
    lines.append(f"  (* the loop's law, {law}; every value with its source: smcrt tune LAW "
                 f"--kind {m.kind} --gain {m.gain:.6g} --tau {m.tau:.6g} --dead-time "
                 f"{m.dead_time:.6g} --ts {spec.period:g})")
    return lines


def register(sub) -> None:
    p = sub.add_parser("bumptest", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", metavar="CONFIG", help="YAML configuration file")
    p.add_argument("--loop", required=True, metavar="NAME", help="the loop to test")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--step", type=nonzero, metavar="PCT",
                   help=f"output step in %% of [op_low, op_high] (signed; default "
                        f"{DEFAULT_STEP_PCT:g})")
    g.add_argument("--step-eu", type=nonzero, metavar="X", help="output step in OP units")
    p.add_argument("--settle-window", type=positive, metavar="S",
                   help="settling window, s (default: tau + theta of the configured model)")
    p.add_argument("--settle-tolerance", type=positive, metavar="PV",
                   help="allowed PV drift over the window, PV units (default: 0.5 %% of the "
                        "expected change)")
    p.add_argument("--settle-timeout", type=positive, metavar="S",
                   help=f"longest wait for PV to settle before the step (default "
                        f"{SETTLE_TIMEOUT_WINDOWS:g} windows)")
    p.add_argument("--record-timeout", type=positive, metavar="S",
                   help=f"longest record after a step (default {RECORD_TIMEOUT_WINDOWS:g} "
                        f"windows)")
    p.add_argument("--step-back", action="store_true",
                   help="step the output back and record that response too (a check)")
    p.add_argument("--band", type=_band, metavar="LO:HI",
                   help="abort when PV leaves [LO, HI] (PV units; default: the loop's "
                        "pv_low/pv_high alarms; LO or HI may be empty)")
    p.add_argument("--kind", choices=("fopdt", "foptd", "ifopdt", "ifoptd"),
                   help="model to identify (default: the kind of the configured model)")
    p.add_argument("--refine", action="store_true",
                   help="fopdt: refine Smith's two-point estimate by least squares")
    p.add_argument("--method", choices=("least_squares", "derivative", "graphical"),
                   help="ifopdt identification method (default least_squares)")
    p.add_argument("--out", metavar="PROPOSAL.yaml",
                   help="where to write the proposal (default CONFIG_STEM.LOOP.proposal.yaml "
                        "beside the config)")
    p.add_argument("--write", action="store_true",
                   help="also replace CONFIG by the proposal (after a backup CONFIG.bak)")
    p.add_argument("--record", metavar="FILE.csv",
                   help="write the recorded t,u,y (for smcrt identify)")
    p.add_argument("--trend", metavar="TREND.csv",
                   help="write the trend of every loop during the test (for smcrt plot)")
    p.add_argument("--lockstep", action="store_true",
                   help="run on the virtual clock (every driver must be kind 'sim')")
    p.add_argument("--scenario", metavar="FILE",
                   help="with --lockstep: loads and sensor faults to apply during the test")
    p.add_argument("--json", action="store_true", help="results as JSON on stdout")
    p.add_argument("--no-ranking", action="store_true",
                   help="skip the robustness ranking of the laws on the identified model "
                        "(runtime.commission.law_ranking; default: in the proposal and JSON)")
    p.add_argument("--live", action="store_true",
                   help="run the test inside the runtime that runs CONFIG (smcrt run), through "
                        "its control socket; the other loops go on")
    p.add_argument("--apply", action="store_true",
                   help="with --live: put the identified model and its tuning in service in the "
                        "running loop (bumpless, logged) once the proposal validates")
    p.add_argument("--disturbance", action="store_true",
                   help="the bump test of a disturbance step: hold the output, wait for a step "
                        "in the loop's ff.input (made by the operator or the plant), record "
                        "until PV settles, identify the disturbance path and propose the ff "
                        "section (CONFIG_STEM.LOOP.ff.proposal.yaml)")
    p.add_argument("--min-step", type=positive, metavar="X",
                   help="--disturbance: the change of ff.input taken as its step (its units; "
                        "default: 10 noise standard deviations, at least 0.1 %% of its size)")
    p.add_argument("--timeout", type=positive, metavar="S",
                   help="--disturbance: the longest wait for the step, s (default 30 windows)")
    p.add_argument("--socket", metavar="PATH",
                   help="with --live: the runtime's control socket (default: the config's "
                        "interfaces.control_socket, else the default path)")
    p.set_defaults(func=cmd_bumptest)
