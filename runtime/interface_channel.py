"""The channel between the scan and the operator interfaces served by the interface process.

One ``AF_UNIX`` ``SOCK_SEQPACKET`` socket pair (message boundaries kept, no framing), one
end in each process (:mod:`runtime.interface_process` starts the other process):

* scan -> interfaces: ``("snap", snapshot)`` (:func:`runtime.interfaces.light_status`) and
  ``("done", id, ok, message, scans)``, the outcome of a command, after the scan that applied
  it (``scans``: the scan count then; the snapshot sent right after it has the same).
  Encoded with :mod:`marshal` (plain data only: the cheapest encoding for the scan thread,
  ``bench/ipc.py``).
* interfaces -> scan: ``["cmd", id, loop, action, value, source, deadline]`` in JSON: the
  scan process never unpickles or unmarshals what a process facing the network sent.
  ``deadline`` is ``time.monotonic()`` seconds (a system-wide clock): a scan that would take
  the command later withdraws it (:class:`runtime.scan.Command`), so a requester that has
  answered "timeout" is never contradicted by a late write.

:class:`ScanEnd` is the scan's side, a housekeeping hook (scan thread, non-blocking, bounded
work per scan); :class:`ScanLink` the interfaces' side (a reader thread; asyncio callers).
Neither side ever waits for the other: a full socket drops the snapshot (counted, the next
one carries the newest state) or answers the command "busy" (``None``).
"""

from __future__ import annotations

import asyncio
import itertools
import json
import logging
import marshal
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from runtime.interfaces import light_status
from runtime.scan import Command, Executive

log = logging.getLogger("runtime.interfaces")

__all__ = ["COMMANDS_PER_SCAN", "COMPLETION_GRACE", "Completion", "ScanEnd", "ScanFacts",
           "ScanLink", "channel", "trend_row"]

MAX_MESSAGE = 1 << 20
"""Largest snapshot read (bytes); one of 16 loops is about 4 kB."""

MAX_COMMAND = 1 << 16
"""Largest command read (bytes); a longer one is truncated and refused."""

COMMANDS_PER_SCAN = 16
"""Commands the scan thread reads from the channel per scan at most (the socket's buffer is
the bounded queue behind them)."""

SAMPLES_PER_SNAPSHOT = 1024
"""Statistics samples per ring a snapshot carries at most (8 bytes each: a snapshot stays far
below the socket's buffer; 0.5 s of a 1 ms scan fits)."""

COMPLETION_GRACE = 1.0
"""Seconds a requester waits beyond a command's deadline for its outcome: a scan that took it
just before the deadline finishes and sends it."""


def channel() -> tuple[socket.socket, socket.socket]:
    """A new socket pair ``(scan end, interface end)``, both blocking and non-inheritable."""
    return socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)


@dataclass(frozen=True)
class ScanFacts:
    """What the interfaces know of the scan that never changes while it runs: ``configs``
    (loop -> :class:`~runtime.block.LoopConfig`), ``tuning`` (loop -> its law's tuning at
    start, for the parameter names), ``period`` (s), ``cascade``: the loops that have a
    cascade set-point source (CASCADE applies to them only)."""

    configs: dict
    tuning: dict
    period: float
    cascade: frozenset = frozenset()

    @classmethod
    def of(cls, executive: Executive) -> ScanFacts:
        return cls({n: b.config for n, b in executive.blocks.items()},
                   {n: dict(b.law_spec.tuning) for n, b in executive.blocks.items()},
                   executive.period,
                   frozenset(b.block.name for b in executive.loops if b.sp_source))


@dataclass(frozen=True)
class Completion:
    """The outcome of a command as its requester gets it: ``ok`` (applied), ``message``,
    ``scans``: the scan count (``Executive.scans``) once the scan that applied it had run: the
    snapshot sent after it (``snapshot["scan"]["scans"]``) shows the command's effect."""

    ok: bool
    message: str
    scans: int = 0


