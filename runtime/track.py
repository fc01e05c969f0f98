"""A loop's *track input*: the final element's actual output, read back from another controller.

A loop configured with ``track: {input: SIGNAL, active: SIGNAL}`` (``loops.NAME.track``) names
an input carrying the output the final element actually has (a PLC's selected output, in OP
units) and, optionally, an input telling whether that other controller is in control now
(non-zero: it is). The executive calls :meth:`TrackInput.apply` once per scan, before the
loops execute (scan thread only):

* **start**: until the loop's first execution with a GOOD track value, the loop's output
  starts from it (:meth:`runtime.block.LoopBlock.start_from`: output and manual output, the
  law initialized from it), so the first output after a (re)start equals what the element
  has. Logged once, with the value. If the track input is still not GOOD at the scan after
  the loop's first GOOD PV (a track input on another link, or a device that does not publish
  it), the start keeps the configured or retained output and a warning says so;
* **tracking**: while ``active`` reads non-zero, ``block.track_output`` is the track value
  (the output follows it in every mode, the law re-initialized each scan); when ``active``
  reads zero again tracking ends and the law continues from the tracked value (bumpless
  hand-back). An ``active`` input that is not GOOD counts as *in control* (the runtime cannot
  tell who drives the element, so it does not fight it); a track value that is not GOOD while
  tracking holds the last output. Transitions are logged.

The start-output decision lives here only until the warm-restart module that orders every
start source (read-back, retained, configured) takes it as its first source.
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
    ``active`` (``None``: no in-control signal; the track value is used at start only)."""

    def __init__(self, block: LoopBlock, signal: str, active: str | None = None):
        self.block, self.signal, self.active = block, signal, active
        self.started = False        # the start from the track value is decided
        self.in_control = False     # the other controller drives the element (last scan)

    def apply(self, image: dict[str, Sample], t: float) -> None:
        """One scan (scan thread, before the loops execute); ``t`` scan time, s."""
        b = self.block
        s = image.get(self.signal, _MISSING)
        good = s.quality is Quality.GOOD and math.isfinite(s.value)
        if not self.started:
            if good:
                self.started = True
                if b.start_from(s.value):
                    log.info("t=%.3f loop %s: output starts from track input %s = %.9g",
                             t, b.name, self.signal, b.op)
            elif b.executions > 0 and b.pv_quality is Quality.GOOD:
                self.started = True
                log.warning("t=%.3f loop %s: track input %s is %s at start; the output "
                            "starts from %.9g (configured or retained)", t, b.name,
                            self.signal, s.quality.value, b.op)
        if self.active is None:
            return
        a = image.get(self.active, _MISSING)
        a_good = a.quality is Quality.GOOD and math.isfinite(a.value)
        in_control = (a.value != 0.0) if a_good else True
        if in_control != self.in_control:
            self.in_control = in_control
            if in_control:
                log.warning("t=%.3f loop %s: another controller drives the output (%s %s); "
                            "the output tracks %s", t, b.name, self.active,
                            f"= {a.value:g}" if a_good else f"is {a.quality.value}",
                            self.signal)
            else:
                log.warning("t=%.3f loop %s: %s = 0: control is back with the runtime, from "
                            "output %.9g", t, b.name, self.active, b.op)
        if in_control:
            b.track_output = s.value if good else b.op
        else:
            b.track_output = None

    def status(self) -> dict:
        return {"input": self.signal, "active": self.active, "in_control": self.in_control}
