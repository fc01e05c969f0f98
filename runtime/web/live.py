"""What the browsers see of the scan: the overview document, the trend rings, and the
server-sent events that carry them.

* :func:`overview`: a snapshot (:func:`runtime.interfaces.light_status`) as the page shows it
  (plain JSON: a non-finite number becomes ``null``, as JSON has no NaN).
* :class:`Trends`: per loop, a ring of ``(wall clock s, SP, PV, OP)`` rows, one per snapshot
  (SP/PV in PV units, OP in OP units), seeded with the rows the scan's end kept
  (:func:`runtime.interface_channel.trend_row`) for a restarted interface process.
* :class:`Broadcast`: the newest overview, encoded once per snapshot as an SSE event; each
  client's stream sends the newest one at most every ``update_interval`` s, so clients cost
  the scan nothing (the snapshot is made once) and the interface process one write each.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections import deque

from runtime.interface_channel import trend_row

__all__ = ["Broadcast", "Trends", "overview", "plain"]


def plain(x):
    """``x`` with every non-finite float as ``None`` (JSON has no NaN or infinity)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    return x


def overview(snap: dict) -> dict:
    """The page's document of one snapshot: ``wall_time`` (s since the epoch), ``scan`` (its
    counters), ``loops`` (each loop's status), ``alarms`` (the runtime's) and ``bumptest``
    (the live bump test's progress, ``None`` without one)."""
    return plain({"wall_time": snap["wall_time"], "t": snap["t"], "scan": snap["scan"],
                  "loops": snap["loops"], "alarms": snap.get("alarms", {}),
                  "bumptest": snap.get("bumptest")})


class Trends:
    """Trend rings of the loops ``names`` (in the snapshot's order), ``size`` rows each."""

    def __init__(self, names, size: int, history=()):
        self.names = list(names)
        self.rings = {n: deque(maxlen=max(1, int(size))) for n in self.names}
        self.last: float | None = None          # wall clock of the newest row
        for row in history:
            self._add(row)

    def _add(self, row) -> None:
        wall, values = row
        if self.last is not None and wall <= self.last:
            return                      # the start's snapshot is the history's last row
        self.last = wall
        for name, (sp, pv, op) in zip(self.names, values):
            self.rings[name].append((wall, sp, pv, op))

    def add(self, snap: dict) -> None:
        self._add(trend_row(snap))

    def series(self, name: str, since: float = 0.0) -> dict:
        """``{"t": [...], "sp": [...], "pv": [...], "op": [...]}`` of the rows after ``since``
        (s since the epoch); ``KeyError`` for an unknown loop."""
        rows = [r for r in self.rings[name] if r[0] > since]
        return plain({"t": [r[0] for r in rows], "sp": [r[1] for r in rows],
                      "pv": [r[2] for r in rows], "op": [r[3] for r in rows]})


class Broadcast:
    """The newest overview as one encoded SSE event, and the wake-up of the streams
    (event-loop thread only)."""

    def __init__(self):
        self.version = 0
        self.event = b""
        self.document: dict | None = None
        self._changed = asyncio.Event()

    def publish(self, document: dict) -> None:
        self.document = document
        self.event = b"data: " + json.dumps(document, separators=(",", ":")).encode() + b"\n\n"
        self.version += 1
        changed, self._changed = self._changed, asyncio.Event()
        changed.set()

    async def after(self, version: int) -> tuple[int, bytes]:
        """The first event newer than ``version`` (waits for it)."""
        while self.version <= version:
            await self._changed.wait()
        return self.version, self.event
