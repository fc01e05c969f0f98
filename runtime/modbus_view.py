"""Modbus TCP server view of the loops for PLCs and legacy SCADA.

One table of registers served by :class:`runtime.modbus_tcp.ModbusTcpServer` (protocol,
exception responses, unit ids, idle timeout and connection limit are described there) in its
own thread and event loop. Holding registers (FC 3) and input registers (FC 4) are the same
registers; FC 6 and FC 16 write; no other function is served (coils, discrete inputs and the
serial-line functions are answered with exception 01). It runs in the interface process: the
table is replaced by the server's loop from the scan thread's snapshots, and writes go to the
scan as commands, both over the channel (:class:`runtime.interface_channel.ScanLink`); nothing
here reads a block.

Register map (``docs/operator-interfaces.md`` has the table). Float32 values are IEEE 754 in
two registers, most significant word first ("ABCD", ``word_order: big``, the default) or least
significant first ("CDAB", ``word_order: little``); bytes inside a register are always big
endian. Infinite limits read as +/-3.4028235e38 (the largest float32). Header at 0::

     0 map version (uint16, 1)      1 number of loops (uint16)
     2 scans (uint32)               4 overruns (uint32)         6 watchdog trips (uint32)
     8 scan period s (float32)     10 scan time s (float32)    12 commands logged (uint32)

Loop ``i`` (configuration order, from 0) at base ``100 + 32 i``::

    +0 PV      +2 SP (W)   +4 working SP   +6 OP   +8 manual OP (W)       (float32)
    +10 mode (W: 0 manual, 1 auto, 2 cascade)   +11 quality (0 good, 1 stale,
    2 out of range, 3 bad)   +12 status bits   +13 alarm bits                (uint16)
    +14 SP low  +16 SP high  +18 OP low  +20 OP high                         (float32)

Writes: refused (exception 02, ILLEGAL DATA ADDRESS) unless the configuration enables that
register of that loop (``writable: {loop: [sp, mode, output]}``); a write must cover exactly
one writable value (both registers of a float32). A valid write becomes a
:class:`~runtime.scan.Command` with source ``modbus:<client ip>`` and is answered after the
scan that applied it: a normal response when applied; exception 03 (ILLEGAL DATA VALUE) for a
value outside the loop's limits, a non-finite float or an unknown mode code (nothing
applied); 04 (SERVER DEVICE FAILURE) when the loop's state refused it (OP outside MANUAL, SP
in CASCADE); 06 (SERVER DEVICE BUSY) when the scan did not apply it within ``write_timeout``
(it is withdrawn: never applied later).

Modbus has no authentication: connections from addresses outside ``allow`` (addresses or
networks, default 127.0.0.1) are closed as soon as they are accepted, before any request is
read. The server binds to 127.0.0.1 unless configured otherwise.

Unit ids: ``device_id`` and, with ``accept_unit_ff`` (default), 0xFF, the Modbus TCP unit id of
"this device"; any other is answered with exception 0x0B.
"""

from __future__ import annotations

import ipaddress
import logging
from typing import Annotated, Literal

from pydantic import Field

from drivers.base import ConfigKeyError
from drivers.scaling import DecodeError, RegisterFormat
from runtime.config.schema import Name
from runtime.interfaces import (
    InterfaceSchema, InterfaceThread, Port, Seconds, refusal_is_out_of_range,
)
from runtime.modbus_tcp import (
    DEVICE_BUSY, DEVICE_FAILURE, ILLEGAL_ADDRESS, ILLEGAL_VALUE, UNIT_THIS_DEVICE,
    ModbusTcpServer,
)

log = logging.getLogger("runtime.modbus_view")

__all__ = ["ALARM_BITS", "HEADER", "LOOP_BASE", "LOOP_FIELDS", "LOOP_STRIDE", "MODES",
           "ModbusView", "ModbusViewSchema", "QUALITIES", "STATUS_BITS", "loop_base"]

MAP_VERSION = 1
LOOP_BASE = 100
LOOP_STRIDE = 32
MODES = ("manual", "auto", "cascade")
QUALITIES = ("good", "stale", "out_of_range", "bad")
STATUS_BITS = ("limited", "fallback", "tracking", "watchdog_tripped", "automatic", "awaiting_pv",
               "alarm_shelved", "alarm_suppressed")
ALARM_BITS = ("pv_high", "pv_low", "deviation", "bad_pv", "output_limited", "law_fault",
              "watchdog", "cascade_source_bad", "fallback")
"""Bit ``i`` of the alarm word is ``ALARM_BITS[i]``; bit 15 is any other alarm."""

