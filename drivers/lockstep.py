"""The lockstep protocol between the runtime's drivers and the plant simulator.

Lockstep makes a software-in-the-loop (SIL) run deterministic: the simulated plant moves only
when the runtime says its scan is done, and the runtime's read waits until the plant has moved.
The exchange travels over the *same* transport as the process values (Modbus TCP registers or
CAN frames), so a SIL run exercises the field drivers unchanged. This module is the single
definition both ends import (``drivers.modbus`` / ``drivers.can`` on the runtime side, only
when a driver is configured with ``lockstep``; :mod:`sim_plant.serve_modbus` /
:mod:`sim_plant.serve_can` on the simulator side). It uses the standard library only.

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

The runtime's driver (``drivers.modbus``, ``drivers.can``)
----------------------------------------------------------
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
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

__all__ = [
    "SEQ_MOD",
    "TICK_ADVANCE",
    "TICK_SYNC",
    "KIND_ACK",
    "TRAILER_SIZE",
    "TRAILER_VERSION",
    "CanLockstep",
    "LockstepPlant",
    "ModbusLockstep",
    "append_trailer",
    "decode_ack",
    "fd_length",
    "decode_tick",
    "encode_ack",
    "encode_tick",
    "seq_next",
    "seq_prev",
    "sim_time",
    "split_trailer",
    "trailer_packer",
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
        raise ValueError(f"{where}: {key!r} is required")
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{where}: {key} must be a number, got {v!r}")
    if integer and v != int(v):
        raise ValueError(f"{where}: {key} must be an integer, got {v!r}")
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ValueError(f"{where}: {key} must be in [{lo}, {hi}], got {v!r}")
    return int(v) if integer else float(v)


def _check_mapping(cfg: Any, known: frozenset[str]) -> str:
    """``"lockstep"`` (the prefix of error messages) once ``cfg`` is a mapping of known keys."""
    where = "lockstep"
    if not isinstance(cfg, Mapping):
        raise ValueError(f"{where} must be a mapping, got {cfg!r}")
    extra = set(cfg) - known
    if extra:
        raise ValueError(f"{where}: unknown keys {sorted(extra)}; known: {sorted(known)}")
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
            raise ValueError(f"{where}: ack_table must be 'input' or 'holding', got {table!r}")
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
            raise ValueError(f"{where}: extended must be true or false, got {ext!r}")
        top = 0x1FFFFFFF if ext else 0x7FF
        tick = _number(where, cfg, "tick_id", lo=0, hi=top, integer=True)
        ack = _number(where, cfg, "ack_id", lo=0, hi=top, integer=True)
        if tick == ack:
            raise ValueError(f"{where}: tick_id and ack_id must differ (both 0x{tick:X})")
        embed = cfg.get("embed", False)
        if not isinstance(embed, bool):
            raise ValueError(f"{where}: embed must be true or false, got {embed!r}")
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
        raise ValueError(f"{where}: {key} must be > 0 (s), got {v!r}")
    if key == "period" and period_ns(v) <= 0:
        raise ValueError(f"{where}: period {v!r} s is below 1 ns")
    return v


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
