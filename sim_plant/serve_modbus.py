"""Serve a simulated device as a Modbus TCP server (pymodbus 3.16 ``SimData``/``SimDevice``).

The register map is the one the runtime's Modbus driver is configured with: the server parses
the *same* driver configuration through :class:`drivers.modbus.ModbusTcpDriver` (never opened),
so addresses, encodings, word and byte orders agree by construction. The runtime's inputs are the
device's sensors (the server writes them), its outputs the actuators (the server reads them).
Registers are served in pymodbus's shared mode (holding and input tables are one address space
per device id, as on many field devices), so two points may not share a register.

Values are *raw* (the driver's scaling turns them into engineering units): a simulated 4-20 mA
transmitter publishes milliamps, or counts, exactly as the device would.

Modes
-----
* **lockstep** (the driver config has ``lockstep``; protocol in :mod:`drivers.lockstep`): the
  device action (pymodbus ``SimDevice.action``, called for every request before it is applied)
  watches writes that cover the tick register. Such a write is applied at once, the actuators are
  decoded, the plant takes the tick and the sensors and the ack are updated (sensors first; the
  block holding the ack last), all before the write's response is sent: when the runtime's write
  returns, its next read finds the new state without polling.
* **real time** (no ``lockstep``): a task advances the device with the wall clock every
  ``realtime_step`` s (the device's own ``dt`` is its integration step), reading the actuator
  registers and publishing the sensors with ``server.async_setValues``.

A sensor that gives no value (``None``) leaves integer registers unchanged and writes NaN to a
float register (the driver then reads ``BAD``/``DECODE_ERROR``).

Transport faults
----------------
After every advance the server asks the device for its active faults
(``device.transport_faults("modbus")``, :mod:`sim_plant.faults`; a device without the method has
none) and implements them:

* ``server_down``: the listening socket is closed and every connection dropped (the runtime's
  driver reads ``BAD``/``COMMS_LOST``, its background connector retries); when the fault ends,
  the server listens again on the *same* port with the registers as they were (actuators keep
  their last values on the device until the runtime writes again), then publishes the current
  sensors;
* ``frames_delay`` (``delay`` s): every response leaves ``delay`` s late (the device action
  awaits before the request is applied);
* ``frames_stop``: no response while the fault lasts (requests time out on the runtime's side);
* ``malformed``: every reply to a register read (function 3 or 4) carries one register fewer
  than asked, in an otherwise well-formed frame (byte count and MBAP length agree with it;
  pymodbus's ``trace_packet`` hook rewrites the bytes): the driver reads
  ``BAD``/``MALFORMED_REPLY`` and drops the connection. Counted in ``malformed``.

Communication watchdog
----------------------
A real device can be told to drive its outputs to a fallback value when the master stops
writing (a comm-loss timeout). ``comm_timeout`` (s) in the SPEC's ``modbus`` section does the
same here, in real time only: an actuator register not written by a client for
``comm_timeout`` s, counted from its last write (the watchdog is armed by the first one), is
set to its safe value ``comm_safe[NAME]`` (raw, as the register holds it; default 0) and the
device applies it; logged (``modbus: comm watchdog: ...``). The next client write re-arms it.
A runtime stopped with ``on_stop: hold`` that does not come back thus still gets its outputs
safe, ``comm_timeout`` s after its last write (``docs/restart.md``).

Durations: in real time the device's time is the wall clock, so a fault ends on the device's
schedule. In lockstep the plant only moves on a tick, and no tick arrives while the link is
broken, so the device's clock would never reach the fault's end: there a fault's ``duration``
counts in wall-clock seconds from the moment the server first sees it (a fault without a
duration lasts until a ``clear`` event, which in lockstep therefore never comes: give one).
"""

from __future__ import annotations

import asyncio
import functools
import logging
import math
import threading
import time
from collections.abc import Mapping
from typing import Any

from sim_plant.faults import InjectedFault

from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from drivers.lockstep import LOCKSTEP_ACK, LOCKSTEP_TICK, LockstepPlant, in_lockstep
from drivers.modbus import ModbusPointAddress, ModbusTcpDriver
from drivers.scaling import RegisterFormat

__all__ = ["SERVER_KEYS", "ModbusPlantServer", "comm_watchdog_errors", "parse_driver_config"]

