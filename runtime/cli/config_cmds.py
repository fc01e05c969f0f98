"""``smcrt validate``, ``smcrt run`` and ``smcrt sim``: a configuration file, checked and run.

    smcrt validate CONFIG [--set KEY=VALUE ...] [--json]
    smcrt run CONFIG [--set KEY=VALUE ...] [--duration S] [--cold-start] [--status-every S]
              [--socket PATH] [--check-restart]
    smcrt sim CONFIG [--set KEY=VALUE ...] [--scenario FILE] [--duration S] [--out TREND.csv]
              [--json]

``--set drivers.plc.port=5021`` overrides one value of CONFIG before it is validated (a
YAML value; repeatable), e.g. the port of a simulator started on an ephemeral port.

Exit codes: 0 success; 1 a run that failed after a valid start (a driver that cannot be
opened, a refused required real-time option); 2 an invalid configuration, scenario or usage
(every error printed as ``FILE:LINE:COL: key.path: message``, nothing started); 130 for an
interrupt of ``sim``. ``run`` stops cleanly on SIGINT/SIGTERM (each output as its ``on_stop``
says: its safe value, or held at its last value; drivers closed, retained state saved) and
exits 0; at start every loop continues from the output of :mod:`runtime.restart` (read back
from the device, retained, or initial). ``run --check-restart`` prints what a restart would
do to each output and writes nothing (``docs/restart.md``). SIGHUP reloads the configuration
file online (``smcrt reload``, :mod:`runtime.online_change`).

Results go to stdout (a table, or JSON with ``--json``); logs and progress to stderr.
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import math
import signal
import sys
import threading
import time
from pathlib import Path

from runtime.cli.argtypes import positive
from runtime.config.loader import ConfigError

log = logging.getLogger("runtime.config")


def _errors(exc: ConfigError, what: str) -> int:
    for issue in exc.issues:
        print(issue, file=sys.stderr)
    n = len(exc.issues)
    print(f"{what}: {n} error{'s' if n != 1 else ''}; nothing was started", file=sys.stderr)
    return 2


def _load(path: str, args: argparse.Namespace | None = None):
    from runtime.config.validate import load_config
    return load_config(path, getattr(args, "set", None) or ())


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


# ------------------------------------------------------------------------------ validate
def cmd_validate(args: argparse.Namespace) -> int:
    try:
        cfg = _load(args.config, args)
    except ConfigError as exc:
        return _errors(exc, args.config)
    s = cfg.summary()
    if args.json:
        print(json.dumps({"ok": True, "config": args.config, **s}, indent=2))
        return 0
    kinds: dict[str, int] = {}
    for k in s["drivers"].values():
        kinds[k] = kinds.get(k, 0) + 1
    tasks = ", ".join(f"{n} {t['period']:g} s" for n, t in s["tasks"].items())
    laws = ", ".join(f"{n} ({lp['law']})" for n, lp in s["loops"].items())
    print(f"OK {args.config}")
    print(f"  drivers: {len(s['drivers'])} ("
          + ", ".join(f"{k}: {v}" for k, v in kinds.items()) + ")")
    print(f"  points:  {s['points']['inputs']} input(s), {s['points']['outputs']} output(s)")
    print(f"  loops:   {len(s['loops'])}" + (f" ({laws})" if laws else ""))
    print(f"  tasks:   {len(s['tasks'])} ({tasks}); base scan {s['scan_period']:g} s")
    if len(s["files"]) > 1:
        print(f"  files:   {', '.join(s['files'])}")
    ls = [n for n, d in cfg.drivers.items() if d.lockstep is not None]
    if ls:
        print(f"  lockstep: {', '.join(ls)} (a SIL simulator paces the scan: smcrt sim-plant)")
    for n, spec in cfg.loops.items():
        auto = [k for k, src in spec.tuning_sources.items() if src != "config"]
        if auto:
            vals = ", ".join(f"{k} = {spec.tuning[k]:.4g}" if isinstance(spec.tuning[k], float)
                             else f"{k} = {spec.tuning[k]}" for k in auto)
            print(f"  {n}: tuning from the model: {vals}")
    return 0


# ----------------------------------------------------------------------------------- run
def cmd_run(args: argparse.Namespace) -> int:
    from runtime.config.build import build

    logging.getLogger("runtime").setLevel(logging.INFO)
    try:
        cfg = _load(args.config, args)
    except ConfigError as exc:
        return _errors(exc, args.config)
    if getattr(args, "check_restart", False):
        from runtime.cli.check_restart import check_restart
        return check_restart(args, cfg)
    try:
        # real time, or a virtual clock paced by the simulator when drivers are in lockstep
        rt = build(cfg, cold_start=args.cold_start)
    except Exception as exc:       # a retained-state directory gone, a driver refusing
        log.error("cannot build the runtime: %s", exc)
        return 1
    for note in rt.notes:
        log.info("%s", note)
    if rt.lockstep:
        log.info("lockstep driver(s) %s: virtual clock, paced by the simulator",
                 ", ".join(rt.lockstep))
    ex = rt.executive

    def stop(signum, frame):
        log.info("%s received: stopping after the current scan", signal.Signals(signum).name)
        ex.stop()

    from runtime.online_change import Reloader
    rt.online = Reloader(rt, overrides=getattr(args, "set", None) or ())

    def reload(signum, frame):
        # the scan runs in this (main) thread: the reload loads and waits in a thread of its own
        threading.Thread(target=rt.online.reload, kwargs={"source": "signal:SIGHUP"},
                         name="reload-sighup", daemon=True).start()

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, stop)
        previous[signal.SIGHUP] = signal.signal(signal.SIGHUP, reload)
    try:
        return _run(args, cfg, rt, ex)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _run(args, cfg, rt, ex) -> int:
    from runtime.config.build import build_interfaces

    try:
        rt.open()
    except Exception as exc:
        # a failed start is a planned stop: the drivers already open are closed by open();
        # nothing was written in this run, held outputs stay as the devices have them
        log.error("cannot open the drivers: %s", exc)
        rt.shutdown()
        return 1
    rt.start_outputs()
    # The interfaces' threads (and the interface process's supervisor, which starts OPC UA and
    # the Modbus view in a process of their own) start before the real-time options, so they
    # keep the normal scheduling policy and every CPU: only the scan (and its watchdog) run
    # SCHED_FIFO on the configured CPUs (a thread inherits its creator's policy and affinity).
    try:
        ifaces = build_interfaces(rt, socket_path=getattr(args, "socket", None))
        ifaces.start()
        rt.interfaces = ifaces
    except Exception as exc:       # a port in use, a missing password file, no asyncua
        log.error("cannot start the operator interfaces: %s", exc)
        rt.shutdown()
        return 1
    try:
        return _run_realtime(args, cfg, rt, ex, ifaces)
    finally:
        ifaces.stop()


def _run_realtime(args, cfg, rt, ex, ifaces) -> int:
    from runtime.clock import RealtimeError, RealtimeOptions, apply_realtime_options

    rto = cfg.schema.scan.realtime
    try:
        apply_realtime_options(RealtimeOptions(
            priority=rto.priority, cpus=tuple(rto.cpus) if rto.cpus is not None else None,
            lock_memory=rto.lock_memory, freeze_gc=rto.freeze_gc,
            cpu_dma_latency=rto.cpu_dma_latency, required=rto.required))
    except RealtimeError as exc:
        log.error("required real-time option refused: %s", exc)
        rt.shutdown()
        return 1
    return _run_scan(args, cfg, rt, ex, ifaces)


def _run_scan(args, cfg, rt, ex, ifaces) -> int:
    every = max(args.status_every, cfg.period) if args.status_every else 0.0
    if every:
        next_t = [every]

        def status(exe, t):
            if t + 1e-9 >= next_t[0]:
                next_t[0] += every
                st = exe.scan_stats
                loops = "; ".join(f"{n} {b.mode.value} sp={b.sp:.4g} pv={b.pv:.4g} "
                                  f"op={b.op:.4g}" for n, b in rt.blocks.items())
                log.info("t=%.1f s scans=%d overruns=%d %s", t, exe.scans, st.overruns, loops)
        ex.housekeeping.append(status)
    log.info("running %s: %s, base scan %g s%s", args.config,
             _plural(len(rt.blocks), "loop"), cfg.period,
             f" for {args.duration:g} s" if args.duration else " until SIGINT/SIGTERM")
    ifaces.ready()
    planned = False
    try:
        st = ex.run(duration=args.duration, open_drivers=False)
        planned = True
    finally:
        ifaces.stopping()
        failed = rt.shutdown(planned=planned)   # an exception out of the scan: all safe
    for drv, names in failed.items():
        log.error("driver %s: safe values not written to %s", drv, ", ".join(names))
    main = st["tasks"]
    held = sum(len(r.held) for r in rt.stop_reports.values())
    outputs = (f"{_plural(held, 'output')} held (on_stop: hold), the others at safe values"
               if held else "outputs at safe values")
    log.info("stopped after %d scans (%.3f s); overruns %s; %s, drivers closed", st["scans"],
             st["time"], ", ".join(f"{n}: {t['overruns']}" for n, t in main.items()), outputs)
    return 0


# ----------------------------------------------------------------------------------- sim
class _Progress:
    """A rich progress bar on stderr, shown only once a run has lasted more than a second."""

    def __init__(self, label: str):
        self.label = label
        self.t0 = time.perf_counter()
        self.bar = None
        self.task = None

    def __call__(self, done: float, total: float) -> None:
        if self.bar is None:
            if time.perf_counter() - self.t0 < 1.0 or done >= total:
                return
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
            self.bar = Progress(TextColumn("{task.description}"), BarColumn(),
                                TextColumn("{task.completed:.0f}/{task.total:.0f} s"),
                                TimeRemainingColumn(), console=Console(stderr=True),
                                transient=True)
            self.bar.start()
            self.task = self.bar.add_task(self.label, total=total)
        self.bar.update(self.task, completed=done)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def _fmt(v, spec=".4g") -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    return format(v, spec)


def _table(result, cfg_path: str, scenario) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(file=sys.stdout, width=None if sys.stdout.isatty() else 110)
    head = (f"{cfg_path}: {result.duration:g} s simulated in {result.wall_s:.2f} s "
            f"({result.scans} scans, lockstep)")
    if scenario.file:
        head += f"; scenario {scenario.file}"
    console.print(head, highlight=False, soft_wrap=True)
    table = Table(show_lines=False)
    for col, just in (("loop", "left"), ("phase", "left"), ("from-to s", "right"),
                      ("IAE", "right"), ("ISE", "right"), ("overshoot %", "right"),
                      ("settling s", "right"), ("TV(u)", "right"), ("note", "left")):
        table.add_column(col, justify=just)
    for loop, phases in result.phases.items():
        for i, p in enumerate(phases):
            # growth is judged on a loop's last phase only: an earlier window may end on the
            # first overshoot (runtime.metrics.LoopMetrics.growing)
            flag = "GROWING" if p["growing"] and i == len(phases) - 1 else ""
            if p.get("note"):
                flag = (flag + " " if flag else "") + "fault"
            table.add_row(loop, p["name"], f"{p['t_start']:g}-{p['t_end']:g}",
                          _fmt(p["iae"]), _fmt(p["ise"]), _fmt(p["overshoot_pct"], ".3g"),
                          _fmt(p["settling_time"], ".4g"), _fmt(p["total_variation_u"]), flag)
    console.print(table)
    for loop, f in result.final.items():
        alarms = f", alarms: {', '.join(f['alarms'])}" if f["alarms"] else ""
        console.print(f"{loop} at the end: {f['mode']}, SP {_fmt(f['sp'])}, PV {_fmt(f['pv'])}"
                      f", OP {_fmt(f['op'])}, PV quality {f['quality']}{alarms}",
                      highlight=False)
    refused = [c for c in result.commands if not c["ok"]]
    for c in refused:
        console.print(f"refused at t={c['t']:g} s: {c['loop']} {c['action']} {c['value']!r}: "
                      f"{c['message']}", highlight=False)


def cmd_sim(args: argparse.Namespace) -> int:
    from runtime.clock import VirtualClock
    from runtime.config.build import build
    from runtime.config.scenario import empty_scenario, load_scenario, run_scenario

    try:
        cfg = _load(args.config, args)
    except ConfigError as exc:
        return _errors(exc, args.config)
    others = {n: d.kind for n, d in cfg.drivers.items()
              if d.kind != "sim" and d.lockstep is None}
    if others:
        names = ", ".join(f"{n} ({k})" for n, k in others.items())
        print(f"smcrt sim: error: lockstep simulation needs every driver to be kind 'sim' or "
              f"in lockstep with a simulator (a 'lockstep' key); {names} talk(s) to a real "
              "peer: use 'smcrt run' with the peer running", file=sys.stderr)
        return 2
    scen_path = args.scenario
    sim_cfg = cfg.schema.sim
    if scen_path is None and sim_cfg is not None and sim_cfg.scenario:
        scen_path = str(cfg.resolve(("sim", "scenario"), sim_cfg.scenario))
    try:
        scenario = load_scenario(scen_path, cfg) if scen_path else empty_scenario()
    except ConfigError as exc:
        return _errors(exc, scen_path)
    duration = args.duration if args.duration is not None else scenario.duration
    if duration is None and sim_cfg is not None:
        duration = sim_cfg.duration
    if duration is None:
        print("smcrt sim: error: no duration: give --duration S or a scenario with "
              "'duration'", file=sys.stderr)
        return 2
    if not (duration > 0 and math.isfinite(duration)):
        print(f"smcrt sim: error: --duration must be > 0 s, got {duration!r}", file=sys.stderr)
        return 2
    if cfg.schema.retain is not None:
        print("sim: the config's retained state is not used in a simulation", file=sys.stderr)
    if cfg.schema.trend is not None and args.out is None:
        print("sim: the config's trend is not written in a simulation (use --out)",
              file=sys.stderr)
    rt = build(cfg, clock=VirtualClock(), trend_path=args.out, trend_append=False,
               use_retain=False, history=True, use_config_trend=False, use_journal=False)
    for note in rt.notes:
        print(f"sim: {note}", file=sys.stderr)
    if rt.lockstep:
        print(f"sim: {', '.join(rt.lockstep)} in lockstep: the simulator (smcrt sim-plant) "
              "paces the run", file=sys.stderr)
    try:
        rt.open()
    except Exception as exc:       # a CAN bus that does not exist, a CANopen node absent
        print(f"smcrt sim: error: cannot open the drivers: {exc}", file=sys.stderr)
        rt.shutdown()
        return 1
    progress = _Progress(f"sim {Path(args.config).name}")
    # as smcrt run: the objects built so far out of the collector's generations (its full
    # collections otherwise traverse them all, and grow with the loops; scan.realtime.freeze_gc)
    frozen = cfg.schema.scan.realtime.freeze_gc
    if frozen:
        gc.collect()
        gc.freeze()
    try:
        result = run_scenario(rt, scenario, duration, progress=progress)
    except KeyboardInterrupt:
        progress.close()
        rt.shutdown()
        print("interrupted", file=sys.stderr)
        return 130
    finally:
        if frozen:
            gc.unfreeze()
    progress.close()
    rt.shutdown()
    if args.json:
        doc = {"config": args.config, "scenario": scenario.file, **result.to_dict()}
        print(json.dumps(doc, indent=2, allow_nan=False, default=str))
    else:
        _table(result, args.config, scenario)
        if args.out:
            print(f"trend written to {args.out}", file=sys.stderr)
    return 0


# ------------------------------------------------------------------------------ register


def _override(text: str) -> str:
    if "=" not in text or text.startswith("="):
        raise argparse.ArgumentTypeError(f"expected KEY.PATH=VALUE, got {text!r}")
    return text


def _add_set(p) -> None:
    p.add_argument("--set", action="append", type=_override, metavar="KEY=VALUE",
                   help="override a value of CONFIG before validation, e.g. "
                        "drivers.plc.port=5021 (a YAML value; repeatable)")


def register(sub) -> None:
    p = sub.add_parser("validate",
                       description="Check CONFIG: schema, cross-references, laws and drivers "
                                   "built once (never opened). Prints an OK summary (exit 0) "
                                   "or every error as FILE:LINE:COL: key.path: message "
                                   "(exit 2).")
    p.add_argument("config", metavar="CONFIG", help="YAML configuration file")
    p.add_argument("--json", action="store_true", help="summary as JSON on stdout")
    _add_set(p)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("run",
                       description="Run CONFIG in real time with its real drivers. Logs to "
                                   "stderr. SIGINT/SIGTERM stop it cleanly: each output to its "
                                   "safe value, or held at its last value with on_stop: hold; "
                                   "drivers closed, retained state saved (exit 0). A start "
                                   "continues each loop from its output read back from the "
                                   "device, else the retained one (docs/restart.md). Exit 2 on an invalid config (nothing started), 1 when "
                                   "the start fails. Drivers in lockstep run on a virtual "
                                   "clock paced by their simulator.")
    p.add_argument("config", metavar="CONFIG", help="YAML configuration file")
    p.add_argument("--duration", type=positive, metavar="S",
                   help="stop after S seconds (default: run until stopped)")
    p.add_argument("--cold-start", action="store_true",
                   help="ignore the retained state (start from the configured values)")
    p.add_argument("--status-every", type=float, default=10.0, metavar="S",
                   help="log a status line every S seconds (0: never; default 10)")
    p.add_argument("--socket", metavar="PATH", default=None,
                   help="serve the control socket at PATH (default: the config's "
                        "interfaces.control_socket, if any)")
    p.add_argument("--check-restart", action="store_true",
                   help="do not run: print what a stop and a restart would do to each output "
                        "(on_stop; starting value and its source; mode), reading the retained "
                        "state and the outputs' read-back; writes nothing (exit 0; 1 when "
                        "something cannot be read)")
    _add_set(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("sim",
                       description="Run CONFIG in lockstep (virtual clock, as fast as the "
                                   "machine allows, bit-reproducible) with a scenario of timed "
                                   "events; print IAE, ISE, overshoot, settling time and total "
                                   "variation per loop and phase. Every driver must be kind "
                                   "'sim' or in lockstep with a simulator (smcrt sim-plant). "
                                   "The scenario defaults to the config's sim.scenario.")
    p.add_argument("config", metavar="CONFIG", help="YAML configuration file")
    p.add_argument("--scenario", metavar="FILE", help="scenario YAML (events, duration)")
    p.add_argument("--duration", type=positive, metavar="S",
                   help="simulated seconds (default: the scenario's duration)")
    p.add_argument("--out", metavar="TREND.csv", help="write the trend (every scan, every loop)")
    p.add_argument("--json", action="store_true", help="metrics as JSON on stdout")
    _add_set(p)
    p.set_defaults(func=cmd_sim)
