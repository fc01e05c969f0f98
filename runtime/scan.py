"""The scan executive: a PLC-style cyclic task running the loop blocks.

One scan, every base period ``T``, at absolute deadlines ``t0 + k*T``::

    1. commands   operator / CLI / OPC UA changes queued since the last scan are applied
    2. read       every driver's inputs, once, into the process image
    3. execute    every loop block due in this scan, in configured order
    4. write      the output image, one call per driver
    5. housekeep  trend, retained state, statistics hooks

Blocks never touch drivers; they see signals in the image (LinuxCNC HAL style: named signals,
one writer per output signal, an explicit order of functions per thread).

Tasks (multi-rate): a loop belongs to a task that runs every ``divisor`` base periods at phase
``phase`` (``k % divisor == phase``), counted on the absolute period index so a task stays
phase-locked even when periods are skipped.

Overruns: a scan that ends after the next deadline is an overrun; the periods it overlapped
are skipped (never caught up in a burst), and both are counted. A watchdog thread trips when a
scan has been running for more than ``watchdog_factor * T`` (a slow block or a hung driver
call): it writes every driver's safe state from its own thread, and the scan thread, when it
resumes, puts every loop in MANUAL at its safe output and raises the ``watchdog`` alarm
(latched until acknowledged). In lockstep (virtual clock) mode the watchdog is off unless
configured, because wall-clock execution time would make a deterministic run depend on the
machine's load.

Statistics per task: start latency (lateness of the scan start against its deadline) and
execution time, p50/p99/p99.9/max over a bounded ring, executions, overruns, skipped periods.
Reading them is cheap for the scan: :meth:`Executive.status_capture` copies the rings (one
memcpy each) and :func:`summarize_status` computes the percentiles afterwards, in the
reader's thread, with numpy (whose sort and partition of int64 release the GIL, so they do
not hold the scan either; Python's ``sorted`` holds it for the whole sort).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from array import array
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from drivers.base import Driver, Sample
from drivers.quality import Quality, Reason
from runtime.alarms import AlarmSet
from runtime.block import LoopBlock, Mode
from runtime.clock import Clock, RealTimeClock, VirtualClock
from runtime.gain_schedule import BLOCK_VARIABLES
from runtime.link_state import LinkMonitor
from runtime.selector import Selector
from runtime.split_range import SplitWriter
from runtime.track import TrackInput

log = logging.getLogger("runtime.scan")

_MISSING = Sample(math.nan, Quality.BAD, Reason.NO_DATA, 0.0)


@dataclass(frozen=True)
class Task:
    """A periodic task: runs every ``divisor`` base periods, at ``phase`` (0 <= phase < divisor)."""

    name: str = "main"
    divisor: int = 1
    phase: int = 0

    def __post_init__(self) -> None:
        if self.divisor < 1:
            raise ValueError(f"task {self.name}: divisor must be >= 1, got {self.divisor}")
        if not 0 <= self.phase < self.divisor:
            raise ValueError(f"task {self.name}: phase must be in [0, {self.divisor}), "
                             f"got {self.phase}")


@dataclass
class LoopBinding:
    """Wiring of one loop block into the process image.

    Attributes:
        block: the loop block; its ``period`` must equal the task's period.
        pv: name of the input signal used as PV.
        op: name of the output signal the block writes (exactly one writer per signal);
            ``None`` for a split-range loop (``block.config.split``: the points it writes,
            :mod:`runtime.split_range`).
        sp_source: for CASCADE, the set-point signal: an input name, or ``loop:NAME`` for
            another loop's output.
        task: name of the task the loop runs in.
        track: input signal carrying the final element's actual output (OP units), and
        track_active: input signal, non-zero while another controller drives the element
            (:mod:`runtime.track`); ``None``: none.
    """

    block: LoopBlock
    pv: str
    op: str | None
    sp_source: str | None = None
    task: str = "main"
    track: str | None = None
    track_active: str | None = None

    @property
    def outputs(self) -> list[str]:
        """The output signals the loop writes: ``op``, or its split-range outputs."""
        return [self.op] if self.op is not None else [s.output for s in self.block.config.split]


_SIDE_WHAT = {"ff_sample": "feedforward input", "ratio_sample": "ratio input",
              "schedule_sample": "schedule variable"}


def _side_signals(c) -> list[tuple[str, str]]:
    """The extra input signals of a loop config ``c`` and the block attributes that receive
    their samples: (attribute, signal)."""
    sig = []
    if c.ff is not None:
        sig.append(("ff_sample", c.ff.input))
    if c.ratio is not None:
        sig.append(("ratio_sample", c.ratio.input))
    if c.schedule is not None and c.schedule.variable not in BLOCK_VARIABLES:
        sig.append(("schedule_sample", c.schedule.variable))
    return sig


class Ring:
    """Bounded ring of int64 samples (no allocation per push); percentiles from a
    :meth:`snapshot`. The write position and the fill follow from :attr:`pushed` (counted
    since :meth:`clear`), so a push is one store and two counters."""

    __slots__ = ("_a", "_size", "_base", "max", "pushed")

    def __init__(self, size: int = 65536):
        self._a = array("q", bytes(8 * size))
        self._size = size
        self._base = 0          # ``pushed`` at the last clear
        self.max = 0
        self.pushed = 0

    def push(self, v: int) -> None:
        p = self.pushed
        self._a[(p - self._base) % self._size] = v
        self.pushed = p + 1
        if v > self.max:
            self.max = v

    @property
    def _n(self) -> int:
        """Samples held."""
        return min(self.pushed - self._base, self._size)

    def since(self, pushed: int, limit: int = 4096) -> tuple[bytes, int]:
        """The samples pushed after the count ``pushed`` that the ring still holds (the
        newest ``limit`` of them at most), as native int64 bytes, and the count now: the
        increments a publisher sends (one copy of at most ``limit`` samples, no sort)."""
        now = self.pushed                   # read once: the count, fill and position agree
        filled = now - self._base
        new = min(now - pushed, filled, self._size, limit)
        if new <= 0:
            return b"", now
        a, i = self._a, filled % self._size
        start = (i - new) % len(a)
        chunk = a[start:i] if start < i else a[start:] + a[:i]
        return chunk.tobytes(), now

    def snapshot(self) -> RingSnapshot:
        """The samples held now (a copy: one memcpy, about 30 us for 65536 samples) and the
        maximum ever pushed."""
        a, n = self._a, self._n
        return RingSnapshot(a[:n] if n < len(a) else a[:], self.max)

    def percentiles(self, qs: Iterable[float]) -> list[float]:
        return self.snapshot().percentiles(qs)

    def clear(self) -> None:
        """Forget every sample and the maximum (O(1)); :attr:`pushed` counts on."""
        self._base = self.pushed
        self.max = 0

    def __len__(self) -> int:
        return self._n


@dataclass(frozen=True)
class RingSnapshot:
    """A copy of a :class:`Ring`'s samples (``array('q')``, in no particular order) and its
    maximum (of every sample pushed, not only those held)."""

    samples: array
    max: int

    def percentiles(self, qs: Iterable[float]) -> list[float]:
        """Nearest-rank percentiles ``qs`` (0-100: rank ``ceil(q/100 n)``) of the samples, NaN
        when there are none. ``np.partition`` on int64 releases the GIL while it works."""
        qs = list(qs)
        n = len(self.samples)
        if n == 0:
            return [math.nan for _ in qs]
        ranks = [min(n - 1, max(0, math.ceil(q / 100.0 * n) - 1)) for q in qs]
        data = np.partition(np.frombuffer(self.samples, dtype=np.int64), sorted(set(ranks)))
        return [float(data[r]) for r in ranks]


@dataclass
class TaskStats:
    latency_ns: Ring = field(default_factory=Ring)
    exec_ns: Ring = field(default_factory=Ring)
    executions: int = 0
    overruns: int = 0
    skipped: int = 0

    def snapshot(self) -> TaskStatsSnapshot:
        """The counters and copies of the rings, cheap enough for the scan thread."""
        return TaskStatsSnapshot(self.latency_ns.snapshot(), self.exec_ns.snapshot(),
                                 self.executions, self.overruns, self.skipped)

    def summary(self) -> dict:
        return self.snapshot().summary()

    def reset(self) -> None:
        """Empty the rings (maxima too) and zero the counters (scan thread only)."""
        for r in (self.latency_ns, self.exec_ns):
            r.clear()
        self.executions = self.overruns = self.skipped = 0


@dataclass(frozen=True)
class TaskStatsSnapshot:
    """:class:`TaskStats` at one instant; :meth:`summary` computes its percentiles (in the
    caller's thread)."""

    latency: RingSnapshot
    execution: RingSnapshot
    executions: int
    overruns: int
    skipped: int

    def summary(self) -> dict:
        """Counters, and start latency and execution time p50/p99/p99.9/max in us."""
        def pct(r: RingSnapshot) -> dict:
            p50, p99, p999 = r.percentiles((50, 99, 99.9))
            return {"p50_us": p50 / 1e3, "p99_us": p99 / 1e3, "p99_9_us": p999 / 1e3,
                    "max_us": r.max / 1e3}
        return {"executions": self.executions, "overruns": self.overruns,
                "skipped_periods": self.skipped, "start_latency": pct(self.latency),
                "execution_time": pct(self.execution)}


def _short(value, limit: int = 80) -> str:
    """``repr(value)``, cut to ``limit`` characters (a 400-digit number in a log line)."""
    r = repr(value)
    return r if len(r) <= limit else r[:limit - 3] + "..."


@dataclass
class Command:
    """A change requested by an interface; applied at the start of the next scan.

    ``action``: ``mode`` (value: manual/auto/cascade), ``sp``, ``output``, ``ratio`` (a
    ratio station's ratio, :mod:`runtime.ratio`), ``tuning``
    (value: dict), ``model`` (value: ``{"model": {kind, gain, tau, dead_time}, "tuning":
    {...}}``, both replaced together), ``ack`` (value: alarm name or None); with ``loop``
    None, ``reload`` (value: a :class:`runtime.online_change.Plan`, applied whole).

    A requester that stops waiting withdraws the command with :meth:`cancel`, so that what it
    tells its user is true: either the command is withdrawn and will never be applied, or a
    scan has already taken it and ``done`` is (or is about to be) set with the outcome. A
    command is never applied after its requester was told it was not. A requester in another
    process, which cannot call :meth:`cancel` in time, gives a ``deadline`` instead
    (``time.monotonic()`` seconds, a system-wide clock): a scan that would take the command
    after it withdraws it.
    """

    loop: str | None
    action: str
    value: object = None
    source: str = "api"
    deadline: float | None = None
    done: threading.Event = field(default_factory=threading.Event, repr=False)
    ok: bool | None = None
    message: str = ""
    #: queued -> taken (a scan is applying it) -> done; or queued -> cancelled
    state: str = field(default="queued", repr=False, compare=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until applied; True if it was applied successfully."""
        self.done.wait(timeout)
        return bool(self.ok)

    def cancel(self, reason: str = "withdrawn by its requester") -> bool:
        """Withdraw the command if no scan has taken it yet (thread-safe). True: it will never
        be applied (``ok`` False, ``message`` says why, ``done`` set); False: a scan took it
        first, the outcome follows on ``done`` (within the scan that is applying it)."""
        with self._lock:
            if self.state == "queued":
                self.state = "cancelled"
                self.ok, self.message = False, f"not applied: {reason}"
                self.done.set()
                return True
            return self.state == "cancelled"

    def take(self) -> bool:
        """The scan's claim before applying (scan thread): False if it was cancelled (or its
        ``deadline`` has passed: it is withdrawn now)."""
        with self._lock:
            if self.state == "queued" and self.deadline is not None \
                    and time.monotonic() > self.deadline:
                self.state = "cancelled"
                self.ok = False
                self.message = "not applied: its deadline passed before a scan took it"
                self.done.set()
            if self.state != "queued":
                return False
            self.state = "taken"
            return True


class Watchdog:
    """Trips when a scan runs longer than ``limit_s`` (wall time), from its own thread."""

    def __init__(self, limit_s: float, on_trip: Callable[[float], None]):
        self.limit_ns = int(limit_s * 1e9)
        self._on_trip = on_trip
        self._start_ns = 0          # 0: not in a scan
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.trips = 0
        self._tripped_scan = -1
        self._scan = 0

    def start(self) -> None:
        """Start the monitor thread (idempotent: one thread while the executive runs)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="scan-watchdog", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        self._start_ns = 0

    def scan_started(self, wall_ns: int, scan: int) -> None:
        self._scan = scan
        self._start_ns = wall_ns

    def scan_ended(self) -> None:
        self._start_ns = 0

    def _run(self) -> None:
        import time
        poll = max(self.limit_ns / 4e9, 0.0005)
        while not self._stop.wait(poll):
            start = self._start_ns
            if start and self._tripped_scan != self._scan:
                elapsed = time.perf_counter_ns() - start
                if elapsed > self.limit_ns:
                    self._tripped_scan = self._scan
                    self.trips += 1
                    try:
                        self._on_trip(elapsed / 1e9)
                    except Exception:     # the watchdog must survive anything
                        log.exception("watchdog trip handler failed")


class Executive:
    """Runs loop blocks on a fixed period with absolute deadlines.

    Args:
        period: base period ``T`` in seconds.
        drivers: ``{name: Driver}``, opened by the caller (or by :meth:`run`).
        loops: loop bindings, executed in this order within a scan.
        tasks: the tasks (default: one task ``main`` at divisor 1).
        clock: :class:`RealTimeClock` (default) or :class:`VirtualClock` (lockstep).
        watchdog_factor: trip when a scan exceeds ``factor * T`` (``None``: real time 10,
            lockstep off).
        io_budget: fraction of ``T`` granted to each driver call (bounds timeouts).
        housekeeping: callables ``f(executive, t_s)`` run at the end of each scan.
        heartbeats: :class:`runtime.heartbeat.Heartbeat` objects, written with the outputs
            of their driver every scan (in the same driver call).
        selectors: :class:`runtime.selector.SelectorConfig` objects: each writes its output
            from its member loops (which have no ``op``), after them, in their task.
    """

    def __init__(self, period: float, drivers: Mapping[str, Driver], loops: list[LoopBinding],
                 tasks: Iterable[Task] = (Task(),), clock: Clock | None = None,
                 watchdog_factor: float | None = None, io_budget: float = 0.4,
                 housekeeping: Iterable[Callable[[Executive, float], None]] = (),
                 heartbeats: Iterable = (), events: deque | None = None,
                 selectors: Iterable = ()):
        if not (period > 0 and math.isfinite(period)):
            raise ValueError(f"period must be > 0 s, got {period!r}")
        self.period_ns = int(round(period * 1e9))
        if self.period_ns <= 0:
            raise ValueError(f"period {period!r} s is below 1 ns")
        self.period = self.period_ns / 1e9
        self.clock = clock or RealTimeClock()
        self.drivers = dict(drivers)
        self.tasks = {t.name: t for t in tasks}
        self.loops = list(loops)
        self.blocks = {b.block.name: b.block for b in self.loops}
        self._pv_of = {b.block.name: b.pv for b in self.loops}
        if len(self.blocks) != len(self.loops):
            raise ValueError("loop names must be unique")
        self._selector_configs = list(selectors)
        self._check_wiring()
        self.stats = {name: TaskStats() for name in self.tasks}
        self.scan_stats = TaskStats()
        # the tasks due at period index k repeat with the divisors' least common multiple
        self._due_cycle = math.lcm(*(t.divisor for t in self.tasks.values()))
        self._due_cache: dict[int, tuple[frozenset[str], tuple[TaskStats, ...]]] = {}
        #: every task due at every scan (each divisor 1): the due tasks, without a call
        self._due_fixed = self._due(0) if self._due_cycle == 1 else None
        self.io_budget = io_budget * self.period
        self.housekeeping = list(housekeeping)
        self.image: dict[str, Sample] = {}
        # output image, one dict per driver (filled in place by the blocks each scan)
        self._out_by_driver: dict[str, dict[str, float]] = {}
        for o in [o for b in self.loops for o in b.outputs] + [
                s.output for s in self._selector_configs]:
            self._out_by_driver.setdefault(self._op_driver[o], {})
        self._out_of = {b.block.name: self._out_by_driver[self._op_driver[b.op]]
                        if b.op is not None else SplitWriter(b.block.config.split, {
                            o: self._out_by_driver[self._op_driver[o]] for o in b.outputs})
                        for b in self.loops}
        self._tracks = [TrackInput(b.block, b.track, b.track_active) for b in self.loops
                        if b.track is not None and b.track_active is not None]
        # a block's extra inputs, copied from the image each scan as (value, quality):
        # (block, attribute, signal) for feedforward (runtime.feedforward: the disturbance),
        # ratio stations (runtime.ratio: the wild flow) and gain schedules on a signal
        # (runtime.gain_schedule: the scheduling variable)
        self._side_inputs = [(b.block, attr, sig) for b in self.loops
                             for attr, sig in _side_signals(b.block.config)]
        self.heartbeats = list(heartbeats)
        #: the live bump test (runtime.commission.live), for the interfaces' snapshot
        self.bumptest = None
        for hb in self.heartbeats:
            if self._op_driver.get(hb.point) != hb.driver:
                raise ValueError(f"heartbeat {hb.point!r} is not an output of driver "
                                 f"{hb.driver!r}")
            if any(hb.point in b.outputs for b in self.loops) or any(
                    hb.point == s.output for s in self._selector_configs):
                raise ValueError(f"heartbeat {hb.point!r} is a loop's output")
        self._beats = [(hb, self._out_by_driver.setdefault(hb.driver, {}))
                       for hb in self.heartbeats]
        # the execution plan: one tuple per loop, in configured order
        self._plan = []
        for b in self.loops:
            src = b.sp_source
            src_block = self.blocks[src[5:]] if src and src.startswith("loop:") else None
            src_signal = src if src and src_block is None else None
            self._plan.append((b.task, b.block, b.pv, b.op, self._out_of[b.block.name], src_block,
                               src_signal))
        self._cascades = [(self.blocks[b.sp_source[5:]], b.block) for b in self.loops
                          if b.sp_source and b.sp_source.startswith("loop:")]
        self._overrun_log_next = 0.0
        self._overruns_unlogged = 0
        self.write_results: dict[str, Sample] = {}
        #: every alarm event of the blocks and the runtime (bounded; a journal may follow it)
        self.events: deque = events if events is not None else deque(maxlen=1000)
        self.command_log: deque = deque(maxlen=1000)
        #: commands taken since start by verdict (the log above keeps only the newest)
        self.command_counts = {"applied": 0, "refused": 0, "withdrawn": 0}
        for b in self.loops:
            b.block.alarms.events = self.events
        #: runtime-level alarms (not a loop's: ``interface_process``), set by the scan thread
        self.alarms = AlarmSet("runtime", self.events)
        #: override selectors (runtime.selector), each with its members' task
        self.selectors = {c.name: Selector(c, [self.blocks[n] for n in c.loops],
                                           self._out_by_driver[self._op_driver[c.output]],
                                           self.alarms, self.blocks[c.loops[0]].op)
                          for c in self._selector_configs}
        task_of = {b.block.name: b.task for b in self.loops}
        self._selectors = [(task_of[s.config.loops[0]], s) for s in self.selectors.values()]
        self._selector_of = {n: s for s in self.selectors.values() for n in s.config.loops}
        #: link state per driver (runtime alarms ``comms:<driver>``), judged by each scan's I/O
        self.links = LinkMonitor(self.drivers, self.alarms)
        #: the drivers whose service() does something (the base's does nothing)
        self._serviced = [d for d in self.drivers.values()
                          if getattr(type(d), "service", None) is not Driver.service
                          or "service" in getattr(d, "__dict__", ())]
        self._commands: deque[Command] = deque()
        self._stop_requested = False    # set by stop() from any thread (a plain attribute, as below)
        # set by the watchdog's thread, read and cleared by the scan: a plain attribute (one
        # store, atomic under the GIL; an Event's is_set is a Python call, three per scan)
        self._trip_requested = False
        self._lock = threading.Lock()
        self.k = 0                      # absolute period index of the next scan
        self.t0_ns: int | None = None
        self.scans = 0
        if watchdog_factor is None and not self.clock.virtual:
            watchdog_factor = 10.0
        self.watchdog = (Watchdog(watchdog_factor * self.period, self._watchdog_trip)
                         if watchdog_factor else None)
        self.block_ns: dict[str, int] = dict.fromkeys(self.blocks, 0)
        self._block_timed: dict[str, int] = dict.fromkeys(self.blocks, 0)

    # -- construction checks ---------------------------------------------------------------
    def _check_wiring(self) -> None:
        out_owner: dict[str, str] = {}
        self._op_driver: dict[str, str] = {}
        for name, drv in self.drivers.items():
            for point in drv.outputs:
                if point in self._op_driver:
                    raise ValueError(f"output {point!r} is defined by drivers "
                                     f"{self._op_driver[point]!r} and {name!r}")
                self._op_driver[point] = name
        inputs = {p for d in self.drivers.values() for p in d.inputs}
        members = {m: s for s in self._selector_configs for m in s.loops}
        for b in self.loops:
            n = b.block.name
            if b.task not in self.tasks:
                raise ValueError(f"loop {n}: unknown task {b.task!r}")
            task = self.tasks[b.task]
            expected = task.divisor * self.period_ns / 1e9
            if abs(b.block.period - expected) > 1e-9 * expected:
                raise ValueError(f"loop {n}: block period {b.block.period} s does not match "
                                 f"task {task.name!r} period {expected} s")
            if b.pv not in inputs:
                raise ValueError(f"loop {n}: PV signal {b.pv!r} is not an input of any driver")
            ratio = b.block.config.ratio
            if ratio is not None and b.sp_source is not None:
                raise ValueError(f"loop {n}: a ratio station and sp_source {b.sp_source!r}: "
                                 "one cascade set-point source")
            for what, sig in (("track", b.track), ("track_active", b.track_active),
                              *((_SIDE_WHAT[a], sig) for a, sig in _side_signals(b.block.config))):
                if sig is not None and sig not in inputs:
                    raise ValueError(f"loop {n}: {what} signal {sig!r} is not an input of "
                                     "any driver")
            if not b.outputs and n not in members:
                raise ValueError(f"loop {n}: no OP signal (op, a split or a selector)")
            if b.outputs and n in members:
                raise ValueError(f"loop {n}: in selector {members[n].name}, it has no op of "
                                 "its own")
            for op in b.outputs:
                if op not in self._op_driver:
                    raise ValueError(f"loop {n}: OP signal {op!r} is not an output of any driver")
                if op in out_owner:
                    raise ValueError(f"output {op!r} is written by loops {out_owner[op]!r} and "
                                     f"{n!r}: one writer per signal")
                out_owner[op] = n
            if b.sp_source is not None:
                src = b.sp_source
                if src.startswith("loop:"):
                    if src[5:] not in self.blocks:
                        raise ValueError(f"loop {n}: cascade source {src!r} is not a loop")
                    if src[5:] == n:
                        raise ValueError(f"loop {n}: cascade source is the loop itself")
                elif src not in inputs:
                    raise ValueError(f"loop {n}: cascade source {src!r} is not an input")
        tasks = {b.block.name: b.task for b in self.loops}
        for sel in self._selector_configs:
            if sel.output not in self._op_driver or sel.output in out_owner:
                raise ValueError(f"selector {sel.name}: output {sel.output!r} is not a driver "
                                 "output, or a loop writes it")
            out_owner[sel.output] = sel.name
            if any(n not in tasks for n in sel.loops) or len({tasks[n] for n in sel.loops}) != 1:
                raise ValueError(f"selector {sel.name}: its loops {list(sel.loops)} must be "
                                 "loops of one task")

    def _due(self, k: int) -> tuple[frozenset[str], tuple[TaskStats, ...]]:
        """The names of the tasks due at period index ``k`` and their statistics (in task
        order), computed once per phase of the divisors' cycle (at most 4096 kept)."""
        key = k % self._due_cycle
        due = self._due_cache.get(key)
        if due is None:
            names = [n for n, t in self.tasks.items() if k % t.divisor == t.phase]
            due = (frozenset(names), tuple(self.stats[n] for n in names))
            if len(self._due_cache) < 4096:
                self._due_cache[key] = due
        return due

    # -- hooks added while running -------------------------------------------------------------
    def add_housekeeping(self, hook: Callable[[Executive, float], None]) -> None:
        """Add a housekeeping hook from any thread: it runs at the end of every scan from the
        next one on. The list is replaced, never changed in place, so a scan in progress
        iterates the list it started with."""
        self.housekeeping = [*self.housekeeping, hook]

    def remove_housekeeping(self, hook: Callable[[Executive, float], None]) -> None:
        """Remove a hook added with :meth:`add_housekeeping` (from any thread; no error if it
        is not there). Compared by equality, so a bound method given again matches."""
        self.housekeeping = [h for h in self.housekeeping if h != hook]

    # -- commands ------------------------------------------------------------------------------
    def submit(self, command: Command) -> Command:
        """Queue a command (thread-safe); it is applied at the start of the next scan."""
        self._commands.append(command)
        return command

    def _apply_commands(self, t: float) -> None:
        while self._commands:
            cmd = self._commands.popleft()
            if cmd.take():
                ok, msg = self._apply(cmd, t)
                cmd.ok, cmd.message, cmd.state = ok, msg, "done"
                verdict = "applied" if ok else "refused"
            else:                   # withdrawn by its requester before this scan: never applied
                ok, msg, verdict = False, cmd.message, "withdrawn"
            self.command_counts[verdict] += 1
            self.command_log.append({"t": t, "source": cmd.source, "loop": cmd.loop,
                                     "action": cmd.action, "value": cmd.value, "ok": ok,
                                     "message": msg})
            (log.info if ok else log.warning)(
                "t=%.3f command from %s: %s %s=%s: %s%s", t, cmd.source, cmd.loop, cmd.action,
                _short(cmd.value), verdict, f" ({msg})" if msg else "")
            cmd.done.set()

    def _apply(self, cmd: Command, t: float) -> tuple[bool, str]:
        if cmd.action == "ack" and cmd.loop is None:
            for b in self.blocks.values():
                b.acknowledge(cmd.value, t, cmd.source)
            self.alarms.acknowledge(cmd.value, t, cmd.source)
            self._trip_requested = False
            return True, "all alarms acknowledged"
        if cmd.action in ("shelve", "unshelve"):
            return self._shelve(cmd, t)
        if cmd.action == "reload" and cmd.loop is None:
            # runtime.online_change.Plan: every online change of one reload, in this scan
            return cmd.value.apply(self, cmd.source)
        block = self.blocks.get(cmd.loop or "")
        if block is None:
            return False, f"unknown loop {cmd.loop!r}"
        try:
            if cmd.action == "mode":
                has_src = block.ratio is not None or any(b.block is block and b.sp_source
                                                         for b in self.loops)
                return block.set_mode(str(cmd.value), cascade_available=has_src)
            if cmd.action == "sp":          # the block refuses non-numbers itself (bools too)
                return block.set_sp(cmd.value)
            if cmd.action == "output":
                return block.set_output(cmd.value)
            if cmd.action == "ratio":
                return block.set_ratio(cmd.value)
            if cmd.action == "tuning":
                if not isinstance(cmd.value, dict):
                    return False, "tuning must be a mapping of parameter names to values"
                return block.set_tuning(cmd.value)
            if cmd.action == "model":
                v = cmd.value
                if not (isinstance(v, dict) and set(v) == {"model", "tuning"}):
                    return False, "model needs a mapping {model: {kind, gain, tau, dead_time}, tuning: {...}}"
                return block.set_model(v["model"], v["tuning"])
            if cmd.action == "ack":
                return block.acknowledge(cmd.value, t, cmd.source)
        except (TypeError, ValueError, OverflowError) as exc:
            return False, f"invalid value {_short(cmd.value)}: {exc}"
        except Exception as exc:            # a command must never stop the scan
            log.exception("command %s %s: unexpected error", cmd.loop, cmd.action)
            return False, f"refused: {type(exc).__name__}: {exc}"
        return False, f"unknown action {cmd.action!r}"

    def _shelve(self, cmd: Command, t: float) -> tuple[bool, str]:
        """``shelve`` (value ``{"alarm": NAME, "duration": S}``) or ``unshelve`` (value NAME)
        of a loop's alarm, or of a runtime alarm (``loop`` empty: ``comms:<driver>``, ...)."""
        alarms = self.alarms if not cmd.loop else getattr(self.blocks.get(cmd.loop), "alarms",
                                                          None)
        if alarms is None:
            return False, f"unknown loop {cmd.loop!r}"
        v = cmd.value
        if cmd.action == "unshelve":
            if not isinstance(v, str):
                return False, "unshelve needs the alarm's name"
            return alarms.unshelve(v, t, cmd.source)
        if not (isinstance(v, dict) and set(v) == {"alarm", "duration"}
                and isinstance(v["alarm"], str)):
            return False, "shelve needs {alarm: NAME, duration: SECONDS}"
        return alarms.shelve(v["alarm"], v["duration"], t, cmd.source)

    # -- the scan ------------------------------------------------------------------------------
    def _watchdog_trip(self, elapsed_s: float) -> None:
        log.error("watchdog: scan running for %.3f s (limit %.3f s): outputs to safe state",
                  elapsed_s, self.watchdog.limit_ns / 1e9)
        self._trip_requested = True
        for name, drv in self.drivers.items():
            res = drv.write_safe_state(budget=self.io_budget)
            bad = [n for n, s in res.items() if s.quality is Quality.BAD]
            if bad:
                log.error("watchdog: driver %s could not write safe values to %s", name, bad)

    def _read(self, t: float) -> None:
        image, links = self.image, self.links
        for name, drv in self.drivers.items():
            samples = drv.read_inputs(self.io_budget)
            image.update(samples)
            links.update(name, samples, t)

    @property
    def outputs(self) -> dict[str, float]:
        """The output image: every output signal written by a loop (and each heartbeat) and
        its latest value."""
        return {n: v for d in self._out_by_driver.values() for n, v in d.items()}

    def _write(self, t: float) -> None:
        for hb, values in self._beats:      # in the same driver call as the loop outputs
            values[hb.point] = hb.next_value()
        for dname, values in self._out_by_driver.items():
            if values:
                drv = self.drivers[dname]
                results = drv.write_outputs(values, self.io_budget)
                self.write_results.update(results)
                if not drv.inputs:              # judged by its reads otherwise
                    self.links.update(dname, results, t)
        for hb, _ in self._beats:
            hb.observe(self.write_results.get(hb.point), t)
        for drv in self._serviced:
            try:
                drv.service()
            except Exception:       # a driver must not, but the scan survives one that does
                log.exception("driver %s: service() raised", drv.name)

    def scan_once(self) -> None:
        """Run one scan at the current period index (no sleeping; lockstep drivers use this)."""
        if self.t0_ns is None:
            self.t0_ns = self.clock.now_ns()
        k = self.k
        t = k * self.period_ns / 1e9
        wall0 = self.clock.wall_ns()
        wd = self.watchdog
        if wd is not None:
            wd.scan_started(wall0, k)
        if self._trip_requested:
            self._enter_safe_state(t)
        if self._commands:
            self._apply_commands(t)
        self._read(t)
        if self._trip_requested:        # the watchdog tripped while the read hung
            self._enter_safe_state(t)
        if self._cascades:
            self._cascade_tracking()
        image = self.image
        for tr in self._tracks:         # after the cascades: another controller's output wins
            tr.apply(image, t)
        for block, attr, signal in self._side_inputs:
            d = image.get(signal, _MISSING)
            setattr(block, attr, (d.value, d.quality))
        due, due_stats = self._due_fixed or self._due(k)
        # per-loop CPU time is sampled on one scan in 16 (two clock reads per loop otherwise)
        timed = (k & 15) == 0
        wall = self.clock.wall_ns
        good = Quality.GOOD
        for task, block, pv, op, out, src_block, src_signal in self._plan:
            if task not in due:
                continue
            s = image.get(pv, _MISSING)
            if src_block is not None:
                c_sp = src_block.op
                c_q = Quality.BAD if src_block.watchdog_tripped else good
            elif src_signal is not None:
                cs = image.get(src_signal, _MISSING)
                c_sp, c_q = cs.value, cs.quality
            else:
                c_sp, c_q = None, good
            if timed:
                w0 = wall()
                out[op] = block.execute(t, s.value, s.quality, c_sp, c_q)
                self.block_ns[block.name] += wall() - w0
                self._block_timed[block.name] += 1
            else:
                out[op] = block.execute(t, s.value, s.quality, c_sp, c_q)
        for task, sel in self._selectors:
            if task in due:
                sel.apply(t)
        if self._trip_requested:        # tripped during this scan: never overwrite safe values
            self._enter_safe_state(t)
        self._write(t)
        for hook in self.housekeeping:
            try:
                hook(self, t)
            except Exception:
                log.exception("housekeeping hook %r failed", hook)
        wall1 = self.clock.wall_ns()
        if wd is not None:
            wd.scan_ended()
        for st in due_stats:
            st.executions += 1
            st.exec_ns.push(wall1 - wall0)
        self.scans += 1
        self.k = k + 1

    def _cascade_tracking(self) -> None:
        for primary, secondary in self._cascades:
            primary.tracking = None if secondary.mode is Mode.CASCADE else secondary.sp_target

    def _enter_safe_state(self, t: float) -> None:
        """Latch the watchdog trip in every block (MANUAL at its safe output, alarm)."""
        self._trip_requested = False
        for block in self.blocks.values():
            if not block.watchdog_tripped:
                block.trip_watchdog(t)
                op_name = next(b.op for b in self.loops if b.block is block)
                self._out_of[block.name][op_name] = block.op
        for sel in self.selectors.values():
            sel.trip()

    def run(self, scans: int | None = None, duration: float | None = None,
            open_drivers: bool = True, report: bool = True) -> dict | None:
        """Run until ``scans`` scans, ``duration`` seconds of scan time, or :meth:`stop`.

        Returns :meth:`status` at exit (``report=False``: ``None``, without the percentiles'
        sort, for a caller that runs in chunks). Drivers are opened first (and closed at exit)
        unless ``open_drivers`` is False.
        """
        if open_drivers:
            for d in self.drivers.values():
                d.open()
        limit_k = None
        if duration is not None:
            limit_k = self.k + int(round(duration * 1e9 / self.period_ns))
        if scans is not None:
            limit_k = self.k + scans if limit_k is None else min(limit_k, self.k + scans)
        clock = self.clock
        if self.t0_ns is None:
            self.t0_ns = clock.now_ns()
        t0, T = self.t0_ns, self.period_ns
        if self.watchdog:
            self.watchdog.start()
        sleep_until, now_ns = clock.sleep_until, clock.now_ns
        push_latency = self.scan_stats.latency_ns.push
        try:
            while not self._stop_requested and (limit_k is None or self.k < limit_k):
                deadline = t0 + self.k * T
                sleep_until(deadline)
                start = now_ns()
                lateness = start - deadline
                push_latency(lateness)
                for st in (self._due_fixed or self._due(self.k))[1]:
                    st.latency_ns.push(lateness)
                self.scan_once()
                end = now_ns()
                next_deadline = t0 + self.k * T
                if end > next_deadline:
                    # overrun: skip the periods this scan overlapped, never catch up in a burst
                    k_next = (end - t0) // T + 1
                    skipped = k_next - self.k
                    for name in self.tasks:
                        self.stats[name].overruns += 1
                        self.stats[name].skipped += skipped
                    self.scan_stats.overruns += 1
                    self.scan_stats.skipped += skipped
                    self._log_overrun(end - deadline, skipped)
                    self.k = k_next
        finally:
            if self.watchdog:
                self.watchdog.stop()
            if open_drivers:
                for d in self.drivers.values():
                    d.close()
        return self.status() if report else None

    def _log_overrun(self, late_ns: int, skipped: int) -> None:
        """Log overruns, at most one line per second of scan time (with a count of the rest)."""
        t = self.k * self.period_ns / 1e9
        if t < self._overrun_log_next:
            self._overruns_unlogged += 1
            return
        more = (f" ({self._overruns_unlogged} more overrun(s) since the last line)"
                if self._overruns_unlogged else "")
        log.warning("overrun at scan %d: %.3f ms > period %.3f ms; skipping %d period(s)%s",
                    self.scans, late_ns / 1e6, self.period_ns / 1e6, skipped, more)
        self._overruns_unlogged = 0
        self._overrun_log_next = t + 1.0

    def stop(self) -> None:
        """Ask :meth:`run` to return after the current scan (thread-safe)."""
        self._stop_requested = True

    # -- observation -------------------------------------------------------------------------
    def status(self) -> dict:
        """Time, counters, per task statistics with percentiles, loops, drivers (the
        ``smcrt status`` document)."""
        return summarize_status(self.status_capture())

    def status_capture(self) -> dict:
        """:meth:`status` without the percentiles' work: each task's ``stats`` is a
        :class:`TaskStatsSnapshot` (copies of its rings). Cheap enough for the scan thread,
        which alone may read the blocks; :func:`summarize_status` finishes it in any thread."""
        t = self.k * self.period_ns / 1e9
        return {
            "time": t,
            "period": self.period,
            "scans": self.scans,
            "virtual_clock": self.clock.virtual,
            "watchdog_trips": self.watchdog.trips if self.watchdog else 0,
            "alarms": self.alarms.to_dict(),
            "tasks": {n: {"divisor": t.divisor, "phase": t.phase,
                          "stats": self.stats[n].snapshot()} for n, t in self.tasks.items()},
            "loops": {n: self._loop_status(b, t) for n, b in self.blocks.items()},
            "cpu_per_loop_us": {n: (ns / 1e3 / max(1, self._block_timed[n]))
                                for n, ns in self.block_ns.items()},
            "drivers": {n: d.stats.snapshot() for n, d in self.drivers.items()},
            "links": self.links.to_dict(),
            "heartbeats": {hb.point: hb.status() for hb in self.heartbeats},
            "selectors": {n: s.status() for n, s in self.selectors.items()},
        }


    def _loop_status(self, block: LoopBlock, t: float) -> dict:
        """:meth:`LoopBlock.status` with its PV's quality reason (``pv_reason``) and the age
        (s) of the PV it shows (``pv_age``: since its last good sample; ``None`` before one):
        a stale value is never shown alone."""
        st = block.status()
        s = self.image.get(self._pv_of[block.name])
        st["pv_reason"] = s.reason.value if s is not None else "no_data"
        age = t - block.pv_time
        st["pv_age"] = age if age == age else None
        st.update(self.selection_of(block.name))
        return st

    def selection_of(self, loop: str) -> dict:
        """For a selector's loop (:mod:`runtime.selector`): ``selector`` (its name) and
        ``selected`` (whether the loop's output is the one applied); ``{}`` for other loops."""
        sel = self._selector_of.get(loop)
        return {} if sel is None else {"selector": sel.name, "selected": sel.selected == loop}

    def reset_statistics(self) -> None:
        """Start every task's statistics (rings, maxima, executions, overruns, skipped
        periods) afresh: what :meth:`status` reports from then on is the window since. The
        base scan's counters (``scan_stats``, published by the operator interfaces) are left
        as they are. Scan thread only (or while no scan runs)."""
        for st in self.stats.values():
            st.reset()


def summarize_status(captured: dict) -> dict:
    """:meth:`Executive.status` from an :meth:`Executive.status_capture` (a new dict; the
    capture is left as it is, so several readers may finish the same one)."""
    tasks = {n: {"divisor": t["divisor"], "phase": t["phase"], **t["stats"].summary()}
             for n, t in captured["tasks"].items()}
    return {**captured, "tasks": tasks}


def lockstep(period: float, drivers: Mapping[str, Driver], loops: list[LoopBinding],
             **kw) -> Executive:
    """An executive on a :class:`VirtualClock` (the drivers should share its time)."""
    return Executive(period, drivers, loops, clock=VirtualClock(), **kw)
