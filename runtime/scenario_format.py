"""The scenario file format: timed events for the simulated plant and commands for the loops.

One format for both ends: the runtime reads it (``smcrt sim``, :mod:`runtime.config.scenario`
checks it against a configuration) and so does the plant simulator (``smcrt sim-plant``,
:mod:`sim_plant.cli`). It lives here, in a leaf module of ``runtime`` that imports neither the
scan, the blocks nor :mod:`sim_plant`, because both may import it: ``runtime/config`` must not
import the simulator, and the simulator may use runtime modules other than the scan and the
blocks. The format is what a file may say (loop commands, and the fault kinds with their
parameters: :data:`FAULT_DOMAINS`, :func:`check_fault`); what a device does with an event is
the device's (:meth:`sim_plant.device.PlantDevice.plan`).

A scenario file (YAML)::

    description: SP step, load step, noise, a frozen transmitter, a Modbus outage
    duration: 600            # s (optional; every event must lie inside it)
    seed: 7                  # optional: the noise seed the scenario was written for
    events:
      - {at: 0,   loop: tic1, mode: auto}
      - {at: 0,   loop: tic1, sp: 55.0, name: set-point step}
      - {at: 200, sensor: TT1, load: 5.0}                    # % of valve at the plant input
      - {at: 250, sensor: TT1, disturbance: {cold_flow: 1.2}}
      - {at: 300, sensor: TT1, noise: false}
      - {at: 320, sensor: TT1, fault: bias, value: 1.5, duration: 30}
      - {at: 360, sensor: TT1, fault: freeze}
      - {at: 380, sensor: TT1, fault: clear}
      - {at: 400, sensor: TT1, fault: transmitter_fail, level: low, duration: 10}
      - {at: 450, actuator: TV1, fault: stuck, duration: 20}
      - {at: 500, transport: modbus, fault: server_down, duration: 5}

Every event has ``at`` (s since the start, >= 0), an optional ``name``, and exactly one action:

===============  ==============================  =====================================================
action           target key                      value
===============  ==============================  =====================================================
``sp``           ``loop``                        number (PV units)
``mode``         ``loop``                        ``manual`` / ``auto`` / ``cascade``
``output``       ``loop``                        number (OP units; the loop in manual)
``tuning``       ``loop``                        mapping parameter -> number or string
``ack``          ``loop``                        ``true`` (all alarms) or an alarm name
``load``         ``sensor`` (its channel)        load level at the plant input, actuator units
                                                 (absolute, not an increment)
``disturbance``  ``sensor`` (its channel)        mapping of the nonlinear plant's load inputs
                                                 (mixing tank: ``cold_flow``, ``cold_temp``,
                                                 ``hot_temp``; CSTR: ``flow``, ``feed_temp``,
                                                 ``feed_conc``)
``noise``        ``sensor``                      ``true``/``false``, or a number: on with that std (EU)
``fault``        ``sensor``/``actuator``/        a fault kind of :data:`FAULT_DOMAINS` with its
                 ``transport`` (optional: all)   parameters as keys (``value``, ``rate``, ``level``,
                                                 ``ma``, ``position``, ``delay``) and ``duration``
===============  ==============================  =====================================================

Loop events (``sp``, ``mode``, ``output``, ``tuning``, ``ack``) are **not** applied by the
simulator: they go to the runtime through its command path. :meth:`ScenarioFile.commands`
returns them as :class:`LoopCommand` (``at``, ``loop``, ``action``, ``value``: the fields of
``runtime.scan.Command``) in time order; whoever runs the runtime submits each at its time.
Everything else is applied to a device (a :class:`~sim_plant.device.PlantDevice`) by
:func:`schedule` (:meth:`ScenarioFile.apply`; the runtime goes through its sim driver's
``simulated_plant``), which schedules it on the device's step grid (see
:meth:`PlantDevice.at <sim_plant.device.PlantDevice.at>`): the same scenario on the same device
gives the same trajectory whatever reads the device and how often.

Parsing is strict: unknown keys, a missing or second action, a wrong type, an unknown fault
kind or parameter, a duplicate key, an event after ``duration`` are :class:`ScenarioError`
with the event index, the key and the line (``events[3].valu (line 12): unknown key ...``).
Equal times keep file order.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from drivers.point_config import suggest
from drivers.scaling import NE43_FAIL_HIGH, NE43_FAIL_LOW

__all__ = ["ACTIONS", "DEVICE_ACTIONS", "FAULT_DOMAINS", "LOOP_ACTIONS", "LoopCommand",
           "ScenarioError", "ScenarioEvent", "ScenarioFile", "TRANSPORT_OF", "check_fault", "load_scenario",
           "parse_scenario", "scenario_from_data", "schedule"]

# fault kinds by domain, kind -> {param: required} (what each does: :mod:`sim_plant.faults`)
SENSOR_FAULTS: dict[str, dict[str, bool]] = {
    "freeze": {},
    "bias": {"value": True},
    "drift": {"rate": True},
    "spike": {"value": True},
    "nan": {},
    "no_value": {},
    "transmitter_fail": {"level": False, "ma": False},
    "current": {"ma": True},
    "clear": {},
}
ACTUATOR_FAULTS: dict[str, dict[str, bool]] = {"stuck": {"position": False}, "clear": {}}
TRANSPORT_FAULTS: dict[str, dict[str, bool]] = {
    "frames_stop": {},
    "frames_delay": {"delay": True},
    "server_down": {},
    "malformed": {},
    "wrong_dlc": {"dlc": False},
    "remote_frames": {},
    "bus_off": {},
    "clear": {},
}
#: transport faults that only one transport has (the others are the same on every transport)
TRANSPORT_OF: dict[str, str] = {"malformed": "modbus", "wrong_dlc": "can", "remote_frames": "can",
                                "bus_off": "can"}
FAULT_DOMAINS: dict[str, dict[str, dict[str, bool]]] = {
    "sensor": SENSOR_FAULTS,
    "actuator": ACTUATOR_FAULTS,
    "transport": TRANSPORT_FAULTS,
}
LOOP_ACTIONS = ("sp", "mode", "output", "ratio", "tuning", "ack")
DEVICE_ACTIONS = ("load", "disturbance", "noise", "fault")
ACTIONS = LOOP_ACTIONS + DEVICE_ACTIONS
MODES = ("manual", "auto", "cascade")
_TOP_KEYS = ("description", "duration", "seed", "events")
_COMMON = ("at", "name")
_FAULT_PARAMS = sorted({p for kinds in FAULT_DOMAINS.values() for spec in kinds.values()
                        for p in spec})
_FAULT_KINDS = {k: d for d, kinds in FAULT_DOMAINS.items() for k in kinds if k != "clear"}


class ScenarioError(ValueError):
    """A scenario that does not parse or does not fit the device. ``index``: the event's
    index (``None`` for top-level problems); ``key``: the offending key or ``None``."""

    def __init__(self, message: str, index: int | None = None, key: str | None = None):
        super().__init__(message)
        self.index = index
        self.key = key


@dataclass(frozen=True)
class LoopCommand:
    """A command for the runtime: submit ``runtime.scan.Command(loop, action, value)`` at
    ``at`` (s)."""

    at: float
    loop: str
    action: str
    value: Any
    index: int
    name: str | None = None


@dataclass(frozen=True)
class ScenarioEvent:
    """A parsed event: ``action`` one of :data:`ACTIONS`; ``target`` the loop, sensor,
    actuator or transport name (``None``: every transport); ``value`` the action's value (the
    fault kind for a fault); ``params`` the fault parameters; ``domain`` the fault domain."""

    index: int
    at: float
    action: str
    target: str | None
    value: Any
    params: Mapping[str, Any] = field(default_factory=dict)
    duration: float | None = None
    domain: str | None = None
    name: str | None = None


class _Lines:
    """Line numbers of the events and their keys, from the YAML node tree."""

    def __init__(self, root: yaml.Node | None) -> None:
        self.events: list[int] = []
        self.keys: list[dict[str, int]] = []
        self.top: dict[str, int] = {}
        self.duplicate: tuple[int | None, str, int] | None = None
        if not isinstance(root, yaml.MappingNode):
            return
        self._scan(root, None)
        for k, v in root.value:
            if isinstance(k, yaml.ScalarNode):
                self.top[k.value] = k.start_mark.line + 1
                if k.value == "events" and isinstance(v, yaml.SequenceNode):
                    for i, item in enumerate(v.value):
                        self.events.append(item.start_mark.line + 1)
                        keys: dict[str, int] = {}
                        if isinstance(item, yaml.MappingNode):
                            self._scan(item, i)
                            for kk, _ in item.value:
                                if isinstance(kk, yaml.ScalarNode):
                                    keys.setdefault(kk.value, kk.start_mark.line + 1)
                        self.keys.append(keys)

    def _scan(self, node: yaml.MappingNode, index: int | None) -> None:
        seen: set[str] = set()
        for k, _ in node.value:
            if isinstance(k, yaml.ScalarNode):
                if k.value in seen and self.duplicate is None:
                    self.duplicate = (index, k.value, k.start_mark.line + 1)
                seen.add(k.value)

    def where(self, index: int | None, key: str | None) -> str:
        if index is None:
            line = self.top.get(key or "")
            return f"{key}" + (f" (line {line})" if line else "")
        line = None
        if index < len(self.keys):
            line = self.keys[index].get(key or "") or self.events[index]
        path = f"events[{index}]" + (f".{key}" if key else "")
        return path + (f" (line {line})" if line else "")


@dataclass(frozen=True)
class ScenarioFile:
    """A parsed scenario file (see the module docstring)."""

    events: tuple[ScenarioEvent, ...]
    description: str = ""
    duration: float | None = None
    seed: int | None = None
    source: str = "<scenario>"

    def commands(self) -> list[LoopCommand]:
        """The loop events, in time order, for the runtime's command path."""
        return [LoopCommand(e.at, e.target, e.action,  # type: ignore[arg-type]
                            e.value, e.index, e.name)
                for e in self.events if e.action in LOOP_ACTIONS]

    def device_events(self) -> list[ScenarioEvent]:
        return [e for e in self.events if e.action in DEVICE_ACTIONS]

    def apply(self, device) -> None:
        """:func:`schedule` the device events on ``device``."""
        schedule(self.device_events(), device, self.source)


