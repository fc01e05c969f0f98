"""The runtime's heartbeat: a point the scan writes with the loop outputs, for a PLC to watch.

A PLC that takes a loop over while the runtime is down (``docs/plc-handover.md``) needs to know
the runtime *scans*: a register that keeps changing as long as, and only as long as, the scan
runs. Configured per driver in the ``heartbeat`` section::

    heartbeat:
      plc:                  # a driver with outputs (any kind)
        output: hb          # one of its output points (no loop writes it, no safe_value)
        kind: counter       # counter (0, 1, ... modulo-1, 0, ...) or toggle (0, 1, 0, ...)
        every: 1            # scans per change (integer >= 1)
        modulo: 65536       # counter only; default: the point's register range (uint16 65536)

The value is put into the driver's output image by the scan thread, just before the output
phase, so it goes out in the *same* ``write_outputs`` call as the loop outputs (for Modbus, in
the same request when the registers are contiguous). Nothing else writes it: a scan that
stalls (a hung driver, SIGSTOP) or a runtime that stops stops the heartbeat, which is the
point. The stop path (``write_safe_state``) does not write it either. A failed write is the
point's quality in the scan's write results and :meth:`Heartbeat.status` (``smcrt status``
``heartbeats``), and a warning at most once a minute of scan time with the count; it never
touches the loops.
"""

from __future__ import annotations

import logging
from typing import Annotated, Literal

from pydantic import Field

from drivers.base import Sample
from drivers.point_config import ConfigModel, Name, suggest
from drivers.quality import Quality

log = logging.getLogger("runtime.heartbeat")

__all__ = ["Heartbeat", "HeartbeatSchema", "check_heartbeats", "heartbeats_from_config"]

#: the values a register of each Modbus encoding holds exactly (a counter wraps there)
ENCODING_RANGE = {"uint16": 1 << 16, "int16": 1 << 15, "uint32": 1 << 32, "int32": 1 << 31,
                  "float32": 1 << 24, "float64": 1 << 53}
DEFAULT_MODULO = 1 << 16
LOG_EVERY_S = 60.0


class HeartbeatSchema(ConfigModel):
    """One driver's heartbeat (see the module docstring)."""

    output: Name
    kind: Literal["counter", "toggle"] = "counter"
    every: Annotated[int, Field(ge=1)] = 1
    modulo: Annotated[int, Field(ge=2)] | None = None


def _point(section: dict, name: str) -> dict | None:
    for p in section.get("outputs") or ():
        if isinstance(p, dict) and p.get("name") == name:
            return p
    return None


def check_heartbeats(section: dict[str, HeartbeatSchema], drivers: dict, loops: dict
                     ) -> list[tuple[tuple, str, bool]]:
    """The refusals of a validated ``heartbeat`` section against the drivers
    (:class:`~runtime.config.validate.DriverSpec` by name) and the loops (schemas by name):
    ``(path within the section, message, at_key)``."""
    issues = []
    writers = {s.op: n for n, s in loops.items()}
    for dname, hb in section.items():
        d = drivers.get(dname)
        if d is None:
            issues.append(((dname,), f"no driver named {dname!r}" + suggest(dname, drivers)
                           + f" (drivers: {', '.join(drivers) or 'none'}): a heartbeat is "
                             "written through the driver it is listed under", True))
            continue
        out = hb.output
        if out not in d.outputs:
            if out in d.inputs:
                why = f"{out!r} is an input of driver {dname!r}; a heartbeat is written: name " \
                      "one of its outputs"
            else:
                other = next((n for n, o in drivers.items() if out in o.outputs), None)
                why = (f"{out!r} is an output of driver {other!r}, not of {dname!r}" if other
                       else f"driver {dname!r} has no output named {out!r}"
                       + suggest(out, d.outputs))
            issues.append(((dname, "output"), why, False))
            continue
        if out in writers:
            issues.append(((dname, "output"), f"{out!r} is written by loop {writers[out]!r}; "
                                              "the heartbeat needs a point of its own", False))
        point = _point(d.section, out) or {}
        if point.get("safe_value") is not None:
            issues.append(((dname, "output"), f"output {out!r} has a safe_value: a heartbeat "
                                              "must stop when the runtime stops, not be "
                                              "written on stop; remove it", False))
        if point.get("scaling") not in (None, {}, {"type": "identity"}):
            issues.append(((dname, "output"), f"output {out!r} has a scaling: a heartbeat "
                                              "writes raw counts; remove it", False))
        if hb.kind == "toggle" and hb.modulo is not None:
            issues.append(((dname, "modulo"), "a toggle has no modulo (it writes 0 and 1)",
                           False))
        span = ENCODING_RANGE.get(point.get("encoding", "uint16"))
        if hb.modulo is not None and span is not None and hb.modulo > span:
            issues.append(((dname, "modulo"), f"{hb.modulo} is beyond the range of the "
                                              f"{point.get('encoding', 'uint16')} register of "
                                              f"{out!r} ({span} values)", False))
    return issues


