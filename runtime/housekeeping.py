"""Housekeeping hooks the executive runs at the end of each scan, and the warm start.

These are what :func:`runtime.config.build.build` wires for ``smcrt run`` and ``smcrt sim``
(and what tests use):

* :class:`TrendHook`: one trend row per loop execution (each loop at its own task period).
* :class:`RetainHook`: the retained state of every loop (:func:`retained_state`), saved with
  fsync when an operator setting changes (rate-limited), the automatic output at a low rate
  without fsync, and once more at an orderly shutdown (see the class).
* :class:`StatsLogger`: a log line of scan statistics every ``period`` seconds of scan time.
* :func:`warm_start`: restore every loop from the retained file (cold start when there is
  none, or when it is unreadable: :mod:`runtime.retain` renames such a file aside).

Hooks take the scan's time ``t`` (s; virtual in lockstep runs) and never read a clock.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from datetime import datetime, timezone

from runtime.block import LoopBlock
from runtime.laws.base import check_nonnegative, check_positive
from runtime.retain import BackgroundWriter, RetainStore, copy_state
from runtime.scan import Executive
from runtime.trend import TrendRecorder

log = logging.getLogger("runtime.housekeeping")

RETAIN_FORMAT = "smc-runtime/loops/1"
"""``format`` member of the retained state (inside the store's container). A state without it
(written before it existed) is read as this format."""


def utc_now() -> str:
    """The wall clock as a trend writes it: ISO 8601, UTC, milliseconds, ``Z``."""
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


class TrendHook:
    """One :class:`~runtime.trend.TrendRecorder` row per loop execution, and per execution of
    an override selector (:mod:`runtime.selector`) one row under the selector's name: ``op``
    its output, ``mode`` the selected loop's name (``NONE``: none eligible, quality ``BAD``),
    SP and PV empty (NaN). A gain-scheduled loop (:mod:`runtime.gain_schedule`) has, per
    execution, a second row under ``LOOP:schedule`` (``:`` is in no configured name): ``op``
    the active set's index, ``mode`` ``SET<i>`` (``NONE`` before the first selection), ``pv``
    the scheduling variable at the last selection, SP NaN, quality ``BAD`` while a bad
    scheduling signal holds the set (``schedule_bad``) or none is active. :meth:`close`
    flushes and closes the file."""

    def __init__(self, recorder: TrendRecorder):
        self.recorder = recorder
        self._seen: dict = {}           # loop name or ("selector", name) -> executions

    def __call__(self, ex: Executive, t: float) -> None:
        rec = self.recorder.record
        seen = self._seen
        utc = None
        for name, b in ex.blocks.items():
            n = b.executions
            if seen.get(name, 0) != n:
                seen[name] = n
                if utc is None:         # once per scan that records: the scan's wall clock
                    utc = "" if ex.clock.virtual else utc_now()
                c = b.config
                rec(t, name, b.sp, b.pv, b.op, b.mode.name, b.pv_quality.name, b.limited,
                    utc=utc, fallback=b.fallback_state, pv_unit=c.pv_unit, op_unit=c.op_unit)
                if b.schedule is not None:
                    v, i, label = b.schedule.trend_row()
                    held = i != i or "schedule_bad" in b.alarms.active
                    rec(t, f"{name}:schedule", math.nan, v, i, label,
                        "BAD" if held else "GOOD", False, utc=utc)
        for name, sel in ex.selectors.items():
            n = sel.blocks[0].executions         # it runs with its loops
            if seen.get(("selector", name), 0) != n:
                seen[("selector", name)] = n
                if utc is None:
                    utc = "" if ex.clock.virtual else utc_now()
                chosen = sel.selected
                rec(t, name, math.nan, math.nan, sel.value, chosen or "NONE",
                    "GOOD" if chosen else "BAD", False, utc=utc,
                    op_unit=sel.blocks[0].config.op_unit)

    def close(self) -> None:
        self.recorder.close()


def retained_state(blocks: Mapping[str, LoopBlock]) -> dict:
    """The retained state of ``blocks`` (name -> block): what :class:`RetainHook` saves."""
    return {"format": RETAIN_FORMAT,
            "loops": {name: b.retained() for name, b in blocks.items()}}


class RetainHook:
    """Saves the retained state of the executive's loops to ``store``.

    When (``t`` is the scan time, s):

    * **with fsync** (the store's ``fsync`` setting) at the first scan, when a setting of
      :meth:`LoopBlock.retained_key` changed (mode, SP target, manual output, law in service,
      configured law: an operator command, a bad-PV shed to MANUAL, a warm start) and at
      least ``min_interval`` has passed since the last synced save, and every ``period`` even
      without a change. A change inside ``min_interval`` is saved when the interval is over,
      never lost;
    * **without fsync**, at most every ``op_interval``, when only the automatic values moved
      (the output ``op``; the SP while it follows a cascade source or the PV): the file is
      replaced atomically but may be older after a power loss (the last synced save);
    * :meth:`close` (orderly shutdown): once more, synchronously, with fsync.

    ``background=True`` (real-time runs) hands each save to a
    :class:`~runtime.retain.BackgroundWriter`: the scan thread pays for a deep copy of the
    state only; the newest state wins. ``background=False`` writes in the scan thread (lockstep
    runs: the saves, and their scans, are the same every run).

    A failed write (``OSError``: disk full, read-only file system) is logged and counted
    (:attr:`errors`, or the writer's ``errors`` in background) and never raised into the scan;
    after ``retry`` seconds the whole state is saved again with fsync. A state that cannot be
    retained (a NaN) raises: a bug to fix.

    Counters: :attr:`saves` (synced), :attr:`op_saves` (without fsync); the store counts what
    reached the file system (``store.writes``, ``store.fsyncs``); :meth:`close` logs them.
    """

    def __init__(self, store: RetainStore, *, period: float = 10.0, min_interval: float = 1.0,
                 op_interval: float = 1.0, retry: float = 1.0, background: bool = False):
        self.store = store
        self.period = check_positive("period", period)
        self.min_interval = check_nonnegative("min_interval", min_interval)
        self.op_interval = check_positive("op_interval", op_interval)
        self.retry = check_nonnegative("retry", retry)
        self.writer = BackgroundWriter(store) if background else None
        self._key: list | None = None      # retained_key() of every loop at the last synced save
        self._auto: list | None = None     # (op, sp_target) of every loop at the last save
        self._last_sync = -math.inf
        self._last_save = -math.inf
        self._not_before = -math.inf
        self._writer_errors = 0
        self.saves = 0
        self.op_saves = 0
        self.errors = 0
        self.last_error: OSError | None = None

    def __call__(self, ex: Executive, t: float) -> None:
        if t < self._not_before:
            return
        w = self.writer
        if w is not None and w.errors != self._writer_errors:
            # a background write failed: save everything again, with fsync, after ``retry``
            self._writer_errors = w.errors
            self._key = None
            self._last_sync = -math.inf
            self._not_before = t + self.retry
            return
        blocks = ex.blocks
        since = t - self._last_sync
        if since >= self.min_interval:      # the settings are compared only when a save may come
            key = [b.retained_key() for b in blocks.values()]
            if since >= self.period or key != self._key:
                if self._save(blocks, t, sync=True):
                    self._key = key
                return
        if t - self._last_save >= self.op_interval:
            if [(b.op, b.sp_target) for b in blocks.values()] != self._auto:
                self._save(blocks, t, sync=False)

    def _save(self, blocks: Mapping[str, LoopBlock], t: float, *, sync: bool) -> bool:
        snapshot = copy_state(retained_state(blocks))
        fsync = None if sync else False          # None: the store's setting
        try:
            if self.writer is not None:
                self.writer.submit(snapshot, fsync=fsync)
            else:
                self.store.save(snapshot, checked=True, fsync=fsync)
        except OSError as exc:
            self.errors += 1
            self.last_error = exc
            self._not_before = t + self.retry
            log.error("retained state: save to %s failed (%s); retrying in %g s",
                      self.store.path, exc, self.retry)
            return False
        self._auto = [(b.op, b.sp_target) for b in blocks.values()]
        self._last_save = t
        if sync:
            self._last_sync = t
            self.saves += 1
        else:
            self.op_saves += 1
        return True

    def close(self, ex: Executive | None = None, timeout: float = 5.0) -> bool:
        """Stop the background writer (after what it holds), then, given ``ex``, the final
        save of its loops: synchronous, with fsync. ``False`` if the writer did not finish
        within ``timeout`` s or the final save failed (logged)."""
        ok = True
        if self.writer is not None and not self.writer.close(timeout):
            log.error("retained state: the background writer did not finish within %g s",
                      timeout)
            ok = False
        if ex is not None:
            try:
                self.store.save(copy_state(retained_state(ex.blocks)), checked=True)
                self.saves += 1
            except OSError as exc:
                log.error("retained state: final save to %s failed: %s", self.store.path, exc)
                ok = False
        s = self.store
        log.info("retained state: %d saves with fsync, %d output-only saves without; %s: "
                 "%d writes, %d fsync calls", self.saves, self.op_saves, s.path, s.writes,
                 s.fsyncs)
        return ok


class StatsLogger:
    def __init__(self, period: float):
        self.period = float(period)
        self._next = self.period

    def __call__(self, ex: Executive, t: float) -> None:
        if t < self._next:
            return
        self._next = t + self.period
        for name, st in ex.stats.items():
            s = st.summary()
            lat, exe = s["start_latency"], s["execution_time"]
            log.info("t=%.1f task %s: %d executions, %d overruns, %d skipped; latency p99 "
                     "%.0f us max %.0f us; execution p99 %.0f us max %.0f us", t, name,
                     s["executions"], s["overruns"], s["skipped_periods"], lat["p99_us"],
                     lat["max_us"], exe["p99_us"], exe["max_us"])


def retained_loops_of(record) -> dict | None:
    """The ``loops`` of a :class:`~runtime.retain.RetainRecord` in :data:`RETAIN_FORMAT`
    (``None``: no record, another format); what :func:`warm_start` restores from."""
    if record is None or record.state.get("format", RETAIN_FORMAT) != RETAIN_FORMAT:
        return None
    loops = record.state.get("loops")
    return loops if isinstance(loops, dict) else None


def warm_start(blocks: Mapping[str, LoopBlock], store: RetainStore) -> list[str]:
    """Restore ``blocks`` (name -> block) from ``store``; returns notes for the operator:
    first where the state came from (or why this is a cold start), then every value refused.
    Nothing is logged here (the caller reports the notes)."""
    state = store.load()
    if state is None:
        return [f"no retained state in {store.path}: cold start"]
    fmt = state.get("format", RETAIN_FORMAT)
    if fmt != RETAIN_FORMAT:
        return [f"retained state {store.path} has format {fmt!r}, expected "
                f"{RETAIN_FORMAT!r}: cold start"]
    notes = [f"warm start from {store.last_record.source}"]
    loops = state.get("loops") or {}
    for name, entry in loops.items():
        block = blocks.get(name)
        if block is None:
            notes.append(f"retained state has unknown loop {name!r}: ignored")
        elif isinstance(entry, dict):
            notes.extend(block.restore(entry))
    missing = sorted(set(blocks) - set(loops))
    if missing:
        notes.append(f"no retained state for loops {missing}: they cold start")
    return notes
