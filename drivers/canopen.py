"""CANopen analog I/O modules (CiA 401 "generic I/O") as a remote node, through ``canopen``.

Kind ``canopen`` (see :mod:`drivers.registry`). One driver owns one node on one bus:

* **analog inputs**: object ``0x6401`` "read analogue input 16-bit", sub-index = channel
  (1..254), ``INTEGER16``, carried by transmit PDOs (TPDOs, node -> us);
* **analog outputs**: object ``0x6411`` "write analogue output 16-bit", ``INTEGER16``,
  carried by receive PDOs (RPDOs, us -> node).

The raw ``INTEGER16`` value of a channel goes through the point's :mod:`drivers.scaling`
(e.g. ``s7`` / ``linear`` 0..27648, ``4-20mA``): the device profile fixes only the data type,
the meaning of the counts is the module's (its manual, or CiA 404 for sensors).

PDO layout
----------
The default follows the CiA 401 default mapping (CiA 401 v3.0, 2008, "default PDO mapping"):
analog channel ``c`` travels in PDO ``2 + (c - 1) // 4`` (TPDO2..4 for inputs 1..12, RPDO2..4
for outputs 1..12; PDO 1 carries digital I/O, not used here) with the predefined COB-IDs of the
CiA 301 connection set (TPDO n: ``0x180 + 0x100 (n-1) + node_id``, RPDO n:
``0x200 + 0x100 (n-1) + node_id``). ``tpdos`` / ``rpdos`` give any other layout explicitly:
``[{"number": 2, "cob_id": 0x285, "channels": [1, 2, 3, 4]}]`` (channels in frame order, each
2 bytes, little-endian as every CANopen number).

``configure: true`` (default) writes the layout to the node by SDO at :meth:`open`, with the
CiA 301 procedure for changing a mapping (COB-ID invalid, transmission type, event timer,
mapping count 0, entries, count, COB-ID valid; the sequence of ``canopen``'s
``PdoMap.save``). In that mode only the configured channels are mapped (packed, in channel
order, in the PDO of their block). It also sets ``0x6423`` "analogue input global interrupt
enable" to TRUE (CiA 401: with FALSE, its default, a module sends no event-driven analog
TPDO), the TPDO event timer (``event_timer``, so values arrive periodically even when constant)
and the node's heartbeat producer time ``0x1017`` (``heartbeat_time``). ``configure: false``
sends no mapping SDO: the node must already have the layout (its defaults, an EDS/DCF
commissioning, or ``tpdos``/``rpdos`` describing it); with the default layout every channel
of a used block is then expected in the frame (4 channels, 8 bytes).

Start-up (:meth:`open`, synchronous, every SDO bounded by ``sdo_timeout``)
------------------------------------------------------------------------
read ``0x1000`` device type (``check_device``; its low 16 bits must be ``expect_profile``,
401 by default), NMT "enter pre-operational", the configuration above, NMT "start"
(``start_node``). Any SDO failure (no response, abort) raises
:class:`~drivers.base.DriverInitializationError` naming the node, the object and the abort.

Operation: no SDO in the scan path
----------------------------------
``canopen``'s network runs a python-can ``Notifier``; its callbacks keep per channel the latest
raw value with the driver-clock time of reception (one dict assignment, read lock-free by the
scan), the time and NMT state of the last heartbeat, and bus faults. :meth:`read_inputs` never
touches the bus. A **supervisor thread** handles what needs SDO or NMT during operation: on a
boot-up message (the node was reset and lost a volatile mapping) it redoes the whole start-up;
when a heartbeat reports a state other than OPERATIONAL it sends NMT start again; attempts are
at least ``restart_backoff`` s apart and failures are counted, never raised.

Quality (in addition to the base rules)
---------------------------------------
* **heartbeat consumer**: no heartbeat for more than ``heartbeat_timeout`` s of the driver
  clock (counted from :meth:`open`, so a node that never sends one is detected too; CiA 301
  starts a consumer at the first heartbeat instead), or a heartbeat with an NMT state other
  than OPERATIONAL (a stopped or pre-operational node exchanges no PDOs): every input and
  output ``BAD``/``COMMS_LOST``, GOOD again with the next OPERATIONAL heartbeat. Outputs are
  still transmitted meanwhile (a node that comes back gets the current values at once) but
  reported BAD: nothing confirms they are applied. ``heartbeat_timeout: null`` disables it.
* never received since open: ``BAD``/``NO_DATA``; older than ``max_age``: ``STALE``.
* a TPDO shorter than its mapping: ``BAD``/``WRONG_DLC`` for its channels (counted
  ``wrong_length``) until a correct one arrives. A longer one is used (the first bytes, as
  CiA 301 lets a receiver do) and counted ``pdo_too_long``.
* bus-off error frames: ``BAD``/``BUS_OFF`` until a frame of the node is received again.

Heartbeat producer (``producer_heartbeat: {node_id, period}``, off by default): the driver
sends its own heartbeat, ``0x700 + node_id`` with the NMT state OPERATIONAL (0x05), every
``period`` s of the driver clock from :meth:`service`, i.e. from the scan thread after the
outputs are written: a scan that stops (a planned stop, a crash, a hung scan) stops the
heartbeat. A node configured to consume it (CiA 301 object 0x1016: the producer's node id and
a time) detects the loss and reacts as its error behaviour (0x1029) and device profile say,
e.g. outputs to their error values: the backstop for outputs held with ``on_stop: hold``
(``docs/restart.md``). Counted ``heartbeats_tx``.

Emergency messages (``0x80 + node_id``) are counted (``emcy``) and the last error code kept
in ``stats.last_error``.

Outputs: ``tx_mode: cyclic`` (default) sends every RPDO that holds a written channel on every
:meth:`write_outputs`; ``on_change`` sends an RPDO when its bytes change and at least every
``tx_period`` s (:meth:`send_due` once per scan resends the due ones). Channels of an RPDO not
written yet carry their ``safe_value`` (raw 0 without one). Each ``bus.send`` is bounded by
``min(send_timeout, budget)``.
"""

