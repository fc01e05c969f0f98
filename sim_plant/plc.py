"""A simulated PLC fallback in front of the plant: it takes a loop over while the runtime is down.

What a PLC programmer writes beside a supervisory controller, per loop (``docs/plc-handover.md``
has the structured-text version), run every ``cycle`` s of device time:

1. **Heartbeat watch.** The runtime writes a counter (``heartbeat``) with its outputs every
   scan. The heartbeat is *alive* while it changed within the last ``heartbeat_timeout`` s.
2. **Selector.** ``RUNTIME``: the actuator gets the runtime's output register
   (``runtime_output``); the PLC's PI follows it (velocity form: it has no integral state to
   initialize, so taking over is bumpless by construction). When the heartbeat is not alive
   the PLC takes over: state ``PLC``, its PI runs on ``pv`` from the actuator's last value,
   at its own set point (``sp``, default: the PV at the takeover). The PLC starts in ``PLC``
   (no heartbeat seen yet) from ``initial_output``.
3. **Hand-back** (the rule a PLC programmer would write: prove the runtime is back, then make
   it match before switching). In ``PLC``, once the heartbeat has changed ``handback_beats``
   times in a row without going stale, the PLC freezes its output (state ``HANDBACK``) and
   waits until the runtime's output register equals it within ``handback_tolerance``
   (actuator units): the runtime sees ``in_control`` = 1 and writes the ``track`` value back,
   so the match comes one or two runtime scans later. Then the actuator switches to the
   runtime's output (state ``RUNTIME``): the step at the switch is at most
   ``handback_tolerance``. No match within ``handback_timeout`` s (a runtime that does not
   track: in MANUAL after a watchdog trip, outside its limits) and the PLC resumes its PI and
   starts counting heartbeats again; a heartbeat that goes stale during the wait, likewise.
4. **Published** (sensor signals the runtime reads as inputs): ``track`` = the actuator
   command the PLC selected (the final element's actual output), ``in_control`` = 1 in
   ``PLC`` and ``HANDBACK``, 0 in ``RUNTIME``.

Values are the registers' raw values (give the points no scaling, or the same units on both
ends). Every transition is logged (WARNING, logger ``sim_plant.plc``) with the time and the
values, and kept in :attr:`FallbackPlc.events`.

SPEC (``plc:``, a list, one entry per loop; see :class:`PlcSchema`)::

    plc:
      - {heartbeat: hb, runtime_output: u, pv: y, track: plc_u, in_control: plc_active,
         heartbeat_timeout: 1.0, kp: 2.0, ti: 3.0, out_low: 0, out_high: 100}
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError

from drivers.base import ConfigKeyError
from drivers.point_config import ConfigModel, Name, Num, Seconds

log = logging.getLogger("sim_plant.plc")

__all__ = ["FallbackPlc", "PlcDevice", "PlcSchema", "plc_device"]

RUNTIME, PLC, HANDBACK = "RUNTIME", "PLC", "HANDBACK"


class PlcSchema(ConfigModel):
    """One loop's fallback PLC. Times in s of device time; outputs in actuator (raw) units."""

    heartbeat: Name                     # actuator signal: the runtime's heartbeat register
    runtime_output: Name                # actuator signal: the runtime's loop output register
    actuator: Name | None = None        # the plant's actuator signal (default runtime_output)
    pv: Name                            # sensor signal the PLC's PI measures
    track: Name                         # sensor signal published: the selected output
    in_control: Name                    # sensor signal published: 1 while the PLC drives
    heartbeat_timeout: Seconds = 1.0
    cycle: Seconds = 0.05
    sp: Num | None = None               # default: the PV at the takeover
    kp: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    ti: Seconds
    process_gain_sign: Literal[1, -1] = 1   # +1: PV rises when the output rises
    out_low: Num = 0.0
    out_high: Num = 100.0
    initial_output: Num = 0.0
    handback_beats: Annotated[int, Field(ge=1)] = 5
    handback_tolerance: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 0.01
    handback_timeout: Seconds = 5.0


