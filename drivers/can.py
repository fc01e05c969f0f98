"""CAN analog I/O through python-can, with signals from a DBC file (cantools) or inline.

Kind ``can`` (see :mod:`drivers.registry`). Any python-can interface works: the bus is
``can.Bus(interface=..., channel=..., bitrate=..., **bus_options)``, so ``socketcan`` on
``vcan0``/``can0``, ``virtual`` (tests), ``pcan``, ``kvaser``... need no code here.

Reception
---------
A python-can ``Notifier`` (one per bus, as python-can 4.6 requires) calls :class:`_Listener`
on its own thread for every frame. The listener decodes the frame's signals and stores, per
signal, the tuple ``(physical value, timestamp)`` in a dict (one atomic item assignment, so the
scan reads it without a lock: lock-light). ``timestamp`` is the driver clock (``clock=``) at
reception, so a virtual clock decides staleness; the frame's own timestamp is on the
interface's time base and is not used. :meth:`read_inputs` then reports, per signal:

* never received since :meth:`open`: ``BAD``/``NO_DATA``;
* older than the point's ``max_age`` (s, per signal): ``STALE`` with the last value;
* outside the signal's DBC ``[minimum, maximum]``: ``OUT_OF_RANGE`` (counted ``out_of_range``);
* last frame of that id had the wrong DLC: ``BAD``/``WRONG_DLC`` (counted ``wrong_dlc``) until a
  correct frame arrives;
* bus-off (error frame with ``CAN_ERR_BUSOFF``) or a failing receive: every input ``BAD`` with
  ``BUS_OFF``/``BUS_ERROR`` until a data frame is received again.

Frames of ids no signal uses are counted (``unknown_id``) and dropped. Other error frames are
counted (``error_frames``). Remote (RTR) frames carry no data, whatever their DLC says: they
are counted (``remote_frames``) and ignored, so a node asking for a frame by its id leaves the
signals of that id as they were.

Transmission
------------
Output signals are grouped by frame. :meth:`write_outputs` updates the signal values (a signal
not written keeps its last value; before the first write it is the signal's ``initial`` value or
0) and sends each frame either every call (``tx_mode: cyclic``, default) or when its data bytes
change and at least every ``heartbeat`` s of the driver clock (``tx_mode: on_change``). Values
are clamped to the signal's DBC range before encoding (quality ``OUT_OF_RANGE``/``CLAMPED``).
A failed ``send`` (python-can ``CanOperationError``, a full TX queue) makes that frame's signals
``BAD``/``BUS_ERROR``.

Inline signals
--------------
``{"name", "id", "start", "length", "byte_order", "signed", "scale", "offset", "min", "max"}``,
with ``start`` in DBC numbering (``little_endian``/Intel: the least significant bit;
``big_endian``/Motorola: the most significant bit, DBC sawtooth numbering), ``extended`` for
29-bit ids, and ``dlc`` to require an exact frame length (otherwise a frame just has to be long
enough for the signals). ``float: true`` makes the signal an IEEE 754 float (``length`` 32 or
64; with 64 bits, scale 1 and offset 0 a Python float crosses the bus exactly).

Hooks for a layer on top (public)
---------------------------------
A protocol layered over the signal frames (the lockstep exchange of :mod:`drivers.lockstep`,
the simulator's node in :mod:`sim_plant.serve_can`) uses these and nothing else:

* :meth:`send_frame`: one frame of the layer's own (not a signal frame);
* ``receive_in_caller``: no notifier thread; the owner takes each frame with :meth:`recv`
  and hands it to :meth:`handle_frame` (or :meth:`accept`) in its own thread (one thread
  hand-off fewer per exchange); :meth:`add_listener` still forces a notifier;
* :meth:`handle_frame`: what the notifier calls for every frame (a subclass may take its own
  frames first); :meth:`accept`: decode and store the signals of one frame, given its signal
  bytes (a layer strips what it appended);
* ``last_frame_hook``: transforms the last frame of every write (a layer appends a trailer);
  ``last_frame_hooked`` says whether that frame was sent;
* ``frame_hook``: transforms the signal bytes of every frame a write sends, before
  ``last_frame_hook`` (the simulator's node cuts frames short for a ``wrong_dlc`` fault);
* :attr:`received_frames`, :attr:`sent_frames` (signal bytes per frame id), :attr:`latest`
  (the last value or fault stored per input).
"""

from __future__ import annotations

import contextlib
import copy
import functools
import math
import struct
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.database.can import Message as DbcMessage
from cantools.database.can import Signal as DbcSignal
from cantools.database.conversion import BaseConversion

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
from drivers.scaling import IDENTITY, Identity, scaling_from_config