from __future__ import annotations

import contextlib
import math
import struct
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import canopen
from canopen import objectdictionary as od
from canopen.sdo import SdoAbortedError, SdoCommunicationError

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
from drivers.scaling import Identity, Linear, RegisterFormat, scaling_from_config

__all__ = [
    "AI_INDEX",
    "AO_INDEX",
    "AI_INTERRUPT_ENABLE",
    "CanopenDriver",
    "cia401_object_dictionary",
    "default_layout",
]

AI_INDEX = 0x6401  #: CiA 401 read analogue input 16-bit (INTEGER16 per channel)
AO_INDEX = 0x6411  #: CiA 401 write analogue output 16-bit
AI_INTERRUPT_ENABLE = 0x6423  #: CiA 401 analogue input global interrupt enable (BOOLEAN)
DEVICE_TYPE = 0x1000
HEARTBEAT_PRODUCER = 0x1017
TPDO_COM, TPDO_MAP, RPDO_COM, RPDO_MAP = 0x1800, 0x1A00, 0x1400, 0x1600
PDO_NOT_VALID = 1 << 31
OPERATIONAL = 5  #: NMT state in a heartbeat (CiA 301)
_STATE_NAMES = {0: "BOOT-UP", 4: "STOPPED", 5: "OPERATIONAL", 127: "PRE-OPERATIONAL"}
_NMT_START, _NMT_PRE_OPERATIONAL = 0x01, 0x80
#: linux/can/error.h: error class bit of a bus-off error frame
CAN_ERR_BUSOFF = 0x00000040
_INT16 = RegisterFormat("int16")  # rounding and saturation rule shared with the Modbus driver
_INT16_SPAN = Identity(-32768.0, 32767.0)  # default scaling: raw counts, OUT_OF_RANGE/CLAMPED past int16
_INPUT_KEYS = {"name", "channel", "scaling", "unit", "max_age"}
_OUTPUT_KEYS = {"name", "channel", "scaling", "unit", "safe_value", "on_stop"}
_PDO_KEYS = {"number", "cob_id", "channels"}


def default_layout(channel: int) -> tuple[int, int]:
    """``(pdo number, position)`` of an analog channel in the CiA 401 default mapping."""
    return 2 + (channel - 1) // 4, (channel - 1) % 4


def _predefined_cob_id(base: int, number: int, node_id: int) -> int | None:
    """CiA 301 predefined connection set: PDO 1..4 only."""
    return base + 0x100 * (number - 1) + node_id if 1 <= number <= 4 else None


# --------------------------------------------------------------------------------------------
# Built-in object dictionary
# --------------------------------------------------------------------------------------------
def _var(name: str, index: int, sub: int, dtype: int, access: str, default: Any, mappable: bool = False):
    v = od.ODVariable(name, index, sub)
    v.data_type, v.access_type, v.default, v.pdo_mappable = dtype, access, default, mappable
    return v


