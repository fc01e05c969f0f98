"""The lockstep protocol between the runtime's drivers and the plant simulator.

Lockstep makes a software-in-the-loop (SIL) run deterministic: the simulated plant moves only
when the runtime says its scan is done, and the runtime's read waits until the plant has moved.
The exchange travels over the *same* transport as the process values (Modbus TCP registers or
CAN frames), so a SIL run exercises the field drivers unchanged. This module is the single
definition both ends import: on the runtime side it is the *layer* that puts a field driver
in lockstep (:func:`in_lockstep`; ``drivers.modbus`` / ``drivers.can`` import it only when a
driver is configured with ``lockstep``), on the simulator side :mod:`sim_plant.serve_modbus`
and :mod:`sim_plant.serve_can` use its messages and :class:`LockstepPlant`. It uses the
standard library only (and :mod:`drivers.base` for its configuration errors); it reaches a
field driver only through the public hooks the driver offers for a layer (see the modules
``drivers.modbus`` and ``drivers.can``). The pydantic schema of the ``lockstep`` section is
:mod:`drivers.lockstep_config`.

Messages
--------
``tick n`` (runtime -> simulator)
    "the outputs of my scan that read state ``n`` are written: advance from ``t_n`` to
    ``t_(n+1)``". Modbus: ``n`` as uint32 in two holding registers (``tick_register``,
    big-endian word order) written *after* the output registers, in the same function-16
    request when they are contiguous. CAN: a frame ``tick_id`` of 5 bytes, ``n`` as uint32
    little-endian and a kind byte (``0`` advance, ``1`` sync request), sent after the output
    frames.
``ack n`` (simulator -> runtime)
    "the sensor values now published are the plant outputs at ``t_n``". Modbus: ``n`` as uint32
    in two registers (``ack_register``) placed contiguous with the sensor registers so that one
    read returns both. CAN: a frame ``ack_id`` of 4 bytes (uint32 little-endian), sent after the
    sensor frames.

CAN protocol versions
    **1** (default, any classic CAN bus): the tick and the ack are frames of their own, as
    above: four frames per scan (outputs, tick, sensors, ack).
    **2** (``embed: true``): the tick rides in the *last* output frame the runtime sends in a
    scan and the ack in the last sensor frame the simulator sends, as a 6-byte trailer after
    the frame's signal bytes (offset = the frame's own length ``L``): uint32 LE ``n``, a kind
    byte (``0`` advance, ``1`` sync, ``2`` ack) and the version byte ``2``
    (:func:`append_trailer`, :func:`split_trailer`). A frame of ``L + 6 <= 8`` bytes stays a
    classic frame; a longer one is sent as a CAN FD frame, zero-padded to the next FD length
    (12, 16, 20, 24, 32, 48, 64), so the bus must be opened for CAN FD (SocketCAN
    ``bus_options: {fd: true}``; vcan carries FD frames; the ``virtual`` bus any). Two frames
    per scan. The version-1 tick frame remains for what has no output frame to ride on (a sync
    request, the tick of an input-only driver, ``on_change`` outputs unchanged) and the
    version-1 ack frame for a publish without sensor frames; both ends accept both forms, so
    a version-2 runtime also works against a version-2 simulator that falls back.

Sequence numbers count modulo 2**32 (:func:`seq_next`); simulated time is ``t_n = n * period``
computed as ``n * period_ns / 1e9`` with ``period_ns = round(period * 1e9)``, the executive's
own expression, so both ends compute the same float.

The simulator (:class:`LockstepPlant`)
--------------------------------------
Holds state ``n`` (plant at ``t_n``, sensors and ``ack n`` published). On ``tick m``:

* ``m == n``: write the actuator values currently received to the device, advance it to
  ``t_(n+1)``, publish the sensors, then ``ack n+1`` (in that order);
* otherwise (a duplicate, a tick from before a restart, a CAN sync request): do not advance;
  CAN republishes the sensors and ``ack n`` so that a runtime that lost the exchange can resync.

At start-up it brings the device to ``t_0``, publishes the sensors and ``ack 0`` before serving
(Modbus: before listening; CAN: one broadcast). The plant therefore only moves in whole periods
and only on a tick: it is paused whenever the runtime is.

The runtime's side: a layer around the field driver (:func:`in_lockstep`)
---------------------------------------------------------------------------
The driver in lockstep is the field driver's class with a layer mixed in before it
(:func:`lockstep_class`: :class:`RegisterLockstep` for a driver offering the register hooks
of ``drivers.modbus``, :class:`FrameLockstep` for the frame hooks of ``drivers.can``); the
field driver's own code knows nothing of the exchange; the drivers' ``from_config`` hands a
``lockstep`` key to :func:`in_lockstep`.

Per scan ``k``: ``read_inputs`` waits for the ack it expects, returns the sensor values stamped
with the scan's clock time (they are the plant at exactly ``t_k``), then ``write_outputs`` sends
the outputs and ``tick n``. State: ``expect`` (the ack awaited, or *unsynchronised*) and the tick
owed for the last state read.

* **synchronised**, ``ack == expect``: GOOD; the tick owed becomes ``expect``, ``expect + 1`` is
  awaited next;
* ``ack == expect - 1`` (the simulator has not processed the tick yet): wait (Modbus: poll the
  ack group every ``poll`` s; CAN: receive frames in the read until the ack comes), bounded by
  ``timeout`` (wall-clock s); on timeout every input is ``BAD``/``TIMEOUT`` and the driver
  becomes unsynchronised;
* any other ack (the simulator restarted, or another runtime drove it): *resync*: accept the
  simulator's state as it is (counted ``lockstep_resyncs``);
* **unsynchronised** (after ``open`` or a timeout): accept the current state (CAN first sends a
  sync request and waits for the next ack frame, since frames are not stored anywhere).

If a scan writes no output to a lockstep driver (an input-only driver), its read sends the tick
owed before waiting, so every driver of the simulator ticks every scan. Ticks are idempotent
(the simulator ignores ``tick m != n``), so resending one after a failure is safe.

The wait is bounded by ``timeout`` alone, not by the executive's I/O budget: under a virtual
clock the scan has no wall-clock deadline, and a slow simulator (a QEMU guest runs Python about
18x slower) must not turn into spurious BAD values that would make the run depend on the load.
A dead simulator still cannot stall the runtime for longer than ``timeout`` per scan.

Configuration (driver key ``lockstep``, read by both ends from the same mapping)
--------------------------------------------------------------------------------
Modbus: ``{tick_register, ack_register, ack_table (input|holding, default input), period,
timeout (default 2.0), poll (default 0.0002)}``.
CAN: ``{tick_id, ack_id, extended (default false), period, timeout (default 2.0), embed
(default false: protocol version 1; true: version 2)}``.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

from drivers.base import ConfigKeyError, PointFault, Raw, Reason


__all__ = [
    "SEQ_MOD",
    "TICK_ADVANCE",
    "TICK_SYNC",
    "KIND_ACK",
    "TRAILER_SIZE",
    "TRAILER_VERSION",
    "LOCKSTEP_ACK",
    "LOCKSTEP_TICK",
    "CanLockstep",
    "FrameLockstep",
    "LockstepLayer",
    "LockstepPlant",
    "ModbusLockstep",
    "RegisterLockstep",
    "append_trailer",
    "check_fd",
    "decode_ack",
    "fd_length",
    "decode_tick",
    "configured_in_lockstep",
    "in_lockstep",
    "lockstep_class",
    "lockstep_errors",
    "encode_ack",
    "encode_tick",
    "seq_next",
    "seq_prev",
    "sim_time",
    "split_trailer",
    "trailer_packer",
    "trailer_packers",
]

#: sequence numbers are uint32 and wrap
SEQ_MOD = 1 << 32
#: kind byte of a CAN tick frame
TICK_ADVANCE, TICK_SYNC = 0, 1

#: kind byte of a version-2 trailer carrying an ack
KIND_ACK = 2
#: protocol version byte closing a version-2 trailer
TRAILER_VERSION = 2

_TICK = struct.Struct("<IB")
_ACK = struct.Struct("<I")
_TRAILER = struct.Struct("<IBB")
#: bytes of a version-2 trailer (n, kind, version)
TRAILER_SIZE = _TRAILER.size
_FD_LENGTHS = (12, 16, 20, 24, 32, 48, 64)


def seq_next(n: int) -> int:
    """``n + 1`` modulo 2**32."""
    return (n + 1) % SEQ_MOD


def seq_prev(n: int) -> int:
    """``n - 1`` modulo 2**32."""
    return (n - 1) % SEQ_MOD


def period_ns(period: float) -> int:
    """The period in integer nanoseconds, as :class:`runtime.scan.Executive` rounds it."""
    return int(round(period * 1e9))


def sim_time(n: int, period_ns_: int) -> float:
    """Simulated time of state ``n`` (s): ``n * period_ns / 1e9``, the executive's expression
    for the start of scan ``n`` on a virtual clock started at 0."""
    return n * period_ns_ / 1e9


# ---------------------------------------------------------------------------------- configs
def _number(where: str, cfg: Mapping[str, Any], key: str, default: Any = None, *, lo: float,
            hi: float = math.inf, integer: bool = False) -> Any:
    v = cfg.get(key, default)
    if v is None:
        raise ConfigKeyError((key,), f"{where}: {key!r} is required")
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigKeyError((key,), f"{where}: {key} must be a number, got {v!r}")
    if integer and v != int(v):
        raise ConfigKeyError((key,), f"{where}: {key} must be an integer, got {v!r}")
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ConfigKeyError((key,), f"{where}: {key} must be in [{lo}, {hi}], got {v!r}")
    return int(v) if integer else float(v)


def _check_mapping(cfg: Any, known: frozenset[str]) -> str:
    """``"lockstep"`` (the prefix of error messages) once ``cfg`` is a mapping of known keys.

    Errors of the configs are :class:`~drivers.base.ConfigKeyError` at the key within the
    lockstep mapping (a driver puts ``("lockstep",)`` before it)."""
    where = "lockstep"
    if not isinstance(cfg, Mapping):
        raise ConfigKeyError((), f"{where} must be a mapping, got {cfg!r}")
    extra = set(cfg) - known
    if extra:
        raise ConfigKeyError((sorted(extra)[0],),
                             f"{where}: unknown keys {sorted(extra)}; known: {sorted(known)}")
    return where


@dataclass(frozen=True)
class ModbusLockstep:
    """Lockstep over Modbus registers (see the module docstring).

    tick_register: first of the two holding registers the runtime writes ``n`` to (0-based).
    ack_register: first of the two registers the simulator publishes ``n`` in; put it right
        after (or before) the sensor registers so one read returns both.
    ack_table: ``input`` (default) or ``holding``: the table the ack is read from.
    period: s, simulated time one tick advances (the scan period).
    timeout: s (wall clock), the longest a read waits for the expected ack.
    poll: s (wall clock) between two reads of the ack while waiting.
    """

    tick_register: int
    ack_register: int
    period: float
    ack_table: str = "input"
    timeout: float = 2.0
    poll: float = 0.0002

    KEYS = frozenset({"tick_register", "ack_register", "ack_table", "period", "timeout", "poll"})

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | ModbusLockstep) -> ModbusLockstep:
        if isinstance(cfg, ModbusLockstep):
            return cfg
        where = _check_mapping(cfg, cls.KEYS)
        table = cfg.get("ack_table", "input")
        if table not in ("input", "holding"):
            raise ConfigKeyError(("ack_table",),
                                 f"{where}: ack_table must be 'input' or 'holding', got {table!r}")
        return cls(
            tick_register=_number(where, cfg, "tick_register", lo=0, hi=65534, integer=True),
            ack_register=_number(where, cfg, "ack_register", lo=0, hi=65534, integer=True),
            period=_positive(where, cfg, "period"),
            ack_table=table,
            timeout=_positive(where, cfg, "timeout", 2.0, hi=3600.0),
            poll=_positive(where, cfg, "poll", 0.0002, hi=1.0),
        )

    @property
    def period_ns(self) -> int:
        return period_ns(self.period)


@dataclass(frozen=True)
class CanLockstep:
    """Lockstep over CAN frames (see the module docstring).

    tick_id: id of the tick frame (runtime -> simulator); ack_id: id of the ack frame.
    extended: both ids are 29-bit. period, timeout: as for Modbus.
    embed: protocol version 2 (tick and ack as trailers of the signal frames; see the module
        docstring); false: version 1 (frames of their own).
    """

    tick_id: int
    ack_id: int
    period: float
    extended: bool = False
    timeout: float = 2.0
    embed: bool = False

    KEYS = frozenset({"tick_id", "ack_id", "extended", "period", "timeout", "embed"})

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | CanLockstep) -> CanLockstep:
        if isinstance(cfg, CanLockstep):
            return cfg
        where = _check_mapping(cfg, cls.KEYS)
        ext = cfg.get("extended", False)
        if not isinstance(ext, bool):
            raise ConfigKeyError(("extended",), f"{where}: extended must be true or false, got {ext!r}")
        top = 0x1FFFFFFF if ext else 0x7FF
        tick = _number(where, cfg, "tick_id", lo=0, hi=top, integer=True)
        ack = _number(where, cfg, "ack_id", lo=0, hi=top, integer=True)
        if tick == ack:
            raise ConfigKeyError(("ack_id",), f"{where}: tick_id and ack_id must differ (both 0x{tick:X})")
        embed = cfg.get("embed", False)
        if not isinstance(embed, bool):
            raise ConfigKeyError(("embed",), f"{where}: embed must be true or false, got {embed!r}")
        return cls(tick, ack, _positive(where, cfg, "period"), ext,
                   _positive(where, cfg, "timeout", 2.0, hi=3600.0), embed)

    @property
    def version(self) -> int:
        """The CAN protocol version: 1 (separate frames) or 2 (embedded trailers)."""
        return 2 if self.embed else 1

    @property
    def period_ns(self) -> int:
        return period_ns(self.period)


def _positive(where: str, cfg: Mapping[str, Any], key: str, default: Any = None,
              hi: float = math.inf) -> float:
    v = _number(where, cfg, key, default, lo=0.0, hi=hi)
    if v <= 0:
        raise ConfigKeyError((key,), f"{where}: {key} must be > 0 (s), got {v!r}")
    if key == "period" and period_ns(v) <= 0:
        raise ConfigKeyError((key,), f"{where}: period {v!r} s is below 1 ns")
    return v


def lockstep_errors(cfg: Mapping[str, Any], scan_period: float, *,
                    can_ids: bool) -> list[ConfigKeyError]:
    """Every problem of a schema-valid ``lockstep`` mapping, at its key within it: CAN ids
    (``can_ids``) fit 11 bits unless ``extended`` and differ; ``period`` equals the scan
    period (one tick advances the simulated plant by one scan)."""
    errors = []
    if can_ids:
        top = 0x1FFFFFFF if cfg.get("extended", False) else 0x7FF
        for key in ("tick_id", "ack_id"):
            v = cfg[key]
            if v > top:
                errors.append(ConfigKeyError((key,), f"must be <= 0x7FF for an 11-bit id (got "
                                                     f"0x{v:X}); set extended: true for 29-bit ids"))
        if not errors and cfg["tick_id"] == cfg["ack_id"]:
            errors.append(ConfigKeyError(("ack_id",), "must differ from tick_id (both "
                                                      f"0x{cfg['ack_id']:X})"))
    period = cfg["period"]
    if round(period * 1e9) != round(scan_period * 1e9):
        errors.append(ConfigKeyError(("period",), f"must equal scan.period {scan_period:g} s (a "
                                                  "tick advances the simulated plant by one scan; "
                                                  f"got {period:g} s)"))
    return errors


# ------------------------------------------------------------------------------ CAN frames
def encode_tick(n: int, kind: int = TICK_ADVANCE) -> bytes:
    """Payload of a tick frame: ``n`` (uint32 LE) and the kind byte."""
    return _TICK.pack(n % SEQ_MOD, kind)


def decode_tick(data: bytes) -> tuple[int, int] | None:
    """``(n, kind)`` of a tick payload; ``None`` if it is not 5 bytes or the kind is unknown."""
    if len(data) != _TICK.size:
        return None
    n, kind = _TICK.unpack(bytes(data))
    return (n, kind) if kind in (TICK_ADVANCE, TICK_SYNC) else None


def encode_ack(n: int) -> bytes:
    """Payload of an ack frame: ``n`` (uint32 LE)."""
    return _ACK.pack(n % SEQ_MOD)


def decode_ack(data: bytes) -> int | None:
    """``n`` of an ack payload; ``None`` if it is not 4 bytes."""
    if len(data) != _ACK.size:
        return None
    return _ACK.unpack(bytes(data))[0]


def fd_length(n: int) -> int:
    """The shortest frame length that holds ``n`` bytes: ``n`` itself up to 8 (classic CAN),
    else the next CAN FD length (12, 16, 20, 24, 32, 48, 64); ``ValueError`` above 64."""
    if n <= 8:
        return n
    for length in _FD_LENGTHS:
        if n <= length:
            return length
    raise ValueError(f"{n} bytes do not fit in a CAN FD frame (64 bytes)")


def append_trailer(payload: bytes, n: int, kind: int) -> tuple[bytes, bool]:
    """``(data, is_fd)``: the frame ``payload`` (its ``L`` signal bytes) followed by the
    version-2 trailer ``(n, kind)``, zero-padded to a valid length; ``is_fd`` when it no longer
    fits a classic frame (more than 8 bytes)."""
    data = bytes(payload) + _TRAILER.pack(n % SEQ_MOD, kind, TRAILER_VERSION)
    length = fd_length(len(data))
    return data + bytes(length - len(data)), length > 8


def trailer_packer(length: int) -> tuple[Callable[[bytes | bytearray, int, int], bytes], bool]:
    """``(pack, is_fd)`` for frames of ``length`` signal bytes, the layout of
    :func:`append_trailer` computed once: ``pack(payload, n, kind)`` (``payload`` of exactly
    ``length`` bytes) is ``append_trailer(payload, n, kind)[0]`` in one :mod:`struct` call."""
    total = fd_length(length + TRAILER_SIZE)
    packer = struct.Struct(f"<{length}sIBB{total - length - TRAILER_SIZE}x").pack

    def pack(payload: bytes | bytearray, n: int, kind: int) -> bytes:
        return packer(payload, n % SEQ_MOD, kind, TRAILER_VERSION)

    return pack, total > 8


def split_trailer(data: bytes | bytearray, length: int) -> tuple[bytes | bytearray, tuple[int, int] | None]:
    """``(signal bytes, (n, kind) | None)`` of a received frame whose signals take ``length``
    bytes: the trailer is recognised by its place (offset ``length``), its version byte and a
    known kind; otherwise the data is returned whole with ``None``."""
    end = length + TRAILER_SIZE
    if len(data) < end or data[end - 1] != TRAILER_VERSION:
        return data, None
    n, kind, _ = _TRAILER.unpack_from(data, length)
    if kind not in (TICK_ADVANCE, TICK_SYNC, KIND_ACK):
        return data, None
    return data[:length], (n, kind)


# --------------------------------------------------------------------------- runtime side
#: pseudo points of the register exchange in the field driver's request plans (no point's name)
LOCKSTEP_TICK, LOCKSTEP_ACK = "<lockstep tick>", "<lockstep ack>"


def trailer_packers(lengths: Iterable[int]) -> dict[int, tuple[Callable[[bytes | bytearray, int, int], bytes], bool]]:
    """``{length: trailer_packer(length)}`` for the signal lengths of the frames an end sends
    (the last frame of its writes carries the trailer), made once."""
    return {n: trailer_packer(n) for n in set(lengths)}


def check_fd(driver: Any) -> None:
    """Protocol version 2 on a CAN driver whose bus does not carry CAN FD: a
    :class:`~drivers.base.ConfigKeyError` at ``lockstep.embed`` naming the first frame that
    needs FD with its trailer."""
    if driver.fd_capable:
        return
    for key, length in (*driver.received_frames.items(), *driver.sent_frames.items()):
        if length + TRAILER_SIZE > 8:
            raise ConfigKeyError(
                ("lockstep", "embed"), f"{driver.name}: lockstep embed: frame 0x{key[0]:X} ({length} bytes) "
                f"needs CAN FD with its {TRAILER_SIZE}-byte trailer: set bus_options: {{fd: true}}")


class LockstepLayer:
    """What both transports share: the exchange's state and its bookkeeping.

    Mixed in before a field driver class (:func:`lockstep_class`); the constructor takes
    ``lockstep`` (the driver's ``lockstep`` mapping, checked by :attr:`CONFIG`) and passes every
    other keyword to the field driver. State: ``_expect`` (the ack awaited; ``None``:
    unsynchronised), ``_tick_due`` (the tick owed for the state last read), ``_ticked``
    (whether it was sent since that read). ``HOOKS``: the public names the field driver class
    must offer."""

    HOOKS: ClassVar[tuple[str, ...]] = ()
    CONFIG: ClassVar[Any]

    def __init__(self, *args: Any, lockstep: Mapping[str, Any], **kw: Any) -> None:
        super().__init__(*args, **kw)  # type: ignore[call-arg]
        try:
            ls = self.CONFIG.from_config(lockstep)
        except ValueError as exc:  # placed within the driver's section
            raise ConfigKeyError(("lockstep", *getattr(exc, "path", ())), f"{self.name}: {exc}") from None
        #: the lockstep configuration (:class:`ModbusLockstep` or :class:`CanLockstep`)
        self.lockstep = ls
        self._expect: int | None = None
        self._tick_due: int | None = None
        self._ticked = False
        self._attach(ls)

    def _attach(self, ls: Any) -> None:
        """Fit the exchange onto the field driver (config checks, plans, hooks)."""
        raise NotImplementedError

    def _open(self) -> None:
        self._expect, self._tick_due, self._ticked = None, None, False
        super()._open()  # type: ignore[misc]

    def _synchronised(self, ack: int) -> None:
        """Take ``ack``, the state just read (a resync when it is not the ack awaited): owe
        its tick, await the next."""
        expect = self._expect
        if expect is not None and ack != expect:
            self.stats.count("lockstep_resyncs")
        self._expect, self._tick_due = seq_next(ack), ack

    def _timed_out(self, names: Iterable[str], detail: str) -> dict[str, PointFault]:
        """No ack in time: every input ``BAD``/``TIMEOUT``, and unsynchronised."""
        self._expect = None
        self.stats.record_error(Reason.TIMEOUT, detail)
        return dict.fromkeys(names, PointFault(Reason.TIMEOUT, detail))


class RegisterLockstep(LockstepLayer):
    """Lockstep in registers (the hooks of ``drivers.modbus``): the ack (uint32 in
    ``ack_register``, ``+1``) is read in the first request of every read, which is repeated
    every ``poll`` s while the ack is the previous state; the tick (uint32 in
    ``tick_register``, ``+1``, holding) is written after the outputs, in their request when
    contiguous. :attr:`ack_address` and :attr:`tick_address` are where the simulator serves
    them."""

    HOOKS = ("plan_exchange", "read_groups", "read_plan", "input_addresses", "output_addresses")
    CONFIG = ModbusLockstep

    def _attach(self, ls: ModbusLockstep) -> None:
        from drivers.modbus import ModbusPointAddress
        from drivers.scaling import RegisterFormat

        u32 = RegisterFormat("uint32")
        self.ack_address = ModbusPointAddress(self.device_id, ls.ack_table, ls.ack_register, u32)
        self.tick_address = ModbusPointAddress(self.device_id, "holding", ls.tick_register, u32)
        for what, a, points in (("ack_register", self.ack_address, self.input_addresses),
                                ("tick_register", self.tick_address, self.output_addresses)):
            mine = set(range(a.address, a.end))
            for n, p in points.items():
                if (p.device_id, p.table) == (a.device_id, a.table) and mine & set(range(p.address, p.end)):
                    raise ConfigKeyError(("lockstep", what), f"lockstep: {what} {a.address} overlaps point {n!r}")
        self.plan_exchange({LOCKSTEP_ACK: self.ack_address}, {LOCKSTEP_TICK: self.tick_address})
        plan = self.read_plan
        self._ack_request, self._other_requests = plan[:1], plan[1:]

    def _read_raw(self, names: Iterable[str], budget: float | None) -> dict[str, Raw | PointFault]:
        ls = self.lockstep
        t_end = time.monotonic() + ls.timeout
        if self._tick_due is not None and not self._ticked:
            self._write_raw({}, ls.timeout)  # no output written since the last read: tick alone
        self._ticked = False
        while True:
            out = self.read_groups(self._ack_request, t_end)
            ack = out.pop(LOCKSTEP_ACK)
            if type(ack) is PointFault:  # the link: expect kept, a restarted simulator is a resync
                return dict.fromkeys(names, ack)
            a = int(ack.value)
            expect = self._expect
            if expect is None or a != seq_prev(expect):  # the ack awaited, or a resync
                break
            if time.monotonic() + ls.poll >= t_end:
                return self._timed_out(names, f"{self.name}: lockstep: no ack {expect} within {ls.timeout} s (at {a})")
            self.stats.count("lockstep_polls")
            time.sleep(ls.poll)
        self._synchronised(a)
        if self._other_requests:
            out.update(self.read_groups(self._other_requests, t_end))
        return out

    def _write_raw(self, raws: Mapping[str, float], budget: float | None) -> dict[str, PointFault]:
        n = self._tick_due
        if n is None:
            return super()._write_raw(raws, budget)
        faults = super()._write_raw({**raws, LOCKSTEP_TICK: float(n)}, budget)
        self._ticked = faults.pop(LOCKSTEP_TICK, None) is None
        return faults


class FrameLockstep(LockstepLayer):
    """Lockstep in CAN frames (the hooks of ``drivers.can``): the tick goes after the output
    frames (version 1: a ``tick_id`` frame; version 2: a trailer of the last output frame), the
    read waits for the ack (an ``ack_id`` frame or a trailer of a sensor frame) receiving the
    frames itself in the scan thread (``receive_in_caller``: no notifier, one thread hand-off
    fewer per scan; a driver given listeners keeps its notifier and the read waits on a
    condition variable it signals). The values returned are those of that ack: the inputs
    whose frames came with this exchange are stamped with the read's clock time, the others
    keep their reception time (and age into ``STALE`` as in field use)."""

    HOOKS = ("send_frame", "recv", "handle_frame", "accept", "received_frames", "sent_frames", "fd_capable")
    CONFIG = CanLockstep

    def _attach(self, ls: CanLockstep) -> None:
        frames = {**self.received_frames, **self.sent_frames}
        for what, fid in (("tick_id", ls.tick_id), ("ack_id", ls.ack_id)):
            if (fid, ls.extended) in frames:
                raise ConfigKeyError(("lockstep", what), f"{self.name}: lockstep {what} 0x{fid:X} is also a signal frame")
        self._embed = ls.embed
        if ls.embed:
            check_fd(self)
            self.last_frame_hook = self._tick_trailer
        self._ack_key = (ls.ack_id, ls.extended)
        self._rx_lengths = self.received_frames  # version 2: where a trailer starts
        self._packers = trailer_packers(self.sent_frames.values())
        self.receive_in_caller = True
        self._pump = True  # the read receives the frames itself (no notifier): set by open
        # the latest ack and the acks counted (under _ack_cv when a notifier receives)
        self._ack_cv = threading.Condition()
        self._ack: int | None = None
        self._ack_count = 0
        self._fresh: set[str] = set()  # inputs received since the last read

    def _open(self) -> None:
        with self._ack_cv:
            self._ack, self._ack_count = None, 0
        self._fresh.clear()
        super()._open()
        self._pump = not self.has_notifier

    # ---- reception (scan thread, or the notifier's) -------------------------------------------
    def handle_frame(self, msg: Any) -> None:
        """The ack (frame or trailer) for the exchange; the signals to the field driver."""
        if not msg.is_error_frame:
            key = (msg.arbitration_id, msg.is_extended_id)
            if key == self._ack_key:
                n = decode_ack(msg.data)
                if n is None:
                    self.stats.count("lockstep_bad_ack")
                else:
                    self._ack_received(n)
                return
            if self._embed:
                length = self._rx_lengths.get(key)
                if length is not None:
                    data, trailer = split_trailer(msg.data, length)
                    self._fresh.update(self.accept(msg, data))
                    if trailer is not None:
                        if trailer[1] == KIND_ACK:
                            self._ack_received(trailer[0])
                        else:
                            self.stats.count("lockstep_bad_ack")
                    return
        self._fresh.update(self.accept(msg, msg.data))

    def _ack_received(self, n: int) -> None:
        if self._pump:  # received by the read itself: nobody waits
            self._ack = n
            self._ack_count += 1
            return
        with self._ack_cv:
            self._ack = n
            self._ack_count += 1
            self._ack_cv.notify_all()

    def _receive_ack(self, prev: int, timeout: float) -> int | None:
        """Receive frames until an ack other than ``prev`` (returned; ``None`` or ``prev`` after
        ``timeout`` s): the synchronised read, without a ``done`` closure."""
        recv, handle = self.recv, self.handle_frame
        monotonic = time.monotonic
        deadline = monotonic() + timeout
        while True:
            remaining = deadline - monotonic()
            msg = recv(max(0.0, remaining))
            if msg is not None:
                handle(msg)
                ack = self._ack
                if ack is not None and ack != prev:
                    return ack
            elif remaining <= 0.0:
                return self._ack

    def _receive_until(self, done: Callable[[], bool], timeout: float) -> bool:
        """Receive frames until ``done()`` or ``timeout`` s (wall clock; 0: only the frames
        already queued)."""
        deadline = time.monotonic() + timeout
        while not done():
            remaining = deadline - time.monotonic()
            msg = self.recv(max(0.0, remaining))
            if msg is not None:
                self.handle_frame(msg)
            elif remaining <= 0.0:
                return done()
        return True

    def _wait_ack(self, names: Iterable[str]) -> dict[str, PointFault] | None:
        """Wait for the ack this read needs; the faults of every input on timeout."""
        ls = self.lockstep
        if self._tick_due is not None and not self._ticked:
            self._send_tick(self._tick_due)  # no output written since the last read: tick alone
        self._ticked = False
        pump = self._pump
        expect = self._expect
        if pump and expect is not None:  # the every-scan case: no condition, no closures
            prev = seq_prev(expect)
            ack = self._ack
            if ack is None or ack == prev:
                ack = self._receive_ack(prev, ls.timeout)
            if ack is not None and ack != prev:
                self._synchronised(ack)
                return None
            return self._timed_out(names, f"{self.name}: lockstep: no ack {expect} within {ls.timeout} s")
        cv = self._ack_cv
        with cv:
            expect = self._expect
            if expect is None:  # unsynchronised: ask for the current state, take the next ack
                if pump:
                    self._receive_until(lambda: False, 0.0)  # frames of the past first
                seen = self._ack_count
                self._send_tick(0, TICK_SYNC)

                def done() -> bool:
                    return self._ack_count > seen
            else:
                prev = seq_prev(expect)

                def done() -> bool:
                    return self._ack is not None and self._ack != prev
            ok = self._receive_until(done, ls.timeout) if pump else cv.wait_for(done, ls.timeout)
            ack = self._ack
        if not ok or ack is None:
            awaited = "" if expect is None else expect
            return self._timed_out(names, f"{self.name}: lockstep: no ack {awaited} within {ls.timeout} s")
        self._synchronised(ack)
        return None

    def _read_raw(self, names: Iterable[str], budget: float | None) -> Mapping[str, Raw | PointFault]:
        faults = self._wait_ack(names)
        if faults is not None:
            return faults
        raws = super()._read_raw(names, budget)
        now = self.clock()  # the values of this exchange are the plant at this scan's time
        fresh, self._fresh = self._fresh, set()
        return {n: (Raw(r.value, now) if type(r) is Raw and n in fresh else r)
                for n in names if (r := raws.get(n)) is not None}

    # ---- transmission ------------------------------------------------------------------------
    def _send_tick(self, n: int, kind: int = TICK_ADVANCE) -> bool:
        ls = self.lockstep
        if not self.send_frame(ls.tick_id, ls.extended, encode_tick(n, kind), what="tick"):
            return False
        self.stats.count("lockstep_ticks")
        return True

    def _tick_trailer(self, data: bytes) -> tuple[bytes, bool] | None:
        """``last_frame_hook`` (version 2): the tick owed as the trailer of the last frame."""
        n = self._tick_due
        if n is None:
            return None
        pack, is_fd = self._packers[len(data)]
        return pack(data, n, TICK_ADVANCE), is_fd

    def _write_raw(self, raws: Mapping[str, float], budget: float | None) -> dict[str, PointFault]:
        faults = super()._write_raw(raws, budget)
        n = self._tick_due
        if n is not None:  # version 2: the tick went with the last output frame, or a tick frame
            self._ticked = self.last_frame_hooked or self._send_tick(n)
        return faults


_LAYERS: tuple[type[LockstepLayer], ...] = (RegisterLockstep, FrameLockstep)
_CLASSES: dict[type, type] = {}


def lockstep_class(field_class: type) -> type:
    """The class of ``field_class`` drivers in lockstep: the layer whose hooks it offers
    (:attr:`LockstepLayer.HOOKS`) mixed in before it; made once per class. ``ValueError`` for a
    class that offers no layer's hooks."""
    if issubclass(field_class, LockstepLayer):
        return field_class
    cls = _CLASSES.get(field_class)
    if cls is None:
        layer = next((layer for layer in _LAYERS if all(hasattr(field_class, h) for h in layer.HOOKS)), None)
        if layer is None:
            raise ValueError(f"driver class {field_class.__name__} offers no lockstep hooks "
                             f"(those of {', '.join(layer.__name__ for layer in _LAYERS)})")
        cls = _CLASSES[field_class] = type(
            f"Lockstep{field_class.__name__}", (layer, field_class),
            {"__module__": __name__, "__doc__": f"{field_class.__name__} in lockstep ({layer.__name__})."})
    return cls


def in_lockstep(field_class: type, *, lockstep: Mapping[str, Any], **config: Any) -> Any:
    """A driver of ``field_class`` built from ``config`` (its constructor's keywords), in
    lockstep with a simulated plant; ``lockstep``: the driver's ``lockstep`` mapping."""
    return lockstep_class(field_class)(lockstep=lockstep, **config)


def configured_in_lockstep(field_class: type, lockstep: Mapping[str, Any], scan_period: float, *,
                           can_ids: bool, **config: Any) -> Any:
    """:func:`in_lockstep` for a configuration's driver: the ``lockstep`` section checked
    first against the scan period (:func:`lockstep_errors`, all of them raised together, their
    paths under ``lockstep``); ``can_ids``: the section names CAN ids (tick_id/ack_id)."""
    ConfigKeyError.raise_all(e.within("lockstep") for e in lockstep_errors(
        lockstep, scan_period, can_ids=can_ids))
    return in_lockstep(field_class, lockstep=lockstep, **config)


# ------------------------------------------------------------------------- simulator side
class Device(Protocol):
    """The duck-typed simulated device (:mod:`sim_plant.driver` documents it)."""

    def advance_to(self, t: float) -> None: ...
    def read(self, names: Iterable[str]) -> Mapping[str, Any]: ...
    def write(self, values: Mapping[str, float]) -> None: ...


class LockstepPlant:
    """The simulator's side of the protocol, independent of the transport.

    Args:
        device: the simulated device (raw actuator and sensor values).
        period: s, simulated time per tick.
        sensors: names of the sensor signals to publish.

    ``state`` is ``n``; :meth:`start` brings the device to ``t_0``; :meth:`tick` applies
    ``tick m`` with the actuator values received; :meth:`sensors_now` reads the sensors.
    Counters: ``advanced`` (ticks that moved the plant), ``ignored`` (ticks that did not).
    """

    def __init__(self, device: Device, period: float, sensors: Iterable[str]):
        if not (period > 0 and math.isfinite(period)) or period_ns(period) <= 0:
            raise ValueError(f"period must be > 0 s, got {period!r}")
        self.device = device
        self.period_ns = period_ns(period)
        self.sensors = list(sensors)
        self.steps = 0  # ticks advanced since start (not wrapped: simulated time never wraps)
        self.advanced = 0
        self.ignored = 0

    @property
    def state(self) -> int:
        """``n``, the sequence number of the published state (modulo 2**32)."""
        return self.steps % SEQ_MOD

    @property
    def t(self) -> float:
        """Simulated time of the current state (s)."""
        return sim_time(self.steps, self.period_ns)

    def start(self) -> None:
        """State 0: the device at ``t_0 = 0``."""
        self.steps = 0
        self.device.advance_to(0.0)

    def tick(self, m: int, actuators: Mapping[str, float]) -> bool:
        """Process ``tick m``; True if the plant advanced (``m`` was the current state)."""
        if m != self.state:
            self.ignored += 1
            return False
        if actuators:
            self.device.write(dict(actuators))
        self.steps += 1
        self.device.advance_to(sim_time(self.steps, self.period_ns))
        self.advanced += 1
        return True

    def sensors_now(self) -> dict[str, Any]:
        """``{name: raw value | (value, t) | None}`` from the device."""
        return dict(self.device.read(self.sensors))