__all__ = ["CanDriver", "CAN_ERR_BUSOFF", "CAN_ERR_RESTARTED"]

#: linux/can/error.h: error class bits in the id of an error frame
CAN_ERR_BUSOFF = 0x00000040
CAN_ERR_RESTARTED = 0x00000100

_BYTE_ORDERS = {
    "little_endian": "little_endian", "intel": "little_endian", "little": "little_endian",
    "big_endian": "big_endian", "motorola": "big_endian", "big": "big_endian",
}  # fmt: skip
_INLINE_KEYS = {
    "name", "id", "extended", "start", "length", "byte_order", "signed", "scale", "offset",
    "min", "max", "dlc", "initial", "unit", "max_age", "safe_value", "on_stop", "scaling", "signal",
    "float",
}  # fmt: skip
_DBC_KEYS = {"name", "signal", "message", "unit", "max_age", "safe_value", "on_stop", "scaling"}


class _Msg(can.Message):
    """A :class:`can.Message` whose deep copy is a plain slot-by-slot copy (``data`` a new
    ``bytearray``, the other slots immutable values shared). python-can's ``virtual`` bus deep
    copies every frame it delivers; ``can.Message.__deepcopy__`` goes through ``copy.deepcopy``
    of the ``bytearray`` (``__reduce_ex__``): ~13 µs against ~2.5 µs here (bench/sil.py). The
    copy is equal field for field; other interfaces never copy."""

    __slots__ = ()

    def __deepcopy__(self, memo: Any) -> _Msg:
        m = _new_msg(_Msg)
        m.timestamp, m.arbitration_id, m.is_extended_id = self.timestamp, self.arbitration_id, self.is_extended_id
        m.is_remote_frame, m.is_error_frame, m.dlc = self.is_remote_frame, self.is_error_frame, self.dlc
        channel = self.channel
        m.channel = channel if channel is None or type(channel) in (str, int) else copy.deepcopy(channel, memo)
        m.data, m.is_fd, m.is_rx = bytearray(self.data), self.is_fd, self.is_rx
        m.bitrate_switch, m.error_state_indicator = self.bitrate_switch, self.error_state_indicator
        return m


_new_msg = object.__new__
_DOUBLE_LE = struct.Struct("<d")


def _msg(arbitration_id: int, is_extended_id: bool, data: bytes | bytearray, is_fd: bool = False) -> _Msg:
    """``_Msg(arbitration_id=..., is_extended_id=..., data=..., is_fd=...)`` built slot by slot:
    the same fields as :meth:`can.Message.__init__` gives them (timestamp 0, no channel,
    ``is_rx`` true, ``dlc`` the data length, ``data`` a new ``bytearray``), ~1 µs instead of ~3
    (equal field for field, tested in tests/sil_wire/test_can_fastpath.py)."""
    m = _new_msg(_Msg)
    m.timestamp, m.arbitration_id, m.is_extended_id = 0.0, arbitration_id, is_extended_id
    m.is_remote_frame = m.is_error_frame = m.bitrate_switch = m.error_state_indicator = False
    m.channel, m.is_fd, m.is_rx = None, is_fd, True
    m.data = b = bytearray(data)
    m.dlc = len(b)
    return m


def _plain_double(message: DbcMessage) -> bool:
    """Whether ``message`` is one IEEE 754 double at bit 0, little-endian, factor 1, offset 0,
    no value table, not multiplexed: its signal bytes are ``struct.pack('<d', value)`` followed
    by zeros, exactly what cantools encodes (the fast path of :class:`_Frame`; tested against
    cantools in tests/sil_wire/test_can_fastpath.py)."""
    if message.is_container or len(message.signals) != 1 or message.length < 8:
        return False
    s = message.signals[0]
    c = s.conversion
    return (s.is_float and s.length == 64 and s.start == 0 and s.byte_order == "little_endian"
            and c.scale == 1 and c.offset == 0 and not c.choices
            and not s.is_multiplexer and not s.multiplexer_ids)


