"""Modbus TCP / RTU analog I/O with pymodbus 3.16's synchronous client.

Kinds (see :mod:`drivers.registry`): ``modbus_tcp`` (MBAP framing over TCP),
``modbus_rtu_tcp`` (RTU frames with CRC over a TCP socket, e.g. a transparent serial gateway)
and ``modbus_rtu`` (a serial line; needs ``pyserial``).

Why the synchronous client
--------------------------
The scan needs a call whose duration has a known upper bound. The synchronous client runs in
the scan thread with ``retries=0`` (the next scan is the retry), and every request is given

    timeout_request = min(timeout, remaining scan budget)

The client's ``recv`` is additionally clamped to that request's deadline (the subclasses
:class:`_BoundedTcpClient` and :class:`_BoundedSerialClient`), so a device that trickles a partial frame cannot stretch a request
beyond its deadline: **a call to read_inputs/write_outputs with budget B returns within about B**
(plus the local processing of replies), whatever the device does. When the budget is spent,
the remaining requests of the call are not sent; their points are ``BAD``/``TIMEOUT``.
The asynchronous client would need an event-loop thread and a cross-thread hop per request, and
the cancellation of a request in flight leaves the transaction manager in a state (a late reply
matched to the next request, for RTU without transaction ids) that is harder to reason about.

Connection management
---------------------
The scan never connects. A background thread opens a *new* client object and hands it over
through a one-slot mailbox; the scan thread owns the client it uses, closes it on a timeout or
I/O error (discarding any late reply, which matters for RTU framing, which has no transaction
id) and asks for a new one. Link failures back off exponentially from ``backoff_min`` to
``backoff_max`` (s): a failed connection attempt and a link closed by a failure (a timeout, a
malformed reply) count alike, and only a request answered on the link ends the count. So a
server that accepts connections but does not answer (hung, SIGSTOP: its kernel still
completes the handshake) gets a new connection after 0.1, 0.2, 0.4 ... s, not one per scan,
and the old connection is always closed before the next is opened (at most one per driver).
While there is no link every point is ``BAD``/
``COMMS_LOST`` and the call returns at once. :meth:`Driver.open` makes one connection attempt
synchronously (bounded by ``connect_timeout``) so that the first scan normally finds a link.

Grouping
--------
Inputs are grouped per (device_id, table) into contiguous ranges of at most ``max_registers``
(125, the limit of function 3/4) registers, merging across gaps of up to ``max_gap`` registers;
one request per group. Outputs (holding registers) are grouped into contiguous blocks of at most
123 registers, one function-16 request per block; when only some points of a block are written,
the contiguous runs of those points are written.

Failures
--------
=====================================  =========================================
what                                   quality / reason
=====================================  =========================================
no link (connecting in the background)  BAD / COMMS_LOST
no reply within the request timeout    BAD / TIMEOUT (TCP: link closed, reconnect;
                                       serial: port kept, see ModbusRtuDriver)
exception response (e.g. code 2)       BAD / EXCEPTION_RESPONSE (link kept)
reply of wrong length / undecodable    BAD / MALFORMED_REPLY (link closed)
NaN or inf float32                     BAD / DECODE_ERROR (that point only)
output beyond its register's encoding  OUT_OF_RANGE / CLAMPED, the encoding's limit
(identity scaling; int, float32)       sent (a bounded scaling must fit: config error)
=====================================  =========================================

Hooks for a layer on top (public)
---------------------------------
A protocol layered over the points (the lockstep exchange of :mod:`drivers.lockstep`) adds
registers of its own with :meth:`~_ModbusDriver.plan_exchange` (read in the first request of
every read, written after the outputs, each merged with contiguous points), reads the planned
requests with :meth:`~_ModbusDriver.read_groups` (``read_plan`` lists them in order) and
writes its registers as pseudo points through ``_write_raw``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pymodbus.client import ModbusSerialClient, ModbusTcpClient
from pymodbus.exceptions import ConnectionException, ModbusException, ModbusIOException
from pymodbus.framer import FramerType

from drivers.base import (
    AnalogInput,
    AnalogOutput,
    ConfigKeyError,
    Driver,
    DriverContext,
    DriverInitializationError,
    PointFault,
    Raw,
    Reason,
    SchemaRef,
    points_without_nulls,
)
from drivers.scaling import (
    DecodeError,
    Identity,
    Linear,
    RegisterFormat,
    Scaling,
    scaling_from_config,
)

__all__ = [
    "ModbusPointAddress",
    "ModbusRtuDriver",
    "ModbusRtuOverTcpDriver",
    "ModbusTcpDriver",
    "plan_reads",
    "plan_writes",
]

log = logging.getLogger(__name__)

MAX_READ_REGISTERS = 125  # Modbus application protocol v1.1b3, function 03/04
MAX_WRITE_REGISTERS = 123  # function 16
TABLES = {"holding": 3, "input": 4}  # table -> read function code


@dataclass(frozen=True)
class ModbusPointAddress:
    """Where a point lives: device (unit) id, table (``holding``/``input``), first register
    (0-based protocol address, not the 4xxxx/3xxxx notation) and its register format."""

    device_id: int
    table: str
    address: int
    fmt: RegisterFormat

    @property
    def end(self) -> int:
        """One past the last register."""
        return self.address + self.fmt.registers


@dataclass(frozen=True)
class _Group:
    """One request: ``count`` registers from ``start``; ``points`` are (name, offset, fmt)."""

    device_id: int
    table: str
    start: int
    count: int
    points: tuple[tuple[str, int, RegisterFormat], ...]


def plan_reads(
    addresses: Mapping[str, ModbusPointAddress], max_registers: int = MAX_READ_REGISTERS, max_gap: int = 0
) -> list[_Group]:
    """The fewest read requests covering ``addresses``: contiguous (or within ``max_gap``)
    ranges per device and table, each at most ``max_registers`` long."""
    by_key: dict[tuple[int, str], list[tuple[str, ModbusPointAddress]]] = {}
    for name, a in addresses.items():
        by_key.setdefault((a.device_id, a.table), []).append((name, a))
    groups: list[_Group] = []
    for (dev, table), items in sorted(by_key.items()):
        items.sort(key=lambda x: (x[1].address, x[0]))
        cur: list[tuple[str, ModbusPointAddress]] = []
        start = end = 0
        for name, a in items:
            if cur and a.address <= end + max_gap and max(end, a.end) - start <= max_registers:
                cur.append((name, a))
                end = max(end, a.end)
                continue
            if cur:
                groups.append(_make_group(dev, table, start, end, cur))
            cur, start, end = [(name, a)], a.address, a.end
        if cur:
            groups.append(_make_group(dev, table, start, end, cur))
    return groups


def _make_group(dev: int, table: str, start: int, end: int, items) -> _Group:
    return _Group(dev, table, start, end - start, tuple((n, a.address - start, a.fmt) for n, a in items))


def plan_writes(addresses: Mapping[str, ModbusPointAddress], max_registers: int = MAX_WRITE_REGISTERS) -> list[_Group]:
    """Function-16 blocks: strictly contiguous, non-overlapping points per device."""
    return plan_reads(addresses, max_registers, max_gap=0)


# ------------------------------------------------------------------------------------------
# Clients
# ------------------------------------------------------------------------------------------
class _BoundedTcpClient(ModbusTcpClient):
    """pymodbus's sync TCP client with every ``recv`` clamped to the request deadline.

    pymodbus waits up to ``comm_params.timeout_connect`` in *each* ``recv`` and checks its own
    deadline only between them; clamping ``recv`` makes the request end by ``deadline``.
    """

    deadline: float = math.inf  # time.monotonic() seconds

    def recv(self, size: int | None) -> bytes:
        remaining = self.deadline - time.monotonic()
        self.comm_params.timeout_connect = remaining if remaining > 0.0 else 0.0
        return super().recv(size)


def _check_number(name: str, value: Any, lo: float, hi: float = math.inf, integer: bool = False,
                  path: tuple | None = None) -> Any:
    """``value`` as a number in ``[lo, hi]``; :class:`ConfigKeyError` at ``path`` (default
    ``(name,)``) otherwise."""
    where = (name,) if path is None else path
    try:
        v = int(value) if integer else float(value)
    except (TypeError, ValueError):
        raise ConfigKeyError(where, f"{name} must be a number, got {value!r}") from None
    if integer and v != value:
        raise ConfigKeyError(where, f"{name} must be an integer, got {value!r}")
    if not (lo <= v <= hi):
        raise ConfigKeyError(where, f"{name} must be in [{lo}, {hi}], got {value!r}")
    return v


def _fit_output(where: str, fmt: RegisterFormat, scaling: Scaling) -> Scaling:
    """An output's scaling under which :meth:`RegisterFormat.encode` never saturates, so the
    value reported sent is the value in the registers: the raw limits of a linear scaling (and
    a bounded identity's range) must fit the encoding (``ValueError`` otherwise); an unbounded
    identity is bounded to the encoding's range, so a value beyond it is clamped and reported
    ``OUT_OF_RANGE``/``CLAMPED`` (float64 holds every finite float: the point keeps
    :data:`~drivers.scaling.IDENTITY` and its fast path)."""
    if isinstance(scaling, Linear):
        lo, hi = scaling.raw_limits  # type: ignore[misc]
        if scaling.clamp:  # outputs never leave the span
            lo, hi = max(lo, scaling.raw_min), min(hi, scaling.raw_max)
    elif isinstance(scaling, Identity):
        lo, hi = scaling.eu_min, scaling.eu_max
        if lo == -math.inf and hi == math.inf:
            if fmt.encoding == "float64":
                return scaling
            return Identity(*fmt.limits, clamp=scaling.clamp)
    else:
        return scaling
    if fmt.encode(lo)[1] or fmt.encode(hi)[1]:  # round() and saturation decide, as on write
        raise ValueError(f"{where}: scaling raw limits [{lo}, {hi}] do not fit {fmt.encoding}")
    return scaling


_POINT_KEYS = {
    "name", "register", "address", "table", "encoding", "word_order", "byte_order",
    "scaling", "unit", "max_age", "safe_value", "on_stop", "device_id",
}  # fmt: skip


class _ModbusDriver(Driver):
    """Shared logic of the Modbus kinds; subclasses implement :meth:`_new_client`."""

    reads_back = True  # outputs are holding registers: read back with function 3

    def __init__(
        self,
        *,
        device_id: int = 1,
        inputs: Iterable[Mapping[str, Any]] = (),
        outputs: Iterable[Mapping[str, Any]] = (),
        timeout: float = 0.1,
        connect_timeout: float = 1.0,
        backoff_min: float = 0.1,
        backoff_max: float = 10.0,
        max_registers: int = MAX_READ_REGISTERS,
        max_gap: int = 0,
        name: str = "",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.device_id = _check_number("device_id", device_id, 0, 255, integer=True)
        self.timeout = _check_number("timeout", timeout, 1e-4, 60.0)
        self.connect_timeout = _check_number("connect_timeout", connect_timeout, 1e-3, 60.0)
        self.backoff_min = _check_number("backoff_min", backoff_min, 1e-3, 3600.0)
        self.backoff_max = _check_number("backoff_max", backoff_max, self.backoff_min, 3600.0)
        max_registers = _check_number("max_registers", max_registers, 1, MAX_READ_REGISTERS, integer=True)
        max_gap = _check_number("max_gap", max_gap, 0, MAX_READ_REGISTERS, integer=True)
        #: point name -> its path in the config section (``("inputs", 2)``), for errors
        self._point_path: dict[str, tuple] = {}
        in_points, self._in_addr = self._parse_points(inputs, output=False)
        out_points, self._out_addr = self._parse_points(outputs, output=True)
        super().__init__(in_points, out_points, name=name, clock=clock)
        self._max_registers, self._max_gap = max_registers, max_gap
        self._exchange_writes: frozenset[str] = frozenset()  # written last (plan_exchange)
        self._write_addr = self._out_addr
        self._read_groups = plan_reads(self._in_addr, max_registers, max_gap)
        self._write_blocks = plan_writes(self._write_addr)
        self._block_of = {n: b for b in self._write_blocks for n, _, _ in b.points}
        # link management: the scan thread owns _client; the connector fills _pending
        self._client: Any = None
        self._pending: Any = None
        self._slot = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._connected_once = False
        self._drop_fault: PointFault | None = None  # what closed the link during the current call
        self._failures = 0          # link failures since a request was last answered

    # ---- config ------------------------------------------------------------------------------
    def _parse_points(self, cfgs: Iterable[Mapping[str, Any]], output: bool):
        points: list[Any] = []
        addr: dict[str, ModbusPointAddress] = {}
        used: dict[tuple[int, int], str] = {}
        section = "outputs" if output else "inputs"
        for i, cfg in enumerate(cfgs):
            at = (section, i)
            if not isinstance(cfg, Mapping):
                raise ConfigKeyError(at, f"a Modbus point must be a mapping, got {cfg!r}")
            name = cfg.get("name")
            where = f"point {name!r}"
            unknown = set(cfg) - _POINT_KEYS - ({"max_age"} if not output else set())
            if output and "max_age" in cfg:
                unknown.add("max_age")
            if not output:
                unknown.update({"safe_value", "on_stop"} & set(cfg))
            if unknown:
                raise ConfigKeyError(at + (sorted(unknown)[0],), f"{where}: unknown keys {sorted(unknown)}")
            if "register" not in cfg and "address" not in cfg:
                raise ConfigKeyError(at, f"{where}: 'register' (0-based address) is required")
            reg_at = at + ("register" if "register" in cfg else "address",)
            reg = _check_number(f"{where}: register", cfg.get("register", cfg.get("address")), 0, 65535,
                                integer=True, path=reg_at)  # fmt: skip
            table = cfg.get("table", "holding" if output else "input")
            if table not in TABLES or (output and table != "holding"):
                allowed = ["holding"] if output else sorted(TABLES)
                raise ConfigKeyError(at + ("table",), f"{where}: table must be one of {allowed}, got {table!r}")
            try:
                fmt = RegisterFormat(
                    cfg.get("encoding", "uint16"), cfg.get("word_order", "big"), cfg.get("byte_order", "big")
                )
            except ValueError as exc:
                raise ConfigKeyError(at, f"{where}: {exc}") from None
            try:
                scaling = scaling_from_config(cfg.get("scaling"))
            except ValueError as exc:
                raise ConfigKeyError(at + ("scaling",), f"{where}: {exc}") from None
            if reg + fmt.registers > 65536:
                raise ConfigKeyError(reg_at, f"{where}: register {reg} + {fmt.registers} exceeds 65535")
            dev = _check_number(f"{where}: device_id", cfg.get("device_id", self.device_id), 0, 255,
                                integer=True, path=at + ("device_id",))  # fmt: skip
            if output:
                try:
                    scaling = _fit_output(where, fmt, scaling)
                except ValueError as exc:
                    raise ConfigKeyError(at + ("scaling",), str(exc)) from None
                for r in range(reg, reg + fmt.registers):
                    if (dev, r) in used:  # at the point: its span of registers overlaps
                        raise ConfigKeyError(at, f"{where}: register {r} already used by {used[(dev, r)]!r}")
                    used[(dev, r)] = name
                point: Any = AnalogOutput(name, scaling, cfg.get("unit", ""), cfg.get("safe_value"),
                                          cfg.get("on_stop", "safe"))
            else:
                point = AnalogInput(name, scaling, cfg.get("unit", ""), cfg.get("max_age"))
            points.append(point)
            addr[name] = ModbusPointAddress(dev, table, reg, fmt)
            self._point_path[name] = at
        return points, addr

    def plan_exchange(self, read: Mapping[str, ModbusPointAddress], write: Mapping[str, ModbusPointAddress]) -> None:
        """Add the registers of a layer's exchange to the request plans, as pseudo points
        (names no point uses): ``read`` in the first request(s) of every read (merged with
        contiguous inputs), ``write`` after every output (in their request when contiguous).
        They must not overlap a point (the layer checks: it knows its config keys)."""
        self._write_addr = {**self._out_addr, **write}
        self._exchange_writes = frozenset(write)
        self._read_groups = plan_reads({**self._in_addr, **read}, self._max_registers, self._max_gap)
        self._read_groups.sort(key=lambda g: all(n not in read for n, _, _ in g.points))
        self._write_blocks = self._exchange_last(plan_writes(self._write_addr))
        self._block_of = {n: b for b in self._write_blocks for n, _, _ in b.points}

    def _exchange_last(self, blocks: list[_Group]) -> list[_Group]:
        """Write order: a block with exchange registers after every output block (a lockstep
        tick says "outputs written")."""
        last = self._exchange_writes
        return sorted(blocks, key=lambda b: any(n in last for n, _, _ in b.points)) if last else blocks

    @classmethod
    def from_config(cls, section: Mapping[str, Any], *, name: str, clock: Callable[[], float],
                    context: DriverContext) -> _ModbusDriver:
        """Build from a section valid under :attr:`config_schema` (the constructor's keyword
        arguments; ``null`` in a point means the default); a ``lockstep`` section, checked
        against ``context.scan_period``, gives the driver in lockstep with a simulated plant
        (:func:`drivers.lockstep.in_lockstep`)."""
        kw = points_without_nulls(section)
        lockstep = kw.pop("lockstep", None)
        if lockstep is None:
            return cls(**kw, name=name, clock=clock)
        from drivers.lockstep import configured_in_lockstep  # stdlib-only protocol

        return configured_in_lockstep(cls, lockstep, context.scan_period, can_ids=False,
                                      name=name, clock=clock, **kw)

    @property
    def read_requests_per_scan(self) -> int:
        return len(self._read_groups)

    @property
    def input_addresses(self) -> dict[str, ModbusPointAddress]:
        """Where each input lives (a copy); the simulator serves the same map."""
        return dict(self._in_addr)

    @property
    def output_addresses(self) -> dict[str, ModbusPointAddress]:
        """Where each output lives (a copy)."""
        return dict(self._out_addr)

    @property
    def read_plan(self) -> list[_Group]:
        """The read requests of one read, in order (a copy)."""
        return list(self._read_groups)

    # ---- link --------------------------------------------------------------------------------
    def _new_client(self) -> Any:
        """A new, unconnected pymodbus sync client (``retries=0``)."""
        raise NotImplementedError

    def _connect_once(self) -> Any:
        client = self._new_client()
        client.comm_params.timeout_connect = self.connect_timeout
        try:
            ok = client.connect()
        except Exception as exc:  # pyserial errors, DNS failures, ...
            log.debug("%s: connect failed: %s", self.name, exc)
            ok = False
        if not ok:
            with contextlib.suppress(Exception):
                client.close()
            return None
        client.comm_params.timeout_connect = self.timeout
        if self._connected_once:
            self.stats.reconnects += 1
        self._connected_once = True
        return client

    def backoff(self) -> float:
        """Seconds to wait before the next connection attempt: 0 after a link that answered,
        else ``backoff_min`` doubled per failure since, at most ``backoff_max``."""
        n = self._failures
        return 0.0 if n == 0 else min(self.backoff_min * 2.0 ** min(n - 1, 60), self.backoff_max)

    def _link_failed(self) -> None:
        with self._slot:
            self._failures += 1

    def _connector(self) -> None:
        while not self._stop.is_set():
            self._wake.wait()
            if self._stop.is_set():
                break
            self._wake.clear()
            while not self._stop.is_set():
                delay = self.backoff()
                if delay and self._stop.wait(delay):
                    break
                client = self._connect_once()
                if client is not None:
                    with self._slot:
                        self._pending = client
                    break
                self.stats.count("connect_failures")
                self._link_failed()

    def _open(self) -> None:
        self._stop.clear()
        self._failures = 0
        self._pending = self._connect_once()
        if self._pending is None:
            self.stats.count("connect_failures")
            self._link_failed()
            self._wake.set()
        self._thread = threading.Thread(target=self._connector, name=f"{self.name}-connect", daemon=True)
        self._thread.start()

    def _close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=self.connect_timeout + 1.0)
            self._thread = None
        with self._slot:
            pending, self._pending = self._pending, None
        for c in (self._client, pending):
            if c is not None:
                with contextlib.suppress(Exception):
                    c.close()
        self._client = None

    def _take_client(self) -> Any:
        if self._client is None and self._pending is not None:
            with self._slot:
                self._client, self._pending = self._pending, None
        return self._client

    def _drop_client(self) -> None:
        """Close the link (before the connector may open the next) and count the failure."""
        c, self._client = self._client, None
        if c is not None:
            with contextlib.suppress(Exception):
                c.close()
        self._link_failed()
        self._wake.set()

    @property
    def connected(self) -> bool:
        """True when the scan thread holds (or will pick up) a link."""
        return self._client is not None or self._pending is not None

    # ---- one request ------------------------------------------------------------------------
    def _execute(self, client: Any, t_end: float | None, call: Callable[[], Any]) -> tuple[Any, PointFault | None]:
        """Run one request within the budget; ``(response, None)`` or ``(None, fault)``."""
        timeout = self.timeout
        if t_end is not None:
            remaining = t_end - time.monotonic()
            if remaining <= 0.0:
                fault = PointFault(Reason.TIMEOUT, "scan budget exhausted")
                self.stats.record_error(Reason.TIMEOUT, f"{self.name}: scan budget exhausted")
                return None, fault
            if remaining < timeout:
                timeout = remaining
        client.comm_params.timeout_connect = timeout
        t0 = time.monotonic()
        client.deadline = t0 + timeout
        try:
            rr = call()
        except ModbusIOException as exc:
            reason = Reason.TIMEOUT if "No response" in str(exc) else Reason.MALFORMED_REPLY
            return None, self._io_fault(reason, exc, t0)
        except ConnectionException as exc:
            return None, self._io_fault(Reason.COMMS_LOST, exc, t0)
        except (ModbusException, ValueError, IndexError, TypeError, OSError) as exc:
            return None, self._io_fault(Reason.MALFORMED_REPLY, exc, t0)
        self.stats.record_request(time.monotonic() - t0)
        if self._failures:
            with self._slot:
                self._failures = 0          # the link answers (an exception response too)
        if rr.isError():
            code = getattr(rr, "exception_code", None)
            detail = f"{self.name}: exception response code {code}"
            self.stats.record_error(Reason.EXCEPTION_RESPONSE, detail)
            return None, PointFault(Reason.EXCEPTION_RESPONSE, detail)
        return rr, None

    def _io_fault(self, reason: Reason, exc: BaseException, t0: float) -> PointFault:
        self.stats.record_request(time.monotonic() - t0)
        detail = f"{self.name}: {type(exc).__name__}: {exc}"
        self.stats.record_error(reason, detail)
        self._drop_client()
        self._drop_fault = fault = PointFault(reason, detail)
        return fault

    def _no_link(self) -> PointFault:
        """The fault of a request that finds no link: the failure that closed the link earlier
        in this call (so a dead device reads TIMEOUT throughout), else COMMS_LOST (counted once
        per call)."""
        if self._drop_fault is None:
            self.stats.record_error(Reason.COMMS_LOST, f"{self.name}: no link")
            self._drop_fault = PointFault(Reason.COMMS_LOST, "no link")
        return self._drop_fault

    # ---- hooks -------------------------------------------------------------------------------
    def _read_raw(self, names: Iterable[str], budget: float | None) -> dict[str, Raw | PointFault]:
        return self.read_groups(self._read_groups, None if budget is None else time.monotonic() + budget)

    def read_groups(self, groups: Iterable[_Group], t_end: float | None) -> dict[str, Raw | PointFault]:
        """One read of the requests ``groups`` (of :attr:`read_plan`) by ``t_end``
        (``time.monotonic()`` s, ``None``: the request timeout only): ``{point: Raw | PointFault}``."""
        self._drop_fault = None
        out: dict[str, Raw | PointFault] = {}
        for g in groups:
            self._read_group(g, t_end, out)
        return out

    def _read_group(self, g: _Group, t_end: float | None, out: dict[str, Raw | PointFault]) -> None:
        """One read request; its points' ``Raw`` values or faults go into ``out``."""
        client = self._take_client()
        if client is None:
            lost = self._no_link()
            for n, _, _ in g.points:
                out[n] = lost
            return
        fn = client.read_holding_registers if g.table == "holding" else client.read_input_registers
        rr, fault = self._execute(client, t_end, lambda: fn(g.start, count=g.count, device_id=g.device_id))
        if fault is None and len(rr.registers) != g.count:
            detail = f"{self.name}: asked {g.count} registers at {g.start}, got {len(rr.registers)}"
            self.stats.record_error(Reason.MALFORMED_REPLY, detail)
            self._drop_client()
            self._drop_fault = fault = PointFault(Reason.MALFORMED_REPLY, detail)
        if fault is not None:
            for n, _, _ in g.points:
                out[n] = fault
            return
        now = self.clock()
        regs = rr.registers
        for n, off, fmt in g.points:
            try:
                out[n] = Raw(fmt.decode(regs[off : off + fmt.registers]), now)
            except DecodeError as exc:
                self.stats.record_error(Reason.DECODE_ERROR, f"{self.name}: {n}: {exc}")
                out[n] = PointFault(Reason.DECODE_ERROR, str(exc))

    def _read_back_raw(self, names: Iterable[str], budget: float | None) -> dict[str, Raw | PointFault]:
        """The outputs' holding registers read back (function 3, the fewest requests)."""
        groups = plan_reads({n: self._out_addr[n] for n in names}, self._max_registers)
        return self.read_groups(groups, None if budget is None else time.monotonic() + budget)

    def _write_raw(self, raws: Mapping[str, float], budget: float | None) -> dict[str, PointFault]:
        t_end = None if budget is None else time.monotonic() + budget
        faults: dict[str, PointFault] = {}
        self._drop_fault = None
        blocks = self._write_plan(raws)
        for b in blocks:
            client = self._take_client()
            if client is None:
                faults.update(dict.fromkeys((n for n, _, _ in b.points), self._no_link()))
                continue
            values: list[int] = []
            for n, _, fmt in b.points:
                regs, saturated = fmt.encode(raws[n])
                if saturated:
                    self.stats.count("encode_saturated")
                values.extend(regs)
            _, fault = self._execute(
                client, t_end, lambda: client.write_registers(b.start, values, device_id=b.device_id)
            )
            if fault is not None:
                faults.update(dict.fromkeys((n for n, _, _ in b.points), fault))
        return faults

    def _write_plan(self, raws: Mapping[str, float]) -> Sequence[_Group]:
        """The precomputed blocks when every point of each touched block is written, else the
        contiguous runs of the points present."""
        touched = {id(self._block_of[n]): self._block_of[n] for n in raws if n in self._block_of}
        if all(all(n in raws for n, _, _ in b.points) for b in touched.values()):
            return self._exchange_last(list(touched.values()))
        return self._exchange_last(plan_writes({n: self._write_addr[n] for n in raws if n in self._write_addr}))


class ModbusTcpDriver(_ModbusDriver):
    """Modbus TCP (MBAP header, function 3/4 reads, function 16 writes).

    host, port: the server (port 502 by default). Other keys: see :class:`_ModbusDriver`
    (``device_id``, ``inputs``, ``outputs``, ``timeout`` s per request, ``connect_timeout`` s,
    ``backoff_min``/``backoff_max`` s, ``max_registers``, ``max_gap``).
    """

    kind = "modbus_tcp"
    config_schema = SchemaRef("drivers.modbus_config:ModbusTcpSchema")
    framer = FramerType.SOCKET

    def __init__(self, host: str, port: int = 502, **kw: Any) -> None:
        if not isinstance(host, str) or not host:
            raise ConfigKeyError(("host",), f"host must be a non-empty string, got {host!r}")
        self.host = host
        self.port = _check_number("port", port, 1, 65535, integer=True)
        kw.setdefault("name", f"{self.kind}:{host}:{self.port}")
        super().__init__(**kw)

    def _new_client(self) -> Any:
        return _BoundedTcpClient(
            self.host, port=self.port, framer=self.framer, timeout=self.connect_timeout, retries=0
        )


class ModbusRtuOverTcpDriver(ModbusTcpDriver):
    """RTU frames (address, PDU, CRC-16) over a TCP socket, as spoken by transparent
    serial-to-Ethernet gateways. Same keys as :class:`ModbusTcpDriver`."""

    kind = "modbus_rtu_tcp"
    framer = FramerType.RTU


#: Modbus over Serial Line V1.02, 2.5.1.1: above 19200 bit/s the inter-character (t1.5) and
#: inter-frame (t3.5) times are fixed at 750 us and 1.750 ms
RTU_FIXED_T15, RTU_FIXED_T35, RTU_FIXED_ABOVE = 750e-6, 1.75e-3, 19200


def rtu_timing(baudrate: int, bytesize: int = 8, parity: str = "N", stopbits: int = 1) -> tuple[float, float, float]:
    """``(character time, t1.5, t3.5)`` in seconds on a serial line.

    A character is start bit + ``bytesize`` data bits + parity bit (if any) + stop bits (11 bits
    in the standard 8E1/8N2 frame). t1.5 and t3.5 are 1.5 and 3.5 character times, fixed at
    0.75 ms and 1.75 ms above 19200 bit/s (Modbus over Serial Line V1.02, 2.5.1.1).
    """
    char = (1 + bytesize + (parity != "N") + stopbits) / baudrate
    if baudrate > RTU_FIXED_ABOVE:
        return char, RTU_FIXED_T15, RTU_FIXED_T35
    return char, 1.5 * char, 3.5 * char


class _BoundedSerialClient(ModbusSerialClient):
    """pymodbus's sync serial client bounded by the request deadline, and keeping the silent
    interval between frames.

    * **Deadline.** pymodbus polls ``in_waiting`` for up to ``comm_params.timeout_connect`` in
      *each* ``recv`` and checks its own deadline only between them, so a device trickling a
      partial frame could stretch a request to about twice its timeout. :meth:`_wait_for_data` here
      polls until ``deadline`` at most (``time.monotonic()``; pymodbus uses ``time.time()``).
    * **End of a reply.** As pymodbus does, a reply is taken as ended when ``in_waiting`` has not
      grown for one poll interval (4 character times, at least 1 ms); the frame itself is
      delimited by its length and CRC (the framer), not by timing. The time the count last grew
      is kept as the end of the last frame on the line.
    * **Silent interval.** Before sending, wait until t3.5 has passed since the end of the last
      frame received or sent (our own frame ends ``len * char`` after ``write`` returns: the UART
      is still shifting it out). pymodbus 3.16 does not wait; at 19200 bit/s and below its poll
      interval happens to exceed t3.5 after a reply, above 19200 it does not (1 ms < 1.75 ms).
    * Reads never block (``timeout=0``; only bytes already waiting are read); ``write_timeout``
      is the driver's per-request ``timeout`` (a write blocks only under flow control).
    """

    deadline: float = math.inf  # time.monotonic() seconds, set per request by the driver

    def __init__(self, port: str, *, t35: float, char: float, request_timeout: float, **kw: Any) -> None:
        super().__init__(port, **kw)
        self.t35, self.char, self.request_timeout = t35, char, request_timeout
        self.line_quiet_from = 0.0  # monotonic: end of the last frame seen on the line + t3.5

    def connect(self) -> bool:
        if self.socket is None and super().connect():
            self.socket.timeout = 0  # type: ignore[union-attr]
            self.socket.write_timeout = self.request_timeout  # type: ignore[union-attr]
        return self.socket is not None

    def send(self, request: bytes, addr: tuple | None = None) -> int:
        if request:
            wait = min(self.line_quiet_from, self.deadline) - time.monotonic()
            if wait > 0.0:
                time.sleep(wait)
        size = super().send(request, addr)
        self.line_quiet_from = time.monotonic() + len(request) * self.char + self.t35
        return size

    def _wait_for_data(self) -> int:
        size = 0
        while True:
            available = self._in_waiting()
            now = time.monotonic()
            if available != size:
                size = available
                self.line_quiet_from = now + self.t35
            elif size:  # no growth for one poll interval: the reply has ended
                return size
            if now >= self.deadline:
                return size
            time.sleep(min(self._recv_interval, max(self.deadline - now, 0.0)))


class ModbusRtuDriver(_ModbusDriver):
    """Modbus RTU on a serial line (RS-485/RS-232; pymodbus's serial client over ``pyserial``).

    port: device path (``/dev/ttyUSB0``, better ``/dev/serial/by-id/...``, stable across
    re-plugging); baudrate (bit/s, 19200), parity (``N``/``E``/``O``; ``E`` is the Modbus
    default), stopbits (1, 2), bytesize (8: RTU carries 8-bit bytes; the key exists to be
    explicit). ``device_id`` (1..247, per driver or per point)
    addresses one slave on a multi-drop line; 0 (broadcast: no reply) and 248..255 (reserved)
    are refused. Other keys as :class:`ModbusTcpDriver`.

    Differences from TCP (see :class:`_BoundedSerialClient` for the timing):

    * A timeout or a malformed reply keeps the port open: the line is fine, one device is
      silent or garbled. Bytes waiting before a request are discarded (pymodbus), so a late
      reply that arrived meanwhile is not taken for the next answer; one still arriving after
      the next request is sent is skipped by device id when it is another device's, but from
      the same device it cannot be told apart (RTU has no transaction id): ``timeout`` must
      exceed the devices' worst turnaround. After a timeout, the remaining reads of the same
      device in the same call are not sent (``TIMEOUT``, "did not answer earlier in this
      call"), so a dead device costs one ``timeout`` per scan; other devices are still read.
    * An I/O error of the port itself (adapter unplugged: ``EIO``) closes it: ``COMMS_LOST``,
      and the background connector reopens the path with backoff.
    * ``timeout`` must cover the largest request and its reply on the wire at ``baudrate``
      (checked at construction) plus the device's turnaround time.
    """

    kind = "modbus_rtu"
    config_schema = SchemaRef("drivers.modbus_config:ModbusRtuSchema")

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = 19200,
        parity: str = "N",
        stopbits: int = 1,
        bytesize: int = 8,
        **kw: Any,
    ) -> None:
        if not isinstance(port, str) or not port:
            raise ConfigKeyError(("port",), f"port must be a non-empty string (a serial device path), got {port!r}")
        if parity not in ("N", "E", "O"):
            raise ConfigKeyError(("parity",), f"parity must be 'N', 'E' or 'O', got {parity!r}")
        self.port = port
        self.serial_options = {
            "baudrate": _check_number("baudrate", baudrate, 50, 10_000_000, integer=True),
            "parity": parity,
            "stopbits": _check_number("stopbits", stopbits, 1, 2, integer=True),
            "bytesize": _check_number("bytesize", bytesize, 8, 8, integer=True),
        }
        self.char_time, self.t15, self.t35 = rtu_timing(**self.serial_options)
        kw.setdefault("name", f"{self.kind}:{port}")
        super().__init__(**kw)
        ids = {self.device_id, *(a.device_id for a in (*self._in_addr.values(), *self._out_addr.values()))}
        for dev in sorted(ids):
            if not 1 <= dev <= 247:
                addr = {**self._in_addr, **self._out_addr}
                where = next((p + ("device_id",) for n, p in self._point_path.items()
                              if addr[n].device_id == dev != self.device_id), ("device_id",))
                raise ConfigKeyError(where,
                    f"device_id must be in [1, 247] on a serial line (0 is broadcast, 248..255 reserved), got {dev}"
                )
        self._check_wire_time()
        self._silent: dict[int, PointFault] = {}  # device -> fault: no answer earlier in this call
        self._timed_out = False

    def _check_wire_time(self) -> None:
        longest = self.max_wire_time
        if self.timeout < longest:
            raise ConfigKeyError(("timeout",),
                f"timeout {self.timeout} s is shorter than the {longest:.4f} s the largest request and "
                f"its reply take on the wire at {self.serial_options['baudrate']} bit/s; raise timeout "
                f"or lower max_registers"
            )

    def plan_exchange(self, read: Mapping[str, ModbusPointAddress], write: Mapping[str, ModbusPointAddress]) -> None:
        super().plan_exchange(read, write)
        self._check_wire_time()

    @property
    def max_wire_time(self) -> float:
        """Seconds the largest planned request and its reply occupy the line (no turnaround):
        a read is 8 bytes out and 5 + 2n back, a function-16 write 9 + 2n out and 8 back."""
        frames = [8 + 5 + 2 * g.count for g in self._read_groups]
        frames += [9 + 2 * b.count + 8 for b in self._write_blocks]
        return max(frames, default=0) * self.char_time

    def _open(self) -> None:
        try:
            import serial  # noqa: F401  (pymodbus's serial client needs it)
        except ImportError as exc:
            raise DriverInitializationError(
                f"{self.name}: modbus_rtu needs pyserial (pip install 'smc-runtime[serial]')"
            ) from exc
        super()._open()

    def _new_client(self) -> Any:
        return _BoundedSerialClient(
            self.port, t35=self.t35, char=self.char_time, request_timeout=self.timeout,
            framer=FramerType.RTU, timeout=self.timeout, retries=0, **self.serial_options,
        )  # fmt: skip

    def read_groups(self, groups: Iterable[_Group], t_end: float | None) -> dict[str, Raw | PointFault]:
        self._silent = {}
        return super().read_groups(groups, t_end)

    def _read_group(self, g: _Group, t_end: float | None, out: dict[str, Raw | PointFault]) -> None:
        silent = self._silent.get(g.device_id)
        if silent is not None:
            self.stats.record_error(Reason.TIMEOUT, silent.detail)
            for n, _, _ in g.points:
                out[n] = silent
            return
        self._timed_out = False
        super()._read_group(g, t_end, out)
        if self._timed_out:
            self._silent[g.device_id] = PointFault(
                Reason.TIMEOUT, f"{self.name}: device {g.device_id} did not answer earlier in this call"
            )

    def _io_fault(self, reason: Reason, exc: BaseException, t0: float) -> PointFault:
        """TIMEOUT and MALFORMED_REPLY keep the port (unless pymodbus closed it); the rest, an
        I/O error of the port itself, closes it as for TCP."""
        client = self._client
        if reason not in (Reason.TIMEOUT, Reason.MALFORMED_REPLY) or client is None or client.socket is None:
            return super()._io_fault(reason, exc, t0)
        self.stats.record_request(time.monotonic() - t0)
        detail = f"{self.name}: {type(exc).__name__}: {exc}"
        self.stats.record_error(reason, detail)
        self._timed_out = reason is Reason.TIMEOUT
        return PointFault(reason, detail)
