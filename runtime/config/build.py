"""From a validated :class:`~runtime.config.validate.Config` to a runnable graph.

:func:`build` creates (does not open) the drivers, one :class:`~runtime.block.LoopBlock` per
loop, their :class:`~runtime.scan.LoopBinding`, the tasks and the
:class:`~runtime.scan.Executive` on the requested clock, plus the housekeeping hooks of the
trend recorder and the retained state. It is the same wiring ``tests/sil.py`` does by hand.

Every driver is created through the driver registry: a kind with a ``config_schema`` by its
``from_config`` (with a :class:`~drivers.base.DriverContext`), the others from their keywords.
A driver that simulates a plant (the ``sim`` kind) exposes it as ``simulated_plant``: a handle
with ``sensors``, ``actuators``, ``load(t, sensor, value)`` and ``fault(t, target, kind,
params, duration)``, collected into :attr:`Runtime.devices`. Scenario events that act on the
plant are scheduled on that plant's own step grid: they are pure functions of simulated time,
so a lockstep run with a scenario stays reproducible bit for bit.

**Clock.** Without an explicit ``clock``, the executive runs on a
:class:`~runtime.clock.VirtualClock` when a driver is configured with ``lockstep`` (the
simulator then paces the scan: each scan waits for the plant's ack) and on the real-time clock
otherwise. Every driver's clock is the executive's clock, so staleness and plant time follow
scan time. A loop's ``safe_output`` becomes its output point's ``safe_value`` when the point
has none, so the watchdog and the shutdown path drive it there.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from drivers.base import Driver
from runtime.block import AlarmLimits, LawSpec, LoopBlock, LoopConfig
from runtime.clock import Clock, RealTimeClock, VirtualClock
from runtime.config.loader import ConfigError, Issue
from runtime.config.validate import Config
from runtime.scan import Executive, LoopBinding, Task

log = logging.getLogger("runtime.config")

__all__ = ["History", "Runtime", "build", "build_interfaces", "check_lockstep",
           "interfaces_schema", "optional_module"]


def optional_module(name: str):
    """Import ``name`` or return ``None`` (a module another helper has not written yet)."""
    try:
        return importlib.import_module(name)
    except ImportError:
        return None


class _LoadHandle:
    """``rt.loads[sensor].set(t, value)``: ``load(t, sensor, value)`` of the simulated plant
    behind that sensor."""

    def __init__(self, plant, sensor: str) -> None:
        self.plant, self.sensor = plant, sensor

    def set(self, t: float, value: float) -> None:
        self.plant.load(t, self.sensor, value)


@dataclass
class History:
    """Per-loop samples of every scan, kept in memory for metrics: ``t`` (s), ``sp``, ``pv``
    (PV units), ``op`` (OP units)."""

    loops: dict[str, dict[str, list]] = field(default_factory=dict)

    def hook(self, blocks: dict[str, LoopBlock]):
        cols = {n: {"t": [], "sp": [], "pv": [], "op": []} for n in blocks}
        self.loops = cols
        items = [(b, cols[n]) for n, b in blocks.items()]

        def record(ex, t):
            for b, c in items:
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
    trend: object | None = None
    retain: object | None = None
    history: History | None = None
    notes: list[str] = field(default_factory=list)
    lockstep: list[str] = field(default_factory=list)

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
        return {"loops": {n: b.retained() for n, b in self.blocks.items()}}

    def shutdown(self) -> dict[str, list[str]]:
        """Orderly stop: every output to its safe value, drivers closed, trend flushed,
        retained state saved. Returns, per driver, the outputs that could not be written."""
        failed: dict[str, list[str]] = {}
        from drivers.quality import Quality
        for name, d in self.drivers.items():
            if d.is_open:
                res = d.write_safe_state(budget=None)
                bad = [n for n, s in res.items() if s.quality is Quality.BAD]
                if bad:
                    failed[name] = bad
            d.close()
        if self.trend is not None:
            self.trend.close()
        if self.retain is not None:
            t = self.executive.k * self.executive.period
            self.retain.save_now(self.retained_state(), t)
            self.retain.close(timeout=5.0)
        return failed


def _loop_config(spec) -> LoopConfig:
    s = spec.schema
    inf = math.inf
    a = s.alarms
    return LoopConfig(
        name=spec.name,
        op_low=-inf if s.op_low is None else s.op_low,
        op_high=inf if s.op_high is None else s.op_high,
        op_rate=s.op_rate,
        sp_low=-inf if s.sp_low is None else s.sp_low,
        sp_high=inf if s.sp_high is None else s.sp_high,
        sp_ramp=s.sp_ramp,
        pv_filter=s.pv_filter,
        bad_pv_action=s.bad_pv_action,
        safe_output=s.safe_output,
        auto_return=s.auto_return,
        startup_grace=s.startup_grace,
        sp_track_pv_in_manual=s.sp_track_pv_in_manual,
        initial_mode=s.initial_mode,
        initial_sp=s.initial_sp,
        initial_output=s.initial_output,
        alarms=AlarmLimits(pv_high=a.pv_high, pv_low=a.pv_low, deviation=a.deviation,
                           deadband=a.deadband, output_limited=a.output_limited),
    )


def _default_safe_values(driver: Driver, safe: dict[str, float]) -> None:
    """A loop's safe output as its output point's ``safe_value`` when the point has none."""
    for name, point in list(driver.outputs.items()):
        if point.safe_value is None and name in safe:
            driver.outputs[name] = dataclasses.replace(point, safe_value=safe[name])


def build(config: Config, *, clock: Clock | None = None, trend_path: str | Path | None = None,
          trend_append: bool = True, use_retain: bool = True, cold_start: bool = False,
          history: bool = False, use_config_trend: bool = True) -> Runtime:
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
    """
    from drivers.base import DriverContext
    from drivers.registry import create_driver, driver_class

    lockstep = check_lockstep(config)
    if clock is None:
        clock = VirtualClock() if lockstep else RealTimeClock()
    schema = config.schema
    period = schema.scan.period

    def drv_clock() -> float:
        return clock.now_ns() / 1e9

    safe = {s.schema.op: s.schema.safe_output for s in config.loops.values()
            if s.schema.safe_output is not None}
    drivers: dict[str, Driver] = {}
    devices: dict[str, object] = {}
    loads: dict[str, _LoadHandle] = {}
    sensors: dict[str, str] = {}
    for name, spec in config.drivers.items():
        cls = driver_class(spec.kind)
        if getattr(cls, "config_schema", None) is not None:
            context = DriverContext(period, lambda p, v, name=name: config.resolve(
                ("drivers", name) + tuple(p), v))
            drv = cls.from_config(spec.kwargs, name=name, clock=drv_clock, context=context)
        else:
            drv = create_driver(spec.kind, name=name, clock=drv_clock, **spec.kwargs)
        _default_safe_values(drv, safe)
        drivers[name] = drv
        plant = getattr(drv, "simulated_plant", None)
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
        block = LoopBlock(_loop_config(spec), LawSpec(spec.schema.law, spec.model,
                                                      dict(spec.tuning)), spec.period)
        blocks[name] = block
        bindings.append(LoopBinding(block, spec.schema.pv, spec.schema.op,
                                    spec.schema.sp_source, spec.task))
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
        mod = optional_module("runtime.trend")
        if mod is None:
            rt_notes.append("trend: runtime.trend is not yet available; no trend is written")
        else:
            kw = {}
            if tcfg is not None:
                kw = dict(max_bytes=tcfg.max_bytes, backups=tcfg.backups,
                          flush_every_s=tcfg.flush_every)
            trend = mod.TrendRecorder(path, append=trend_append, **kw)
            items = list(blocks.items())

            def record_trend(ex, t, rec=trend, items=items):
                for n, b in items:
                    rec.record(t, n, b.sp, b.pv, b.op, b.mode.name, b.pv_quality.name,
                               b.limited)
            hooks.append(record_trend)

    retain = None
    rcfg = schema.retain if use_retain else None
    if rcfg is not None:
        mod = optional_module("runtime.retain")
        if mod is None:
            rt_notes.append("retain: runtime.retain is not yet available; state is not "
                            "retained")
        else:
            store = mod.RetainStore(config.resolve(("retain", "path"), rcfg.path),
                                    backup=rcfg.backup, fsync=rcfg.fsync)
            retain = mod.RetainPolicy(store, rcfg.period)
            if cold_start or rcfg.cold_start:
                rt_notes.append(f"retain: cold start (retained state in {store.path} not read)")
            else:
                state = store.load()
                if state is None:
                    rt_notes.append(f"retain: no retained state in {store.path}: cold start")
                else:
                    for n, st in (state.get("loops") or {}).items():
                        if n in blocks and isinstance(st, dict):
                            for w in blocks[n].restore(st):
                                rt_notes.append(f"retain: {w}")
                    rt_notes.append(f"retain: warm start from {store.path}")

            def save(ex, t, policy=retain, blocks=blocks):
                policy.maybe_save({"loops": {n: b.retained() for n, b in blocks.items()}}, t)
            hooks.append(save)

    ex = Executive(period, drivers, bindings, tasks=tasks, clock=clock,
                   watchdog_factor=schema.scan.watchdog_factor,
                   io_budget=schema.scan.io_budget, housekeeping=hooks)
    if lockstep and not isinstance(clock, VirtualClock):
        rt_notes.append(f"lockstep driver(s) {', '.join(lockstep)} on a "
                        f"{type(clock).__name__}: the simulator still advances one period per "
                        "scan")
    return Runtime(config, ex, drivers, blocks, devices, loads, sensors, trend, retain, hist,
                   rt_notes, lockstep)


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
def interfaces_schema(config: Config):
    """The validated ``interfaces`` section of ``config`` (``None`` when absent); validation
    (:mod:`runtime.config.validate`) checked it with positions."""
    return config.schema.interfaces