SERVER_KEYS = ("comm_timeout", "comm_safe")
"""Keys of the SPEC's ``modbus`` section that are the simulated device's, not the driver's."""


def comm_watchdog_errors(section: Mapping[str, Any], actuators) -> list[tuple[tuple, str]]:
    """``(path within the section, message)`` for every bad ``comm_timeout`` / ``comm_safe``
    of a SPEC's ``modbus`` section (``actuators``: the names of the driver's outputs)."""
    errors = []
    t = section.get("comm_timeout")
    if t is not None and (isinstance(t, bool) or not isinstance(t, (int, float))
                          or not (t > 0 and math.isfinite(t))):
        errors.append((("comm_timeout",), f"must be a number of seconds > 0 (got {t!r})"))
    if section.get("lockstep") is not None and t is not None:
        errors.append((("comm_timeout",), "is for real time only (the plant of a lockstep run "
                                          "moves only when the runtime ticks)"))
    safe = section.get("comm_safe")
    if safe is not None:
        if not isinstance(safe, Mapping):
            errors.append((("comm_safe",), f"must map actuator names to raw values (got "
                                           f"{safe!r})"))
        else:
            if t is None:
                errors.append((("comm_safe",), "needs comm_timeout"))
            for name, v in safe.items():
                if name not in actuators:
                    errors.append((("comm_safe", name), f"{name!r} is not an output of the "
                                   f"driver (outputs: {', '.join(actuators)})"))
                elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    errors.append((("comm_safe", name), f"must be a finite number (got {v!r})"))
    return errors

log = logging.getLogger("sim_plant.modbus")
_U32 = RegisterFormat("uint32")


def parse_driver_config(config: Mapping[str, Any]) -> ModbusTcpDriver:
    """The runtime's Modbus driver built (not opened) from its config mapping: the register map
    both ends share (with ``lockstep``, the driver in lockstep: its ``ack_address`` and
    ``tick_address``). ``kind``, ``host`` and ``port`` are irrelevant to the map."""
    cfg = {k: v for k, v in config.items() if k not in ("kind", "host", "port", "lockstep")
           + SERVER_KEYS}
    if config.get("lockstep") is not None:
        return in_lockstep(ModbusTcpDriver, lockstep=config["lockstep"], host="127.0.0.1", port=502, **cfg)
    return ModbusTcpDriver(host="127.0.0.1", port=502, **cfg)


