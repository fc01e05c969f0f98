"""Scenarios for ``smcrt sim``: timed events, a lockstep run, and metrics per loop and phase.

The format is :mod:`runtime.scenario_format` (one format for both ends, the simulator's too)::

    description: unit set-point step, then a load step
    duration: 200             # s of simulated time (--duration overrides)
    events:
      - {at: 0,   loop: tic1, sp: 1.0, name: set-point step}
      - {at: 100, sensor: y,  load: 0.1, name: load step}
      - {at: 150, sensor: y,  fault: freeze}
      - {at: 160, sensor: y,  fault: clear}
      - {at: 165, sensor: y,  fault: bias, value: 0.2, duration: 5}
      - {at: 170, loop: tic1, mode: manual}
      - {at: 175, loop: tic1, output: 0.5}
      - {at: 180, loop: tic1, tuning: {delta: 0.5}}
      - {at: 185, loop: tic1, ack: true}

Each event has ``at`` (s, >= 0), an optional ``name`` and exactly one action:

* ``sp``, ``mode``, ``output``, ``tuning``, ``ack`` on a ``loop``: submitted as
  :class:`runtime.scan.Command` (the operator's path into the loops) at time ``at`` and so
  applied at the start of the first scan *after* ``at`` (the scan of that instant is already
  running, as for an operator). An event at 0 thus acts at ``t = T``, after the start-up scan
  has initialised the loops at their configured state. A refused command is reported, never
  forced;
* device events on a sim channel (its ``sensor``, or its ``actuator`` for an actuator fault):
  ``load`` (the load at the plant's input, actuator units, an absolute level),
  ``disturbance`` (a nonlinear plant's load inputs), ``noise`` and ``fault`` (every sensor and
  actuator fault of :data:`runtime.scenario_format.FAULT_DOMAINS`: ``freeze``, ``bias``,
  ``drift``, ``spike``, ``nan``, ``no_value``, ``transmitter_fail``, ``stuck``, ``clear``, with
  their parameters and an optional ``duration``). They take effect from the first scan
  instant at or after ``at``, scheduled on the plant of the sim driver through its
  ``simulated_plant`` handle (``schedule(events)``, collected by
  :func:`runtime.config.build.build`).

Transport faults (``frames_stop``, ``server_down``, ...) act on a plant served over a wire:
they belong in the simulator's own run, not in an in-process one, and are refused here. In a
SIL run (drivers in ``lockstep``) the plant lives in the simulator: a scenario then holds loop
events only (the simulator's SPEC carries the plant's loads).

Events are applied in time order (file order for equal times). Device events are functions of
simulated time, commands are queued between lockstep chunks, so two runs of the same config
and scenario produce bit-identical trends.

Phases (for metrics): per loop, a new phase starts at each event that concerns it (its set
point, mode, output or tuning; a device event on the sensor that is its PV or on the actuator
that is its OP) and lasts until the next one or the end. A set-point phase reports overshoot
and settling against the step size; other phases are load-type (settling band 2 % of the
peak error), see :mod:`runtime.metrics`.
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.point_config import suggest
from runtime.config.build import Runtime
from runtime.config.loader import ConfigError, Document, Issue, load_yaml
from runtime.config.validate import Config, _show
from runtime.scan import Command
from runtime.scenario_format import LOOP_ACTIONS, ScenarioError, ScenarioEvent, scenario_from_data

__all__ = ["Event", "RunScenario", "SimResult", "empty_scenario", "event_scan",
           "load_scenario", "run_scenario", "schedule_device_events"]


@dataclass(frozen=True)
class Event:
    """One event. ``action``: a loop action or ``load``/``disturbance``/``noise``/``fault``;
    ``value``: its value (the fault kind for a fault); ``loop`` (loop events), ``target`` (the
    signal of a device event), ``sensor`` (= ``target`` when it is a sensor), ``domain``,
    ``params`` and ``duration`` (faults); ``index``: position in the file."""

    at: float
    action: str
    value: Any
    loop: str | None = None
    sensor: str | None = None
    name: str | None = None
    target: str | None = None
    domain: str | None = None
    params: dict = field(default_factory=dict)
    duration: float | None = None
    index: int = 0


@dataclass
class RunScenario:
    """The run scenario of a configuration: a scenario file checked against it. ``events``:
    loop and device events in time order."""

    file: str | None
    description: str
    duration: float | None
    events: list[Event]


def empty_scenario() -> RunScenario:
    return RunScenario(None, "no events", None, [])


def _where(exc_text: str, source: str) -> str:
    """The message of a :class:`~runtime.scenario_format.ScenarioError` without its
    ``SOURCE: events[0].key:`` prefix (the position is given by the issue's mark)."""
    return re.sub(rf"^{re.escape(source)}: (events\[\d+\])?[^:]*?: ", "", exc_text, count=1)


def _key_path(key: str | None) -> tuple:
    return tuple(key.split(".")) if key else ()


def load_scenario(path: str | Path, config: Config) -> RunScenario:
    """Load and check a scenario against ``config``; :class:`ConfigError` with every issue.

    Parsing is :mod:`runtime.scenario_format`'s, event by event so that every bad event is
    reported; positions (file:line:col) come from :func:`runtime.config.loader.load_yaml`.
    """
    doc = load_yaml(path)
    source = str(path)
    issues: list[Issue] = []
    data = doc.data
    if not isinstance(data, dict):
        raise ConfigError([Issue((), "a scenario is a mapping with duration and events "
                                     f"(got {_show(data)})", doc.mark(()))])
    try:
        top = scenario_from_data({k: v for k, v in data.items() if k != "events"}, source)
    except ScenarioError as exc:
        key = _key_path(exc.key)
        raise ConfigError([Issue(key, _where(str(exc), source),
                                 doc.mark(key, key=str(exc).find("unknown key") >= 0))]) from None
    raw = data.get("events", [])
    if raw is None:
        raw = []
    if not isinstance(raw, list):
        raise ConfigError([Issue(("events",), f"must be a list of events (got {_show(raw)})",
                                 doc.mark(("events",)))])
    parsed = []
    for i, ev in enumerate(raw):
        try:
            (e,) = scenario_from_data({"events": [ev]}, source).events
        except ScenarioError as exc:
            p = ("events", i) + _key_path(exc.key)
            msg = _where(str(exc), source)
            _err(issues, doc, p, msg, key="unknown key" in msg)
            continue
        e = dataclasses.replace(e, index=i)
        if top.duration is not None and e.at > top.duration:
            _err(issues, doc, ("events", i, "at"), f"at {e.at:g} s is after the scenario's "
                                                   f"duration {top.duration:g} s")
            continue
        parsed.append(e)
    if issues:
        raise ConfigError(issues)
    events = [ev for ev in (_check(e, config, doc, issues) for e in parsed) if ev is not None]
    if not issues:
        _check_on_devices(events, config, doc, issues)
    if issues:
        raise ConfigError(issues)
    events.sort(key=lambda ev: ev.at)        # stable: file order for equal times
    return RunScenario(source, top.description, top.duration, events)


def _check(e, config: Config, doc: Document, issues: list[Issue]) -> Event | None:
    """An :class:`Event` from a parsed :class:`~runtime.scenario_format.ScenarioEvent`, checked
    against the loops and sim channels of ``config``."""
    p = ("events", e.index)
    if e.action in LOOP_ACTIONS:
        if e.target not in config.loops:
            _err(issues, doc, p + ("loop",), f"no loop named {e.target!r}"
                 + suggest(e.target, config.loops) + f"; loops: {', '.join(config.loops)}")
            return None
        ls = config.loops[e.target].schema
        if e.action == "sp":
            lo = -math.inf if ls.sp_low is None else ls.sp_low
            hi = math.inf if ls.sp_high is None else ls.sp_high
            if not lo <= e.value <= hi:
                _err(issues, doc, p + ("sp",), f"outside the loop's set-point limits "
                                               f"[{lo:g}, {hi:g}] (got {e.value:g})")
        if e.action == "mode" and e.value == "cascade" and ls.sp_source is None \
                and ls.ratio is None:
            _err(issues, doc, p + ("mode",), f"loop {e.target} has no sp_source for cascade")
        if e.action == "ratio":
            if ls.ratio is None:
                _err(issues, doc, p + ("ratio",), f"loop {e.target} has no ratio station")
            elif not ls.ratio.limits[0] <= e.value <= ls.ratio.limits[1]:
                lo, hi = ls.ratio.limits
                _err(issues, doc, p + ("ratio",), f"outside the loop's ratio limits "
                                                  f"[{lo:g}, {hi:g}] (got {e.value:g})")
        return Event(e.at, e.action, e.value, loop=e.target, name=e.name, index=e.index)
    plants = {n: d.plant for n, d in config.drivers.items() if d.plant is not None}
    sensors = {y: n for n, p in plants.items() for y in p.sensors}
    actuators = {u: n for n, p in plants.items() for u in p.actuators}
    if e.domain == "transport":
        _err(issues, doc, p + ("fault",), f"a {e.value} fault acts on a plant served over a "
             "wire (smcrt sim-plant), not on an in-process sim driver")
        return None
    key = "actuator" if e.domain == "actuator" else "sensor"
    known = actuators if key == "actuator" else sensors
    if e.target not in known:
        where = (f"; {key}s: {', '.join(known)}" if known else
                 "; the configuration has no sim driver" + (
                     " (in a lockstep SIL run the plant and its loads live in the "
                     "simulator's SPEC)" if not plants and config.drivers else ""))
        _err(issues, doc, p + (key,), f"no sim channel has the {key} {e.target!r}"
             + suggest(e.target, known) + where)
        return None
    return Event(e.at, e.action, e.value, sensor=e.target if key == "sensor" else None,
                 name=e.name, target=e.target, domain=e.domain, params=dict(e.params),
                 duration=e.duration, index=e.index)


def _check_on_devices(events: list[Event], config: Config, doc: Document,
                      issues: list[Issue]) -> None:
    """What only the device can tell (noise on a sensor without a noise model, a
    disturbance input the plant lacks, a transmitter failure without a 4-20 mA transmitter):
    the events scheduled on a fresh device of each simulated plant (its ``simulated_plant``
    handle's ``fresh()``)."""
    for spec in config.drivers.values():
        if spec.plant is None:
            continue
        signals = set(spec.plant.sensors) | set(spec.plant.actuators)
        mine = [e for e in events if e.target is not None and e.target in signals]
        if not mine:
            continue
        plant = spec.plant.fresh()
        for e in mine:
            try:
                plant.schedule(_device_events([e]))
            except ScenarioError as exc:
                msg = re.sub(r"^[^:]*: events\[\d+\] \(\w+\): ", "", str(exc))
                _err(issues, doc, ("events", e.index, e.action), msg)


def _device_events(events: list[Event], period: float | None = None) -> list[ScenarioEvent]:
    """The format's events of device ``events``, their times moved to the first scan instant
    at or after them when ``period`` is given."""
    out = []
    for e in events:
        at = e.at if period is None else _scan_of(e.at, period) * period
        out.append(ScenarioEvent(e.index, at, e.action, e.target, e.value, dict(e.params),
                                 e.duration, e.domain, e.name))
    return out


def _err(issues, doc: Document, path, msg, key=False):
    issues.append(Issue(tuple(path), msg, doc.mark(path, key=key)))


# ---------------------------------------------------------------------------- running
@dataclass
class SimResult:
    duration: float
    scans: int
    wall_s: float
    phases: dict[str, list[dict]]
    final: dict[str, dict]
    commands: list[dict] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"duration": self.duration, "scans": self.scans, "wall_s": self.wall_s,
                "loops": {n: {"phases": ph, "final": self.final[n]}
                          for n, ph in self.phases.items()},
                "commands": self.commands}


