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
import gc
import logging
import os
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

    #: wall time (ns) for measuring execution, the real one even under a virtual clock
    #: (``time.perf_counter_ns`` itself: no Python frame per call)
    wall_ns = staticmethod(time.perf_counter_ns)


class RealTimeClock(Clock):
    def __init__(self, spin_ns: int = 100_000):
        self.spin_ns = int(spin_ns)

    def now_ns(self) -> int:
        return time.monotonic_ns()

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
        self._now = int(start_ns)

    def now_ns(self) -> int:
        return self._now

    def sleep_until(self, deadline_ns: int) -> None:
        if deadline_ns > self._now:
            self._now = int(deadline_ns)

    def advance(self, ns: int) -> None:
        """Let virtual time pass inside a scan (tests: a block that 'takes' time)."""
        self._now += int(ns)


@dataclass(frozen=True)
class RealtimeOptions:
    """Process-level real-time settings (all off by default).

    Attributes:
        priority: SCHED_FIFO priority 1-99 (``None``: leave the scheduler alone).
        cpus: CPU numbers to pin the process to (``None``: all).
        lock_memory: ``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page faults in the scan.
        freeze_gc: ``gc.freeze()`` after start-up, so start-up objects are never scanned again.
        required: raise :class:`RealtimeError` when the OS refuses any requested option.
    """

    priority: int | None = None
    cpus: tuple[int, ...] | None = None
    lock_memory: bool = False
    freeze_gc: bool = False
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