class ModbusPlantServer:
    """A device behind a Modbus TCP server laid out as ``driver_config`` describes.

    Args:
        device: the simulated device (``advance_to``, ``read``, ``write``; raw values).
        driver_config: the runtime's Modbus driver config (``inputs``, ``outputs``,
            ``device_id``, optional ``lockstep``).
        host, port: where to listen (``port=0``: an ephemeral port, see :attr:`port`).
        realtime_step: s, wall-clock period of the real-time task.
    """

    def __init__(self, device: Any, driver_config: Mapping[str, Any], *, host: str = "127.0.0.1",
                 port: int = 0, realtime_step: float = 0.01):
        if not (realtime_step > 0 and math.isfinite(realtime_step)):
            raise ValueError(f"realtime_step must be > 0 s, got {realtime_step!r}")
        drv = parse_driver_config(driver_config)
        problems = comm_watchdog_errors(driver_config, drv.output_addresses)
        if problems:
            raise ValueError("; ".join(f"{'.'.join(map(str, p))}: {m}" for p, m in problems))
        self.comm_timeout: float | None = driver_config.get("comm_timeout")
        self.comm_safe = {n: float((driver_config.get("comm_safe") or {}).get(n, 0.0))
                          for n in drv.output_addresses}
        self._last_write: dict[str, float] = {}  # actuator -> time.monotonic() of its last write
        self.comm_trips = 0
        self.device = device
        self.host, self.port = host, int(port)
        self.realtime_step = float(realtime_step)
        self.sensors: dict[str, ModbusPointAddress] = drv.input_addresses
        self.actuators: dict[str, ModbusPointAddress] = drv.output_addresses
        self.lockstep = getattr(drv, "lockstep", None)
        self.plant = (LockstepPlant(device, self.lockstep.period, self.sensors)
                      if self.lockstep is not None else None)
        self.ack: ModbusPointAddress | None = None
        self.tick: ModbusPointAddress | None = None
        every = {**self.sensors, **self.actuators}
        if self.lockstep is not None:
            self.ack, self.tick = drv.ack_address, drv.tick_address
            every.update({LOCKSTEP_ACK: self.ack, LOCKSTEP_TICK: self.tick})
        self._regs = _register_sets(every)
        self.server: ModbusTcpServer | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._internal = False  # our own async_setValues/getValues: not a client request
        self._written: set[str] = set()  # actuators a client has written at least once
        self._t0 = 0.0
        self._task: asyncio.Task | None = None
        self._thread: threading.Thread | None = None
        self.ready = threading.Event()
        self.requests_with_tick = 0
        self._faults = getattr(device, "transport_faults", None)
        # lockstep: wall clock a fault was first seen
        self._first_seen: dict[InjectedFault, float] = {}
        self._outage: asyncio.Task | None = None
        self.down = False  # the server is down (server_down fault)
        self.outages = 0
        self.delayed = 0
        self.malformed = 0

    # ---- lifecycle -----------------------------------------------------------------------
    def _new_server(self) -> ModbusTcpServer:
        devices = [SimDevice(id=dev, action=functools.partial(self._action, dev),
                             simdata=[SimData(a, count=n, values=0, datatype=DataType.REGISTERS)
                                      for a, n in _runs(sorted(regs))])
                   for dev, regs in sorted(self._regs.items())]
        return ModbusTcpServer(devices, address=(self.host, self.port),
                               trace_packet=self._trace_packet)

    async def start(self) -> None:
        """Bring the plant to its initial state, publish it, then listen (on the running loop)."""
        self.loop = asyncio.get_running_loop()
        self.server = self._new_server()
        if self.plant is not None:
            self.plant.start()
        else:
            self.device.advance_to(0.0)
        await self._publish()
        await self._publish_actuators()
        await self.server.serve_forever(background=True)
        self.port = self.server.transport.sockets[0].getsockname()[1]
        if self.plant is None:
            self._t0 = time.monotonic()
            self._task = asyncio.create_task(self._realtime())
        self.ready.set()
        log.info("modbus: serving on %s:%d (%s)", self.host, self.port,
                 "lockstep" if self.plant is not None else "real time")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            self._task = None
        if self._outage is not None:
            self._outage.cancel()
            self._outage = None
        if self.server is not None:
            await self.server.shutdown()
            self.server = None

    def start_in_thread(self, timeout: float = 10.0) -> ModbusPlantServer:
        """Run the server on an event loop of its own thread (in-process tests and benches)."""
        loop = asyncio.new_event_loop()

        def run() -> None:
            asyncio.set_event_loop(loop)
            loop.run_until_complete(self.start())
            loop.run_forever()
            loop.run_until_complete(self.stop())
            loop.close()

        self._thread = threading.Thread(target=run, name="modbus-plant", daemon=True)
        self._thread.start()
        if not self.ready.wait(timeout):
            raise RuntimeError("the Modbus plant server did not start")
        return self

    def stop_thread(self) -> None:
        if self._thread is not None and self.loop is not None:
            self.loop.call_soon_threadsafe(self.loop.stop)
            self._thread.join(5.0)
            self._thread = None

    # ---- register access -------------------------------------------------------------------
    async def _set(self, dev: int, address: int, values: list[int]) -> None:
        self._internal = True
        try:
            await self.server.async_setValues(dev, 16, address, values)  # type: ignore[union-attr]
        finally:
            self._internal = False

    async def _get(self, dev: int, address: int, count: int) -> list[int]:
        self._internal = True
        try:
            return list(await self.server.async_getValues(dev, 3, address, count))  # type: ignore[union-attr]
        finally:
            self._internal = False

    async def _actuator_values(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for name, a in self.actuators.items():
            if name in self._written:
                out[name] = a.fmt.decode(await self._get(a.device_id, a.address, a.fmt.registers))
        return out

    async def _publish_actuators(self) -> None:
        """The actuator registers at start: the device's commands (``device.actuator(name)``,
        raw), so a client reading its outputs back (a warm restart) finds what the device
        does, not zeros. A device without ``actuator``, or a register that is no actuator of
        the device (a fallback PLC's heartbeat input), is left at 0."""
        command = getattr(self.device, "actuator", None)
        if command is None:
            return
        for name, a in self.actuators.items():
            try:
                value = float(command(name))
            except KeyError:
                continue
            await self._set(a.device_id, a.address, _encode(a.fmt, value))

    async def _publish(self) -> None:
        """Sensors, then the ack (in the last request, merged with contiguous sensors)."""
        raw = (self.plant.sensors_now() if self.plant is not None
               else dict(self.device.read(list(self.sensors))))
        by_dev: dict[int, dict[int, int]] = {}
        for name, a in self.sensors.items():
            v = raw.get(name)
            if isinstance(v, tuple):
                v = v[0]
            if v is None:
                if a.fmt.encoding.startswith("float"):
                    v = math.nan
                else:
                    continue
            regs = _encode(a.fmt, float(v))
            by_dev.setdefault(a.device_id, {}).update(zip(range(a.address, a.end), regs))
        ack_run = None
        if self.ack is not None and self.plant is not None:
            a = self.ack
            by_dev.setdefault(a.device_id, {}).update(zip(range(a.address, a.end), _U32.encode(self.plant.state)[0]))
        writes: list[tuple[int, int, list[int]]] = []
        for dev, regs in by_dev.items():
            for start, n in _runs(sorted(regs)):
                run = (dev, start, [regs[r] for r in range(start, start + n)])
                if self.ack is not None and dev == self.ack.device_id and start <= self.ack.address < start + n:
                    ack_run = run
                else:
                    writes.append(run)
        if ack_run is not None:
            writes.append(ack_run)
        for dev, start, values in writes:
            await self._set(dev, start, values)

    async def _action(self, dev: int, fc: int, start_address: int, address: int, count: int,
                      registers: list[int], set_values: Any) -> None:
        """pymodbus device action: runs before every request is applied."""
        if self._internal:
            return None
        if self._faults is not None:
            await self._hold_response()
        if set_values is None:
            return None
        end = address + count
        now = time.monotonic()
        for name, a in self.actuators.items():
            if a.device_id == dev and address <= a.address and a.end <= end:
                self._written.add(name)
                self._last_write[name] = now
        tick = self.tick
        if tick is None or tick.device_id != dev or not (address <= tick.address and tick.end <= end):
            return None
        off = address - start_address
        registers[off : off + count] = list(set_values)  # apply now; pymodbus rewrites the same
        m = int(_U32.decode(registers[tick.address - start_address : tick.end - start_address]))
        self.requests_with_tick += 1
        assert self.plant is not None
        if self.plant.tick(m, await self._actuator_values()):
            await self._publish()
            self._check_outage()
        return None

    # ---- transport faults --------------------------------------------------------------------
    def _active(self) -> list[InjectedFault]:
        """The device's active Modbus transport faults; in lockstep a fault's duration counts
        on the wall clock from when it was first seen (see the module docstring)."""
        if self._faults is None:
            return []
        faults = self._faults("modbus")
        if self.plant is None or not faults:
            return faults
        now = time.monotonic()
        out = []
        for f in faults:
            seen = self._first_seen.setdefault(f, now)
            if f.duration is None or now < seen + f.duration:
                out.append(f)
        return out

    def _trace_packet(self, sending: bool, data: bytes) -> bytes:
        """pymodbus's hook on every packet received or sent: a ``malformed`` fault cuts the
        last register off each read reply (:func:`_one_register_short`)."""
        if not sending or self._faults is None:
            return data
        if any(f.kind == "malformed" for f in self._active()):
            short = _one_register_short(data)
            if short is not data:
                self.malformed += 1
                return short
        return data

    async def _hold_response(self) -> None:
        """frames_stop: hold the request while the fault lasts; frames_delay: ``delay`` s."""
        faults = self._active()
        while any(f.kind == "frames_stop" for f in faults):
            await asyncio.sleep(min(self.realtime_step, 0.01))
            faults = self._active()
        delay = max((float(f.params["delay"]) for f in faults if f.kind == "frames_delay"), default=0.0)
        if delay > 0.0:
            self.delayed += 1
            await asyncio.sleep(delay)

    def _check_outage(self) -> None:
        """Start an outage when a server_down fault is active and the server is up."""
        if self._faults is None or self.down:
            return
        if any(f.kind == "server_down" for f in self._active()):
            self.down = True
            self._outage = asyncio.get_running_loop().create_task(self._serve_outage())

    async def _serve_outage(self) -> None:
        """Down (socket closed, connections dropped) while server_down lasts, then back on the
        same port with the same registers."""
        assert self.server is not None
        saved = []
        for dev, regs in sorted(self._regs.items()):
            for start, n in _runs(sorted(regs)):
                saved.append((dev, start, await self._get(dev, start, n)))
        await self.server.shutdown()
        self.server = None
        self.outages += 1
        log.info("modbus: server down (fault)")
        try:
            while any(f.kind == "server_down" for f in self._active()):
                await asyncio.sleep(min(self.realtime_step, 0.01))
            self.server = self._new_server()
            for dev, start, values in saved:
                await self._set(dev, start, values)
            self._written.clear()  # actuators: the device keeps its values until written again
            await self._publish()
            await self.server.serve_forever(background=True)
            log.info("modbus: server back on %s:%d", self.host, self.port)
        finally:
            self.down = False
            self._outage = None

    async def _realtime(self) -> None:
        step, t0 = self.realtime_step, self._t0
        k = 0
        while True:
            k += 1
            await asyncio.sleep(max(0.0, t0 + k * step - time.monotonic()))
            up = self.server is not None and not self.down
            if up and self.comm_timeout is not None:
                await self._comm_watchdog()
            if up:
                acts = await self._actuator_values()
                if acts:
                    self.device.write(acts)
            self.device.advance_to(time.monotonic() - t0)
            if up:
                await self._publish()
                self._check_outage()


    async def _comm_watchdog(self) -> None:
        """Actuators not written for ``comm_timeout`` s to their ``comm_safe`` raw value."""
        now = time.monotonic()
        for name, t in list(self._last_write.items()):
            if now - t >= self.comm_timeout:
                del self._last_write[name]      # tripped: re-armed by the next write
                a = self.actuators[name]
                await self._set(a.device_id, a.address, _encode(a.fmt, self.comm_safe[name]))
                self.comm_trips += 1
                log.info("modbus: comm watchdog: no write to %s for %.3f s (comm_timeout %g s): "
                         "%s to its safe value %g", name, now - t, self.comm_timeout, name,
                         self.comm_safe[name])


def _one_register_short(adu: bytes) -> bytes:
    """A Modbus TCP read reply (function 3/4: MBAP, function, byte count, registers) with its
    last register removed and byte count and MBAP length lowered to match; any other frame
    (a write reply, an exception, a reply of one register) as it is."""
    if len(adu) < 13 or adu[7] not in (3, 4) or adu[8] != len(adu) - 9 or adu[8] < 4:
        return adu
    n = adu[8] - 2
    return adu[:4] + (n + 3).to_bytes(2, "big") + adu[6:8] + bytes([n]) + adu[9:9 + n]


def _encode(fmt: RegisterFormat, raw: float) -> list[int]:
    """Registers of a raw value (NaN passes through float encodings unchanged)."""
    return fmt.encode(raw)[0]


def _register_sets(points: Mapping[str, ModbusPointAddress]) -> dict[int, set[int]]:
    """Registers used per device id; two points sharing a register (any table) is an error."""
    owner: dict[tuple[int, int], str] = {}
    for name, a in points.items():
        for r in range(a.address, a.end):
            other = owner.get((a.device_id, r))
            if other is not None:
                raise ValueError(f"register {r} of device {a.device_id} is used by {other!r} and "
                                 f"{name!r}; the simulator serves one address space per device")
            owner[(a.device_id, r)] = name
    out: dict[int, set[int]] = {}
    for dev, r in owner:
        out.setdefault(dev, set()).add(r)
    return out


def _runs(sorted_regs: list[int]) -> list[tuple[int, int]]:
    """Contiguous runs ``(start, count)`` of a sorted register list."""
    runs: list[tuple[int, int]] = []
    for r in sorted_regs:
        if runs and runs[-1][0] + runs[-1][1] == r:
            runs[-1] = (runs[-1][0], runs[-1][1] + 1)
        else:
            runs.append((r, 1))
    return runs