def schedule(events, device, source: str = "<scenario>") -> None:
    """Check every device event of ``events`` against ``device`` (its ``plan(event)``: the
    change to make, or ``ValueError`` when it does not fit) and schedule each at its time
    (``device.at(t, fn)``); :class:`ScenarioError` with the event index if one does not fit,
    nothing is scheduled then. :class:`sim_plant.device.PlantDevice` is such a device."""
    plans = []
    for e in events:
        try:
            plans.append((e.at, device.plan(e)))
        except ValueError as exc:
            raise ScenarioError(f"{source}: events[{e.index}] ({e.action}): {exc}",
                                e.index) from None
    for at, fn in plans:
        device.at(at, fn)


def _number(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where} must be a finite number, got {v!r}")
    return float(v)


def check_fault(domain: str, kind: str, target: str | None,
                params: Mapping[str, Any] | None = None, duration: float | None = None
                ) -> tuple[dict[str, Any], float | None]:
    """``(params, duration)`` of a fault, checked and normalised (numbers as floats);
    ``ValueError`` names the offending kind or parameter."""
    if domain not in FAULT_DOMAINS:
        raise ValueError(f"fault domain must be one of {', '.join(FAULT_DOMAINS)}, "
                         f"got {domain!r}")
    kinds = FAULT_DOMAINS[domain]
    if kind not in kinds:
        raise ValueError(f"unknown {domain} fault {kind!r}; kinds: {', '.join(kinds)}")
    spec = kinds[kind]
    params = dict(params or {})
    unknown = sorted(set(params) - set(spec))
    if unknown:
        raise ValueError(f"{domain} fault {kind!r} takes no parameter {unknown[0]!r}"
                         + (f" (parameters: {', '.join(spec)})" if spec else ""))
    for p, required in spec.items():
        if required and p not in params:
            raise ValueError(f"{domain} fault {kind!r} needs {p!r}")
    for p, v in params.items():
        if p == "level":
            if v not in ("low", "high"):
                raise ValueError(f"fault {kind!r} level must be 'low' or 'high', got {v!r}")
        else:
            params[p] = _number(f"fault {kind!r} {p}", v)
    if kind == "transmitter_fail" and "level" in params and "ma" in params:
        raise ValueError("fault 'transmitter_fail': give level or ma, not both")
    if kind == "transmitter_fail" and "ma" in params \
            and not (0.0 <= params["ma"] <= NE43_FAIL_LOW or NE43_FAIL_HIGH <= params["ma"] < 30.0):
        raise ValueError(f"fault 'transmitter_fail' ma must be in [0, {NE43_FAIL_LOW}] or "
                         f"[{NE43_FAIL_HIGH}, 30) mA (NE 43 failure signal), got {params['ma']}")
    if kind == "current" and not 0.0 <= params["ma"] < 30.0:
        raise ValueError(f"fault 'current' ma must be in [0, 30) mA, got {params['ma']}")
    if kind == "frames_delay" and not params["delay"] > 0:
        raise ValueError(f"fault 'frames_delay' delay must be > 0 s, got {params['delay']}")
    if kind == "wrong_dlc" and "dlc" in params and params["dlc"] not in range(0, 8):
        raise ValueError(f"fault 'wrong_dlc' dlc must be a whole number of bytes in 0..7 (shorter "
                         f"than a classic frame), got {params['dlc']:g}")
    if "dlc" in params:
        params["dlc"] = int(params["dlc"])
    only = TRANSPORT_OF.get(kind) if domain == "transport" else None
    if only is not None and target is not None and target != only:
        raise ValueError(f"fault {kind!r} is a {only} fault: its target must be {only!r} (or none), "
                         f"got {target!r}")
    if duration is not None:
        duration = _number(f"fault {kind!r} duration", duration)
        if not duration > 0:
            raise ValueError(f"fault {kind!r} duration must be > 0 s, got {duration}")
        if kind == "clear":
            raise ValueError("fault 'clear' takes no duration")
    if domain != "transport" and target is None:
        raise ValueError(f"{'an' if domain == 'actuator' else 'a'} {domain} fault needs its "
                         "target signal")
    return params, duration


