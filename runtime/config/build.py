"""From a validated :class:`~runtime.config.validate.Config` to a runnable graph.

:func:`build` creates (does not open) the drivers, one :class:`~runtime.block.LoopBlock` per
loop, their :class:`~runtime.scan.LoopBinding`, the tasks and the
:class:`~runtime.scan.Executive` on the requested clock, plus the housekeeping hooks of the
trend and the retained state (:class:`~runtime.housekeeping.TrendHook`,
:class:`~runtime.housekeeping.RetainHook`, after :func:`~runtime.housekeeping.warm_start`).
It is the same wiring ``tests/sil.py`` does by hand.

Every driver is created through the driver registry (:func:`drivers.registry.create_driver`:
its kind's ``from_config`` with the section and a :class:`~drivers.base.DriverContext`).
A driver that simulates a plant (the ``sim`` kind) exposes it as ``simulated_plant``: a handle
with ``sensors``, ``actuators``, ``load(t, sensor, value)`` and ``schedule(events)`` (a
scenario's device events, :mod:`runtime.scenario_format`), collected into
:attr:`Runtime.devices`. Scenario events that act on the plant are scheduled on that plant's
own step grid: they are pure functions of simulated time,
so a lockstep run with a scenario stays reproducible bit for bit.

**Clock.** Without an explicit ``clock``, the executive runs on a
:class:`~runtime.clock.VirtualClock` when a driver is configured with ``lockstep`` (the
simulator then paces the scan: each scan waits for the plant's ack) and on the real-time clock
otherwise. Every driver's clock is the executive's clock, so staleness and plant time follow
scan time. A loop's ``safe_output`` becomes its output point's ``safe_value`` when the point
has none, so the watchdog and the shutdown path drive it there.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from drivers.base import Driver
from runtime.alarm_journal import AlarmJournal, JournalEvents
from runtime.block import AlarmLimits, LawSpec, LoopBlock, LoopConfig
from runtime.clock import Clock, RealTimeClock, VirtualClock
from runtime.config.loader import ConfigError, Issue
from runtime.config.validate import Config
from runtime.feedforward import FeedforwardConfig
from runtime.gain_schedule import ScheduleConfig, ScheduleSet
from runtime.ratio import RatioConfig
from runtime.heartbeat import heartbeats_from_config
from runtime.housekeeping import (RetainHook, TrendHook, retained_loops_of, retained_state,
                                  warm_start)
from runtime.retain import RetainStore
from runtime.scan import Executive, LoopBinding, Task
from runtime.selector import SelectorConfig
from runtime.split_range import SplitOutput, live_op_range, point_safe_values
from runtime.trend import TrendRecorder

log = logging.getLogger("runtime.config")

__all__ = ["History", "Runtime", "build", "build_interfaces", "check_lockstep",
           "interfaces_schema"]


class _LoadHandle:
    """``rt.loads[sensor].set(t, value)``: ``load(t, sensor, value)`` of the simulated plant
    behind that sensor."""

    def __init__(self, plant, sensor: str) -> None:
        self.plant, self.sensor = plant, sensor

    def set(self, t: float, value: float) -> None:
        self.plant.load(t, self.sensor, value)


@dataclass
class History:
    """Per-loop samples of the loop's own executions, kept in memory for metrics: ``t`` (s, the
    scan instant of the execution), ``sp``, ``pv`` (PV units), ``op`` (OP units). A loop in a
    slower or phased task has a sample only at the scans its task ran (none before its first
    execution, when its PV is not read yet)."""

    loops: dict[str, dict[str, list]] = field(default_factory=dict)

    def hook(self, blocks: dict[str, LoopBlock]):
        cols = {n: {"t": [], "sp": [], "pv": [], "op": []} for n in blocks}
        self.loops = cols
        items = [[b, cols[n], b.executions] for n, b in blocks.items()]

        def record(ex, t):
            for item in items:
                b, c, seen = item
                if b.executions == seen:
                    continue            # its task did not run this scan
                item[2] = b.executions
                c["t"].append(t)
                c["sp"].append(b.sp)
                c["pv"].append(b.pv)
                c["op"].append(b.op)
        return record


@dataclass
class Runtime:
    """Everything :func:`build` made. ``devices``: driver name -> its ``simulated_plant``
    (drivers that simulate a plant); ``sensors``: sensor or actuator signal of a simulated
    plant -> its driver's name; ``loads``: sensor -> ``set(t, value)`` (the plant's
    ``load``); ``lockstep``: names of the
    drivers in lockstep; ``notes``: what was not wired and why (printed by the CLI)."""

    config: Config
    executive: Executive
    drivers: dict[str, Driver]
    blocks: dict[str, LoopBlock]
    devices: dict[str, object] = field(default_factory=dict)
    loads: dict[str, _LoadHandle] = field(default_factory=dict)
    sensors: dict[str, str] = field(default_factory=dict)
    trend: TrendHook | None = None
    retain: RetainHook | None = None
    history: History | None = None
    notes: list[str] = field(default_factory=list)
    lockstep: list[str] = field(default_factory=list)
    #: the retained state's ``loops`` read at the warm start (``None``: none, or a cold start)
    retained_loops: dict | None = None
    #: a cold start: the configured values (no retained state, no read-back of outputs)
    cold_start: bool = False
    #: per driver, what the last :meth:`shutdown` did to its outputs
    stop_reports: dict = field(default_factory=dict)
    interfaces: object = None
    """The :class:`~runtime.interfaces.Interfaces` of ``smcrt run`` (online changes)."""
    journal: AlarmJournal | None = None
    """The alarm journal (``alarm_journal`` section), closed by :meth:`shutdown`."""
    online: object = None
    """The :class:`runtime.online_change.Reloader` of ``smcrt run`` (reload, diff, apply)."""

    def open(self) -> None:
        """Open every driver; on a failure, close those already open and re-raise."""
        opened = []
        try:
            for d in self.drivers.values():
                d.open()
                opened.append(d)
        except BaseException:
            for d in opened:
                d.close()
            raise

    def retained_state(self) -> dict:
        """What :attr:`retain` saves (:func:`runtime.housekeeping.retained_state`)."""
        return retained_state(self.blocks)

    def restart_facts(self, retained: dict | None, read_back: bool = True) -> list:
        """What :func:`runtime.restart.plan_start` needs per loop: ``retained`` (the retained
        state's ``loops``) and, with ``read_back``, the value each output has on its device
        (:meth:`drivers.base.Driver.read_outputs`, open drivers only; one read per driver)
        and the loop's track input (:meth:`~drivers.base.Driver.read_inputs` of its driver,
        one read per driver)."""
        from runtime.restart import StartFacts, split_read_back

        reads: dict[str, dict] = {}
        inputs: dict[str, dict] = {}
        facts = []
        member = {n: sel.config.output for sel in self.executive.selectors.values()
                  for n in sel.config.loops}

        def read(point: str) -> tuple[str | None, object]:
            """(driver, the point's read-back sample or None): one read per driver."""
            drv = next((n for n, d in self.drivers.items() if point in d.outputs), None)
            if not read_back or drv is None:
                return drv, None
            if drv not in reads:
                d = self.drivers[drv]
                reads[drv] = d.read_outputs(budget=None) if d.is_open else {}
            return drv, reads[drv].get(point)

        for b in self.executive.loops:
            split, note = b.block.config.split, ""
            if b.op is not None or b.block.name in member:   # its point, or its selector's
                drv, back = read(b.op if b.op is not None else member[b.block.name])
            else:                                  # a split loop: the outputs' loop output
                got = {e.output: read(e.output) for e in split}
                drv = got[split[0].output][0]
                back, note = (split_read_back(split, {n: s for n, (_, s) in got.items()
                                                      if s is not None})
                              if read_back else (None, ""))
            track = None
            if read_back and b.track is not None:
                tdrv = next(n for n, d in self.drivers.items() if b.track in d.inputs)
                if tdrv not in inputs:
                    d = self.drivers[tdrv]
                    inputs[tdrv] = d.read_inputs(budget=None) if d.is_open else {}
                track = inputs[tdrv].get(b.track)
            facts.append(StartFacts(b.block.name, b.op or "+".join(b.outputs)
                                    or member.get(b.block.name, ""), drv, b.block.config,
                                    (retained or {}).get(b.block.name), back, track, note))
        return facts

    def start_outputs(self) -> list:
        """After :meth:`open`, before the first scan: every loop continues from its starting
        output (:mod:`runtime.restart`: track input, read-back, retained, initial), logged
        per loop;
        returns the :class:`~runtime.restart.StartPlan` of each loop."""
        from runtime.restart import plan_start

        plans = [plan_start(f) for f in self.restart_facts(
            None if self.cold_start else self.retained_loops, read_back=not self.cold_start)]
        for p in plans:
            self.blocks[p.loop].start_from(p.value, p.mode)
            log.info("start: %s", p.describe())
        for sel in self.executive.selectors.values():
            sel.start_from()
            log.info("start: selector %s: output %s starts at %.6g (the %s select of its "
                     "loops' starting outputs)", sel.name, sel.config.output, sel.value,
                     sel.config.select)
        return plans

    def shutdown(self, planned: bool = True) -> dict[str, list[str]]:
        """Orderly stop: drivers closed, trend flushed, retained state saved. A ``planned``
        stop (SIGINT/SIGTERM, end of ``--duration``, a failed start) treats each output as
        its ``on_stop`` says (``safe``: its safe value; ``hold``: not written, the device
        keeps its last value), logged per driver; otherwise (a failure of the scan) every
        output goes to its safe value. Returns, per driver, the outputs that could not be
        written; :attr:`stop_reports` keeps what was done."""
        failed: dict[str, list[str]] = {}
        from drivers.base import StopReport
        from drivers.quality import Quality
        self.stop_reports = {}
        for name, d in self.drivers.items():
            if d.is_open:
                if planned:
                    rep = d.write_stop_state(budget=None)
                    _log_stop(name, rep)
                else:
                    rep = StopReport(safe=d.write_safe_state(budget=None))
                    log.info("driver %s: unplanned stop: every output to its safe value", name)
                self.stop_reports[name] = rep
                bad = [n for n, s in rep.safe.items() if s.quality is Quality.BAD]
                if bad:
                    failed[name] = bad
            d.close()
        if self.trend is not None:
            self.trend.close()
        if self.retain is not None:
            self.retain.close(self.executive)   # the final save: synchronous, with fsync
        if self.journal is not None:
            self.journal.close()
        return failed


def _log_stop(driver: str, rep) -> None:
    """One log line per driver of a planned stop: outputs held (at which value), set safe,
    left as they were."""
    parts = []
    if rep.held:
        parts.append("held " + ", ".join(
            f"{n} at {v:.6g}" if v is not None else f"{n} (not written in this run)"
            for n, v in rep.held.items()))
    if rep.safe:
        parts.append("set safe " + ", ".join(f"{n} = {s.value:.6g}" + (
            "" if s.quality.value != "bad" else f" (FAILED: {s.reason.value})")
            for n, s in rep.safe.items()))
    if rep.untouched:
        parts.append("left as they are (no safe_value) " + ", ".join(rep.untouched))
    if parts:
        log.info("driver %s: planned stop: %s", driver, "; ".join(parts))


def _point_facts(drivers: dict[str, Driver], pv: str, op: str) -> dict:
    """Units of a loop's PV and OP points and the PV point's engineering span (its
    scaling's ``eu`` range, when finite)."""
    facts = {}
    for drv in drivers.values():
        if pv in drv.inputs:
            point = drv.inputs[pv]
            facts["pv_unit"] = point.unit
            span = sorted((getattr(point.scaling, "eu_min", -math.inf),
                           getattr(point.scaling, "eu_max", math.inf)))
            if all(math.isfinite(x) for x in span):
                facts["pv_range"] = tuple(span)
        if op in drv.outputs:
            facts["op_unit"] = drv.outputs[op].unit
    return facts


def _split_of(schema) -> tuple[SplitOutput, ...]:
    """A loop's split-range outputs (``()``: none)."""
    return tuple(SplitOutput(e.output, e.op_range, e.out_range, e.out_limits)
                 for e in schema.split or ())


def _loop_config(spec, drivers: dict[str, Driver]) -> LoopConfig:
    s = spec.schema
    inf = math.inf
    a = s.alarms
    split = _split_of(s)
    op_low, op_high = live_op_range(split) if split else (
        -inf if s.op_low is None else s.op_low, inf if s.op_high is None else s.op_high)
    return LoopConfig(
        name=spec.name,
        op_low=op_low,
        op_high=op_high,
        op_rate=s.op_rate,
        sp_low=-inf if s.sp_low is None else s.sp_low,
        sp_high=inf if s.sp_high is None else s.sp_high,
        sp_ramp=s.sp_ramp,
        pv_filter=s.pv_filter,
        bad_pv_action=s.bad_pv_action,
        safe_output=s.safe_output,
        auto_return=s.auto_return,
        bad_pv_delay=s.bad_pv_delay,
        startup_grace=s.startup_grace,
        sp_track_pv_in_manual=s.sp_track_pv_in_manual,
        initial_mode=s.initial_mode,
        initial_sp=s.initial_sp,
        initial_output=s.initial_output,
        alarms=AlarmLimits(pv_high_high=a.pv_high_high, pv_high=a.pv_high, pv_low=a.pv_low,
                           pv_low_low=a.pv_low_low, deviation=a.deviation,
                           deadband=a.deadband, output_limited=a.output_limited,
                           priority=dict(a.priority), on_delay=dict(a.on_delay),
                           off_delay=dict(a.off_delay),
                           suppress_in_manual=tuple(a.suppress_in_manual),
                           max_shelve=a.max_shelve),
        gap=s.gap,
        split=split,
        description=s.description,
        ff=(FeedforwardConfig(s.ff.input, s.ff.gain, s.ff.lead, s.ff.lag, s.ff.dead_time)
            if s.ff is not None else None),
        ratio=(RatioConfig(s.ratio.input, s.ratio.initial, tuple(s.ratio.limits), s.ratio.bias)
               if s.ratio is not None else None),
        schedule=(ScheduleConfig(s.schedule.variable,
                                 tuple(ScheduleSet(LawSpec(s.law, m, dict(t)), below)
                                       for below, m, t in spec.schedule),
                                 s.schedule.hysteresis) if s.schedule is not None else None),
        **_point_facts(drivers, s.pv, s.op),
    )


def _default_safe_values(driver: Driver, safe: dict[str, float]) -> None:
    """A loop's safe output as its output point's ``safe_value`` when the point has none."""
    for name, point in list(driver.outputs.items()):
        if point.safe_value is None and name in safe:
            driver.outputs[name] = replace(point, safe_value=safe[name])


def build(config: Config, *, clock: Clock | None = None, trend_path: str | Path | None = None,
          trend_append: bool = True, use_retain: bool = True, cold_start: bool = False,
          history: bool = False, use_config_trend: bool = True,
          use_journal: bool = True) -> Runtime:
    """Build the runtime of ``config`` on ``clock``; nothing is opened.

    Args:
        clock: the executive's clock; default a :class:`~runtime.clock.VirtualClock` when a
            driver is in lockstep, else the real-time clock.
        trend_path: trend CSV to write (overrides the config's ``trend.path``).
        trend_append: continue an existing trend file (``False``: rotate it away first).
        use_retain: wire the config's retained state (warm start from it, unless
            ``cold_start`` or the config's ``retain.cold_start``).
        history: keep every scan's SP/PV/OP in memory (:class:`History`) for metrics.
        use_config_trend: honour the config's ``trend`` section.
        use_journal: honour the config's ``alarm_journal`` section (the plant's alarm history:
            a simulation or a test on the side does not write it).
    """
    from drivers.registry import create_driver

    lockstep = check_lockstep(config)
    if clock is None:
        clock = VirtualClock() if lockstep else RealTimeClock()
    schema = config.schema
    period = schema.scan.period

    drv_clock = clock.now_s
    safe = {}
    for s in config.loops.values():     # a split loop's safe output, mapped to each output
        safe.update(point_safe_values(s.schema.op, _split_of(s.schema), s.schema.safe_output))
    selectors = [SelectorConfig(n, sel.select, tuple(sel.loops), sel.output, sel.safe_output)
                 for n, sel in (schema.selectors or {}).items()]
    for sel in selectors:
        safe.update(point_safe_values(sel.output, (), sel.safe_output))
    drivers: dict[str, Driver] = {}
    devices: dict[str, object] = {}
    loads: dict[str, _LoadHandle] = {}
    sensors: dict[str, str] = {}
    for name, spec in config.drivers.items():
        drv = create_driver(spec.kind, spec.section, name=name, clock=drv_clock,
                            context=config.driver_context(name))
        _default_safe_values(drv, safe)
        drivers[name] = drv
        plant = drv.simulated_plant
        if plant is not None:
            devices[name] = plant
            for sig in plant.sensors:
                loads[sig] = _LoadHandle(plant, sig)
                sensors[sig] = name
            for sig in plant.actuators:
                sensors[sig] = name

    blocks: dict[str, LoopBlock] = {}
    bindings = []
    for name, spec in config.loops.items():
        block = LoopBlock(_loop_config(spec, drivers), LawSpec(spec.schema.law, spec.model,
                                                      dict(spec.tuning)), spec.period)
        blocks[name] = block
        track = spec.schema.track
        bindings.append(LoopBinding(block, spec.schema.pv, spec.schema.op,
                                    spec.schema.sp_source, spec.task,
                                    track.input if track else None,
                                    track.active if track else None))
    tasks = [Task(n, d, p) for n, (d, p) in config.tasks.items()]
    hooks = []
    rt_notes: list[str] = []
    hist = History() if history else None
    if hist is not None:
        hooks.append(hist.hook(blocks))

    trend = None
    tcfg = schema.trend if use_config_trend else None
    path = trend_path if trend_path is not None else (
        config.resolve(("trend", "path"), tcfg.path) if tcfg is not None else None)
    if path is not None:
        kw = {}
        if tcfg is not None:
            kw = dict(max_bytes=tcfg.max_bytes, backups=tcfg.backups,
                      flush_every_s=tcfg.flush_every)
        trend = TrendHook(TrendRecorder(path, append=trend_append, **kw))
        hooks.append(trend)

    retain = None
    retained_loops = None
    rcfg = schema.retain if use_retain else None
    cold = bool(cold_start or (rcfg is not None and rcfg.cold_start))
    if rcfg is not None:
        store = RetainStore(config.resolve(("retain", "path"), rcfg.path),
                            backup=rcfg.backup, fsync=rcfg.fsync)
        if cold_start or rcfg.cold_start:
            rt_notes.append(f"retain: cold start (retained state in {store.path} not read)")
        else:
            rt_notes.extend(f"retain: {n}" for n in warm_start(blocks, store))
            retained_loops = retained_loops_of(store.last_record)
        # lockstep (virtual clock): writes in the scan thread, at the same scans every run
        retain = RetainHook(store, period=rcfg.period, min_interval=rcfg.min_interval_s,
                            op_interval=rcfg.op_interval,
                            background=not isinstance(clock, VirtualClock))
        hooks.append(retain)

    journal = events = None
    jcfg = schema.alarm_journal if use_journal else None
    if jcfg is not None:
        journal = AlarmJournal(config.resolve(("alarm_journal", "path"), jcfg.path),
                               max_bytes=jcfg.max_bytes, backups=jcfg.backups)
        events = JournalEvents(journal)
    ex = Executive(period, drivers, bindings, tasks=tasks, clock=clock,
                   watchdog_factor=schema.scan.watchdog_factor,
                   io_budget=schema.scan.io_budget, housekeeping=hooks,
                   heartbeats=heartbeats_from_config(schema.heartbeat, config.drivers),
                   events=events, selectors=selectors)
    if lockstep and not isinstance(clock, VirtualClock):
        rt_notes.append(f"lockstep driver(s) {', '.join(lockstep)} on a "
                        f"{type(clock).__name__}: the simulator still advances one period per "
                        "scan")
    rt = Runtime(config, ex, drivers, blocks, devices, loads, sensors, trend, retain, hist,
                 rt_notes, lockstep, retained_loops, cold)
    rt.journal = journal
    return rt


def check_lockstep(config: Config) -> list[str]:
    """The names of the drivers in lockstep; :class:`ConfigError` (with the position) when a
    driver's ``lockstep.period`` is not the scan period (validation reports it first)."""
    names, issues = [], []
    T_ns = round(config.period * 1e9)
    for name, spec in config.drivers.items():
        if spec.lockstep is None:
            continue
        names.append(name)
        period = spec.lockstep.get("period")
        if not isinstance(period, (int, float)) or round(period * 1e9) != T_ns:
            path = ("drivers", name, "lockstep", "period")
            issues.append(Issue(path, f"must equal scan.period {config.period:g} s (got "
                                      f"{period!r})", config.doc.mark(path)))
    if issues:
        raise ConfigError(issues)
    return names


# ------------------------------------------------------------------------------ interfaces
def interfaces_schema(config: Config) -> dict:
    """The validated ``interfaces`` section of ``config``: kind -> its kind's
    ``config_schema`` instance (``{}`` when absent); validation
    (:mod:`runtime.config.validate`) checked it with positions."""
    return dict(config.schema.interfaces or {})


class _Resolver:
    """``resolve(path within the section, value)`` for the section at ``prefix`` of ``doc``:
    a file name relative to the file holding it (picklable, for the interface process)."""

    def __init__(self, doc, prefix: tuple):
        self.doc, self.prefix = doc, prefix

    def __call__(self, path, value: str) -> Path:
        from runtime.config.validate import resolve_file
        return resolve_file(self.doc, self.prefix + tuple(path), value)


def build_interfaces(rt: Runtime, socket_path: str | Path | None = None):
    """The :class:`runtime.interfaces.Interfaces` of ``rt``'s ``interfaces`` section (not started).

    Every registered kind (:func:`runtime.interfaces.known_kinds`) with a section, or whose
    :meth:`~runtime.interfaces.Interface.implicit_section` asks to run without one (systemd
    under ``$NOTIFY_SOCKET``, the control socket with ``socket_path``), is taken. Those with
    ``process = "scan"`` are built here by their ``from_config``; those with ``process =
    "interface"`` are handed (as :class:`~runtime.interface_process.Kind`, in
    ``context.served``) to the ``interface_process`` kind, which serves them in the interface
    process. ``socket_path`` overrides the control socket's path (and enables the socket).
    """
    from runtime.interface_process import Kind
    from runtime.interfaces import InterfaceContext, Interfaces, interface_class, known_kinds

    config, ex = rt.config, rt.executive
    given = interfaces_schema(config)
    socket = Path(socket_path) if socket_path else None
    rto = config.schema.scan.realtime
    scan_cpus = tuple(rto.cpus) if rto is not None and rto.cpus else None
    chosen, served = [], []
    for kind in known_kinds():
        try:
            cls = interface_class(kind)
        except (ImportError, TypeError) as exc:
            if kind in given:
                raise
            log.warning("%s (not configured; skipped)", exc)
            continue
        resolve = _Resolver(config.doc, ("interfaces", kind))
        ctx = InterfaceContext(resolve=resolve, socket_path=socket, online=rt.online,
                               scan_cpus=scan_cpus)
        section = given[kind] if kind in given else cls.implicit_section(ctx)
        if section is None:
            continue
        if cls.process == "interface":
            served.append(Kind(kind, f"{cls.__module__}:{cls.__qualname__}", section, resolve))
        else:
            chosen.append((kind, cls, section, ctx))
    members = {}
    for kind, cls, section, ctx in chosen:
        iface = cls.from_config(section, executive=ex, context=replace(ctx, served=tuple(served)))
        if iface is not None:
            members[kind] = iface
    if "interface_process" in members and "control_socket" in members:
        # the web faceplate's online changes go through the control socket (its apply)
        members["interface_process"].control_socket = str(members["control_socket"].path)
    return Interfaces(ex, members)