@dataclass
class _Frame:
    """A frame this driver receives or sends: its cantools message and which points it feeds.

    ``double``: the frame is one plain little-endian double at byte 0 (:func:`_plain_double`);
    encoding and decoding then use :mod:`struct` directly instead of cantools (same bytes, same
    values, same range check as ``strict=True``: ~1 µs instead of ~7 µs per frame)."""

    message: DbcMessage
    exact_dlc: bool
    min_len: int
    #: (point name, signal name, DBC minimum, DBC maximum)
    signals: list[tuple[str, str, float, float]]
    double: bool = False

    @functools.cached_property
    def points(self) -> tuple[str, ...]:
        """The names of the points it feeds (once parsing is complete)."""
        return tuple(p for p, _, _, _ in self.signals)

    def encode(self, values: Mapping[str, float]) -> bytes:
        """The frame's signal bytes for ``values`` (physical), as cantools
        ``encode(values, scaling=True, strict=True)``: ``EncodeError`` outside the DBC range."""
        if not self.double:
            return self.message.encode(values, scaling=True, strict=True)
        sig = self.message.signals[0]
        v = values[sig.name]
        # cantools' strict range check (message.py _assert_signal_values_valid, scale 1)
        if (sig.minimum is not None and v < sig.minimum - 1e-6) or (sig.maximum is not None and v > sig.maximum + 1e-6):
            raise cantools.database.EncodeError(
                f'signal "{sig.name}" value {v} outside [{sig.minimum}, {sig.maximum}] in message "{self.message.name}"')
        data = _DOUBLE_LE.pack(v)
        n = self.message.length
        return data if n == 8 else data + bytes(n - 8)


class _Listener(can.Listener):
    """Runs on the Notifier thread: hands every frame to :meth:`CanDriver.handle_frame`."""

    def __init__(self, driver: CanDriver) -> None:
        self.d = driver

    def on_message_received(self, msg: can.Message) -> None:
        self.d.handle_frame(msg)

    def on_error(self, exc: Exception) -> None:
        self.d._receive_failed(exc)