def cia401_object_dictionary(
    node_id: int,
    inputs: int = 4,
    outputs: int = 4,
    tpdos: int = 4,
    rpdos: int = 4,
    device_type: int = 0x000C0191,
) -> od.ObjectDictionary:
    """The objects of a CiA 401 analog module that this driver uses, with CiA 401 defaults.

    node_id: 1..127 (defaults of the COB-IDs depend on it). inputs, outputs: number of
    channels of 0x6401 / 0x6411 (0: the object is absent). tpdos, rpdos: PDO communication + mapping records (the
    driver only needs those it uses). device_type: 0x1000, low word 401 (0x191), bits 18/19
    "analogue inputs/outputs present" (CiA 401 additional information).

    Defaults: TPDO n (n = 2..4) maps inputs ``4(n-2)+1 .. 4(n-2)+4`` (those that exist), RPDO n
    the outputs likewise, transmission type 255, COB-IDs of the predefined connection set;
    PDO 1 (digital I/O in CiA 401) and PDOs without channels invalid. Used by the driver when
    no EDS is given, and by simulated nodes (tests, ``sim_plant``) with ``canopen.LocalNode``.
    """
    d = od.ObjectDictionary()
    d.node_id = node_id
    U8, U16, U32, I16 = od.UNSIGNED8, od.UNSIGNED16, od.UNSIGNED32, od.INTEGER16
    d.add_object(_var("Device type", DEVICE_TYPE, 0, U32, "ro", device_type))
    d.add_object(_var("Producer heartbeat time", HEARTBEAT_PRODUCER, 0, U16, "rw", 0))
    for com, mapi, base, count, obj, n_ch, kind in (
        (TPDO_COM, TPDO_MAP, 0x180, tpdos, AI_INDEX, inputs, "Transmit"),
        (RPDO_COM, RPDO_MAP, 0x200, rpdos, AO_INDEX, outputs, "Receive"),
    ):
        for i in range(count):
            n = i + 1
            chans = [c for c in range(1, n_ch + 1) if default_layout(c)[0] == n]
            cob = _predefined_cob_id(base, n, node_id)
            cob = PDO_NOT_VALID | (cob or 0) if cob is None or not chans else cob
            rec = od.ODRecord(f"{kind} PDO {n} communication parameter", com + i)
            subs = [(0, "Highest sub-index supported", U8, "const", 5 if kind == "Transmit" else 2),
                    (1, "COB-ID", U32, "rw", cob), (2, "Transmission type", U8, "rw", 255)]  # fmt: skip
            if kind == "Transmit":
                subs += [(3, "Inhibit time", U16, "rw", 0), (5, "Event timer", U16, "rw", 0)]
            for sub, name, dt, acc, dflt in subs:
                rec.add_member(_var(name, com + i, sub, dt, acc, dflt))
            d.add_object(rec)
            m = od.ODRecord(f"{kind} PDO {n} mapping parameter", mapi + i)
            m.add_member(_var("Number of mapped objects", mapi + i, 0, U8, "rw", len(chans)))
            for sub in range(1, 9):
                entry = (obj << 16 | chans[sub - 1] << 8 | 16) if sub <= len(chans) else 0
                m.add_member(_var(f"Mapped object {sub}", mapi + i, sub, U32, "rw", entry))
            d.add_object(m)
    for index, name, n_ch, access in ((AI_INDEX, "Read analogue input 16-bit", inputs, "ro"),
                                      (AO_INDEX, "Write analogue output 16-bit", outputs, "rw")):  # fmt: skip
        if not n_ch:
            continue
        arr = od.ODArray(name, index)
        arr.add_member(_var("Number of channels", index, 0, U8, "ro", n_ch))
        for c in range(1, n_ch + 1):
            arr.add_member(_var(f"{name} {c}", index, c, I16, access, 0, mappable=True))
        d.add_object(arr)
    d.add_object(_var("Analogue input global interrupt enable", AI_INTERRUPT_ENABLE, 0,
                      od.BOOLEAN, "rw", False))  # fmt: skip
    return d


# --------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------
@dataclass
class _Pdo:
    """One PDO this driver receives (TPDO of the node) or sends (RPDO of the node)."""

    number: int
    cob_id: int
    channels: list[int]
    #: (position in the frame, point name)
    points: list[tuple[int, str]] = field(default_factory=list)
    values: list[int] = field(default_factory=list)  # RPDO: raw value per position
    armed: bool = False  # RPDO: a channel was written since open

    @property
    def length(self) -> int:
        return 2 * len(self.channels)


def _check(name: str, v: Any, lo: float, hi: float, *, integer: bool = False, none: bool = False,
           path: tuple | None = None) -> Any:
    """``v`` if a number in ``[lo, hi]`` (or ``None`` with ``none``); :class:`ConfigKeyError`
    at ``path`` (default ``(name,)``) otherwise."""
    if v is None and none:
        return None
    ok = isinstance(v, int) if integer else isinstance(v, (int, float))
    if isinstance(v, bool) or not ok or not math.isfinite(v) or not lo <= v <= hi:
        kind = "an integer" if integer else "a number"
        raise ConfigKeyError((name,) if path is None else path, f"{name} must be {kind} in [{lo}, {hi}], got {v!r}")
    return v


