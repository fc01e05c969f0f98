"""A loop's *track input*: the final element's actual output, read back from another controller.

A loop configured with ``track: {input: SIGNAL, active: SIGNAL}`` (``loops.NAME.track``) names
an input carrying the output the final element actually has (a PLC's selected output, in OP
units) and, optionally, an input telling whether that other controller is in control now
(non-zero: it is). The executive calls :meth:`TrackInput.apply` once per scan, before the
loops execute (scan thread only):

* **tracking**: while ``active`` reads non-zero, ``block.track_output`` is the track value
  (the output follows it in every mode, the law re-initialized each scan); when ``active``
  reads zero again tracking ends and the law continues from the tracked value (bumpless
  hand-back). An ``active`` input that is not GOOD counts as *in control* (the runtime cannot
  tell who drives the element, so it does not fight it); a track value that is not GOOD while
  tracking holds the last output. Transitions are logged.

The loop's output *starts* from the track input too, at (re)start: that is the first source
of :mod:`runtime.restart` (track, read-back, retained, initial), decided once before the first
scan, not here.
"""

from __future__ import annotations

import logging
import math

from drivers.base import Sample
from drivers.quality import Quality, Reason
from runtime.block import LoopBlock

log = logging.getLogger("runtime.track")

__all__ = ["TrackInput"]

_MISSING = Sample(math.nan, Quality.BAD, Reason.NO_DATA, 0.0)


class TrackInput:
    """The track input of one loop: ``signal`` (the element's actual output, OP units) and
    ``active`` (``None``: no in-control signal; then the track value is only the start
    source of :mod:`runtime.restart` and nothing is done per scan)."""

    def __init__(self, block: LoopBlock, signal: str, active: str | None = None):
        self.block, self.signal, self.active = block, signal, active
        self.in_control = False     # the other controller drives the element (last scan)

    def apply(self, image: dict[str, Sample], t: float) -> None:
        """One scan (scan thread, before the loops execute); ``t`` scan time, s."""
        b = self.block
        s = image.get(self.signal, _MISSING)
        good = s.quality is Quality.GOOD and math.isfinite(s.value)
        if self.active is None:
            return
        a = image.get(self.active, _MISSING)
        a_good = a.quality is Quality.GOOD and math.isfinite(a.value)
        in_control = (a.value != 0.0) if a_good else True
        if in_control != self.in_control:
            self.in_control = in_control
            if in_control:
                log.warning("t=%.3f loop %s: another controller drives the output (%s %s); "
                            "the output tracks %s = %.9g", t, b.name, self.active,
                            f"= {a.value:g}" if a_good else f"is {a.quality.value}",
                            self.signal, s.value)
            else:
                log.warning("t=%.3f loop %s: %s = 0: control is back with the runtime, from "
                            "output %.9g", t, b.name, self.active, b.op)
        if in_control:
            b.track_output = s.value if good else b.op
        else:
            b.track_output = None

    def status(self) -> dict:
        return {"input": self.signal, "active": self.active, "in_control": self.in_control}