class FallbackPlc:
    """The logic of one :class:`PlcSchema` (pure: no I/O; the device wrapper feeds it)."""

    def __init__(self, cfg: PlcSchema):
        if not cfg.out_low < cfg.out_high:
            raise ConfigKeyError(("out_high",), f"must be > out_low ({cfg.out_low:g})")
        if not cfg.out_low <= cfg.initial_output <= cfg.out_high:
            raise ConfigKeyError(("initial_output",), "must be within [out_low, out_high]")
        self.cfg = cfg
        self.actuator = cfg.actuator or cfg.runtime_output
        self.state = PLC
        self.out = float(cfg.initial_output)   # the selected output (what the actuator gets)
        self.sp = cfg.sp
        self.heartbeat: float | None = None    # latest value written by the runtime
        self.runtime_output: float | None = None
        self._seen: float | None = None
        self._changed_at: float | None = None
        self._beats = 0
        self._e_prev: float | None = None
        self._since = 0.0
        self.events: list[tuple[float, str, str]] = []

    def _event(self, t: float, state: str, text: str) -> None:
        self.events.append((t, state, text))
        log.warning("plc %s: t=%.3f %s: %s", self.actuator, t, state, text)

    def _clamp(self, v: float) -> float:
        return min(self.cfg.out_high, max(self.cfg.out_low, v))

    def step(self, t: float, pv: float | None) -> float:
        """One PLC cycle at device time ``t`` with the PV; returns the selected output."""
        c = self.cfg
        hb = self.heartbeat
        if hb is not None and hb != self._seen:
            self._seen, self._changed_at = hb, t
            self._beats += 1
        alive = self._changed_at is not None and t - self._changed_at < c.heartbeat_timeout
        if not alive:
            self._beats = 0
        good_pv = pv is not None and math.isfinite(pv)
        if self.state == RUNTIME:
            u = self.runtime_output
            if not alive:
                self.state = PLC
                self.sp = c.sp if c.sp is not None else pv
                self._e_prev = None
                self._event(t, PLC, f"heartbeat unchanged for {c.heartbeat_timeout:g} s: PLC "
                                    f"in control from output {self.out:.9g} (sp {self.sp})")
            elif u is not None and math.isfinite(u):
                self.out = u
        elif self.state == HANDBACK:
            u = self.runtime_output
            if not alive:
                self.state = PLC
                self._event(t, PLC, "heartbeat stale again during the hand-back: PLC keeps "
                                    "control")
            elif u is not None and abs(u - self.out) <= c.handback_tolerance:
                self._event(t, RUNTIME, f"runtime output {u:.9g} matches the PLC's "
                                        f"{self.out:.9g}: control handed back")
                self.state = RUNTIME
                self.out = u
            elif t - self._since > c.handback_timeout:
                self.state = PLC
                self._beats = 0
                self._event(t, PLC, f"hand-back refused: runtime output {u!r} did not reach "
                                    f"{self.out:.9g} within {c.handback_timeout:g} s")
        if self.state == PLC:
            if self.sp is None and good_pv:
                self.sp = pv                        # started without a heartbeat
            if good_pv and self.sp is not None:
                e = c.process_gain_sign * (self.sp - pv)
                if self._e_prev is not None:
                    self.out = self._clamp(self.out + c.kp * ((e - self._e_prev)
                                                              + c.cycle / c.ti * e))
                self._e_prev = e
            if alive and self._beats >= c.handback_beats:
                self.state = HANDBACK
                self._since = t
                self._e_prev = None
                self._event(t, HANDBACK, f"{self._beats} heartbeats: output frozen at "
                                         f"{self.out:.9g}, waiting for the runtime to match")
        return self.out

    @property
    def in_control(self) -> float:
        return 0.0 if self.state == RUNTIME else 1.0


class PlcDevice:
    """A device with fallback PLCs between the runtime's registers and the plant: the
    duck-typed device interface (``advance_to``, ``read``, ``write``) of the wrapped
    ``device``; everything else (``at``, ``transport_faults``, scenarios) is the device's."""

    def __init__(self, device: Any, plcs: Iterable[FallbackPlc], cycle: float):
        self.device = device
        self.plcs = list(plcs)
        self.cycle = float(cycle)
        self._k = 0                     # PLC cycles done
        self._own = {}
        for p in self.plcs:
            self._own[p.cfg.track] = (p, "track")
            self._own[p.cfg.in_control] = (p, "in_control")

    def __getattr__(self, name: str) -> Any:
        return getattr(self.device, name)

    def write(self, values: Mapping[str, float]) -> None:
        rest = dict(values)
        for p in self.plcs:
            if p.cfg.heartbeat in rest:
                p.heartbeat = float(rest.pop(p.cfg.heartbeat))
            if p.cfg.runtime_output in rest:
                p.runtime_output = float(rest.pop(p.cfg.runtime_output))
        if rest:
            self.device.write(rest)

    def advance_to(self, t: float) -> None:
        while (self._k + 1) * self.cycle <= t + 1e-12:
            self._k += 1
            tc = self._k * self.cycle
            self.device.advance_to(tc)
            pvs = self.device.read([p.cfg.pv for p in self.plcs])
            for p in self.plcs:
                pv = pvs.get(p.cfg.pv)
                if isinstance(pv, tuple):
                    pv = pv[0]
                self.device.write({p.actuator: p.step(tc, pv)})
        self.device.advance_to(t)

    def read(self, names: Iterable[str]) -> dict:
        names = list(names)
        out = dict(self.device.read([n for n in names if n not in self._own]))
        for n in names:
            if n in self._own:
                p, what = self._own[n]
                out[n] = p.out if what == "track" else p.in_control
        return out


def plc_device(device: Any, section: Any) -> PlcDevice:
    """``device`` behind the fallback PLCs of a SPEC's ``plc`` list;
    :class:`~drivers.base.ConfigKeyError` (path within the list) when it is refused."""
    if not isinstance(section, list) or not section:
        raise ConfigKeyError((), "must be a list of fallback PLCs, one per loop")
    plcs = []
    for i, body in enumerate(section):
        try:
            cfg = PlcSchema.model_validate(body)
        except ValidationError as exc:
            err = exc.errors()[0]
            loc = tuple(err["loc"])
            msg = err["msg"]
            if err["type"] == "extra_forbidden":
                msg = "unknown key of a fallback PLC; keys: " + ", ".join(PlcSchema.model_fields)
            raise ConfigKeyError((i,) + loc, msg) from None
        try:
            plcs.append(FallbackPlc(cfg))
        except ConfigKeyError as exc:
            raise exc.within(i) from None
    cycles = {p.cfg.cycle for p in plcs}
    if len(cycles) > 1:
        raise ConfigKeyError((1, "cycle"), "every fallback PLC of a device runs at one cycle")
    names = [n for p in plcs for n in (p.cfg.track, p.cfg.in_control)]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ConfigKeyError((), f"published signals used twice: {sorted(dup)}")
    return PlcDevice(device, plcs, cycles.pop())
