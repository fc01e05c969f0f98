"""A null-modem cable in software (two pseudo-terminals joined by a relay thread) and a pymodbus
RTU serial server on its far end.

Pure Python (``os.openpty`` + one relay thread), no system dependency: the equivalent of
``socat -d -d pty,raw,echo=0,link=A pty,raw,echo=0,link=B``. Each end is reached through a
stable symlink (``link``), as socat's ``link=`` does, so an end can be *unplugged* (its pty closed
and the symlink removed: the program holding it sees ``EIO``, as when a USB serial adapter is
pulled, and cannot reopen the path) and *plugged* back (a new pty behind the same path).

A pty has no baud rate: bytes pass as fast as the relay copies them. ``gap`` (in the far-end ->
near-end direction) emulates timing instead: every chunk the device writes is forwarded in
pieces of ``gap_every`` bytes with ``gap`` seconds of silence between them, which is how the
tests put an inter-character gap (longer than 1.5 or 3.5 character times) inside a reply.

Both ends are put in raw mode (no echo, no line discipline) when created, like socat's
``raw,echo=0``; pyserial sets raw mode again when it opens an end. The relay keeps each end's
slave side open itself, so the master never reads a hang-up while nobody has the port open.
"""

from __future__ import annotations

import asyncio
import os
import select
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path

from pymodbus.framer import FramerType
from pymodbus.server import ModbusSerialServer
from pymodbus.simulator import DataType, SimData, SimDevice

from tests.drivers.modbus_server import N_REGISTERS, ServerThread

__all__ = ["PtyPair", "RtuLine"]