def build_interfaces(rt: Runtime, socket_path: str | Path | None = None):
    """The :class:`runtime.interfaces.Interfaces` of ``rt``'s ``interfaces`` section (not started).

    systemd notifications are on whenever ``$NOTIFY_SOCKET`` is set (a ``Type=notify`` unit
    waits for READY), unless ``systemd.notify`` is false. ``socket_path`` overrides the
    control socket's path (and enables the socket).
    """
    from runtime.interfaces import Interfaces, ScanBridge
    from runtime.notify import SystemdNotifier

    config, ex = rt.config, rt.executive
    s = interfaces_schema(config)
    out = Interfaces()
    cs = s.control_socket if s is not None else None
    if cs is not None or socket_path is not None:
        from runtime.control import ControlServer, default_socket_path
        path = socket_path or (config.resolve(("interfaces", "control_socket", "path"), cs.path)
                               if cs.path else default_socket_path())
        out.control = ControlServer(ex, path)
    op = s.opcua if s is not None else None
    mb = s.modbus_view if s is not None else None
    bridge = None
    if op is not None or mb is not None:
        bridge = ScanBridge(ex, min(x.publish_interval for x in (op, mb) if x is not None))
    if op is not None:
        from runtime.opcua_server import OpcUaServer

        def res(key, v):
            return str(config.resolve(("interfaces", "opcua", key), v)) if v else None
        out.opcua = OpcUaServer(
            ex, bridge, host=op.host, port=op.port, users=res("users_file", op.users_file),
            certificate_users={n: str(config.resolve(("interfaces", "opcua",
                                                      "certificate_users", n), p))
                               for n, p in op.certificate_users.items()},
            certificate=res("certificate", op.certificate),
            private_key=res("private_key", op.private_key), security=op.security,
            allow_anonymous=op.allow_anonymous, write_timeout=op.write_timeout,
            namespace=op.namespace, application_uri=op.application_uri)
    if mb is not None:
        from runtime.modbus_view import ModbusView
        out.modbus = ModbusView(ex, bridge, host=mb.host, port=mb.port, device_id=mb.device_id,
                                allow=mb.allow, writable=mb.writable, word_order=mb.word_order,
                                write_timeout=mb.write_timeout)
    sd = s.systemd if s is not None else None
    if os.environ.get("NOTIFY_SOCKET") and (sd is None or sd.notify):
        out.systemd = SystemdNotifier(ex, interval=sd.status_interval if sd else None,
                                      watchdog=None if sd is None or sd.watchdog else False)
    return out
