"""Faults injectable into a simulated device at scenario times.

Three domains, each fault a kind plus parameters (units in the table), optionally limited to a
``duration`` (s) after which it clears itself; ``clear`` ends every fault of its target.

Sensor faults (target: a sensor signal name)
--------------------------------------------
=====================  ================================================================  =========
kind                   what the device sends                                             params
=====================  ================================================================  =========
``freeze``             the value and its timestamp stop at the fault instant: ``read``    --
                       returns ``(value, t_frozen)``, which the SimDriver turns into an
                       ageing value (STALE after the point's ``max_age``)
``bias``               measured value + ``value`` (EU)                                  value
``drift``              measured value + ``rate * (t - t_start)`` (EU/s)                  rate
``spike``              measured value + ``value`` (EU) for ``duration`` (default one      value
                       device step)
``nan``                NaN (a float register holding NaN: BAD/DECODE_ERROR)              --
``no_value``           nothing (``None``: BAD/NO_DATA)                                   --
``transmitter_fail``   the transmitter's failure current (NE 43): ``level`` ``low``       level, ma
                       (default, ``fail_low_ma`` <= 3.6 mA) or ``high`` (>= 21 mA), or an
                       explicit ``ma`` (<= 3.6 or >= 21.0 mA); needs a 4-20 mA :class:`~sim_plant.sensors.Transmitter`
=====================  ================================================================  =========

Shifting faults (bias, drift, spike) add up and combine with an output fault (freeze, nan,
no_value, transmitter_fail); a new output fault replaces the previous one.

Actuator faults (target: an actuator signal name)
-------------------------------------------------
``stuck``: the element stays at ``position`` (EU; default where it is) whatever the command.

Transport faults (target: a transport name, e.g. ``modbus`` or ``can``; none: every transport)
------------------------------------------------------------------------------------------------
Not applied by the device: the serving side (``serve_modbus``, ``serve_can``) asks
``device.transport_faults()`` each time it serves and implements them:

* ``frames_stop``: send no frames (CAN) / no responses (Modbus: requests time out);
* ``frames_delay``: delay every frame or response by ``delay`` (s);
* ``server_down``: the Modbus server closes its socket and refuses connections (for CAN: the
  node goes silent, as ``frames_stop``); with ``duration``, it comes back after it.

``device.transport_faults(transport=None)`` returns the active :class:`InjectedFault` objects (kind,
target, params, start, end) whose target is ``transport`` or every transport. ``clear`` with a
transport target ends the faults aimed at that transport; without one, every transport fault.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any
from drivers.scaling import NE43_FAIL_HIGH, NE43_FAIL_LOW

__all__ = ["ACTUATOR_FAULTS", "DOMAINS", "InjectedFault", "SENSOR_FAULTS", "SensorFaults",
           "TRANSPORT_FAULTS", "make_fault"]

# kind -> {param: required}
SENSOR_FAULTS: dict[str, dict[str, bool]] = {
    "freeze": {},
    "bias": {"value": True},
    "drift": {"rate": True},
    "spike": {"value": True},
    "nan": {},
    "no_value": {},
    "transmitter_fail": {"level": False, "ma": False},
    "clear": {},
}
ACTUATOR_FAULTS: dict[str, dict[str, bool]] = {"stuck": {"position": False}, "clear": {}}
TRANSPORT_FAULTS: dict[str, dict[str, bool]] = {
    "frames_stop": {},
    "frames_delay": {"delay": True},
    "server_down": {},
    "clear": {},
}
DOMAINS: dict[str, dict[str, dict[str, bool]]] = {
    "sensor": SENSOR_FAULTS,
    "actuator": ACTUATOR_FAULTS,
    "transport": TRANSPORT_FAULTS,
}
_OUTPUT_KINDS = ("freeze", "nan", "no_value", "transmitter_fail")
_SHIFT_KINDS = ("bias", "drift", "spike")


@dataclass(eq=False)
class InjectedFault:
    """One fault injected into a simulated device: ``domain`` (sensor/actuator/transport),
    ``kind``, ``target`` (signal or transport name; ``None`` for every transport), ``params``,
    ``duration`` (s or ``None``). ``start``/``end`` (device time, s) are set when it is
    applied. Compared by identity."""

    domain: str
    kind: str
    target: str | None
    params: dict[str, Any] = field(default_factory=dict)
    duration: float | None = None
    start: float | None = None
    end: float | None = None


def _number(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where} must be a finite number, got {v!r}")
    return float(v)


def make_fault(domain: str, kind: str, target: str | None, params: Mapping[str, Any] | None = None,
               duration: float | None = None) -> InjectedFault:
    """A checked :class:`InjectedFault`; ``ValueError`` names the offending kind or parameter."""
    if domain not in DOMAINS:
        raise ValueError(f"fault domain must be one of {', '.join(DOMAINS)}, got {domain!r}")
    kinds = DOMAINS[domain]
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
    if kind == "frames_delay" and not params["delay"] > 0:
        raise ValueError(f"fault 'frames_delay' delay must be > 0 s, got {params['delay']}")
    if duration is not None:
        duration = _number(f"fault {kind!r} duration", duration)
        if not duration > 0:
            raise ValueError(f"fault {kind!r} duration must be > 0 s, got {duration}")
        if kind == "clear":
            raise ValueError("fault 'clear' takes no duration")
    if domain != "transport" and target is None:
        raise ValueError(f"{'an' if domain == 'actuator' else 'a'} {domain} fault needs its "
                         "target signal")
    return InjectedFault(domain, kind, target, params, duration)


class SensorFaults:
    """The faults active on one sensor: at most one output fault and any shifting faults."""

    __slots__ = ("output", "shifts", "frozen")

    def __init__(self) -> None:
        self.output: InjectedFault | None = None
        self.shifts: list[InjectedFault] = []
        self.frozen: tuple[float, float] | None = None   # (raw value, time) while frozen

    @property
    def active(self) -> bool:
        return self.output is not None or bool(self.shifts)

    def apply(self, fault: InjectedFault) -> None:
        if fault.kind == "clear":
            self.output, self.shifts, self.frozen = None, [], None
        elif fault.kind in _OUTPUT_KINDS:
            self.output = fault
            self.frozen = None
        else:
            self.shifts.append(fault)

    def remove(self, fault: InjectedFault) -> None:
        if self.output is fault:
            self.output, self.frozen = None, None
        elif fault in self.shifts:
            self.shifts.remove(fault)

    def offset(self, t: float) -> float:
        """Sum of the shifting faults at device time ``t`` (EU)."""
        s = 0.0
        for f in self.shifts:
            if f.kind == "drift":
                s += f.params["rate"] * (t - f.start)  # type: ignore[operator]
            else:
                s += f.params["value"]
        return s