def _num(v: Any, where: str, lo: float | None = None) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(f"{where}: must be a finite number, got {v!r}")
    if lo is not None and v < lo:
        raise ScenarioError(f"{where}: must be >= {lo:g}, got {v!r}")
    return float(v)


def _name(v: Any, where: str) -> str:
    if not isinstance(v, str) or not v:
        raise ScenarioError(f"{where}: must be a non-empty name, got {v!r}")
    return v


def _event(i: int, ev: Any, lines: _Lines, source: str) -> ScenarioEvent:
    def err(key: str | None, msg: str) -> ScenarioError:
        return ScenarioError(f"{source}: {lines.where(i, key)}: {msg}", i, key)

    if not isinstance(ev, Mapping):
        raise err(None, f"an event is a mapping with 'at' and one action, got {ev!r}")
    for k in ev:
        if not isinstance(k, str):
            raise err(None, f"keys must be names, got {k!r}")
    given = [a for a in ACTIONS if a in ev]
    if not given:
        unknown = [k for k in ev if k not in ACTIONS and k not in _COMMON
                   and k not in ("loop", "sensor", "actuator", "transport", "duration")
                   and k not in _FAULT_PARAMS]
        hint = suggest(unknown[0], ACTIONS) if unknown else ""
        raise err(unknown[0] if unknown else None,
                  f"no action{hint}; an event needs exactly one of {', '.join(ACTIONS)}")
    if len(given) > 1:
        raise err(given[1], f"a second action ({', '.join(given)}); an event has exactly one")
    action = given[0]
    if "at" not in ev:
        raise err(None, "missing 'at' (s)")
    try:
        at = _num(ev["at"], "at", 0.0)
    except ScenarioError as exc:
        raise err("at", str(exc).split(": ", 1)[1]) from None
    name = ev.get("name")
    if name is not None and not isinstance(name, str):
        raise err("name", f"must be a string, got {name!r}")
    v = ev[action]

    def check_keys(allowed) -> None:
        for k in ev:
            if k not in allowed:
                raise err(k, f"unknown key for a {action} event{suggest(k, allowed)}; "
                             f"keys: {', '.join(allowed)}")

    def target(key: str) -> str:
        if key not in ev:
            raise err(None, f"a {action} event needs {key!r}")
        try:
            return _name(ev[key], key)
        except ScenarioError as exc:
            raise err(key, str(exc).split(": ", 1)[1]) from None

    def number(value: Any, key: str, lo: float | None = None) -> float:
        try:
            return _num(value, key, lo)
        except ScenarioError as exc:
            raise err(key, str(exc).split(": ", 1)[1]) from None

    if action in LOOP_ACTIONS:
        check_keys(_COMMON + ("loop", action))
        loop = target("loop")
        if action in ("sp", "output", "ratio"):
            v = number(v, action)
        elif action == "mode":
            if v not in MODES:
                raise err("mode", f"must be one of {', '.join(MODES)}, got {v!r}"
                          + suggest(str(v), MODES))
        elif action == "tuning":
            if not isinstance(v, Mapping) or not v:
                raise err("tuning", f"must be a non-empty mapping parameter -> value, got {v!r}")
            for tk, tv in v.items():
                if not isinstance(tk, str) or isinstance(tv, bool) or not isinstance(
                        tv, (int, float, str)):
                    raise err("tuning", f"parameter {tk!r}: a number or a string, got {tv!r}")
            v = dict(v)
        else:  # ack
            if v is True:
                v = None
            elif not isinstance(v, str) or not v:
                raise err("ack", f"use ack: true or ack: ALARM_NAME, got {v!r}")
        return ScenarioEvent(i, at, action, loop, v, name=name)

    if action in ("load", "disturbance", "noise"):
        check_keys(_COMMON + ("sensor", action))
        sensor = target("sensor")
        if action == "load":
            v = number(v, "load")
        elif action == "disturbance":
            if not isinstance(v, Mapping) or not v:
                raise err("disturbance", f"must be a non-empty mapping input -> value, got {v!r}")
            v = {str(k): number(x, f"disturbance.{k}") for k, x in v.items()}
        elif not isinstance(v, bool):
            v = number(v, "noise", 0.0)
        return ScenarioEvent(i, at, action, sensor, v, name=name)

    # fault
    if not isinstance(v, str):
        raise err("fault", f"must be a fault kind, got {v!r}")
    targets = [k for k in ("sensor", "actuator", "transport") if k in ev]
    if len(targets) > 1:
        raise err(targets[1], f"a fault has one target, got {', '.join(targets)}")
    if v == "clear":
        if not targets:
            raise err(None, "a clear fault needs 'sensor', 'actuator' or 'transport'")
        domain = targets[0]
    elif v in _FAULT_KINDS:
        domain = _FAULT_KINDS[v]
        if domain != "transport" and targets != [domain]:
            raise err(targets[0] if targets else None,
                      f"a {v} fault is {'an' if domain == 'actuator' else 'a'} {domain} "
                      f"fault: it needs {domain!r}"
                      + (f", not {targets[0]!r}" if targets else ""))
        if domain == "transport" and targets not in ([], ["transport"]):
            raise err(targets[0], f"a {v} fault is a transport fault: use 'transport' or "
                                  "no target (every transport)")
    else:
        raise err("fault", f"unknown fault {v!r}{suggest(v, list(_FAULT_KINDS) + ['clear'])}; "
                           f"kinds: {', '.join(list(_FAULT_KINDS) + ['clear'])}")
    spec = FAULT_DOMAINS[domain][v]
    check_keys(_COMMON + ("fault", domain) + (("duration",) if v != "clear" else ())
               + tuple(spec))
    tgt = target(domain) if domain in ev else None
    params = {p: ev[p] for p in spec if p in ev}
    duration = ev.get("duration")
    try:
        params, duration = check_fault(domain, v, tgt, params, duration)
    except ValueError as exc:
        bad = next((k for k in list(params) + ["duration"] if f"{k}" in str(exc)), "fault")
        raise err(bad, str(exc)) from None
    return ScenarioEvent(i, at, "fault", tgt, v, params, duration, domain, name)