def _scan_of(t: float, period: float) -> int:
    """First scan at or after ``t``: where a load or fault at ``t`` takes effect."""
    return int(math.ceil(t / period - 1e-9))


def _command_scan(t: float, period: float) -> int:
    """First scan strictly after ``t``: a command issued at ``t`` is queued while the scan of
    that instant runs and applied at the start of the next one (as an operator's would be)."""
    return int(math.floor(t / period + 1e-9)) + 1


def event_scan(ev: Event, period: float) -> int:
    """The scan at which ``ev`` takes effect (device events: at or after ``at``; commands:
    strictly after)."""
    return _command_scan(ev.at, period) if ev.action in LOOP_ACTIONS else \
        _scan_of(ev.at, period)


def schedule_device_events(rt: Runtime, scenario: RunScenario,
                           n_total: int | None = None) -> None:
    """Schedule the device events of ``scenario`` (those before scan ``n_total``) on the plant
    of their sim driver (its ``simulated_plant``, :attr:`Runtime.devices`), at the first scan
    instant at or after their time."""
    T = rt.executive.period
    by_driver: dict[str, list[Event]] = {}
    for ev in scenario.events:
        if ev.action in LOOP_ACTIONS:
            continue
        if n_total is not None and event_scan(ev, T) >= n_total:
            continue
        by_driver.setdefault(rt.sensors[ev.target], []).append(ev)
    for name, events in by_driver.items():
        rt.devices[name].schedule(_device_events(events, T))


