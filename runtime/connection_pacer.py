"""Admission of a server's new connections at a bounded rate, in arrival order.

A client that opens connection after connection (a password guesser, one connection per
guess) makes the server do a whole handshake each time: for OPC UA about a millisecond of the
interface process's CPU (Hello, OpenSecureChannel, CreateSession, ActivateSession), so four
guessers at 800 connections/s took 68 % of it and every other client's reads waited
(docs/benchmarks.md). A :class:`ConnectionPacer` bounds that work whatever the clients do:

* a new connection is served (its first byte read) only with a token; tokens accrue at
  ``rate`` per second up to ``burst``, so a client that connects once (a SCADA) is admitted at
  once and a flood costs at most ``rate`` handshakes per second;
* connections without a token wait, in arrival order, with their reading paused (the kernel
  holds what they send); at most ``max_waiting`` wait: a newer one beyond is refused (closed
  unread, counted), so a flood of idle connections cannot pile up file descriptors;
* a connection that goes away while it waits gives up its place.

A well-behaved client opening a connection during a flood waits behind at most
``max_waiting`` others: ``max_waiting / rate`` seconds at worst (32 / 20 = 1.6 s by default).
Counters: ``admitted``, ``delayed`` (admitted after waiting), ``refused``.
"""

from __future__ import annotations

import asyncio
import collections
import time
from collections.abc import Callable

__all__ = ["ConnectionPacer"]


class ConnectionPacer:
    """Token bucket of ``rate`` admissions per second (``burst`` at most banked) with a FIFO
    of at most ``max_waiting`` connections waiting; ``clock``: monotonic seconds."""

    def __init__(self, rate: float, burst: int, max_waiting: int, *,
                 clock: Callable[[], float] = time.monotonic):
        if not rate > 0:
            raise ValueError(f"rate must be > 0 connections/s, got {rate!r}")
        if not burst >= 1 or not max_waiting >= 0:
            raise ValueError(f"burst must be >= 1 and max_waiting >= 0, got {burst!r}, "
                             f"{max_waiting!r}")
        self.rate, self.burst, self.max_waiting = float(rate), int(burst), int(max_waiting)
        self._clock = clock
        self._tokens = float(burst)
        self._t = clock()
        self._waiting: collections.deque[asyncio.Future] = collections.deque()
        self._timer: asyncio.TimerHandle | None = None
        self.admitted = self.delayed = self.refused = 0

    @property
    def waiting(self) -> int:
        return sum(1 for f in self._waiting if not f.done())

    def _refill(self) -> None:
        now = self._clock()
        self._tokens = min(self.burst, self._tokens + (now - self._t) * self.rate)
        self._t = now

    async def admit(self) -> bool:
        """Wait for this connection's turn: ``True`` once admitted, ``False`` when refused
        (too many waiting: close it). Cancelled (the connection went away): its place is
        given up."""
        self._refill()
        if not self._waiting and self._tokens >= 1.0:
            self._tokens -= 1.0
            self.admitted += 1
            return True
        self._waiting = collections.deque(f for f in self._waiting if not f.done())
        if len(self._waiting) >= self.max_waiting:
            self.refused += 1
            return False
        fut = asyncio.get_running_loop().create_future()
        self._waiting.append(fut)
        self._schedule()
        await fut                  # cancelled: done() from now on, skipped by _release
        self.admitted += 1
        self.delayed += 1
        return True

    def _schedule(self) -> None:
        if self._timer is None and self._waiting:
            delay = max(0.0, (1.0 - self._tokens) / self.rate)
            self._timer = asyncio.get_running_loop().call_later(delay, self._release)

    def _release(self) -> None:
        self._timer = None
        self._refill()
        while self._waiting and self._tokens >= 1.0:
            fut = self._waiting.popleft()
            if not fut.done():
                self._tokens -= 1.0
                fut.set_result(None)
        self._schedule()