class Heartbeat:
    """The heartbeat of driver ``driver`` on its output ``point``: :meth:`next_value` once per
    scan (scan thread), :meth:`observe` with that scan's write result."""

    def __init__(self, driver: str, point: str, kind: str = "counter", every: int = 1,
                 modulo: int = DEFAULT_MODULO):
        if kind not in ("counter", "toggle"):
            raise ValueError(f"heartbeat kind must be counter or toggle, got {kind!r}")
        if every < 1 or modulo < 2:
            raise ValueError("heartbeat every must be >= 1 and modulo >= 2")
        self.driver, self.point, self.kind = driver, point, kind
        self.every, self.modulo = int(every), 2 if kind == "toggle" else int(modulo)
        self.value = 0
        self._scans = 0
        self.writes = 0
        self.failures = 0
        self.quality = Quality.BAD     # of the latest write
        self._failing = False
        self._unlogged = 0
        self._log_next = -1.0

    def next_value(self) -> float:
        """The value of this scan (changes every ``every`` scans, wrapping at ``modulo``)."""
        self._scans += 1
        if self._scans >= self.every:
            self._scans = 0
            self.value = (self.value + 1) % self.modulo
        return float(self.value)

    def observe(self, result: Sample | None, t: float) -> None:
        """The write result of this scan's heartbeat (``None``: not in the results)."""
        q = result.quality if result is not None else Quality.BAD
        self.quality = q
        if q is not Quality.BAD:
            self.writes += 1
            if self._failing:
                self._failing = False
                log.warning("t=%.3f heartbeat %s.%s: written again (%d failed write(s) in "
                            "all)", t, self.driver, self.point, self.failures)
                self._unlogged = 0
                self._log_next = -1.0
            return
        self.failures += 1
        self._failing = True
        if t >= self._log_next:
            reason = result.reason.name if result is not None else "NO_RESULT"
            more = f" ({self._unlogged} more since the last line)" if self._unlogged else ""
            log.warning("t=%.3f heartbeat %s.%s: write failed (%s)%s; a PLC watching it "
                        "will take over", t, self.driver, self.point, reason, more)
            self._unlogged = 0
            self._log_next = t + LOG_EVERY_S
        else:
            self._unlogged += 1

    def status(self) -> dict:
        return {"driver": self.driver, "point": self.point, "value": self.value,
                "quality": self.quality.value, "writes": self.writes,
                "failures": self.failures}


def heartbeats_from_config(section: dict[str, HeartbeatSchema] | None,
                           drivers: dict) -> list[Heartbeat]:
    """The :class:`Heartbeat` of each entry of a validated ``heartbeat`` section; ``drivers``:
    the validated :class:`~runtime.config.validate.DriverSpec` by name (for the default
    modulo, the register range of the point's encoding)."""
    out = []
    for dname, hb in (section or {}).items():
        point = _point(drivers[dname].section, hb.output) or {}
        modulo = hb.modulo or ENCODING_RANGE.get(point.get("encoding", "uint16"),
                                                 DEFAULT_MODULO)
        out.append(Heartbeat(dname, hb.output, hb.kind, hb.every, modulo))
    return out