def run_scenario(rt: Runtime, scenario: RunScenario, duration: float,
                 progress: Callable[[float, float], None] | None = None,
                 chunk_s: float = 10.0) -> SimResult:
    """Run ``rt`` (built on a virtual clock, with ``history=True``) through ``scenario`` for
    ``duration`` s of simulated time: ``round(duration / T)`` scans at ``t = k T``. With
    drivers in lockstep the simulator paces the scans (each read waits for its ack).

    ``progress(t_done, duration)`` is called between chunks of ``chunk_s`` simulated seconds.
    """
    ex = rt.executive
    T = ex.period
    n_total = int(round(duration / T))
    # device events: pure functions of time, scheduled up front on the scan grid
    schedule_device_events(rt, scenario, n_total)
    commands: dict[int, list[Event]] = {}
    for ev in scenario.events:
        k = event_scan(ev, T)
        if k < n_total and ev.action in LOOP_ACTIONS:
            commands.setdefault(k, []).append(ev)
    stops = sorted(set(commands) | set(range(0, n_total, max(1, int(round(chunk_s / T)))))
                   | {n_total})
    w0 = time.perf_counter()
    for k in stops:
        if k > ex.k:
            ex.run(scans=k - ex.k, open_drivers=False, report=False)
            if progress is not None:
                progress(ex.k * T, n_total * T)
        for ev in commands.get(k, ()):
            action = {"sp": "sp", "mode": "mode", "output": "output", "ratio": "ratio",
                      "tuning": "tuning", "ack": "ack"}[ev.action]
            ex.submit(Command(ev.loop, action, ev.value, source="scenario"))
    wall = time.perf_counter() - w0
    return SimResult(n_total * T, ex.scans, wall, loop_phases(rt, scenario, n_total * T),
                     {n: _final(b) for n, b in rt.blocks.items()}, list(ex.command_log))


