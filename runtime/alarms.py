"""Alarms of a source (a loop, the runtime), managed after ISA-18.2.

An alarm is a named condition with a state: **active** (the condition, after its delays),
**acknowledged**, **shelved** (until a time), **suppressed** (by the loop's mode) and the scan
time of its last change. What an operator is shown is :meth:`Alarm.annunciated`: active, not
shelved, not suppressed; the condition itself is kept whatever the annunciation, so the block's
logic never depends on it.

* **Priority** (:class:`Priority`: critical, high, medium, low) per alarm name, from
  :data:`DEFAULT_PRIORITY` unless configured; OPC UA severities follow it (:data:`SEVERITY`).
* **On/off delay** (s): the condition must hold ``on_delay`` before the alarm activates and be
  gone ``off_delay`` before it clears (chattering alarms are the first thing ISA-18.2's
  rationalization removes). Needs the set's execution ``period``: a condition not reported
  for more than one period has ended (its caller reports a condition only while it differs
  from the alarm's state).
* **Deadband** on analog limits: a high alarm activates above the limit and clears below
  ``limit - deadband`` (a low alarm mirrors that).
* **Shelving**: an operator removes an alarm from annunciation for at most ``max_shelve`` s
  (a shelved alarm comes back by itself when its time runs out, ISA-18.2 11.6); unshelving
  ends it earlier. Each shelve and unshelve is an event with who did it.
* **Suppression by mode**: alarms named in ``suppress_in_manual`` (default the deviation and
  the output-limited alarms, meaningless while an operator sets the output) are not
  annunciated while the loop is in MANUAL.
* **Acknowledgement**: an activation is unacknowledged until acknowledged; an alarm that
  clears unacknowledged stays listed (``acknowledged`` false) until it is.

Every change (activation, clearance, acknowledgement, shelve, unshelve, suppression) is an
:class:`AlarmEvent` in the bounded event list shared with the executive (which a journal can
follow: :mod:`runtime.alarm_journal`) and a log line (logger ``runtime.alarms``). Times are
the scan clock's seconds (virtual in lockstep runs), never the wall clock.
"""

from __future__ import annotations

import enum
import logging
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field

log = logging.getLogger("runtime.alarms")

__all__ = ["DEFAULT_PRIORITY", "SEVERITY", "Alarm", "AlarmEvent", "AlarmSet", "AlarmSpec",
           "Priority", "SUPPRESS_IN_MANUAL"]


class Priority(str, enum.Enum):
    CRITICAL = "critical"
    HIGH = "high"
    MEDIUM = "medium"
    LOW = "low"


SEVERITY = {Priority.CRITICAL: 900, Priority.HIGH: 700, Priority.MEDIUM: 500,
            Priority.LOW: 300}
"""OPC UA Severity (1..1000) of each priority."""

DEFAULT_PRIORITY = {
    "watchdog": Priority.CRITICAL, "pv_high_high": Priority.HIGH, "pv_low_low": Priority.HIGH,
    "fallback": Priority.HIGH, "bad_pv": Priority.HIGH, "law_fault": Priority.HIGH,
    "pv_high": Priority.MEDIUM, "pv_low": Priority.MEDIUM, "deviation": Priority.MEDIUM,
    "cascade_source_bad": Priority.MEDIUM, "output_limited": Priority.LOW,
    "interface_process": Priority.MEDIUM}
"""Priority of an alarm name unless configured; ``comms:<driver>`` and ``selector:<name>`` (no
loop of an override selector can be selected, :mod:`runtime.selector`) are high, any other
name medium."""

_NONE: frozenset[str] = frozenset()

SUPPRESS_IN_MANUAL = ("deviation", "output_limited")
"""Alarms not annunciated in MANUAL unless configured otherwise."""


def default_priority(name: str) -> Priority:
    if name.startswith(("comms:", "selector:")):
        return Priority.HIGH
    return DEFAULT_PRIORITY.get(name, Priority.MEDIUM)


@dataclass(frozen=True)
class AlarmSpec:
    """How one alarm is managed: ``priority``, ``on_delay`` and ``off_delay`` (s)."""

    priority: Priority = Priority.MEDIUM
    on_delay: float = 0.0
    off_delay: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "priority", Priority(self.priority))
        for key in ("on_delay", "off_delay"):
            v = getattr(self, key)
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"{key} must be >= 0 s, got {v!r}")


