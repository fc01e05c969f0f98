"""Link state per driver: is the device (or bus) there, since when, and why not.

Judged every scan from what the driver's read returned, whatever its protocol:

* **up** when one of its inputs is fresh (``GOOD`` or ``OUT_OF_RANGE``), or when every bad
  input is bad for a reason of its own (an exception response, a decode error, a sensor
  failure: the device answered);
* **down** when no input is fresh and one is ``BAD`` for a link reason (:data:`LINK_REASONS`:
  timeout, no link, bus off, ...) or ``STALE`` (nothing heard within ``max_age``).

A driver without inputs is judged by its last writes the same way. A link that goes down
raises the runtime alarm ``comms:<driver>`` at once, with the reason, and logs one line; it is
back once it has been up for ``clear_after`` s (default 1 s: a link that flaps every scan is
one outage, not two log lines a scan), which clears the alarm and logs the outage's length.
Times are the scan clock's seconds.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass

from drivers.base import Sample
from drivers.quality import Quality, Reason
from runtime.alarms import AlarmSet

log = logging.getLogger("runtime.links")

__all__ = ["LINK_REASONS", "Link", "LinkMonitor", "link_down_reason"]

#: reasons of a BAD point that say the link, not the point, failed
LINK_REASONS = frozenset({Reason.TIMEOUT, Reason.COMMS_LOST, Reason.MALFORMED_REPLY,
                          Reason.BUS_ERROR, Reason.BUS_OFF, Reason.NOT_OPEN,
                          Reason.DRIVER_ERROR})
_GOOD, _OOR, _STALE = Quality.GOOD, Quality.OUT_OF_RANGE, Quality.STALE


def link_down_reason(samples: Mapping[str, Sample]) -> str | None:
    """``None`` when ``samples`` (one driver's read) show the link up, else why it is down
    (the first link reason met, ``"stale"``); no samples: ``None`` (nothing to judge)."""
    why = None
    for s in samples.values():
        q = s.quality
        if q is _GOOD or q is _OOR:
            return None
        if why is None:
            if q is _STALE:
                why = "stale"
            elif s.reason in LINK_REASONS:
                why = s.reason.value
    return why


@dataclass
class Link:
    """One driver's link: ``up``; ``since`` (scan s) of the last change of ``up``; ``reason``
    of the current outage (``None`` when up); ``outages`` since start."""

    up: bool = True
    since: float = 0.0
    reason: str | None = None
    outages: int = 0
    _up_since: float | None = None       # up again (not yet for clear_after) since

    def to_dict(self) -> dict:
        return {"up": self.up, "since": self.since, "reason": self.reason,
                "outages": self.outages}


class LinkMonitor:
    """The links of an executive's drivers; :meth:`update` once per driver per scan."""

    def __init__(self, drivers, alarms: AlarmSet, clear_after: float = 1.0):
        self.alarms = alarms
        self.clear_after = float(clear_after)
        self.links = {name: Link() for name in drivers}

    def update(self, name: str, samples: Mapping[str, Sample], now: float) -> None:
        if not samples:
            return
        link = self.links[name]
        why = link_down_reason(samples)
        if why is None:
            if link.up:
                return
            if link._up_since is None:
                link._up_since = now
            if now - link._up_since + 1e-9 >= self.clear_after:
                outage = link._up_since - link.since
                log.warning("t=%.3f driver %s: link back after %.3f s (%s)", now, name, outage,
                            link.reason)
                link.up, link.since, link.reason, link._up_since = True, link._up_since, None, None
                self.alarms.set(f"comms:{name}", False, now)
            return
        link._up_since = None
        if not link.up:
            return
        link.up, link.since, link.reason = False, now, why
        link.outages += 1
        log.warning("t=%.3f driver %s: link lost (%s)", now, name, why)
        self.alarms.set(f"comms:{name}", True, now, f"driver {name}: link lost ({why})")

    def to_dict(self) -> dict:
        return {n: link.to_dict() for n, link in self.links.items()}