def _final(b) -> dict:
    """The end state; a value that is not finite (a BAD PV is NaN) is ``None`` (JSON null)."""
    return {"sp": _clean(b.sp), "pv": _clean(b.pv), "op": _clean(b.op), "mode": b.mode.value,
            "quality": b.pv_quality.value, "alarms": b.alarms.active_names()}


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def loop_phases(rt: Runtime, scenario: RunScenario, t_end: float) -> dict[str, list[dict]]:
    """Metrics of every phase of every loop (see the module docstring)."""
    import numpy as np

    from runtime.metrics import phase_metrics

    T = rt.executive.period
    out: dict[str, list[dict]] = {}
    for name, spec in rt.config.loops.items():
        h = rt.history.loops[name]
        t, r, y, u = (np.asarray(h[c], dtype=float) for c in ("t", "sp", "pv", "op"))
        # metrics over the executions with a PV (none before the first good reading)
        ok = np.isfinite(r) & np.isfinite(y) & np.isfinite(u)
        t_all = t
        t, r, y, u = t[ok], r[ok], y[ok], u[ok]
        pv = spec.schema.pv
        sp_prev = spec.schema.initial_sp
        starts: list[tuple[float, str, str, float | None]] = []   # (t, kind, label, step)
        for ev in scenario.events:
            ts = event_scan(ev, T) * T
            if ts >= t_end - 1e-9:
                continue
            if ev.loop == name:
                if ev.action == "sp":
                    step = ev.value - sp_prev
                    label = ev.name or f"sp {sp_prev:g} -> {ev.value:g}"
                    sp_prev = ev.value
                    starts.append((ts, "setpoint" if step != 0 else "load", label,
                                   step or None))
                else:
                    what = ("ack all alarms" if ev.action == "ack" and ev.value is None else
                            f"{ev.action} {ev.value}")
                    starts.append((ts, "load", ev.name or what, None))
            elif ev.target is not None and ev.target in (pv, spec.schema.op):
                what = (f"load {ev.value:g}" if ev.action == "load" else
                        f"fault {ev.value}" if ev.action == "fault" else
                        f"{ev.action} {ev.value}")
                starts.append((ts, "load", ev.name or f"{what} on {ev.target}", None))
        merged: list[list] = []
        for s in starts:          # events at the same scan make one phase
            if merged and abs(merged[-1][0] - s[0]) < 1e-9:
                m = merged[-1]
                m[2] = f"{m[2]} + {s[2]}"
                if s[1] == "setpoint":
                    m[1], m[3] = "setpoint", s[3]
            else:
                merged.append(list(s))
        if not merged or merged[0][0] > 0:
            merged.insert(0, [0.0, "load", "start", None])
        phases = []
        for i, (t0, kind, label, step) in enumerate(merged):
            t1 = merged[i + 1][0] if i + 1 < len(merged) else t_end
            n = int(np.count_nonzero((t >= t0 - 1e-9) & (t < t1 - 1e-9)))
            if n < 2:
                continue
            m = phase_metrics(t, r, y, u, t0, t1, phase=kind, step=step,
                              u_initial=spec.schema.initial_output)
            d = {k: _clean(v) for k, v in m.to_dict().items()}
            d["name"] = label
            if not np.all(ok[(t_all >= t0 - 1e-9) & (t_all < t1 - 1e-9)]):
                d["note"] = "PV not finite in part of the phase (sensor fault)"
            phases.append(d)
        out[name] = phases
    return out