class _End:
    """One pseudo-terminal: ``master`` (relay side), ``slave`` (held open), ``link`` path."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.master = self.slave = -1

    @property
    def plugged(self) -> bool:
        return self.master >= 0

    def plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        tmp = self.link.with_name(self.link.name + ".new")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.link)  # atomic: the path never points at a missing pty
        self.master, self.slave = master, slave

    def unplug(self) -> None:
        self.link.unlink(missing_ok=True)
        for fd in (self.master, self.slave):
            if fd >= 0:
                os.close(fd)
        self.master = self.slave = -1


class PtyPair:
    """Two pty ends, ``near`` and ``far``, joined by a relay thread.

    ``PtyPair(directory)`` creates ``directory/near`` and ``directory/far``; ``open()`` starts the
    relay; ``unplug(end)`` / ``plug(end)`` remove and restore an end (``"near"``/``"far"``);
    ``close()`` stops the relay and removes both. ``bytes_to_far`` / ``bytes_to_near`` count the
    bytes put on the wire in each direction (counted once delivered, or lost to an unplugged end).
    """

    def __init__(self, directory: str | os.PathLike[str], gap: float = 0.0, gap_every: int = 1) -> None:
        d = Path(directory)
        self.ends = {"near": _End(d / "near"), "far": _End(d / "far")}
        self.gap, self.gap_every = gap, max(1, gap_every)
        self.bytes_to_far = self.bytes_to_near = 0
        #: called on the relay thread for each chunk read, before it is delivered (so a time
        #: taken there is never later than the receiver's): (``"to_far"``/``"to_near"``, bytes)
        self.on_bytes: Callable[[str, bytes], None] | None = None
        self._lock = threading.Lock()
        self._wake_r, self._wake_w = os.pipe()
        self._stop = False
        self._thread: threading.Thread | None = None

    @property
    def near(self) -> str:
        """Path of the near end (the driver's ``port``)."""
        return str(self.ends["near"].link)

    @property
    def far(self) -> str:
        """Path of the far end (the simulated device's port)."""
        return str(self.ends["far"].link)

    def open(self) -> PtyPair:
        with self._lock:
            for end in self.ends.values():
                end.plug()
        self._thread = threading.Thread(target=self._relay, name="pty-relay", daemon=True)
        self._thread.start()
        return self

    def unplug(self, end: str = "near") -> None:
        with self._lock:
            self.ends[end].unplug()
        os.write(self._wake_w, b"x")

    def plug(self, end: str = "near") -> None:
        with self._lock:
            self.ends[end].plug()
        os.write(self._wake_w, b"x")

    def close(self) -> None:
        self._stop = True
        os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(2.0)
        with self._lock:
            for end in self.ends.values():
                end.unplug()
        os.close(self._wake_r)
        os.close(self._wake_w)

    def __enter__(self) -> PtyPair:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- relay -------------------------------------------------------------------------------
    def _relay(self) -> None:
        while not self._stop:
            with self._lock:
                fds = [e.master for e in self.ends.values() if e.plugged]
            readable, _, _ = select.select([self._wake_r, *fds], [], [], 0.5)
            if self._wake_r in readable:
                os.read(self._wake_r, 64)
            with self._lock:
                near, far = self.ends["near"], self.ends["far"]
                for src, dst in ((near, far), (far, near)):
                    if not src.plugged or src.master not in readable:
                        continue
                    try:
                        data = os.read(src.master, 4096)
                    except (BlockingIOError, OSError):
                        continue
                    # before delivery: a time taken there is never later than the receiver's
                    if self.on_bytes is not None:
                        self.on_bytes("to_far" if src is near else "to_near", data)
                    if dst.plugged:
                        self._forward(dst.master, data, gapped=src is far)
                    if src is near:
                        self.bytes_to_far += len(data)
                    else:
                        self.bytes_to_near += len(data)
            # bytes for an unplugged end are lost, as on a cable with nothing at its end

    def _forward(self, fd: int, data: bytes, gapped: bool) -> None:
        if not (gapped and self.gap > 0.0):
            self._write(fd, data)
            return
        for i in range(0, len(data), self.gap_every):
            if i:
                time.sleep(self.gap)  # the relay is the line: nothing else moves meanwhile
            self._write(fd, data[i : i + self.gap_every])

    @staticmethod
    def _write(fd: int, data: bytes) -> None:
        while data:
            try:
                n = os.write(fd, data)
            except BlockingIOError:
                select.select([], [fd], [], 0.1)
                continue
            except OSError:
                return
            data = data[n:]


class RtuLine(ServerThread):
    """A pymodbus 3.16 ``ModbusSerialServer`` (RTU framing, ``SimDevice`` per id) on the far end
    of a :class:`PtyPair`: the slaves of one RS-485 line.

    A real line is silent for an address nobody has: pymodbus's simulator instead answers
    unknown ids with exception 4 (its ``SimCore`` raises ``KeyError``, not the
    ``NoSuchIdException`` that ``ignore_missing_devices`` handles), so replies to any id not in
    ``answering`` are dropped on their way out (``trace_packet``). ``answering`` starts as
    ``device_ids``; remove an id to make that device go dead. ``set``/``get``/``stop`` as
    :class:`ServerThread`.
    """

    def __init__(self, port: str, device_ids=(1,), **serial: object) -> None:
        super().__init__(FramerType.RTU, device_ids)
        self.serial_port, self.serial = port, serial
        self.answering = set(device_ids)
        self.replies = 0

    def _trace(self, sending: bool, packet: bytes) -> bytes:
        if sending and packet:
            if packet[0] not in self.answering:
                return b""
            self.replies += 1
        return packet

    def start(self, port: int = 0) -> RtuLine:
        """Open the far end and serve (``port`` is unused: the serial port is ``serial_port``)."""
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, name="rtu-line", daemon=True)
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self._serve(), self.loop).result(10)
        return self

    async def _serve(self) -> None:
        devices = [
            SimDevice(id=i, simdata=[SimData(0, count=N_REGISTERS, values=0, datatype=DataType.REGISTERS)])
            for i in self.device_ids
        ]
        self.server = ModbusSerialServer(
            devices, framer=FramerType.RTU, port=self.serial_port, trace_packet=self._trace, **self.serial
        )
        await self.server.serve_forever(background=True)

    def stop(self) -> None:
        loop = self.loop
        super().stop()
        if loop is not None:
            loop.close()