# name -> (offset, encoding, writable action or None)
HEADER = {"version": (0, "uint16"), "loops": (1, "uint16"), "scans": (2, "uint32"),
          "overruns": (4, "uint32"), "watchdog_trips": (6, "uint32"),
          "period": (8, "float32"), "time": (10, "float32"), "commands": (12, "uint32")}
LOOP_FIELDS = {"pv": (0, "float32", None), "sp": (2, "float32", "sp"),
               "working_sp": (4, "float32", None), "op": (6, "float32", None),
               "manual_op": (8, "float32", "output"), "mode": (10, "uint16", "mode"),
               "quality": (11, "uint16", None), "status": (12, "uint16", None),
               "alarms": (13, "uint16", None), "sp_low": (14, "float32", None),
               "sp_high": (16, "float32", None), "op_low": (18, "float32", None),
               "op_high": (20, "float32", None)}
WRITABLE = ("sp", "mode", "output")


def loop_base(index: int) -> int:
    """First register of the loop at position ``index`` (configuration order)."""
    return LOOP_BASE + LOOP_STRIDE * index


class ModbusViewSchema(InterfaceSchema):
    """``interfaces.modbus_view`` (:class:`ModbusView`); every ``writable`` loop must exist
    (checked by the validator from :meth:`ModbusView.loop_references`)."""

    host: str = "127.0.0.1"
    port: Port = 5020
    device_id: Annotated[int, Field(ge=1, le=247)] = 1
    accept_unit_ff: bool = True
    allow: list[str] = ["127.0.0.1"]
    writable: dict[Name, list[Literal["sp", "mode", "output"]]] = {}
    word_order: Literal["big", "little"] = "big"
    publish_interval: Seconds = 0.5
    write_timeout: Seconds = 2.0
    idle_timeout: Seconds = 60.0
    max_connections: Annotated[int, Field(ge=1, le=1024)] = 16


def _show_writable(writable: dict[str, set[str]]) -> dict[str, list[str]]:
    return {loop: sorted(actions) for loop, actions in sorted(writable.items())}


def _networks(allow) -> list:
    """The ``allow`` entries as networks (:class:`ConfigKeyError` at the entry that is no
    address or network)."""
    out = []
    for i, a in enumerate(allow):
        try:
            out.append(ipaddress.ip_network(a, strict=False))
        except ValueError as exc:
            raise ConfigKeyError(("allow", i), f"not an address or network: {exc}") from None
    return out


def _bits(names, table) -> int:
    word = 0
    for n in names:
        try:
            word |= 1 << table.index(n)
        except ValueError:
            word |= 1 << 15
    return word


