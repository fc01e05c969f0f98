"""The scan's two clocks behind one interface, and the real-time process options.

* :class:`RealTimeClock`: ``time.monotonic_ns``; ``sleep_until`` sleeps to shortly before the
  absolute deadline, then spins the last ``spin_ns`` (``time.sleep`` alone overshoots by the
  timer slack, typically 50-100 us on Linux).
* :class:`VirtualClock`: lockstep time. ``now_ns`` is exactly the last deadline slept to, so a
  run advances exactly one period per scan, as fast as the machine allows, and is reproducible
  bit for bit.

Both count integer nanoseconds: period ``k`` starts at ``t0 + k*T`` exactly, with no drift and
no floating-point accumulation.

:func:`apply_realtime_options` applies SCHED_FIFO priority, CPU affinity, ``mlockall`` and
``gc.freeze`` as configured and reports each one's outcome; a refusal by the OS is reported
(and logged as a warning), never silently ignored, and raises when the option is ``required``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import gc
import logging
import os
import struct
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

log = logging.getLogger("runtime.clock")


class Clock(ABC):
    """Monotonic time in integer nanoseconds, and sleeping to an absolute deadline."""

    virtual: bool = False

    @abstractmethod
    def now_ns(self) -> int: ...

    @abstractmethod
    def sleep_until(self, deadline_ns: int) -> None: ...

    def now_s(self) -> float:
        """:meth:`now_ns` in seconds (``now_ns() / 1e9``, the same float): the drivers' clock,
        one call per read or write."""
        return self.now_ns() / 1e9

    #: wall time (ns) for measuring execution, the real one even under a virtual clock
    #: (``time.perf_counter_ns`` itself: no Python frame per call)
    wall_ns = staticmethod(time.perf_counter_ns)


class RealTimeClock(Clock):
    def __init__(self, spin_ns: int = 100_000):
        self.spin_ns = int(spin_ns)

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def now_s(self) -> float:
        return time.monotonic_ns() / 1e9

    def sleep_until(self, deadline_ns: int) -> None:
        remaining = deadline_ns - time.monotonic_ns()
        if remaining > self.spin_ns:
            time.sleep((remaining - self.spin_ns) / 1e9)
        while time.monotonic_ns() < deadline_ns:
            pass


class VirtualClock(Clock):
    """Lockstep time: starts at ``start_ns`` and jumps to each deadline slept to."""

    virtual = True

    def __init__(self, start_ns: int = 0):
        self._set(int(start_ns))

    def _set(self, now_ns: int) -> None:
        self._now = now_ns
        self._now_s = now_ns / 1e9      # computed once per change, read by every driver call

    def now_ns(self) -> int:
        return self._now

    def now_s(self) -> float:
        return self._now_s

    def sleep_until(self, deadline_ns: int) -> None:
        if deadline_ns > self._now:
            self._set(int(deadline_ns))

    def advance(self, ns: int) -> None:
        """Let virtual time pass inside a scan (tests: a block that 'takes' time)."""
        self._set(self._now + int(ns))


@dataclass(frozen=True)
class RealtimeOptions:
    """Process-level real-time settings (all off by default).

    Attributes:
        priority: SCHED_FIFO priority 1-99 (``None``: leave the scheduler alone).
        cpus: CPU numbers to pin the process to (``None``: all).
        lock_memory: ``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page faults in the scan.
        freeze_gc: ``gc.freeze()`` after start-up, so start-up objects are never scanned again.
        cpu_dma_latency: us; hold ``/dev/cpu_dma_latency`` at this value while the process
            lives (the kernel's PM QoS request: 0 keeps idle CPUs out of the idle states that
            take longer than that to leave, so a scan does not start on a CPU waking from
            sleep with cold caches); ``None``: leave it. Needs root (the device is 0600).
        required: raise :class:`RealtimeError` when the OS refuses any requested option.
    """

    priority: int | None = None
    cpus: tuple[int, ...] | None = None
    lock_memory: bool = False
    freeze_gc: bool = False
    cpu_dma_latency: int | None = None
    required: bool = False


class RealtimeError(RuntimeError):
    """A required real-time option was refused by the operating system."""


@dataclass(frozen=True)
class OptionResult:
    option: str
    ok: bool
    message: str

    def to_dict(self) -> dict:
        return {"option": self.option, "ok": self.ok, "message": self.message}


def _mlockall() -> tuple[bool, str]:
    name = ctypes.util.find_library("c")
    if not name:
        return False, "libc not found"
    libc = ctypes.CDLL(name, use_errno=True)
    mcl_current, mcl_future = 1, 2
    if libc.mlockall(mcl_current | mcl_future) != 0:
        err = ctypes.get_errno()
        return False, (f"mlockall refused: {os.strerror(err)} (errno {err}); "
                       "raise LimitMEMLOCK / ulimit -l")
    return True, "memory locked (MCL_CURRENT|MCL_FUTURE)"


CPU_DMA_LATENCY = "/dev/cpu_dma_latency"
_dma_hold: list[int] = []
"""The open request on :data:`CPU_DMA_LATENCY` (the kernel drops it when the fd closes): one
per process, held until :func:`release_cpu_dma_latency` or exit."""


def _hold_cpu_dma_latency(us: int) -> tuple[bool, str]:
    release_cpu_dma_latency()
    path = CPU_DMA_LATENCY
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)
    except OSError as exc:
        hint = "; needs root" if exc.errno in (errno.EACCES, errno.EPERM) else ""
        return False, (f"cpu_dma_latency {us} us refused: {path}: {exc.strerror} (errno "
                       f"{exc.errno}){hint}")
    try:
        os.write(fd, struct.pack("i", int(us)))
    except OSError as exc:
        os.close(fd)
        return False, f"cpu_dma_latency {us} us refused: write to {path}: {exc.strerror}"
    _dma_hold.append(fd)
    return True, f"{path} held at {us} us while the process runs"


def release_cpu_dma_latency() -> None:
    """Withdraw this process's :data:`CPU_DMA_LATENCY` request (none held: nothing)."""
    while _dma_hold:
        os.close(_dma_hold.pop())