@dataclass
class Alarm:
    name: str
    priority: Priority = Priority.MEDIUM
    active: bool = False
    acknowledged: bool = True
    since: float | None = None   # scan time (s) of the last change of ``active``
    message: str = ""
    shelved_until: float | None = None
    shelved_by: str = ""
    suppressed: bool = False
    _pending: float | None = None    # the condition's change has been seen since (s)
    _seen: float = -math.inf         # ... and was last reported at (s)

    @property
    def annunciated(self) -> bool:
        return self.active and self.shelved_until is None and not self.suppressed

    def to_dict(self) -> dict:
        return {"name": self.name, "priority": self.priority.value, "active": self.active,
                "acknowledged": self.acknowledged, "since": self.since,
                "message": self.message, "shelved_until": self.shelved_until,
                "shelved_by": self.shelved_by, "suppressed": self.suppressed,
                "annunciated": self.annunciated}


@dataclass(frozen=True)
class AlarmEvent:
    """``kind``: ``active``, ``cleared``, ``acknowledged``, ``shelved``, ``unshelved``,
    ``suppressed`` or ``unsuppressed``; ``by``: who (a command's source), when an operator.
    Not an alarm's: ``schedule`` (a gain schedule switched sets, :mod:`runtime.gain_schedule`;
    ``alarm`` is "schedule", ``active`` False)."""

    time: float
    source: str
    alarm: str
    active: bool
    message: str
    kind: str = ""
    priority: str = ""
    by: str = ""

    def to_dict(self) -> dict:
        return {"time": self.time, "source": self.source, "alarm": self.alarm,
                "active": self.active, "message": self.message, "kind": self.kind,
                "priority": self.priority, "by": self.by}