class ModbusView(InterfaceThread):
    """Serve the register map of the scan's loops over Modbus TCP; the ``modbus_view``
    interface kind.

    ``start()`` returns once the server listens (``port`` 0 picks a free port, then
    :attr:`port` holds it); ``stop()`` closes it.

    Args:
        scan: the :class:`~runtime.interface_channel.ScanLink` (loops, snapshots, commands).
        host, port: listening address (default 127.0.0.1:5020; 502 needs
            ``CAP_NET_BIND_SERVICE``).
        device_id: the unit id served.
        accept_unit_ff: serve unit id 0xFF too ("this device" on Modbus TCP); other unit ids
            are answered with exception 0x0B (GATEWAY TARGET DEVICE FAILED TO RESPOND).
        allow: client addresses or networks allowed to connect (``"10.0.0.0/24"``).
        writable: ``{loop: ["sp", "mode", "output"]}``: the registers clients may write.
        word_order: ``big`` (ABCD) or ``little`` (CDAB) for 32-bit values.
        write_timeout: seconds a write waits for the scan to apply it.
        idle_timeout: seconds without a request after which a connection is closed.
        max_connections: connections served at once; a new one beyond closes the longest
            idle connection (:class:`~runtime.modbus_tcp.ModbusTcpServer`).
    """

    def __init__(self, scan, *, host: str = "127.0.0.1", port: int = 5020,
                 device_id: int = 1, allow=("127.0.0.1",), writable: dict | None = None,
                 word_order: str = "big", write_timeout: float = 2.0,
                 accept_unit_ff: bool = True, idle_timeout: float = 60.0,
                 max_connections: int = 16):
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be in 0..65535, got {port!r}")
        if not 1 <= device_id <= 247:
            raise ValueError(f"device_id must be in 1..247, got {device_id!r}")
        self.allow = _networks(allow)
        super().__init__(scan, write_timeout)
        self.host, self.port, self.device_id = host, int(port), device_id
        self.unit_ids = (device_id, UNIT_THIS_DEVICE) if accept_unit_ff else (device_id,)
        self.f32 = RegisterFormat("float32", word_order)
        self.u32 = RegisterFormat("uint32", word_order)
        self.u16 = RegisterFormat("uint16")
        self.loops = list(self._configs)
        self.writable = self._writable(writable or {})
        self.size = loop_base(len(self.loops))
        self._write_map = self._writable_registers(self.writable)
        self.registers = [0] * self.size
        self.server = ModbusTcpServer(self.registers, self._write, host=host, port=self.port,
                                      unit_ids=self.unit_ids, allowed=self.allowed,
                                      idle_timeout=idle_timeout,
                                      max_connections=max_connections)

    def _writable(self, writable: dict) -> dict[str, set[str]]:
        out = {}
        for loop, actions in writable.items():
            if loop not in self._configs:
                raise ValueError(f"writable: unknown loop {loop!r}")
            bad = set(actions) - set(WRITABLE)
            if bad:
                raise ValueError(f"writable.{loop}: {sorted(bad)} not among {list(WRITABLE)}")
            out[loop] = set(actions)
        return out

    def _writable_registers(self, writable: dict[str, set[str]]) -> dict[int, tuple[str, str]]:
        """register -> (loop, field) for every register of a writable field."""
        out = {}
        for i, loop in enumerate(self.loops):
            for fname, (off, enc, action) in LOOP_FIELDS.items():
                if action in writable.get(loop, ()):
                    for r in range(2 if enc == "float32" else 1):
                        out[loop_base(i) + off + r] = (loop, fname)
        return out

    thread_name = "modbus-view"
    config_schema = ModbusViewSchema

    @classmethod
    def check_config(cls, section: ModbusViewSchema) -> None:
        _networks(section.allow)

    @classmethod
    def loop_references(cls, section: ModbusViewSchema):
        return [(("writable", loop), loop) for loop in section.writable]

    @classmethod
    def from_config(cls, section: ModbusViewSchema, *, executive, context) -> ModbusView:
        return cls(context.scan, host=section.host, port=section.port,
                   device_id=section.device_id, allow=section.allow,
                   writable=section.writable, word_order=section.word_order,
                   write_timeout=section.write_timeout,
                   accept_unit_ff=section.accept_unit_ff, idle_timeout=section.idle_timeout,
                   max_connections=section.max_connections)

    def describe(self) -> str:
        return f"Modbus {self.host}:{self.port}"

    def reconfigure(self, section: ModbusViewSchema) -> list[str]:
        """Online: ``allow``, ``accept_unit_ff``, ``writable``, ``write_timeout``,
        ``idle_timeout``, ``max_connections`` (a connection already open stays; the new
        limits apply to what comes next). Everything else needs a new process."""
        fixed = {"host": self.host, "port": self.port, "device_id": self.device_id,
                 "word_order": self.f32.word_order}
        moved = [k for k, v in fixed.items() if getattr(section, k) != v]
        if moved:
            raise ValueError(f"{', '.join(moved)} change(s) need a restart")
        notes = super().reconfigure(section)
        allow, writable = _networks(section.allow), self._writable(section.writable)
        write_map = self._writable_registers(writable)
        srv = self.server
        if allow != self.allow:
            notes.append(f"allow {[str(a) for a in self.allow]} -> {section.allow}")
        self.allow = allow
        unit_ids = (self.device_id, UNIT_THIS_DEVICE) if section.accept_unit_ff else (self.device_id,)
        if unit_ids != self.unit_ids:
            notes.append(f"unit ids {self.unit_ids} -> {unit_ids}")
        self.unit_ids = srv.unit_ids = unit_ids
        if writable != self.writable:
            notes.append(f"writable {_show_writable(self.writable)} -> "
                         f"{_show_writable(writable)}")
        self.writable, self._write_map = writable, write_map
        for key in ("idle_timeout", "max_connections"):
            new = getattr(section, key)
            if getattr(srv, key) != new:
                notes.append(f"{key} {getattr(srv, key):g} -> {new:g}")
                setattr(srv, key, type(getattr(srv, key))(new))
        return notes

    # -- the register image --------------------------------------------------------------------
    def _header_regs(self, snap: dict) -> list[int]:
        regs = [0] * LOOP_BASE
        sc = snap["scan"]
        values = {"version": MAP_VERSION, "loops": len(self.loops), "scans": sc["scans"],
                  "overruns": sc["overruns"], "watchdog_trips": sc["watchdog_trips"],
                  "period": sc["period"], "time": snap["t"], "commands": sc["commands"]}
        fmt = {"uint16": self.u16, "uint32": self.u32, "float32": self.f32}
        for name, (off, enc) in HEADER.items():
            r, _ = fmt[enc].encode(values[name] if enc == "float32"
                                   else values[name] % (1 << (16 if enc == "uint16" else 32)))
            regs[off:off + len(r)] = r
        return regs

    def _loop_regs(self, name: str, st: dict) -> list[int]:
        c = self._configs[name]
        awaiting = bool(st.get("awaiting_pv"))
        automatic = (st["mode"] != "manual" and st["fallback"] is None and not st["tracking"]
                     and not st["watchdog_tripped"] and not awaiting)
        alarms = (st.get("alarm_states") or {}).values()
        status = _bits([k for k in STATUS_BITS[:4] if st[k]] + (["automatic"] if automatic else [])
                       + (["awaiting_pv"] if awaiting else [])
                       + (["alarm_shelved"] if any(a.get("shelved_until") is not None
                                                   for a in alarms) else [])
                       + (["alarm_suppressed"] if any(a.get("suppressed") for a in alarms)
                          else []), STATUS_BITS)
        values = {"pv": st["pv"], "sp": st["sp_target"], "working_sp": st["sp"], "op": st["op"],
                  "manual_op": st.get("manual_op", st["op"]),
                  "mode": MODES.index(st["mode"]),
                  "quality": QUALITIES.index(st["quality"]) if st["quality"] in QUALITIES else 3,
                  "status": status, "alarms": _bits(st["alarms"], ALARM_BITS),
                  "sp_low": c.sp_low, "sp_high": c.sp_high, "op_low": c.op_low,
                  "op_high": c.op_high}
        regs = [0] * LOOP_STRIDE
        for fname, (off, enc, _a) in LOOP_FIELDS.items():
            r, _ = (self.f32 if enc == "float32" else self.u16).encode(values[fname])
            regs[off:off + len(r)] = r
        return regs

    def image(self, snap: dict) -> list[int]:
        """All registers (0 .. :attr:`size`) for a snapshot."""
        regs = self._header_regs(snap)
        for name in self.loops:
            regs += self._loop_regs(name, snap["loops"][name])
        return regs

    # -- lifecycle ---------------------------------------------------------------------------
    def allowed(self, ip: str) -> bool:
        try:
            a = ipaddress.ip_address(ip)
        except ValueError:
            return False
        if a.version == 6 and a.ipv4_mapped is not None:
            a = a.ipv4_mapped
        return any(a in net for net in self.allow)

    @property
    def refused_connections(self) -> int:
        """Connections closed because their address is not in ``allow``."""
        return self.server.refused

    async def _setup(self) -> None:
        await self.server.start()
        self.port = self.server.port
        log.info("Modbus view on %s:%d, unit(s) %s, %d loop(s), allow %s", self.host,
                 self.port, ", ".join(map(str, self.unit_ids)), len(self.loops),
                 ", ".join(map(str, self.allow)))

    async def _teardown(self) -> None:
        await self.server.close()

    # -- values from the scan thread -----------------------------------------------------------
    async def _apply(self, snap: dict) -> None:
        self.registers[:] = self.image(snap)

    # -- writes from clients -----------------------------------------------------------------
    async def _write(self, address: int, values: list[int], client: str) -> int | None:
        """A client's write of ``values`` at ``address`` (inside the table): ``None`` once the
        scan applied it, else the exception code (module docstring)."""
        fields = {self._write_map.get(a) for a in range(address, address + len(values))}
        if None in fields or len(fields) != 1:
            self.server.warn.warning("write", "Modbus view: %s wrote %d register(s) at %d: "
                                     "not one writable value", client, len(values), address)
            return ILLEGAL_ADDRESS
        loop_name, fname = fields.pop()
        off, enc, action = LOOP_FIELDS[fname]
        base = loop_base(self.loops.index(loop_name))
        n = 2 if enc == "float32" else 1
        if address != base + off or len(values) != n:
            return ILLEGAL_ADDRESS
        if action == "mode":
            code = values[0]
            if not 0 <= code < len(MODES):
                return ILLEGAL_VALUE
            value = MODES[code]
        else:
            try:
                value = self.f32.decode(values)
            except DecodeError:
                return ILLEGAL_VALUE
        cmd = await self.command(loop_name, action, value, f"modbus:{client}")
        if cmd is None:
            return DEVICE_BUSY
        if cmd.ok:
            return None
        if refusal_is_out_of_range(self._configs[loop_name], action, value):
            return ILLEGAL_VALUE
        return DEVICE_FAILURE