def scenario_from_data(data: Any, source: str = "<scenario>", lines: _Lines | None = None
                       ) -> ScenarioFile:
    """A :class:`ScenarioFile` from already-loaded YAML data."""
    lines = lines or _Lines(None)

    def top(key: str, msg: str) -> ScenarioError:
        return ScenarioError(f"{source}: {lines.where(None, key)}: {msg}", None, key)

    if not isinstance(data, Mapping):
        raise ScenarioError(f"{source}: a scenario is a mapping with 'events', got {data!r}")
    for k in data:
        if k not in _TOP_KEYS:
            raise top(str(k), f"unknown key{suggest(str(k), _TOP_KEYS)}; keys: "
                              f"{', '.join(_TOP_KEYS)}")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise top("description", f"must be a string, got {desc!r}")
    duration = data.get("duration")
    if duration is not None:
        if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not (
                math.isfinite(duration) and duration > 0):
            raise top("duration", f"must be a number > 0 (s), got {duration!r}")
        duration = float(duration)
    seed = data.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise top("seed", f"must be an integer >= 0, got {seed!r}")
    events = data.get("events", [])
    if not isinstance(events, list):
        raise top("events", f"must be a list of events, got {events!r}")
    parsed = [_event(i, e, lines, source) for i, e in enumerate(events)]
    if duration is not None:
        for e in parsed:
            if e.at > duration:
                raise ScenarioError(f"{source}: {lines.where(e.index, 'at')}: at {e.at:g} s is "
                                    f"after the scenario's duration {duration:g} s",
                                    e.index, "at")
    parsed.sort(key=lambda e: e.at)   # stable: file order for equal times
    return ScenarioFile(tuple(parsed), desc, duration, seed, source)


def parse_scenario(text: str, source: str = "<scenario>") -> ScenarioFile:
    """A :class:`ScenarioFile` from YAML text."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{source}: not valid YAML: {exc}") from None
    lines = _Lines(root)
    if lines.duplicate is not None:
        i, key, line = lines.duplicate
        where = f"events[{i}].{key}" if i is not None else key
        raise ScenarioError(f"{source}: {where} (line {line}): duplicate key", i, key)
    return scenario_from_data(data if data is not None else {}, source, lines)


def load_scenario(path: str | Path) -> ScenarioFile:
    """A :class:`ScenarioFile` from a YAML file."""
    p = Path(path)
    return parse_scenario(p.read_text(encoding="utf-8"), str(p))