class AlarmSet:
    """The alarms of one source. ``set(name, condition, now, message)`` while the condition
    differs from the alarm's state (or every scan).

    Args:
        source: the loop's name (or ``runtime``), in events and logs.
        events: the shared event list (default: a bounded one of its own).
        period: the caller's execution period (s); needed for on/off delays.
        specs: alarm name -> :class:`AlarmSpec` (default: the name's default priority, no
            delay).
        suppress_in_manual: alarm names not annunciated in MANUAL.
        max_shelve: the longest shelving an operator may ask for (s).
    """

    # one set per loop, read on every execution (the active names, shelving and the mode it
    # suppresses for): slots, those first
    __slots__ = ("active", "shelved", "manual", "alarms", "specs", "period", "events", "source",
                 "suppress_in_manual", "max_shelve")

    def __init__(self, source: str, events: deque | None = None, max_events: int = 1000, *,
                 period: float | None = None, specs: Mapping[str, AlarmSpec] | None = None,
                 suppress_in_manual: tuple[str, ...] = SUPPRESS_IN_MANUAL,
                 max_shelve: float = 8 * 3600.0):
        self.source = source
        self.alarms: dict[str, Alarm] = {}
        # names of the active alarms (fast membership), replaced on a change, never mutated:
        # while none is active every set shares the one empty frozenset (no object of its own
        # to read per execution)
        self.active: frozenset[str] = _NONE
        self.events: deque[AlarmEvent] = events if events is not None else deque(maxlen=max_events)
        self.period = period
        self.specs = dict(specs or {})
        if period is None and any(s.on_delay or s.off_delay for s in self.specs.values()):
            raise ValueError(f"{source}: alarm delays need the execution period")
        self.suppress_in_manual = frozenset(suppress_in_manual)
        self.max_shelve = float(max_shelve)
        self.shelved: frozenset[str] = _NONE     # replaced on a change, as ``active``
        self.manual = False

    # -- conditions ---------------------------------------------------------------------------
    def _alarm(self, name: str) -> Alarm:
        alarm = self.alarms.get(name)
        if alarm is None:
            spec = self.specs.get(name)
            alarm = self.alarms[name] = Alarm(
                name, spec.priority if spec else default_priority(name),
                suppressed=self.manual and name in self.suppress_in_manual)
        return alarm

    def set(self, name: str, condition: bool, now: float, message: str = "") -> None:
        alarm = self.alarms.get(name)
        if alarm is None:
            if not condition:
                return
            alarm = self._alarm(name)
        if condition == alarm.active:
            alarm._pending = None
            return
        spec = self.specs.get(name)
        delay = (spec.on_delay if condition else spec.off_delay) if spec else 0.0
        if delay:
            if alarm._pending is None or now - alarm._seen > 1.5 * self.period:
                alarm._pending = now         # a new change (the last one ended unreported)
            alarm._seen = now
            if now - alarm._pending + 1e-9 < delay:
                return
        alarm._pending = None
        alarm.active = condition
        self.active = self.active | {name} if condition else self.active - {name}
        alarm.since = now
        if condition:
            alarm.acknowledged = False
            alarm.message = message
        self._event(alarm, now, "active" if condition else "cleared",
                    message if condition else "cleared")

    def limit_high(self, name: str, value: float, limit: float | None, deadband: float,
                   now: float) -> None:
        """High-limit alarm with deadband; ``limit=None`` disables it."""
        if limit is None:
            return
        active = name in self.active
        cond = value > (limit - deadband if active else limit)
        if cond != active:
            self.set(name, cond, now, f"{value:.6g} > {limit:.6g}")

    def limit_low(self, name: str, value: float, limit: float | None, deadband: float,
                  now: float) -> None:
        if limit is None:
            return
        active = name in self.active
        cond = value < (limit + deadband if active else limit)
        if cond != active:
            self.set(name, cond, now, f"{value:.6g} < {limit:.6g}")

    def is_active(self, name: str) -> bool:
        return name in self.active

    # -- operator actions ---------------------------------------------------------------------
    def acknowledge(self, name: str | None = None, now: float | None = None,
                    by: str = "") -> int:
        """Acknowledge one alarm or all; returns how many changed."""
        n = 0
        for a in self.alarms.values():
            if (name is None or a.name == name) and not a.acknowledged:
                a.acknowledged = True
                n += 1
                if now is not None:
                    self._event(a, now, "acknowledged", "acknowledged", by)
        return n

    def shelve(self, name: str, duration: float, now: float, by: str = "") -> tuple[bool, str]:
        """Remove ``name`` from annunciation for ``duration`` s (at most ``max_shelve``)."""
        try:
            duration = float(duration)
        except (TypeError, ValueError):
            return False, f"shelve duration must be a number of seconds, got {duration!r}"
        if not (0 < duration <= self.max_shelve):
            return False, (f"shelve duration {duration:g} s outside (0, {self.max_shelve:g}] s "
                           "(max_shelve)")
        if name not in self.alarms:
            known = ", ".join(sorted(self.alarms)) or "none raised yet"
            return False, f"no alarm {name!r} on {self.source} (alarms: {known})"
        alarm = self.alarms[name]
        alarm.shelved_until, alarm.shelved_by = now + duration, by
        self.shelved = self.shelved | {name}
        self._event(alarm, now, "shelved", f"shelved for {duration:g} s", by)
        return True, f"{name} shelved for {duration:g} s"

    def unshelve(self, name: str, now: float, by: str = "") -> tuple[bool, str]:
        if name not in self.shelved:
            return False, f"{name!r} on {self.source} is not shelved"
        self._unshelve(self.alarms[name], now, "unshelved", by)
        return True, f"{name} unshelved"

    def _unshelve(self, alarm: Alarm, now: float, message: str, by: str = "") -> None:
        alarm.shelved_until, alarm.shelved_by = None, ""
        self.shelved = self.shelved - {alarm.name}
        self._event(alarm, now, "unshelved", message, by)

    # -- per execution ------------------------------------------------------------------------
    def tick(self, now: float, manual: bool) -> None:
        """Once per execution, cheap: shelving that ran out ends; suppression follows the
        mode (``manual``)."""
        if self.shelved:
            for name in self.shelved:        # (an unshelve replaces the set, not changes it)
                alarm = self.alarms[name]
                if now + 1e-9 >= alarm.shelved_until:
                    self._unshelve(alarm, now, "shelving expired")
        if manual != self.manual:
            self.manual = manual
            for name in self.suppress_in_manual:
                alarm = self.alarms.get(name)
                if alarm is not None and alarm.suppressed != manual:
                    alarm.suppressed = manual
                    self._event(alarm, now, "suppressed" if manual else "unsuppressed",
                                "suppressed in MANUAL" if manual else "annunciated again")

    # -- reading ------------------------------------------------------------------------------
    def _event(self, alarm: Alarm, now: float, kind: str, message: str, by: str = "") -> None:
        self.events.append(AlarmEvent(now, self.source, alarm.name, alarm.active, message, kind,
                                      alarm.priority.value, by))
        if kind == "active":
            log.warning("t=%.3f %s: alarm %s (%s): %s", now, self.source, alarm.name,
                        alarm.priority.value, message)
        else:
            log.info("t=%.3f %s: alarm %s %s%s%s", now, self.source, alarm.name, kind,
                     f" ({message})" if message not in (kind, "cleared", "acknowledged") else "",
                     f" by {by}" if by else "")

    def active_names(self) -> list[str]:
        """The annunciated alarms (active, not shelved, not suppressed), sorted."""
        alarms = self.alarms
        return sorted(n for n in self.active if alarms[n].annunciated)

    def to_dict(self) -> dict:
        return {n: a.to_dict() for n, a in sorted(self.alarms.items())}