class CanDriver(Driver):
    """Analog inputs and outputs carried in CAN frames.

    interface, channel: python-can interface name and channel (``socketcan``/``vcan0``).
    bitrate: bit/s, passed to the interface (ignored by ``virtual`` and ``socketcan``).
    bus_options: further keyword arguments for ``can.Bus``.
    dbc: path of a DBC file; inputs/outputs may then name ``signal`` (and ``message`` if the
        signal name is ambiguous). Points without ``signal`` in the DBC are inline (see module).
    inputs, outputs: lists of point mappings.
    tx_mode: ``cyclic`` (every write) or ``on_change``; heartbeat: s, resend period in
        ``on_change`` mode. send_timeout: s, upper bound of one ``bus.send``.
    """

    kind = "can"
    config_schema = SchemaRef("drivers.can_config:CanDriverSchema")

    def __init__(
        self,
        *,
        interface: str = "socketcan",
        channel: str | int = "vcan0",
        bitrate: int | None = None,
        bus_options: Mapping[str, Any] | None = None,
        dbc: str | Path | None = None,
        inputs: Iterable[Mapping[str, Any]] = (),
        outputs: Iterable[Mapping[str, Any]] = (),
        tx_mode: str = "cyclic",
        heartbeat: float = 1.0,
        send_timeout: float = 0.01,
        name: str = "",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if tx_mode not in ("cyclic", "on_change"):
            raise ConfigKeyError(("tx_mode",), f"tx_mode must be 'cyclic' or 'on_change', got {tx_mode!r}")
        for key, v in (("heartbeat", heartbeat), ("send_timeout", send_timeout)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigKeyError((key,), f"{key} must be a finite number > 0 (s), got {v!r}")
        self.bus_config: dict[str, Any] = {"interface": interface, "channel": channel, **(bus_options or {})}
        if bitrate is not None:
            self.bus_config["bitrate"] = int(bitrate)
        self.tx_mode, self.heartbeat, self.send_timeout = tx_mode, float(heartbeat), float(send_timeout)
        self.db = None
        if dbc is not None:
            try:
                self.db = cantools.database.load_file(str(dbc), strict=True)
            except Exception as exc:
                raise ConfigKeyError(("dbc",), f"cannot load DBC {dbc}: {exc}") from exc
        self._rx: dict[tuple[int, bool], _Frame] = {}
        self._tx: dict[tuple[int, bool], _Frame] = {}
        in_points = self._parse(inputs, self._rx, output=False)
        out_points = self._parse(outputs, self._tx, output=True)
        super().__init__(in_points, out_points, name=name or f"can:{interface}:{channel}", clock=clock)
        self._latest: dict[str, Raw | PointFault] = {}
        self._bus_fault: PointFault | None = None
        self._tx_values: dict[tuple[int, bool], dict[str, float]] = {
            key: {sig: self._initial[(key, sig)] for _, sig, _, _ in f.signals} for key, f in self._tx.items()
        }
        self._tx_last: dict[tuple[int, bool], tuple[bytes, float]] = {}
        self._tx_of = {p: key for key, f in self._tx.items() for p, _, _, _ in f.signals}
        self._sig_of = {p: sig for f in self._tx.values() for p, sig, _, _ in f.signals}
        # the write's per-call lookups, precomputed: point -> (its frame's values, signal name);
        # the frames of a cyclic write in order, each with its values
        self._tx_slot = {p: (self._tx_values[self._tx_of[p]], sig) for p, sig in self._sig_of.items()}
        self._tx_plan = [(key, f, self._tx_values[key]) for key, f in self._tx.items()]
        self.bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self._extra_listeners: list[can.Listener] = []
        self._rx_listener = _Listener(self)
        #: no notifier thread (unless :meth:`add_listener` asks for one): the owner receives
        #: with :meth:`recv` and :meth:`handle_frame` in its own thread
        self.receive_in_caller = False
        #: ``hook(signal bytes) -> (bytes, is_fd) | None`` applied to the last frame of every
        #: write that sends one (``None``: that frame as it is); ``last_frame_hooked``: whether
        #: the latest write sent a frame the hook changed
        self.last_frame_hook: Callable[[bytes], tuple[bytes, bool] | None] | None = None
        self.last_frame_hooked = False
        #: ``hook(signal bytes) -> bytes`` applied to every frame a write sends (``None``: none)
        self.frame_hook: Callable[[bytes], bytes] | None = None

    # ---- config ------------------------------------------------------------------------------
    def _parse(self, cfgs: Iterable[Mapping[str, Any]], frames: dict, output: bool) -> list[Any]:
        if not hasattr(self, "_initial"):
            self._initial: dict[tuple[tuple[int, bool], str], float] = {}
        # inline frame -> its signals: (point, signal, point config, path of the point)
        inline: dict[tuple[int, bool], list[tuple[str, DbcSignal, Mapping[str, Any], tuple]]] = {}
        points: list[Any] = []
        section = "outputs" if output else "inputs"
        for i, cfg in enumerate(cfgs):
            at = (section, i)
            if not isinstance(cfg, Mapping) or not cfg.get("name"):
                raise ConfigKeyError(at, f"a CAN point must be a mapping with a 'name', got {cfg!r}")
            name = cfg["name"]
            where = f"CAN point {name!r}"
            from_dbc = self.db is not None and "id" not in cfg
            allowed = (_DBC_KEYS if from_dbc else _INLINE_KEYS) - ({"max_age"} if output else {"safe_value", "on_stop"})
            unknown = set(cfg) - allowed
            if unknown:
                raise ConfigKeyError(at + (sorted(unknown)[0],), f"{where}: unknown keys {sorted(unknown)}")
            if from_dbc:
                msg, sig = self._dbc_signal(cfg, where, at)
                key = (msg.frame_id, msg.is_extended_frame)
                frame = frames.get(key)
                if frame is None:
                    frame = frames[key] = _Frame(msg, True, msg.length, [], _plain_double(msg))
                elif frame.message is not msg:
                    raise ConfigKeyError(at, f"{where}: frame 0x{key[0]:X} mixes DBC and inline signals")
                initial = sig.conversion.raw_to_scaled(sig.raw_initial) if sig.raw_initial is not None else 0.0
            else:
                sig, key, initial = self._inline_signal(cfg, where, at)
                inline.setdefault(key, []).append((name, sig, cfg, at))
            lo = -math.inf if sig.minimum is None else float(sig.minimum)
            hi = math.inf if sig.maximum is None else float(sig.maximum)
            if from_dbc:
                frames[key].signals.append((name, sig.name, lo, hi))
            self._initial[(key, sig.name)] = float(initial)
            try:
                scaling = (scaling_from_config(cfg["scaling"]) if cfg.get("scaling")
                           else IDENTITY if lo == -math.inf and hi == math.inf else Identity(lo, hi))
            except ValueError as exc:
                raise ConfigKeyError(at + ("scaling",), f"{where}: {exc}") from None
            if output:
                points.append(AnalogOutput(name, scaling, cfg.get("unit", ""), cfg.get("safe_value"),
                                           cfg.get("on_stop", "safe")))
            else:
                points.append(AnalogInput(name, scaling, cfg.get("unit", ""), cfg.get("max_age")))
        for key, items in inline.items():
            last = items[-1][3]  # a frame's error is placed at its last point (the one that broke it)
            if key in frames:
                raise ConfigKeyError(items[0][3] + ("id",), f"frame 0x{key[0]:X} mixes DBC and inline signals")
            with_dlc = [(int(c["dlc"]), at) for _, _, c, at in items if "dlc" in c]
            dlcs = {d for d, _ in with_dlc}
            if len(dlcs) > 1:
                raise ConfigKeyError(with_dlc[-1][1] + ("dlc",), f"frame 0x{key[0]:X}: conflicting dlc {sorted(dlcs)}")
            need = max(_bytes_needed(s) for _, s, _, _ in items)
            dlc = dlcs.pop() if dlcs else None
            if dlc is not None and not need <= dlc <= 8:
                raise ConfigKeyError(with_dlc[0][1] + ("dlc",),
                                     f"frame 0x{key[0]:X}: dlc {dlc} but the signals need {need} bytes")
            sigs = [s for _, s, _, _ in items]
            names = [s.name for s in sigs]
            if len(set(names)) != len(names):
                raise ConfigKeyError(last, f"frame 0x{key[0]:X}: a signal is used twice")
            try:
                msg = DbcMessage(key[0], f"inline_{key[0]:X}", dlc or need, sigs,
                                 is_extended_frame=key[1], strict=True)  # fmt: skip
            except Exception as exc:  # overlapping signals
                raise ConfigKeyError(last, f"frame 0x{key[0]:X}: {exc}") from None
            frames[key] = _Frame(msg, dlc is not None, need, [
                (p, s.name, -math.inf if s.minimum is None else s.minimum, math.inf if s.maximum is None else s.maximum)
                for p, s, _, _ in items], _plain_double(msg))  # fmt: skip
        return points

    def _dbc_signal(self, cfg: Mapping[str, Any], where: str, at: tuple) -> tuple[DbcMessage, DbcSignal]:
        sig_name = cfg.get("signal")
        if not sig_name:
            raise ConfigKeyError(at, f"{where}: 'signal' (DBC signal name) or inline 'id' is required")
        assert self.db is not None
        if "message" in cfg:
            try:
                m = cfg["message"]
                msgs = [self.db.get_message_by_frame_id(m) if isinstance(m, int) else self.db.get_message_by_name(m)]
            except KeyError:
                raise ConfigKeyError(at + ("message",), f"{where}: no message {cfg['message']!r} in the DBC") from None
        else:
            msgs = [m for m in self.db.messages if any(s.name == sig_name for s in m.signals)]
        found = [(m, s) for m in msgs for s in m.signals if s.name == sig_name]
        if not found:
            raise ConfigKeyError(at + ("signal",), f"{where}: no signal {sig_name!r} in the DBC")
        if len(found) > 1:
            raise ConfigKeyError(at + ("signal",), f"{where}: signal {sig_name!r} is in several messages; give 'message'")
        msg, sig = found[0]
        if sig.is_multiplexer or sig.multiplexer_ids:
            raise ConfigKeyError(at + ("signal",), f"{where}: multiplexed signals are not supported")
        return msg, sig

    def _inline_signal(self, cfg: Mapping[str, Any], where: str,
                       at: tuple) -> tuple[DbcSignal, tuple[int, bool], float]:  # fmt: skip
        try:
            fid = int(cfg["id"])
            start, length = int(cfg["start"]), int(cfg["length"])
        except KeyError as exc:
            raise ConfigKeyError(at, f"{where}: inline signals need {exc.args[0]!r}") from None
        except (TypeError, ValueError):
            raise ConfigKeyError(at, f"{where}: id, start and length must be integers") from None
        ext = bool(cfg.get("extended", False))
        if not 0 <= fid <= (0x1FFFFFFF if ext else 0x7FF):
            raise ConfigKeyError(at + ("id",), f"{where}: id 0x{fid:X} out of range for {'29' if ext else '11'}-bit ids")
        if not (1 <= length <= 64 and 0 <= start <= 63):
            raise ConfigKeyError(at + ("start" if not 0 <= start <= 63 else "length",),
                                 f"{where}: start must be 0..63 and length 1..64")
        order = _BYTE_ORDERS.get(cfg.get("byte_order", "little_endian"))
        if order is None:
            raise ConfigKeyError(at + ("byte_order",), f"{where}: byte_order must be one of {sorted(_BYTE_ORDERS)}")
        scale, offset = float(cfg.get("scale", 1.0)), float(cfg.get("offset", 0.0))
        if scale == 0 or not (math.isfinite(scale) and math.isfinite(offset)):
            raise ConfigKeyError(at + ("scale" if scale == 0 or not math.isfinite(scale) else "offset",),
                                 f"{where}: scale must be finite and non-zero, offset finite")
        is_float = cfg.get("float", False)
        if not isinstance(is_float, bool):
            raise ConfigKeyError(at + ("float",), f"{where}: float must be true or false, got {is_float!r}")
        if is_float and length not in (32, 64):
            raise ConfigKeyError(at + ("length",), f"{where}: a float signal has length 32 or 64, got {length}")
        sig = DbcSignal(
            cfg.get("signal", cfg["name"]),
            start,
            length,
            byte_order=order,
            is_signed=bool(cfg.get("signed", False)),
            conversion=BaseConversion.factory(scale=scale, offset=offset, is_float=is_float),
            minimum=cfg.get("min"),
            maximum=cfg.get("max"),
            unit=cfg.get("unit"),
        )
        if _bytes_needed(sig) > 8:
            raise ConfigKeyError(at + ("start",), f"{where}: signal does not fit in 8 bytes")
        return sig, (fid, ext), float(cfg.get("initial", 0.0))

    @classmethod
    def from_config(cls, section: Mapping[str, Any], *, name: str, clock: Callable[[], float],
                    context: DriverContext) -> CanDriver:
        """Build from a section valid under :attr:`config_schema` (the constructor's keyword
        arguments; ``null`` in a point means the default): the ``dbc`` file resolved by
        ``context`` and required to exist; a ``lockstep`` section, checked against
        ``context.scan_period``, gives the driver in lockstep with a simulated plant
        (:func:`drivers.lockstep.in_lockstep`)."""
        kw = points_without_nulls(section)
        if kw.get("dbc"):
            kw["dbc"] = context.existing_file("dbc", kw["dbc"], "DBC")
        lockstep = kw.pop("lockstep", None)
        if lockstep is None:
            return cls(**kw, name=name, clock=clock)
        from drivers.lockstep import configured_in_lockstep  # stdlib-only protocol

        return configured_in_lockstep(cls, lockstep, context.scan_period, can_ids=True,
                                      name=name, clock=clock, **kw)

    @property
    def received_frames(self) -> dict[tuple[int, bool], int]:
        """``{(id, extended): signal bytes}`` of the frames this driver receives (a copy)."""
        return {key: f.message.length for key, f in self._rx.items()}

    @property
    def sent_frames(self) -> dict[tuple[int, bool], int]:
        """``{(id, extended): signal bytes}`` of the frames this driver sends (a copy)."""
        return {key: f.message.length for key, f in self._tx.items()}

    @property
    def fd_capable(self) -> bool:
        """Whether the bus carries CAN FD frames: the ``virtual`` interface carries any frame,
        another needs ``fd: true`` in ``bus_options``."""
        return self.bus_config.get("interface") == "virtual" or bool(self.bus_config.get("fd"))

    # ---- lifecycle ---------------------------------------------------------------------------
    def _open(self) -> None:
        try:
            self.bus = can.Bus(**self.bus_config)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise DriverInitializationError(f"{self.name}: cannot open CAN bus: {exc}") from exc
        self._latest.clear()
        self._tx_last.clear()
        self._bus_fault = None
        if self.receive_in_caller and not self._extra_listeners:
            return  # the owner receives (recv + handle_frame): no notifier
        self._notifier = can.Notifier(self.bus, [self._rx_listener, *self._extra_listeners], timeout=0.1)

    def add_listener(self, listener: can.Listener) -> None:
        """Call ``listener`` on the notifier thread for every frame, after the driver's own
        decoding of it (so a listener sees the signal values of that frame already stored).
        Call it before :meth:`open` on a driver with ``receive_in_caller`` (which otherwise
        has no notifier)."""
        self._extra_listeners.append(listener)
        if self._notifier is not None:
            self._notifier.add_listener(listener)

    @property
    def has_notifier(self) -> bool:
        """Whether a notifier thread receives the frames (open, and not ``receive_in_caller``
        without listeners)."""
        return self._notifier is not None

    def _close(self) -> None:
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
        if self.bus is not None:
            with contextlib.suppress(Exception):
                self.bus.shutdown()
            self.bus = None

    # ---- reception -----------------------------------------------------------------------------
    def recv(self, timeout: float) -> can.Message | None:
        """One frame from the bus within ``timeout`` s (the owner's receive with
        ``receive_in_caller``); a failing receive is recorded as on the notifier thread
        (inputs ``BUS_ERROR``) and gives ``None``."""
        try:
            return self.bus.recv(timeout)  # type: ignore[union-attr]
        except (can.CanError, OSError, ValueError) as exc:
            self._receive_failed(exc)
            return None

    def handle_frame(self, msg: can.Message) -> None:
        """A received frame (the notifier calls this for each; with ``receive_in_caller`` the
        owner does): :meth:`accept` with its whole data. Never raises."""
        self.accept(msg, msg.data)

    def accept(self, msg: can.Message, data: bytes | bytearray) -> tuple[str, ...]:
        """Decode and store the signals of ``msg`` from ``data`` (its signal bytes: the frame's
        data, or the part a layer left of it); count error frames and unknown ids. The names
        of the inputs given a value (``()`` for any other frame). Never raises."""
        stats = self.stats
        if msg.is_error_frame:
            stats.count("error_frames")
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                stats.count("bus_off")
                self._bus_fault = PointFault(Reason.BUS_OFF, "bus-off")
            elif msg.arbitration_id & CAN_ERR_RESTARTED:
                self._bus_fault = None
            return ()
        if msg.is_remote_frame:
            stats.count("remote_frames")
            return ()
        frame = self._rx.get((msg.arbitration_id, msg.is_extended_id))
        if frame is None:
            stats.count("unknown_id")
            return ()
        now = self.clock()
        self._bus_fault = None
        stats.count("frames_rx")
        n = len(data)
        latest = self._latest
        if (n != frame.message.length) if frame.exact_dlc else (n < frame.min_len):
            stats.count("wrong_dlc")
            fault = PointFault(Reason.WRONG_DLC, f"id 0x{msg.arbitration_id:X}: dlc {n}")
            for point, _, _, _ in frame.signals:
                latest[point] = fault
            return ()
        if frame.double:  # n >= 8 (checked above): one plain double at byte 0
            point, _, lo, hi = frame.signals[0]
            v = _DOUBLE_LE.unpack_from(data)[0]
            if v < lo or v > hi:
                stats.count("out_of_range")
            latest[point] = Raw(v, now)
            return frame.points
        try:
            values = frame.message.decode(bytes(data), decode_choices=False, allow_truncated=True)
        except Exception as exc:  # cantools raises assorted errors on malformed payloads
            stats.count("decode_errors")
            fault = PointFault(Reason.DECODE_ERROR, str(exc))
            for point, _, _, _ in frame.signals:
                latest[point] = fault
            return ()
        for point, sig, lo, hi in frame.signals:
            v = values.get(sig)
            if v is None:
                continue
            try:
                v = float(v)
            except OverflowError:  # cantools decodes integer-scaled signals as Python ints
                stats.count("decode_errors")
                latest[point] = PointFault(Reason.DECODE_ERROR,
                                      f"id 0x{msg.arbitration_id:X}: {sig} beyond the float range")
                continue
            if v < lo or v > hi:
                stats.count("out_of_range")
            latest[point] = Raw(v, now)
        return frame.points

    def _receive_failed(self, exc: Exception) -> None:
        self.stats.record_error(Reason.BUS_ERROR, f"{self.name}: receive failed: {exc}")
        self._bus_fault = PointFault(Reason.BUS_ERROR, str(exc))
        time.sleep(0.01)  # a dead interface must not spin the receiving thread

    @property
    def latest(self) -> Mapping[str, Raw | PointFault]:
        """The last value (raw, with its reception time) or fault stored per input; an input
        never received is missing. Read-only."""
        return self._latest

    # ---- hooks -------------------------------------------------------------------------------
    def _read_raw(self, names: Iterable[str], budget: float | None) -> Mapping[str, Raw | PointFault]:
        fault = self._bus_fault
        if fault is not None:
            self.stats.record_error(fault.reason, f"{self.name}: {fault.detail}")
            return dict.fromkeys(names, fault)
        return self._latest  # read-only for the base; missing names are NO_DATA

    # ---- transmission --------------------------------------------------------------------------
    def send_frame(self, arbitration_id: int, is_extended_id: bool, data: bytes, *, what: str = "frame") -> bool:
        """Send one frame that is not a signal frame (a layer's own) within ``send_timeout``;
        ``False`` when it fails (recorded ``BUS_ERROR``, ``what`` names it)."""
        try:
            self.bus.send(_msg(arbitration_id, is_extended_id, data), timeout=self.send_timeout)  # type: ignore[union-attr]
        except (can.CanError, OSError) as exc:
            self.stats.record_error(Reason.BUS_ERROR, f"{self.name}: send {what}: {exc}")
            return False
        return True

    def write_frames(self, raws: Mapping[str, float], budget: float | None = None) -> dict[str, PointFault]:
        """Send the frames of the raw signal values ``raws`` (``{output: raw}``, what
        :meth:`write_outputs` passes on after scaling); ``{output: PointFault}`` of those not sent.
        The last frame goes through ``last_frame_hook``."""
        slots = self._tx_slot
        for point, raw in raws.items():
            values, sig = slots[point]
            values[sig] = raw
        now = self.clock()
        faults: dict[str, PointFault] = {}
        timeout = self.send_timeout if budget is None else max(0.0, min(self.send_timeout, budget))
        on_change = self.tx_mode == "on_change"
        if on_change:  # the frames of the points written
            tx, tx_values = self._tx, self._tx_values
            plan = [(key, tx[key], tx_values[key]) for key in {self._tx_of[p] for p in raws}]
        else:  # cyclic: every frame, every write
            plan = self._tx_plan
        sends: list[tuple[tuple[int, bool], _Frame, bytes]] = []
        for key, frame, values in plan:
            try:
                data = frame.encode(values)
            except Exception as exc:  # a value outside the signal (user scaling beyond the DBC range)
                self.stats.record_error(Reason.INVALID_VALUE, f"{self.name}: encode 0x{key[0]:X}: {exc}")
                data = self._salvage(key, frame, values, raws, faults)
                if data is None:
                    continue
            if on_change:
                last = self._tx_last.get(key)
                if last is not None and last[0] == data and now - last[1] < self.heartbeat:
                    continue
            sends.append((key, frame, data))
        each = self.frame_hook
        if each is not None:
            sends = [(key, frame, each(data)) for key, frame, data in sends]
        hook = self.last_frame_hook
        self.last_frame_hooked = False
        bus, stats, tx_last, monotonic = self.bus, self.stats, self._tx_last, time.monotonic
        last_i = len(sends) - 1
        for i, (key, frame, data) in enumerate(sends):
            hooked = hook(data) if hook is not None and i == last_i else None
            msg = _msg(key[0], key[1], data) if hooked is None else _msg(key[0], key[1], *hooked)
            t0 = monotonic()
            try:
                bus.send(msg, timeout=timeout)  # type: ignore[union-attr]
            except (can.CanError, OSError) as exc:
                reason = Reason.TIMEOUT if isinstance(exc, TimeoutError) else Reason.BUS_ERROR
                stats.record_error(reason, f"{self.name}: send 0x{key[0]:X}: {exc}")
                fault = PointFault(reason, str(exc))
                faults.update((p, fault) for p, _, _, _ in frame.signals if p in raws)
                continue
            stats.record_request(monotonic() - t0)
            stats.count("frames_tx")
            tx_last[key] = (data, now)
            if hooked is not None:
                self.last_frame_hooked = True
        return faults

    _write_raw = write_frames  # the base's hook is the raw write

    def _salvage(self, key, frame: _Frame, values: dict, raws: Mapping[str, float],
                 faults: dict[str, PointFault]) -> bytes | None:
        """A frame that does not encode: keep the values of this write that do (one by one,
        on top of the frame's last good content: what was last sent, else the initial values),
        fault the others (``INVALID_VALUE``), and put the frame's values back to what encodes,
        so one bad value never blocks its neighbours, now or in later writes. The bytes to
        send, or ``None`` when nothing encodes."""
        last = self._tx_last.get(key)
        good = {sig: self._initial[(key, sig)] for _, sig, _, _ in frame.signals}
        if last is not None:
            try:
                good.update(frame.message.decode(bytes(last[0]), decode_choices=False))
            except Exception:
                pass
        for point, sig, _, _ in frame.signals:
            if point not in raws:
                continue
            trial = {**good, sig: raws[point]}
            try:
                frame.encode(trial)
            except Exception as exc:
                faults[point] = PointFault(Reason.INVALID_VALUE, f"{point}: {exc}")
                continue
            good = trial
        values.clear()
        values.update(good)
        try:
            return frame.encode(values)
        except Exception as exc:   # the last good content itself: fault every point written
            fault = PointFault(Reason.INVALID_VALUE, str(exc))
            faults.update((p, fault) for p, _, _, _ in frame.signals if p in raws)
            return None

    def service(self) -> None:
        """Once per scan (the executive calls it): :meth:`send_heartbeats`."""
        self.send_heartbeats()

    def send_heartbeats(self) -> dict[str, PointFault]:
        """In ``on_change`` mode, resend the frames whose heartbeat period has elapsed (call
        once per scan when no output changed). Never raises."""
        if not self._is_open or self.tx_mode != "on_change":
            return {}
        now = self.clock()
        due = [k for k in self._tx if k in self._tx_last and now - self._tx_last[k][1] >= self.heartbeat]
        if not due:
            return {}
        raws = {p: self._tx_values[k][s] for k in due for p, s, _, _ in self._tx[k].signals}
        try:
            return self._write_raw(raws, None)
        except Exception as exc:
            self.stats.record_error(Reason.DRIVER_ERROR, f"{self.name}: heartbeat: {exc}")
            return {}


def _bytes_needed(sig: DbcSignal) -> int:
    """Bytes a frame needs to carry ``sig`` (DBC bit numbering)."""
    if sig.byte_order == "little_endian":
        return (sig.start + sig.length - 1) // 8 + 1
    # Motorola: start is the MSB; walk the sawtooth to the LSB
    pos = (sig.start // 8) * 8 + (7 - sig.start % 8) + sig.length - 1  # big-endian linear index
    return pos // 8 + 1