class ScanEnd:
    """The scan's side of the channel: a housekeeping hook of ``executive``.

    Each scan it reads at most :data:`COMMANDS_PER_SCAN` commands and submits them (source and
    deadline kept), sends the outcome of those a scan completed, and every ``interval``
    seconds of scan time (and right after a scan that completed a command) a snapshot; the
    newest is kept in :attr:`latest` for a restarted interface process. :meth:`attach` and
    :meth:`detach` (any thread) switch the socket; commands of a detached socket still run,
    their outcomes go nowhere. ``fault`` (any thread): a message raises the runtime alarm
    ``interface_process`` with it at the next scan, ``None`` clears it.

    Counters: ``drops`` (snapshots not sent: socket full), ``bad`` (messages refused).

    ``history``: how many snapshots' trend rows :attr:`rows` keeps (0: none), for the trend
    of a (re)started interface process (:func:`trend_row`: wall clock, SP, PV, OP of every
    loop; one small tuple per publish, never per scan). ``samples``: each snapshot carries
    the statistics samples since the previous one (:meth:`_samples`, for histograms).
    """

    ALARM = "interface_process"

    def __init__(self, executive: Executive, interval: float = 0.5, history: int = 0,
                 samples: bool = False):
        if not interval > 0:
            raise ValueError(f"interval must be > 0 s, got {interval!r}")
        self.executive = executive
        self.interval = float(interval)
        self.rows: deque = deque(maxlen=max(0, int(history)))
        self.samples = bool(samples)
        self._cursors: dict = {}                # ring -> samples count already sent
        self.latest: dict | None = None
        self.fault: str | None = None
        self.drops = 0
        self.bad = 0
        self._sock: socket.socket | None = None
        self._pending: deque = deque()          # (socket, id, Command)
        self._outbox: deque = deque(maxlen=4096)  # (socket, bytes): outcomes not sent yet
        self._next_t: float | None = None
        self._shown: str | None = None
        self._buf = bytearray(MAX_COMMAND)     # recv_into: no allocation per scan
        executive.add_housekeeping(self)

    def attach(self, sock: socket.socket) -> None:
        sock.setblocking(False)
        self._next_t = None                     # a snapshot at the next scan
        self._sock = sock

    def detach(self) -> socket.socket | None:
        """Stop using the socket; returned to the caller, who closes it once the scan thread
        is surely past it (a scan later)."""
        sock, self._sock = self._sock, None
        return sock

    def close(self) -> None:
        self.executive.remove_housekeeping(self)
        sock = self.detach()
        if sock is not None:
            sock.close()

    # -- scan thread ---------------------------------------------------------------------
    def __call__(self, ex: Executive, t: float) -> None:
        sock = self._sock
        if sock is not None:
            self._receive(sock, ex)
        completed = self._complete(ex.scans)
        if self.fault != self._shown:
            self._shown = self.fault
            ex.alarms.set(self.ALARM, self.fault is not None, t, self.fault or "")
        self._flush(sock)
        if completed or self._next_t is None or t + 1e-9 >= self._next_t:
            self._next_t = t + self.interval
            snap = light_status(ex, t)
            if self.samples:
                snap["samples"] = self._samples(ex)
            self.latest = snap
            if self.rows.maxlen:
                self.rows.append(trend_row(snap))
            if sock is not None and not self._send(sock, marshal.dumps(("snap", snap))):
                self.drops += 1

    def _samples(self, ex: Executive) -> dict:
        """The statistics samples pushed since the previous snapshot (native int64 ns,
        at most :data:`SAMPLES_PER_SNAPSHOT` per ring): ``latency`` of the base scan, ``tasks``
        (name -> execution times), for histograms in the interface process (no sort here)."""
        def new(ring):
            data, self._cursors[id(ring)] = ring.since(self._cursors.get(id(ring), 0),
                                                       SAMPLES_PER_SNAPSHOT)
            return data
        return {"latency": new(ex.scan_stats.latency_ns),
                "tasks": {n: new(st.exec_ns) for n, st in ex.stats.items()}}

    def _receive(self, sock: socket.socket, ex: Executive) -> None:
        for _ in range(COMMANDS_PER_SCAN):
            try:
                n = sock.recv_into(self._buf)
            except OSError:                     # nothing waiting, or the peer is gone
                return
            if not n:
                return
            try:
                kind, cid, loop, action, value, source, deadline = json.loads(self._buf[:n])
                if kind != "cmd" or not isinstance(cid, int):
                    raise ValueError(f"not a command: {kind!r}")
                cmd = Command(loop, str(action), value, source=str(source),
                              deadline=float(deadline))
            except (ValueError, TypeError) as exc:
                self.bad += 1
                log.warning("interface channel: message refused: %s", exc)
                continue
            self._pending.append((sock, cid, ex.submit(cmd)))

    def _complete(self, scans: int) -> bool:
        done = False
        for _ in range(len(self._pending)):
            item = self._pending.popleft()
            sock, cid, cmd = item
            if not cmd.done.is_set():
                self._pending.append(item)
                continue
            done = True
            self._outbox.append((sock, marshal.dumps(("done", cid, bool(cmd.ok),
                                                      str(cmd.message), scans))))
        return done

    def _flush(self, current: socket.socket | None) -> None:
        while self._outbox:
            sock, data = self._outbox[0]
            if sock is current and not self._send(sock, data):
                return                          # full: the rest at the next scan
            self._outbox.popleft()

    @staticmethod
    def _send(sock: socket.socket, data: bytes) -> bool:
        try:
            sock.send(data)
        except BlockingIOError:
            return False
        except OSError:                         # the peer is gone: the supervisor sees it
            return True
        return True