def apply_realtime_options(opts: RealtimeOptions) -> list[OptionResult]:
    """Apply ``opts`` to this process; returns one result per requested option."""
    results: list[OptionResult] = []
    if opts.cpus is not None:
        try:
            os.sched_setaffinity(0, set(opts.cpus))
            results.append(OptionResult("cpus", True, f"pinned to CPUs {sorted(opts.cpus)}"))
        except (OSError, ValueError) as exc:
            results.append(OptionResult("cpus", False, f"CPU affinity refused: {exc}"))
    if opts.priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(opts.priority)))
            results.append(OptionResult("priority", True, f"SCHED_FIFO priority {opts.priority}"))
        except (OSError, ValueError) as exc:
            results.append(OptionResult(
                "priority", False,
                f"SCHED_FIFO priority {opts.priority} refused: {exc}; needs CAP_SYS_NICE or "
                "LimitRTPRIO"))
    if opts.lock_memory:
        ok, msg = _mlockall()
        results.append(OptionResult("lock_memory", ok, msg))
    if opts.cpu_dma_latency is not None:
        ok, msg = _hold_cpu_dma_latency(opts.cpu_dma_latency)
        results.append(OptionResult("cpu_dma_latency", ok, msg))
    if opts.freeze_gc:
        gc.collect()
        gc.freeze()
        results.append(OptionResult("freeze_gc", True,
                                    f"gc frozen ({gc.get_freeze_count()} objects)"))
    for r in results:
        (log.info if r.ok else log.warning)("real-time option %s: %s", r.option, r.message)
    refused = [r for r in results if not r.ok]
    if refused and opts.required:
        raise RealtimeError("; ".join(r.message for r in refused))
    return results
