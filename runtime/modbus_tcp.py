"""A small Modbus TCP server for the Modbus view: one register table, FC 3/4/6/16 only.

Written against the Modbus Application Protocol Specification V1.1b3 (functions, section 6;
exception responses, section 7) and the Modbus Messaging on TCP/IP Implementation Guide V1.0b
(MBAP header). pymodbus' server is not used here: its request handler answers a quantity out
of range with ``80 01`` (no function code, the wrong exception), and unit ids, framing errors
and connection handling cannot be changed without reaching into its internals.

Requests (``fc``: function code; every check in the order of the specification's diagrams):

* FC 3/4 (read holding / input registers, the same table): quantity 1..125, else 03;
  ``address + quantity`` inside the table, else 02.
* FC 6 (write single register): address inside the table, else 02 (any 16-bit value is a
  valid value for the protocol; the view decides on the meaning).
* FC 16 (write multiple registers): quantity 1..123 and byte count ``2 * quantity``, else 03;
  addresses inside the table, else 02.
* Any other function code (coils, discrete inputs, serial-line diagnostics, ...): ``fc | 0x80``
  with 01 (ILLEGAL FUNCTION).

A write is answered after ``write(address, values, client)`` (a coroutine; ``None`` for a
normal response, or an exception code) returns; the table is updated only then. A request
that fails inside the server (a bug, not the client's fault) is answered with 04 (SERVER
DEVICE FAILURE) and logged with its traceback (rate-limited).

Framing: a request whose MBAP length is outside 2..254 (a unit id, a function code and at most
252 data bytes), or whose PDU is not the size its function code defines, leaves the stream
without a reliable frame boundary: the connection is closed. A frame with a protocol id other
than 0 is not Modbus and is dropped unanswered (its length is still read, so the stream stays
in step). Unit ids: ``unit_ids`` are served; any other is answered with 0x0B (GATEWAY TARGET
DEVICE FAILED TO RESPOND: nothing behind that unit id), so a misconfigured client learns it at
once instead of timing out.

Connections: from addresses ``allowed(ip)`` refuses, closed at once; one that completes no
request within ``idle_timeout`` s, or takes no response within that time, is closed; at most
``max_connections``. A new connection when all slots are taken closes the connection that is
least likely to be a client in use: one that has never completed a request before one that
has, the longest idle first; a connection waiting for a write's answer is never closed for
another. When every slot waits for a write, the new connection is closed instead. Warnings
for refused, evicted, malformed or idle connections are rate-limited (:class:`RateLimitedLog`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import time
from collections.abc import Awaitable, Callable, Collection
from dataclasses import dataclass, field

from runtime.rate_limited_log import RateLimitedLog

log = logging.getLogger("runtime.modbus_view")

__all__ = ["DEVICE_BUSY", "DEVICE_FAILURE", "GATEWAY_TARGET_FAILED", "ILLEGAL_ADDRESS",
           "ILLEGAL_FUNCTION", "ILLEGAL_VALUE", "MAX_READ", "MAX_WRITE", "SERVED_FUNCTIONS",
           "UNIT_THIS_DEVICE", "FrameError", "ModbusTcpServer",
           "handle_pdu"]

ILLEGAL_FUNCTION = 0x01
ILLEGAL_ADDRESS = 0x02
ILLEGAL_VALUE = 0x03
DEVICE_FAILURE = 0x04
DEVICE_BUSY = 0x06
GATEWAY_TARGET_FAILED = 0x0B

READ_HOLDING, READ_INPUT, WRITE_SINGLE, WRITE_MULTIPLE = 3, 4, 6, 16
SERVED_FUNCTIONS = (READ_HOLDING, READ_INPUT, WRITE_SINGLE, WRITE_MULTIPLE)
MAX_READ = 125                  # registers per FC 3/4 request (spec 6.3, 6.4)
MAX_WRITE = 123                 # registers per FC 16 request (spec 6.12)
UNIT_THIS_DEVICE = 0xFF         # Modbus TCP: "this device", no serial line behind
_MAX_MBAP_LENGTH = 254          # unit id + 253-byte PDU (ADU of 260 bytes)
_MBAP = 7                       # transaction id, protocol id, length, unit id

Write = Callable[[int, list[int], str], Awaitable[int | None]]


class FrameError(ValueError):
    """A request that is not a frame of its function code: the connection is closed."""


def _exception(fc: int, code: int) -> bytes:
    return bytes((fc | 0x80, code))


async def handle_pdu(pdu: bytes, registers: list[int], write: Write, client: str) -> bytes:
    """The response PDU to a request PDU (function code and data) on ``registers`` (the
    table, 16-bit values; changed by a write ``write`` accepted). Raises :class:`FrameError`
    when the PDU is not the size its function code defines."""
    fc, data = pdu[0], pdu[1:]
    if fc not in SERVED_FUNCTIONS:
        return _exception(fc, ILLEGAL_FUNCTION)
    size = len(registers)
    if fc in (READ_HOLDING, READ_INPUT, WRITE_SINGLE):
        if len(data) != 4:
            raise FrameError(f"function {fc}: {len(data)} data bytes, expected 4")
        address, word = int.from_bytes(data[0:2], "big"), int.from_bytes(data[2:4], "big")
        if fc == WRITE_SINGLE:
            if address >= size:
                return _exception(fc, ILLEGAL_ADDRESS)
            code = await write(address, [word], client)
            if code is not None:
                return _exception(fc, code)
            registers[address] = word
            return pdu                                 # the echo of the request
        if not 1 <= word <= MAX_READ:
            return _exception(fc, ILLEGAL_VALUE)
        if address + word > size:
            return _exception(fc, ILLEGAL_ADDRESS)
        values = registers[address:address + word]
        return bytes((fc, 2 * word)) + b"".join(v.to_bytes(2, "big") for v in values)
    # WRITE_MULTIPLE: address, quantity, byte count, values
    if len(data) < 5 or len(data) != 5 + data[4]:
        raise FrameError(f"function 16: {len(data)} data bytes, byte count "
                         f"{data[4] if len(data) >= 5 else 'missing'}")
    address, quantity = int.from_bytes(data[0:2], "big"), int.from_bytes(data[2:4], "big")
    if not 1 <= quantity <= MAX_WRITE or data[4] != 2 * quantity:
        return _exception(fc, ILLEGAL_VALUE)
    if address + quantity > size:
        return _exception(fc, ILLEGAL_ADDRESS)
    values = [int.from_bytes(data[5 + 2 * i:7 + 2 * i], "big") for i in range(quantity)]
    code = await write(address, values, client)
    if code is not None:
        return _exception(fc, code)
    registers[address:address + quantity] = values
    return pdu[:5]                                     # function, address, quantity


@dataclass(eq=False)
class _Connection:
    ip: str
    writer: asyncio.StreamWriter
    since: float                                       # monotonic s of the last request
    served: int = 0                                    # requests completed
    busy: bool = False                                 # a request is being answered
    task: asyncio.Task | None = field(default=None, repr=False)


class ModbusTcpServer:
    """Serve ``registers`` (a list of 16-bit ints the owner replaces in place, in this
    server's event loop) on ``host:port`` (``port`` 0: a free port, then :attr:`port` holds
    it). Counters: ``refused`` (not allowed), ``evicted`` (closed for a new connection),
    ``rejected`` (closed at once: every slot busy), ``timed_out`` (idle), ``malformed``
    (closed on a framing error)."""

    def __init__(self, registers: list[int], write: Write, *, host: str, port: int,
                 unit_ids: Collection[int], allowed: Callable[[str], bool],
                 idle_timeout: float, max_connections: int):
        if not idle_timeout > 0:
            raise ValueError(f"idle_timeout must be > 0 s, got {idle_timeout!r}")
        if not max_connections >= 1:
            raise ValueError(f"max_connections must be >= 1, got {max_connections!r}")
        self.registers, self.write = registers, write
        self.host, self.port = host, port
        self.unit_ids = frozenset(unit_ids)
        self.allowed, self.idle_timeout = allowed, float(idle_timeout)
        self.max_connections = int(max_connections)
        self.connections: set[_Connection] = set()
        self.refused = self.evicted = self.rejected = self.timed_out = self.malformed = 0
        self.warn = RateLimitedLog(log)
        self._acceptor: asyncio.Task | None = None
        self._listener: socket.socket | None = None

    async def start(self) -> None:
        """Listen; connections are accepted one per event-loop turn (:meth:`_accept`)."""
        family = socket.getaddrinfo(self.host or None, self.port, type=socket.SOCK_STREAM,
                                    flags=socket.AI_PASSIVE)[0][0]      # "::" is IPv6
        # OSError "[Errno 98] Address already in use (while attempting to bind on ...)"
        self._listener = socket.create_server((self.host, self.port), family=family,
                                              backlog=128)
        self._listener.setblocking(False)
        self.port = self._listener.getsockname()[1]
        self._acceptor = asyncio.create_task(self._accept(), name="modbus-view-accept")

    async def _accept(self) -> None:
        """Accept one connection at a time. asyncio's own server accepts up to its backlog
        (100) in one callback, each with its transport and task, so a client reconnecting in
        a loop (200 half-open connections the eviction keeps closing) held the event loop for
        tens of ms at a time and every served client's answer waited behind the batch."""
        loop = asyncio.get_running_loop()
        while True:
            try:
                conn, _ = await loop.sock_accept(self._listener)
            except OSError as exc:            # EMFILE, ENFILE, ENOBUFS: wait, then go on
                self.warn.warning("accept", "Modbus view: accept failed: %s", exc)
                await asyncio.sleep(0.1)
                continue
            reader = asyncio.StreamReader()
            protocol = asyncio.StreamReaderProtocol(reader, self._serve)
            try:
                await loop.connect_accepted_socket(lambda: protocol, conn)
            except OSError:
                conn.close()

    async def close(self) -> None:
        if self._acceptor is not None:
            self._acceptor.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._acceptor
            self._acceptor = None
            self._listener.close()
            for c in list(self.connections):
                c.writer.transport.abort()
                if c.task is not None:
                    c.task.cancel()

    # -- connections --------------------------------------------------------------------------
    def _make_room(self) -> bool:
        """Close one connection for a new one when every slot is taken (False: none can go)."""
        if len(self.connections) < self.max_connections:
            return True
        idle = [c for c in self.connections if not c.busy]
        if not idle:
            return False
        victim = min(idle, key=lambda c: (c.served > 0, c.since))
        self.evicted += 1
        self.warn.warning("evicted", "Modbus view: %d connections (max_connections): closed "
                          "the one from %s idle %.1f s (%d request(s)) for a new one",
                          len(self.connections), victim.ip, time.monotonic() - victim.since,
                          victim.served)
        self._drop(victim)
        return True

    def _drop(self, c: _Connection) -> None:
        self.connections.discard(c)
        c.writer.transport.abort()
        if c.task is not None and c.task is not asyncio.current_task():
            c.task.cancel()

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername")
        ip = peer[0] if peer else ""
        if not self.allowed(ip):
            self.refused += 1
            self.warn.warning("refused", "Modbus view: refused a connection from %s (not in "
                              "allow)", ip)
            writer.transport.abort()
            return
        if not self._make_room():
            self.rejected += 1
            self.warn.warning("rejected", "Modbus view: %d connections all answering a write "
                              "(max_connections): closed a new one from %s",
                              len(self.connections), ip)
            writer.transport.abort()
            return
        c = _Connection(ip, writer, time.monotonic(), task=asyncio.current_task())
        self.connections.add(c)
        try:
            await self._requests(c, reader)
        except asyncio.CancelledError:
            pass                                       # evicted, or the server closes
        except (ConnectionError, asyncio.IncompleteReadError):
            pass                                       # the client went away
        finally:
            self.connections.discard(c)
            writer.transport.abort()

    async def _requests(self, c: _Connection, reader: asyncio.StreamReader) -> None:
        while True:
            try:
                async with asyncio.timeout(self.idle_timeout):
                    head = await reader.readexactly(_MBAP)
                    tid, pid = head[0:2], int.from_bytes(head[2:4], "big")
                    length, unit = int.from_bytes(head[4:6], "big"), head[6]
                    if not 2 <= length <= _MAX_MBAP_LENGTH:
                        return self._malformed(c, f"MBAP length {length} outside 2..254")
                    pdu = await reader.readexactly(length - 1)
            except TimeoutError:
                self.timed_out += 1
                self.warn.warning("idle", "Modbus view: closed the connection from %s: no "
                                  "request for %g s (idle_timeout)", c.ip, self.idle_timeout)
                return
            if pid != 0:
                self.warn.warning("protocol", "Modbus view: dropped a frame from %s with "
                                  "protocol id %d (not Modbus)", c.ip, pid)
                continue
            c.busy = True
            try:
                if unit not in self.unit_ids:
                    response = _exception(pdu[0], GATEWAY_TARGET_FAILED)
                else:
                    response = await handle_pdu(pdu, self.registers, self.write, c.ip)
            except FrameError as exc:
                return self._malformed(c, str(exc))
            except Exception:                          # a fault of ours, not of the client
                self.warn.warning("failure", "Modbus view: request from %s failed", c.ip,
                                  exc_info=True)
                response = _exception(pdu[0], DEVICE_FAILURE)
            finally:
                c.busy = False
            c.writer.write(tid + b"\x00\x00" + (len(response) + 1).to_bytes(2, "big")
                           + bytes((unit,)) + response)
            try:
                async with asyncio.timeout(self.idle_timeout):
                    await c.writer.drain()         # a client that sends but never reads
            except TimeoutError:
                self.timed_out += 1
                self.warn.warning("idle", "Modbus view: closed the connection from %s: it "
                                  "read no response for %g s (idle_timeout)", c.ip,
                                  self.idle_timeout)
                return
            c.served += 1
            c.since = time.monotonic()

    def _malformed(self, c: _Connection, why: str) -> None:
        self.malformed += 1
        self.warn.warning("malformed", "Modbus view: closed the connection from %s: %s",
                          c.ip, why)