def trend_row(snap: dict) -> tuple:
    """``(wall_time, ((sp, pv, op), ...))`` of a snapshot, loops in its order (s since the
    epoch; SP the target, PV units; OP, OP units)."""
    return (snap["wall_time"],
            tuple((st["sp_target"], st["pv"], st["op"]) for st in snap["loops"].values()))


class ScanLink:
    """The interfaces' side of the channel: the scan as an interface process sees it.

    ``facts``: :class:`ScanFacts`; ``snapshot``: the newest one known at start; ``history``:
    the :func:`trend_row` rows the scan's end kept before (oldest first). A reader
    thread takes snapshots (:attr:`latest`, then every subscriber, called in that thread:
    they must not block) and outcomes; :attr:`closed` is set when the scan's end is gone.
    """

    def __init__(self, sock: socket.socket, facts: ScanFacts, snapshot: dict | None = None,
                 history=()):
        self.configs = dict(facts.configs)
        self.tuning = {n: dict(t) for n, t in facts.tuning.items()}
        self.period = facts.period
        self.cascade = frozenset(getattr(facts, "cascade", ()))
        self.history = list(history)
        self.latest = snapshot
        self.closed = threading.Event()
        self._sock = sock
        self._subscribers: list[Callable[[dict], None]] = []
        self._waiting: dict[int, tuple[asyncio.AbstractEventLoop, asyncio.Future]] = {}
        self._ids = itertools.count(1)
        self._thread = threading.Thread(target=self._read, name="scan-link", daemon=True)
        self._thread.start()

    def subscribe(self, fn: Callable[[dict], None]) -> None:
        self._subscribers.append(fn)

    def unsubscribe(self, fn: Callable[[dict], None]) -> None:
        try:
            self._subscribers.remove(fn)
        except ValueError:
            pass

    def close(self) -> None:
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._thread.join(5)
        self._sock.close()

    def _read(self) -> None:
        buf = bytearray(MAX_MESSAGE)
        view = memoryview(buf)
        try:
            while True:
                try:
                    n = self._sock.recv_into(buf)
                except OSError:
                    return
                if not n:
                    return
                msg = marshal.loads(view[:n])
                if msg[0] == "snap":
                    self.latest = msg[1]
                    for fn in list(self._subscribers):
                        try:
                            fn(msg[1])
                        except Exception:
                            log.exception("snapshot subscriber %r failed", fn)
                elif msg[0] == "done":
                    waiting = self._waiting.pop(msg[1], None)
                    if waiting is not None:
                        aloop, fut = waiting
                        done = Completion(msg[2], msg[3], msg[4])
                        try:
                            aloop.call_soon_threadsafe(
                                lambda f=fut, d=done: f.done() or f.set_result(d))
                        except RuntimeError:    # that interface's loop has closed
                            pass
        finally:
            self.closed.set()

    async def command(self, loop: str, action: str, value, source: str,
                      timeout: float) -> Completion | None:
        """Send a command and wait (without blocking the event loop) for its outcome; ``None``
        when the channel is full (busy) or no scan took it within ``timeout`` s (it is then
        withdrawn by the scan: never applied later)."""
        cid = next(self._ids)
        deadline = time.monotonic() + timeout
        try:
            data = json.dumps(["cmd", cid, loop, action, value, source, deadline]).encode()
        except (TypeError, ValueError) as exc:
            return Completion(False, f"not a plain value: {exc}")
        aloop = asyncio.get_running_loop()
        fut = aloop.create_future()
        self._waiting[cid] = (aloop, fut)
        try:
            try:
                self._sock.send(data, socket.MSG_DONTWAIT)
            except OSError as exc:              # full (busy), or the scan's end is gone
                log.warning("interface channel: %s %s=%r from %s not sent: %s", loop, action,
                            value, source, exc)
                return None
            try:
                return await asyncio.wait_for(fut, timeout + COMPLETION_GRACE)
            except (asyncio.TimeoutError, TimeoutError):
                return None
        finally:
            self._waiting.pop(cid, None)