class CanopenDriver(Driver):
    """Analog inputs and outputs of one CiA 401 node; see the module docstring.

    interface, channel, bitrate, bus_options: the python-can bus (as :mod:`drivers.can`).
    node_id: 1..127. eds: optional EDS/DCF file of the node (else the built-in dictionary).
    inputs: ``[{"name", "channel", "scaling", "unit", "max_age"}]`` (channel = 0x6401 sub-index);
    outputs: ``[{"name", "channel", "scaling", "unit", "safe_value"}]`` (0x6411 sub-index).
    tpdos, rpdos: explicit PDO layout (see module); default the CiA 401 layout.
    configure: write the layout, 0x6423, the event timer and 0x1017 by SDO at open.
    transmission_type: of the configured TPDOs (255: event-driven, device profile).
    event_timer: s, TPDO event timer (0 or None: not written). heartbeat_time: s, node's
    heartbeat producer time (None: not written). heartbeat_timeout: s, consumer time (None:
    no heartbeat supervision). producer_heartbeat: ``{"node_id", "period"}`` (s) of the
    runtime's own heartbeat (None: none; see the module docstring). check_device / expect_profile: read 0x1000 at open and require
    this profile number (None: any). start_node: send NMT start. sdo_timeout: s per SDO
    response. restart_backoff: s between re-initialisation attempts. tx_mode, tx_period (s),
    send_timeout (s): output transmission.
    """

    kind = "canopen"
    config_schema = SchemaRef("drivers.canopen_config:CanopenDriverSchema")

    def __init__(
        self,
        *,
        node_id: int,
        interface: str = "socketcan",
        channel: str | int = "vcan0",
        bitrate: int | None = None,
        bus_options: Mapping[str, Any] | None = None,
        eds: str | Path | None = None,
        inputs: Iterable[Mapping[str, Any]] = (),
        outputs: Iterable[Mapping[str, Any]] = (),
        tpdos: Iterable[Mapping[str, Any]] | None = None,
        rpdos: Iterable[Mapping[str, Any]] | None = None,
        configure: bool = True,
        transmission_type: int = 255,
        event_timer: float | None = 0.1,
        heartbeat_time: float | None = 0.1,
        heartbeat_timeout: float | None = 0.5,
        producer_heartbeat: Mapping[str, Any] | None = None,
        check_device: bool = True,
        expect_profile: int | None = 401,
        start_node: bool = True,
        sdo_timeout: float = 0.3,
        restart_backoff: float = 1.0,
        tx_mode: str = "cyclic",
        tx_period: float = 1.0,
        send_timeout: float = 0.01,
        name: str = "",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.node_id = _check("node_id", node_id, 1, 127, integer=True)
        if tx_mode not in ("cyclic", "on_change"):
            raise ConfigKeyError(("tx_mode",), f"tx_mode must be 'cyclic' or 'on_change', got {tx_mode!r}")
        self.tx_mode = tx_mode
        self.transmission_type = _check("transmission_type", transmission_type, 0, 255, integer=True)
        self.event_timer = _check("event_timer", event_timer, 0, 65.535, none=True)
        self.heartbeat_time = _check("heartbeat_time", heartbeat_time, 0.001, 65.535, none=True)
        self.heartbeat_timeout = _check("heartbeat_timeout", heartbeat_timeout, 1e-6, math.inf, none=True)
        if self.heartbeat_timeout is not None and self.heartbeat_time is not None and \
                self.heartbeat_timeout <= self.heartbeat_time:  # fmt: skip
            raise ConfigKeyError(("heartbeat_timeout",), f"heartbeat_timeout ({heartbeat_timeout} s) must exceed heartbeat_time "
                             f"({heartbeat_time} s), or every heartbeat period would be a loss")  # fmt: skip
        self.producer: tuple[int, float] | None = None   # (node id, period s)
        if producer_heartbeat is not None:
            pid = _check("producer_heartbeat.node_id", producer_heartbeat.get("node_id"), 1, 127,
                         integer=True, path=("producer_heartbeat", "node_id"))
            if pid == self.node_id:
                raise ConfigKeyError(("producer_heartbeat", "node_id"),
                                     f"producer_heartbeat.node_id must differ from the node's "
                                     f"node_id {self.node_id}")
            period = _check("producer_heartbeat.period", producer_heartbeat.get("period"), 0.001,
                            65.535, path=("producer_heartbeat", "period"))
            self.producer = (int(pid), float(period))
        self._hb_sent = -math.inf
        for key, v in (("sdo_timeout", sdo_timeout), ("restart_backoff", restart_backoff),
                       ("tx_period", tx_period), ("send_timeout", send_timeout)):  # fmt: skip
            _check(key, v, 1e-6, math.inf)
        self.sdo_timeout, self.restart_backoff = float(sdo_timeout), float(restart_backoff)
        self.tx_period, self.send_timeout = float(tx_period), float(send_timeout)
        self.configure, self.check_device, self.start_node = bool(configure), bool(check_device), bool(start_node)
        self.expect_profile = _check("expect_profile", expect_profile, 0, 0xFFFF, integer=True, none=True)
        self.bus_config: dict[str, Any] = {"interface": interface, "channel": channel, **(bus_options or {})}
        if bitrate is not None:
            self.bus_config["bitrate"] = int(bitrate)

        #: point name -> its path in the config section (``("inputs", 2)``), for errors
        self._point_path: dict[str, tuple] = {}
        in_points, in_ch = self._points(inputs, output=False)
        out_points, out_ch = self._points(outputs, output=True)
        self._rx = self._layout(tpdos, in_ch, "tpdos", 0x180)
        self._tx = self._layout(rpdos, out_ch, "rpdos", 0x200)
        n_in = max([c for p in self._rx.values() for c in p.channels], default=0)
        n_out = max([c for p in self._tx.values() for c in p.channels], default=0)
        n_tpdo = max([p.number for p in self._rx.values()], default=0)
        n_rpdo = max([p.number for p in self._tx.values()], default=0)
        if eds is not None:
            try:
                self.od = canopen.import_od(str(eds), self.node_id)
            except Exception as exc:
                raise ConfigKeyError(("eds",), f"cannot load EDS/DCF {eds}: {exc}") from exc
            self._check_od(str(eds), n_tpdo, n_rpdo, bool(in_ch), bool(out_ch))
        else:
            self.od = cia401_object_dictionary(self.node_id, n_in, n_out, max(n_tpdo, 1), max(n_rpdo, 1))
        super().__init__(in_points, out_points, name=name or f"canopen:{interface}:{channel}:{self.node_id}",
                         clock=clock)  # fmt: skip
        for pdo in self._tx.values():
            pdo.values = [self._safe_raw(pdo, pos) for pos in range(len(pdo.channels))]
        self._tx_of = {p: (pdo, pos) for pdo in self._tx.values() for pos, p in pdo.points}
        self._tx_last: dict[int, tuple[bytes, float]] = {}
        self._latest: dict[str, Raw | PointFault] = {}
        self._bus_fault: PointFault | None = None
        self._hb_time = 0.0
        self._nmt_state: int | None = None
        self._reinit = threading.Event()  # boot-up seen: redo the start-up
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._supervisor: threading.Thread | None = None
        self.network: canopen.Network | None = None
        self.node: canopen.RemoteNode | None = None
        self.bus: can.BusABC | None = None

    # ---- config ------------------------------------------------------------------------------
    def _points(self, cfgs: Iterable[Mapping[str, Any]], output: bool) -> tuple[list[Any], dict[int, str]]:
        points: list[Any] = []
        channels: dict[int, str] = {}
        allowed = _OUTPUT_KEYS if output else _INPUT_KEYS
        section = "outputs" if output else "inputs"
        for i, cfg in enumerate(cfgs):
            at = (section, i)
            if not isinstance(cfg, Mapping) or not cfg.get("name"):
                raise ConfigKeyError(at, f"a CANopen point must be a mapping with a 'name', got {cfg!r}")
            name = cfg["name"]
            where = f"CANopen point {name!r}"
            unknown = set(cfg) - allowed
            if unknown:
                raise ConfigKeyError(at + (sorted(unknown)[0],), f"{where}: unknown keys {sorted(unknown)}")
            ch = _check(f"{where}: channel", cfg.get("channel"), 1, 254, integer=True, path=at + ("channel",))
            if ch in channels:
                raise ConfigKeyError(at + ("channel",), f"{where}: channel {ch} already used by {channels[ch]!r}")
            channels[ch] = name
            self._point_path[name] = at
            try:
                scaling = scaling_from_config(cfg["scaling"]) if cfg.get("scaling") else _INT16_SPAN
            except ValueError as exc:
                raise ConfigKeyError(at + ("scaling",), f"{where}: {exc}") from None
            if output:
                if isinstance(scaling, Linear):
                    lo, hi = scaling.raw_limits  # type: ignore[misc]
                    if scaling.clamp:
                        lo, hi = max(lo, scaling.raw_min), min(hi, scaling.raw_max)
                    if lo < -32768.5 or hi > 32767.5:
                        raise ConfigKeyError(at + ("scaling",),
                                             f"{where}: scaling raw limits [{lo}, {hi}] do not fit INTEGER16")
                points.append(AnalogOutput(name, scaling, cfg.get("unit", ""), cfg.get("safe_value"),
                                           cfg.get("on_stop", "safe")))
            else:
                points.append(AnalogInput(name, scaling, cfg.get("unit", ""), cfg.get("max_age")))
        return points, channels

    def _layout(self, cfgs: Iterable[Mapping[str, Any]] | None, channels: dict[int, str],
                key: str, cob_base: int) -> dict[int, _Pdo]:  # fmt: skip
        pdos: dict[int, _Pdo] = {}  # by number
        at: dict[int, tuple] = {}  # PDO number -> its path in the config section (explicit layout)
        if cfgs is None:
            for ch in sorted(channels):
                number, pos = default_layout(ch)
                if number > 4:
                    raise ConfigKeyError(self._point_path[channels[ch]] + ("channel",),
                                         f"{key}: channel {ch} is beyond the CiA 401 default mapping "
                                         f"(channels 1..12); describe the PDOs in {key!r}")  # fmt: skip
                pdo = pdos.get(number)
                if pdo is None:
                    cob = _predefined_cob_id(cob_base, number, self.node_id)
                    first = 4 * (number - 2) + 1
                    # configure: only the configured channels; fixed: the whole default block
                    chans = [] if self.configure else list(range(first, first + 4))
                    pdo = pdos[number] = _Pdo(number, cob, chans)  # type: ignore[arg-type]
                if self.configure:
                    pdo.channels.append(ch)
        else:
            for i, cfg in enumerate(cfgs):
                where, here = f"{key}[{i}]", (key, i)
                if not isinstance(cfg, Mapping):
                    raise ConfigKeyError(here, f"{where}: must be a mapping with 'number' and 'channels'")
                unknown = set(cfg) - _PDO_KEYS
                if unknown:
                    raise ConfigKeyError(here + (sorted(unknown)[0],), f"{where}: unknown keys {sorted(unknown)}")
                number = _check(f"{where}: number", cfg.get("number"), 1, 512, integer=True, path=here + ("number",))
                if number in pdos:
                    raise ConfigKeyError(here + ("number",), f"{where}: PDO {number} given twice")
                cob = cfg.get("cob_id", _predefined_cob_id(cob_base, number, self.node_id))
                if cob is None:
                    raise ConfigKeyError(here, f"{where}: PDO {number} has no predefined COB-ID; give 'cob_id'")
                cob = _check(f"{where}: cob_id", cob, 1, 0x7FF, integer=True, path=here + ("cob_id",))
                chans = cfg.get("channels")
                if not isinstance(chans, (list, tuple)) or not 1 <= len(chans) <= 4:
                    raise ConfigKeyError(here + ("channels",),
                                         f"{where}: 'channels' must list 1 to 4 channels (2 bytes each)")
                for j, c in enumerate(chans):
                    _check(f"{where}: channel", c, 1, 254, integer=True, path=here + ("channels", j))
                pdos[number] = _Pdo(number, cob, list(chans))
                at[number] = here
        cobs: dict[int, int] = {}
        for pdo in pdos.values():
            if pdo.cob_id in cobs:
                raise ConfigKeyError(at.get(pdo.number, (key,)) + ("cob_id",), f"{key}: two PDOs share a COB-ID")
            cobs[pdo.cob_id] = pdo.number
        placed: dict[int, int] = {}
        for pdo in pdos.values():
            for pos, ch in enumerate(pdo.channels):
                if ch in placed:
                    raise ConfigKeyError(at.get(pdo.number, (key,)) + ("channels", pos),
                                         f"{key}: channel {ch} mapped in PDO {placed[ch]} and PDO {pdo.number}")
                placed[ch] = pdo.number
                if ch in channels:
                    pdo.points.append((pos, channels[ch]))
        missing = sorted(set(channels) - set(placed))
        if missing:
            raise ConfigKeyError((key,), f"{key}: channels {missing} are configured as points but mapped in no PDO")
        return {p.cob_id: p for p in pdos.values()}

    @classmethod
    def from_config(cls, section: Mapping[str, Any], *, name: str, clock: Callable[[], float],
                    context: DriverContext) -> CanopenDriver:
        """Build from a section valid under :attr:`config_schema` (the constructor's keyword
        arguments: an explicit ``null`` of ``event_timer``, ``heartbeat_time``,
        ``heartbeat_timeout`` or ``expect_profile`` is passed on, ``null`` in a point means
        the default); the ``eds`` file resolved by ``context`` and required to exist."""
        kw = points_without_nulls(section)
        if kw.get("eds"):
            kw["eds"] = context.existing_file("eds", kw["eds"], "EDS/DCF")
        return cls(**kw, name=name, clock=clock)

    def _check_od(self, eds: str, n_tpdo: int, n_rpdo: int, has_in: bool, has_out: bool) -> None:
        need = [(AI_INDEX, has_in), (AO_INDEX, has_out)]
        if self.configure:
            need += [(TPDO_COM + n - 1, True) for n in (p.number for p in self._rx.values())]
            need += [(TPDO_MAP + n - 1, True) for n in (p.number for p in self._rx.values())]
            need += [(RPDO_COM + n - 1, True) for n in (p.number for p in self._tx.values())]
            need += [(RPDO_MAP + n - 1, True) for n in (p.number for p in self._tx.values())]
        missing = [f"0x{i:04X}" for i, needed in need if needed and i not in self.od]
        if missing:
            raise ConfigKeyError(("eds",), f"EDS/DCF {eds} lacks objects {', '.join(missing)}")

    def _safe_raw(self, pdo: _Pdo, pos: int) -> int:
        name = next((n for p, n in pdo.points if p == pos), None)
        point = self.outputs.get(name) if name else None
        if point is None or point.safe_value is None:
            return 0
        raw, _, _ = point.scaling.to_raw(point.safe_value)
        return self._int16(raw)

    @staticmethod
    def _int16(raw: float) -> int:
        (reg,), _ = _INT16.encode(raw)
        return reg - 0x10000 if reg & 0x8000 else reg

    # ---- lifecycle ---------------------------------------------------------------------------
    def _open(self) -> None:
        try:
            self.bus = can.Bus(**self.bus_config)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise DriverInitializationError(f"{self.name}: cannot open CAN bus: {exc}") from exc
        net = canopen.Network(self.bus)
        net.NOTIFIER_CYCLE = 0.1  # bounds the notifier's stop (close) to ~0.1 s
        net.listeners.append(_BusErrorListener(self))
        node = canopen.RemoteNode(self.node_id, self.od)
        node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout
        net.add_node(node)
        for cob in self._rx:
            net.subscribe(cob, self._on_tpdo)
        node.nmt.add_heartbeat_callback(self._on_heartbeat)
        net.subscribe(0x80 + self.node_id, self._on_emcy)
        self.network, self.node = net, node
        self._latest.clear()
        self._tx_last.clear()
        for pdo in self._tx.values():
            pdo.armed = False
        self._bus_fault, self._nmt_state = None, None
        self._hb_sent = -math.inf
        self._reinit.clear()
        try:
            net.connect()
            self._initialise()
        except BaseException:
            self._shutdown_network()
            raise
        self._hb_time = self.clock()
        self._stop.clear()
        self._supervisor = threading.Thread(target=self._supervise, name=f"{self.name}-supervisor", daemon=True)
        self._supervisor.start()

    def _close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._supervisor is not None:
            self._supervisor.join(timeout=max(2.0, 10 * self.sdo_timeout))
            self._supervisor = None
        self._shutdown_network()

    def _shutdown_network(self) -> None:
        net, self.network, self.node = self.network, None, None
        if net is not None:
            with contextlib.suppress(Exception):
                net.disconnect()  # stops the notifier and shuts the bus down
        elif self.bus is not None:
            with contextlib.suppress(Exception):
                self.bus.shutdown()
        self.bus = None

    # ---- start-up (SDO and NMT; open and the supervisor thread only) --------------------------
    def _sdo(self, what: str, fn: Callable[[], Any]) -> Any:
        try:
            return fn()
        except SdoCommunicationError as exc:
            raise DriverInitializationError(
                f"{self.name}: node {self.node_id}: {what}: no SDO response within {self.sdo_timeout} s "
                f"(node absent, not powered, other node id or bit rate?) [{exc}]") from exc  # fmt: skip
        except SdoAbortedError as exc:
            raise DriverInitializationError(f"{self.name}: node {self.node_id}: {what}: SDO abort {exc}") from exc
        except (can.CanError, OSError) as exc:
            raise DriverInitializationError(f"{self.name}: node {self.node_id}: {what}: bus error {exc}") from exc

    def _initialise(self) -> None:
        node = self.node
        assert node is not None
        if self.check_device:
            dtype = self._sdo("reading 0x1000 device type", lambda: node.sdo[DEVICE_TYPE].raw)
            profile = int(dtype) & 0xFFFF
            if self.expect_profile is not None and profile != self.expect_profile:
                raise DriverInitializationError(
                    f"{self.name}: node {self.node_id}: device type 0x{int(dtype):08X} is profile "
                    f"{profile}, not {self.expect_profile} (set expect_profile to accept it)")  # fmt: skip
        if self.configure:
            self._sdo("NMT enter pre-operational", lambda: node.nmt.send_command(_NMT_PRE_OPERATIONAL))
            for pdos, maps, obj in ((self._rx, node.tpdo, AI_INDEX), (self._tx, node.rpdo, AO_INDEX)):
                for pdo in pdos.values():
                    self._sdo(f"mapping {'T' if obj == AI_INDEX else 'R'}PDO{pdo.number}",
                              lambda pdo=pdo, maps=maps, obj=obj: self._save_pdo(maps[pdo.number], pdo, obj))  # fmt: skip
            if self._rx:
                self._sdo("writing 0x6423 analogue input global interrupt enable",
                          lambda: setattr(node.sdo[AI_INTERRUPT_ENABLE], "raw", True))  # fmt: skip
            if self.heartbeat_time is not None:
                ms = max(1, round(self.heartbeat_time * 1000))
                self._sdo("writing 0x1017 producer heartbeat time",
                          lambda: setattr(node.sdo[HEARTBEAT_PRODUCER], "raw", ms))  # fmt: skip
        if self.start_node:
            self._sdo("NMT start", lambda: node.nmt.send_command(_NMT_START))

    def _save_pdo(self, m: Any, pdo: _Pdo, obj: int) -> None:
        """Write one PDO's communication and mapping parameters (canopen ``PdoMap.save``)."""
        m.clear()
        for ch in pdo.channels:
            if m.add_variable(obj, ch, 16) is None:
                raise DriverInitializationError(f"object 0x{obj:04X} sub {ch} is not in the dictionary")
        m.cob_id, m.enabled, m.rtr_allowed = pdo.cob_id, True, True
        if obj == AI_INDEX:
            m.trans_type = self.transmission_type
            m.event_timer = round(self.event_timer * 1000) if self.event_timer else None
        else:
            m.trans_type = 255
            m.event_timer = None
        m.inhibit_time = m.sync_start_value = None
        m.save()
        if obj == AI_INDEX:  # canopen's own receive path for this PDO: ours is _on_tpdo
            with contextlib.suppress(Exception):
                self.network.unsubscribe(pdo.cob_id, m.on_message)  # type: ignore[union-attr]

    def _supervise(self) -> None:
        """Background recovery: never in the scan path, never raises."""
        while not self._stop.is_set():
            self._wake.wait(self.restart_backoff)
            self._wake.clear()
            if self._stop.is_set():
                return
            full = self._reinit.is_set()
            state = self._nmt_state
            if not full and (not self.start_node or state is None or state == OPERATIONAL):
                continue
            self._reinit.clear()
            try:
                if full:
                    self._initialise()
                elif self.node is not None:
                    self.node.nmt.send_command(_NMT_START)
                self.stats.reconnects += 1
            except Exception as exc:
                if full:
                    self._reinit.set()
                self.stats.record_error(Reason.COMMS_LOST, f"{self.name}: re-initialisation: {exc}")
            # at most one attempt per restart_backoff
            self._stop.wait(self.restart_backoff)

    # ---- notifier callbacks (never raise) -----------------------------------------------------
    def _on_tpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        pdo = self._rx.get(can_id)
        if pdo is None:
            return
        stats = self.stats
        now = self.clock()
        self._bus_fault = None
        n, need = len(data), pdo.length
        latest = self._latest
        if n < need:
            stats.count("wrong_length")
            fault = PointFault(Reason.WRONG_DLC, f"TPDO{pdo.number} 0x{can_id:X}: {n} bytes, mapping needs {need}")
            for _, point in pdo.points:
                latest[point] = fault
            return
        if n > need:
            stats.count("pdo_too_long")
        stats.count("pdos_rx")
        for pos, point in pdo.points:
            latest[point] = Raw(float(int.from_bytes(data[2 * pos : 2 * pos + 2], "little", signed=True)), now)

    def _on_heartbeat(self, state: int) -> None:
        self.stats.count("heartbeats")
        self._hb_time = self.clock()
        self._bus_fault = None
        self._nmt_state = state
        if state == 0:  # boot-up: the node was reset, its volatile configuration is gone
            self.stats.count("boot_ups")
            self._reinit.set()
            self._wake.set()
        elif state != OPERATIONAL:
            self._wake.set()

    def _on_emcy(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.stats.count("emcy")
        if len(data) >= 2:
            code = int.from_bytes(data[:2], "little")
            if code:
                self.stats.last_error = f"{self.name}: EMCY 0x{code:04X} data {bytes(data).hex()}"

    # ---- hooks -------------------------------------------------------------------------------
    def _link_fault(self) -> PointFault | None:
        fault = self._bus_fault
        if fault is not None:
            return fault
        if self.heartbeat_timeout is not None:
            age = self.clock() - self._hb_time
            if age > self.heartbeat_timeout:
                return PointFault(Reason.COMMS_LOST, f"node {self.node_id}: no heartbeat for {age:.3g} s")
            state = self._nmt_state
            if state is not None and state != OPERATIONAL:
                return PointFault(Reason.COMMS_LOST,
                             f"node {self.node_id}: NMT state {_STATE_NAMES.get(state, state)}")  # fmt: skip
        return None

    def _read_raw(self, names: Iterable[str], budget: float | None) -> Mapping[str, Raw | PointFault]:
        fault = self._link_fault()
        if fault is not None:
            self.stats.record_error(fault.reason, f"{self.name}: {fault.detail}")
            return dict.fromkeys(names, fault)
        return self._latest  # read-only for the base; missing names are NO_DATA

    def _write_raw(self, raws: Mapping[str, float], budget: float | None) -> dict[str, PointFault]:
        touched: set[int] = set()
        for point, raw in raws.items():
            pdo, pos = self._tx_of[point]
            pdo.values[pos] = self._int16(raw)
            pdo.armed = True
            touched.add(pdo.cob_id)
        due = touched if self.tx_mode == "on_change" else [c for c, p in self._tx.items() if p.armed]
        faults = self._send(due, budget)
        link = self._link_fault()
        if link is not None:
            for p in raws:
                faults.setdefault(p, link)
        return faults

    def _send(self, cobs: Iterable[int], budget: float | None) -> dict[str, PointFault]:
        faults: dict[str, PointFault] = {}
        bus, net = self.bus, self.network
        now = self.clock()
        deadline = time.monotonic() + (self.send_timeout if budget is None else max(0.0, budget))
        for cob in cobs:
            pdo = self._tx[cob]
            data = struct.pack(f"<{len(pdo.values)}h", *pdo.values)
            if self.tx_mode == "on_change":
                last = self._tx_last.get(cob)
                if last is not None and last[0] == data and now - last[1] < self.tx_period:
                    continue
            timeout = max(0.0, min(self.send_timeout, deadline - time.monotonic()))
            t0 = time.monotonic()
            fault = None
            if bus is None or net is None:
                fault = PointFault(Reason.NOT_OPEN, "bus closed")
            elif not net.send_lock.acquire(timeout=timeout):  # an SDO transfer of the supervisor
                fault = PointFault(Reason.TIMEOUT, f"RPDO{pdo.number}: bus busy")
            else:
                try:
                    bus.send(can.Message(arbitration_id=cob, is_extended_id=False, data=data), timeout=timeout)
                except (can.CanError, OSError) as exc:
                    fault = PointFault(Reason.TIMEOUT if isinstance(exc, TimeoutError) else Reason.BUS_ERROR, str(exc))
                finally:
                    net.send_lock.release()
            if fault is not None:
                self.stats.record_error(fault.reason, f"{self.name}: send RPDO{pdo.number} 0x{cob:X}: {fault.detail}")
                faults.update((p, fault) for _, p in pdo.points)
                continue
            self.stats.record_request(time.monotonic() - t0)
            self.stats.count("pdos_tx")
            self._tx_last[cob] = (data, now)
        return faults

    def service(self) -> None:
        """Once per scan (the executive calls it): :meth:`send_due`, then the runtime's own
        heartbeat when it is due (``producer_heartbeat``)."""
        self.send_due()
        if self.producer is not None and self._is_open:
            self.produce_heartbeat()

    def produce_heartbeat(self) -> bool:
        """Send the runtime's heartbeat if ``period`` has passed since the last one (driver
        clock); ``True`` if sent. Never raises (a failure is counted)."""
        node, period = self.producer  # type: ignore[misc]
        now = self.clock()
        if now - self._hb_sent < period:
            return False
        bus, net = self.bus, self.network
        if bus is None or net is None or not net.send_lock.acquire(timeout=self.send_timeout):
            self.stats.record_error(Reason.TIMEOUT, f"{self.name}: heartbeat: bus busy or closed")
            return False
        try:
            bus.send(can.Message(arbitration_id=0x700 + node, is_extended_id=False,
                                 data=bytes([OPERATIONAL])), timeout=self.send_timeout)
        except (can.CanError, OSError) as exc:
            self.stats.record_error(Reason.BUS_ERROR, f"{self.name}: heartbeat: {exc}")
            return False
        finally:
            net.send_lock.release()
        self._hb_sent = now
        self.stats.count("heartbeats_tx")
        return True

    def send_due(self) -> dict[str, PointFault]:
        """In ``on_change`` mode, resend the RPDOs whose ``tx_period`` has elapsed (call once
        per scan). ``{point: PointFault}`` of what could not be sent. Never raises."""
        if not self._is_open or self.tx_mode != "on_change":
            return {}
        now = self.clock()
        due = [c for c, (_, t) in self._tx_last.items() if now - t >= self.tx_period]
        if not due:
            return {}
        try:
            return self._send(due, None)
        except Exception as exc:
            self.stats.record_error(Reason.DRIVER_ERROR, f"{self.name}: send_due: {exc}")
            return {}

    @property
    def nmt_state(self) -> str | None:
        """NMT state of the node from its last heartbeat (``None`` before the first)."""
        s = self._nmt_state
        return None if s is None else _STATE_NAMES.get(s, f"0x{s:02X}")


class _BusErrorListener(can.Listener):
    """Error frames (``canopen``'s own listener drops them): bus-off -> every point BAD.
    Remote frames (node guarding, a PDO asked for by RTR), which ``canopen`` drops too, are
    counted (``remote_frames``)."""

    def __init__(self, driver: CanopenDriver) -> None:
        self.d = driver

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_remote_frame:
            self.d.stats.count("remote_frames")
        elif msg.is_error_frame:
            self.d.stats.count("error_frames")
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self.d.stats.count("bus_off")
                self.d._bus_fault = PointFault(Reason.BUS_OFF, "bus-off")

    def on_error(self, exc: Exception) -> None:
        self.d.stats.record_error(Reason.BUS_ERROR, f"{self.d.name}: receive failed: {exc}")
        self.d._bus_fault = PointFault(Reason.BUS_ERROR, str(exc))
        time.sleep(0.01)  # a dead interface must not spin the notifier thread
