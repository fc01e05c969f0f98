"""Faults injectable into a simulated device at scenario times.

Three domains, each fault a kind plus parameters (units in the table), optionally limited to a
``duration`` (s) after which it clears itself; ``clear`` ends every fault of its target.
The kinds and their parameters are the scenario format's
(:data:`runtime.scenario_format.FAULT_DOMAINS`, checked by
:func:`runtime.scenario_format.check_fault`); this module is what they do on a device.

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
``current``            the loop current ``ma`` (mA, [0, 30)) whatever is measured: a     ma
                       transmitter whose output stage went wrong; between 3.6 and 3.8 mA
                       or 20.5 and 21 mA it is neither measurement nor failure (NE 43:
                       OUT_OF_RANGE); needs a 4-20 mA transmitter
=====================  ================================================================  =========

Shifting faults (bias, drift, spike) add up and combine with an output fault (freeze, nan,
no_value, transmitter_fail, current); a new output fault replaces the previous one.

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
  node goes silent, as ``frames_stop``); with ``duration``, it comes back after it;
* ``malformed`` (Modbus only): every read reply carries one register fewer than asked, in a
  frame that is otherwise well formed (byte count and MBAP length agree with it);
* ``wrong_dlc`` (CAN only): every sensor frame is cut to ``dlc`` bytes (default 4);
* ``remote_frames`` (CAN only): a remote (RTR) frame on each sensor frame's id before each
  data frame; the data frames go on as usual;
* ``bus_off`` (CAN only): the controller's view of a bus that went down: an error frame
  ``CAN_ERR_BUSOFF`` when the fault starts, no frame while it lasts, ``CAN_ERR_RESTARTED``
  when it ends (on a real bus the runtime's own controller reports these).

``device.transport_faults(transport=None)`` returns the active :class:`InjectedFault` objects
(kind, target, params, start, end) whose target is ``transport`` or every transport. ``clear``
with a transport target ends the faults aimed at that transport; without one, every transport
fault.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from runtime.scenario_format import check_fault

__all__ = ["InjectedFault", "SensorFaults", "make_fault"]

_OUTPUT_KINDS = ("freeze", "nan", "no_value", "transmitter_fail", "current")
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


def make_fault(domain: str, kind: str, target: str | None, params: Mapping[str, Any] | None = None,
               duration: float | None = None) -> InjectedFault:
    """A checked :class:`InjectedFault` (:func:`runtime.scenario_format.check_fault`);
    ``ValueError`` names the offending kind or parameter."""
    return InjectedFault(domain, kind, target, *check_fault(domain, kind, target, params, duration))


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
