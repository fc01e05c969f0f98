"""The open-loop bump test of one loop on the running plant, then identification and tuning.

Sequence (one state machine, advanced by an executive housekeeping hook at the end of every
scan, so it runs the same way on the real-time clock with real drivers and in lockstep on the
simulator; every change to the loop goes through :class:`runtime.scan.Command`, the operator's
path, applied at the start of the next scan)::

    start     first execution with a GOOD PV: remember mode, set point and output
    manual    Command(mode=manual): bumpless (the block holds its last output)
    settle    wait until PV is settled (criterion below) or ``settle_timeout``
    step      Command(output = u0 + du), du within [op_low, op_high]
    record    t, u, y every execution until the response has settled or ``record_timeout``
    back      (option) Command(output = u0), record until settled again or the timeout
    restore   Command(output = u0) and the original set point, then, one scan later,
              Command(mode = original mode) (bumpless: the law starts from u0)

Aborts (bad PV, PV outside the band, an operator interrupt, a refused command) jump to
``restore`` from wherever the test is: the output goes back to ``u0`` and the mode to what it
was. A mode that cannot be restored (AUTO is refused while the PV is bad) is reported; the loop
then stays in MANUAL at ``u0``.

Someone else's change (on a running runtime, :mod:`runtime.commission.live`: an operator, the
SCADA, the watchdog) is detected while the test holds the loop (settle, record, back): the
loop left MANUAL or its output is not the one the test set. The test then stops *without*
restoring: the loop is left as the other party set it (status ``aborted``,
``restored["ok"]`` false, the reason names the mode and output found).

Settling criterion (:func:`settle_check`). Over the last ``window`` seconds of PV samples
(default ``tau + theta`` of the loop's configured model, at least 20 samples), with ``sigma``
the noise standard deviation estimated from second differences (robust to a smooth trend,
:func:`runtime.identify` uses the same estimator):

* a straight line is fitted; ``drift = |slope| * window`` and ``spread`` = peak-to-peak of the
  residuals from the line;
* **flat** (before the step; after the step of a self-regulating loop; after the step back):
  settled when ``drift <= tol`` and ``spread <= tol + 8 sigma`` with
  ``tol = max(tolerance, 4 sigma)``. ``tolerance`` is ``--settle-tolerance`` (PV units) or
  0.5 % of the expected change: ``|K| |du|`` of the configured model before the step, the
  observed change after it (``|K| |du| window`` for an integrating model: the drift the step
  would cause over one window, times 0.005). The spread test catches an oscillation that a
  zero-slope line would hide;
* **ramp** (after the step of an integrating loop): settled when the slopes fitted to the two
  halves of the window agree within 2 % of the slope plus three standard errors
  (``3 sigma sqrt(12/m) / (window/2)`` for ``m`` samples a half);
* after a step, at least one ``window`` must have elapsed and PV must have moved by 5 % of the
  expected change (or 10 sigma), so the flat stretch of the dead time is never taken for the
  end of the response.

With the default tolerance a first-order response is taken as settled about 5.3 time
constants after its dead time (the tail drifts by ``dy e^{-t/tau}`` per time constant), which
leaves a final-value error well under 1 %.

Data convention of the record (that of :mod:`runtime.identify`): row ``k`` is the scan at
``t[k]`` (s, scan time): ``y[k]`` the raw PV read in that scan (before the loop's PV filter),
``u[k]`` the output written in it and held until the next execution.
"""

from __future__ import annotations

import math
import threading
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field, fields

import numpy as np

from drivers.quality import Quality
from runtime.block import Mode
from runtime.identify import noise_std
from runtime.scan import Command

__all__ = ["BumpTest", "BumpTestOptions", "BumpTestRecord", "SettleCheck", "alternative_laws",
           "identify_record", "settle_check", "tune_all"]

REL_TOLERANCE = 0.005
"""Default settling tolerance as a fraction of the expected (or observed) change."""

MOVED_FRACTION = 0.05
"""After a step, PV must have moved by this fraction of the expected change."""

MIN_WINDOW_SAMPLES = 20
MAX_CHECK_SAMPLES = 2000
"""The settle check decimates longer windows to this many samples (bounded cost per check)."""


# ------------------------------------------------------------------------- criterion
@dataclass(frozen=True)
class SettleCheck:
    """Outcome of :func:`settle_check`; figures in PV units (``slope``: PV units/s)."""

    settled: bool
    drift: float
    spread: float
    sigma: float
    slope: float
    tolerance: float
    samples: int

    def describe(self) -> str:
        return (f"drift {self.drift:.3g}, spread {self.spread:.3g}, noise {self.sigma:.3g}, "
                f"tolerance {self.tolerance:.3g} over {self.samples} samples")


def settle_check(t, y, tolerance: float, *, ramp: bool = False) -> SettleCheck:
    """Is the PV record ``(t, y)`` (one settling window) settled? See the module docstring.

    Args:
        t, y: times (s, increasing) and PV values (PV units) of the window, >= 10 samples.
        tolerance: allowed drift over the window, PV units (> 0; raised to 4 sigma).
        ramp: test for a straight ramp (integrating process after a step) instead of a flat
            line.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if len(t) != len(y):
        raise ValueError(f"t and y must have the same length, got {len(t)} and {len(y)}")
    if len(t) < 10:
        raise ValueError(f"a settling window needs at least 10 samples, got {len(t)}")
    if not (tolerance > 0 and math.isfinite(tolerance)):
        raise ValueError(f"tolerance must be > 0, got {tolerance!r}")
    if len(t) > MAX_CHECK_SAMPLES:
        step = int(math.ceil(len(t) / MAX_CHECK_SAMPLES))
        t, y = t[::-1][::step][::-1], y[::-1][::step][::-1]
    tt = t - t[0]
    width = float(tt[-1])
    slope, icpt = np.polyfit(tt, y, 1)
    res = y - (icpt + slope * tt)
    sigma = noise_std(y)
    tol = max(float(tolerance), 4.0 * sigma)
    drift = abs(float(slope)) * width
    spread = float(np.ptp(res))
    if ramp:
        h = len(tt) // 2
        s1 = float(np.polyfit(tt[:h], y[:h], 1)[0])
        s2 = float(np.polyfit(tt[h:], y[h:], 1)[0])
        se = 3.0 * sigma * math.sqrt(12.0 / h) / max(width / 2.0, 1e-12)
        settled = abs(s2 - s1) <= 0.02 * abs(float(slope)) + se
    else:
        settled = drift <= tol and spread <= tol + 8.0 * sigma
    return SettleCheck(bool(settled), drift, spread, sigma, float(slope), tol, len(t))


# ----------------------------------------------------------------------------- options
@dataclass
class BumpTestOptions:
    """What to do. Units: OP units for ``step``, PV units for ``band`` and the tolerance,
    seconds of scan time for windows and timeouts.

    Attributes:
        loop: the loop's name.
        step: output step ``du`` (OP units, signed; 0 is refused).
        window: settling window (s); ``None``: ``tau + theta`` of the configured model, at
            least 20 executions.
        tolerance: settling tolerance (PV units); ``None``: 0.5 % of the expected change.
        settle_timeout: longest wait for PV to settle before the step (s); the step is made
            anyway after it, with a warning.
        record_timeout: longest record after each step (s); identification then uses what was
            recorded, with a warning.
        step_back: step the output back to ``u0`` after the record and record that response.
        band: ``(low, high)`` PV band; leaving it aborts the test.
        integrating: the process is integrating (IFOPTD): the response is recorded until its
            ramp is straight.
        expected_gain: ``K`` of the configured model (for the default tolerance).
    """

    loop: str
    step: float
    window: float
    settle_timeout: float
    record_timeout: float
    tolerance: float | None = None
    step_back: bool = False
    band: tuple[float, float] | None = None
    integrating: bool = False
    expected_gain: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.step) and self.step != 0.0):
            raise ValueError(f"step must be a finite, non-zero output change, got {self.step!r}")
        check_timing(self)

    def to_dict(self) -> dict:
        """JSON-able (infinite band ends as ``None``); :meth:`from_dict` reads it back."""
        return options_to_dict(self)

    @classmethod
    def from_dict(cls, d) -> BumpTestOptions:
        """Options from :meth:`to_dict` (a request off the control socket): ``ValueError``
        for unknown keys, missing or mistyped values."""
        return options_from_dict(cls, d, "bump-test", numbers=(
            "step", "window", "settle_timeout", "record_timeout", "expected_gain"),
            optional=("tolerance",), flags=("step_back", "integrating"))


def check_timing(o) -> None:
    """``ValueError`` unless the options ``o`` have a window and timeouts > 0 s, a tolerance
    > 0 (or none) and a band LOW < HIGH (or none)."""
    for k in ("window", "settle_timeout", "record_timeout"):
        v = getattr(o, k)
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(f"{k} must be > 0 s, got {v!r}")
    if o.tolerance is not None and not (o.tolerance > 0 and math.isfinite(o.tolerance)):
        raise ValueError(f"tolerance must be > 0 (PV units), got {o.tolerance!r}")
    if o.band is not None and not o.band[0] < o.band[1]:
        raise ValueError(f"band must be LOW:HIGH with LOW < HIGH, got {o.band!r}")


def options_to_dict(o) -> dict:
    """The fields of the options dataclass ``o``, JSON-able (infinite band ends as ``None``)."""
    d = {f.name: getattr(o, f.name) for f in fields(o)}
    if o.band is not None:
        d["band"] = [None if math.isinf(x) else x for x in o.band]
    return d


def options_from_dict(cls, d, what: str, *, numbers=(), optional=(), flags=()):
    """``cls(**d)`` for a mapping from :func:`options_to_dict` (off the control socket):
    ``numbers`` must be numbers, ``optional`` numbers or ``None``, ``flags`` booleans, ``loop`` a name, ``band``
    ``[low, high]`` (``None`` ends: infinite); ``ValueError`` naming ``what`` otherwise."""
    if not isinstance(d, dict):
        raise ValueError(f"{what} options must be a mapping, got {type(d).__name__}")
    unknown = set(d) - {f.name for f in fields(cls)}
    if unknown:
        raise ValueError(f"unknown {what} options {sorted(unknown)}")
    kw = dict(d)
    try:
        for k in (*numbers, *optional):
            if k in kw and not (kw[k] is None and k in optional):
                kw[k] = _number(k, kw[k])
        band = kw.get("band")
        if band is not None:
            if not isinstance(band, (list, tuple)) or len(band) != 2:
                raise ValueError(f"band must be [low, high], got {band!r}")
            kw["band"] = (-math.inf if band[0] is None else _number("band", band[0]),
                          math.inf if band[1] is None else _number("band", band[1]))
        for k in flags:
            if k in kw and not isinstance(kw[k], bool):
                raise ValueError(f"{k} must be true or false, got {kw[k]!r}")
        if not isinstance(kw.get("loop"), str):
            raise ValueError(f"loop must be a loop name, got {kw.get('loop')!r}")
        return cls(**kw)
    except TypeError as exc:        # a missing required option
        raise ValueError(f"{what} options: {exc}") from None


def _number(key: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{key} must be a number, got {v!r}")
    return float(v)


# ------------------------------------------------------------------------------ record
@dataclass
class BumpTestRecord:
    """What happened. ``status``: ``ok`` (both records done, output and mode restored),
    ``aborted`` (a safety abort), ``interrupted`` (operator), ``incomplete`` (the executive
    stopped before the restore was confirmed). Times in scan seconds."""

    loop: str
    status: str = "incomplete"
    reason: str = ""
    original: dict = field(default_factory=dict)      # mode, sp, op
    restored: dict = field(default_factory=dict)      # op, mode, ok, messages
    u0: float = math.nan
    du: float = 0.0
    t_manual: float | None = None
    t_step: float | None = None
    t_back: float | None = None
    t_end: float | None = None
    settle: dict = field(default_factory=dict)        # before the step
    response: dict = field(default_factory=dict)      # after the step
    back: dict = field(default_factory=dict)          # after the step back
    warnings: list[str] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    t: array = field(default_factory=lambda: array("d"))
    u: array = field(default_factory=lambda: array("d"))
    y: array = field(default_factory=lambda: array("d"))

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def segment(self, start: float | None, end: float | None) -> tuple[np.ndarray, ...]:
        """``(t, u, y)`` arrays of the samples with ``start <= t < end``."""
        t = np.frombuffer(self.t, dtype=float) if len(self.t) else np.zeros(0)
        u = np.frombuffer(self.u, dtype=float) if len(self.u) else np.zeros(0)
        y = np.frombuffer(self.y, dtype=float) if len(self.y) else np.zeros(0)
        m = np.ones(len(t), bool)
        if start is not None:
            m &= t >= start - 1e-9
        if end is not None:
            m &= t < end - 1e-9
        return t[m].copy(), u[m].copy(), y[m].copy()

    def samples(self) -> dict:
        """The recorded samples as lists (``t``, ``u``, ``y``; NaN for a bad PV)."""
        return {"t": list(self.t), "u": list(self.u), "y": list(self.y)}

    @classmethod
    def from_dict(cls, d: dict) -> BumpTestRecord:
        """A record from :meth:`to_dict` plus :meth:`samples` (``None`` in ``y`` read as NaN;
        what a live test sends over the control socket)."""
        rec = cls(d["loop"])
        for k in ("status", "reason", "original", "restored", "du", "t_manual", "t_step",
                  "t_back", "t_end", "settle", "response", "back", "warnings", "events"):
            if k in d:
                setattr(rec, k, d[k])
        rec.u0 = math.nan if d.get("u0") is None else float(d["u0"])
        for k in ("t", "u", "y"):
            getattr(rec, k).extend(math.nan if v is None else float(v) for v in d.get(k, ()))
        if not len(rec.t) == len(rec.u) == len(rec.y):
            raise ValueError(f"record: t, u and y differ in length "
                             f"({len(rec.t)}, {len(rec.u)}, {len(rec.y)})")
        return rec

    def to_dict(self) -> dict:
        return {"loop": self.loop, "status": self.status, "reason": self.reason,
                "original": dict(self.original), "restored": dict(self.restored),
                "u0": self.u0, "du": self.du, "t_manual": self.t_manual, "t_step": self.t_step,
                "t_back": self.t_back, "t_end": self.t_end, "settle": dict(self.settle),
                "response": dict(self.response), "back": dict(self.back),
                "samples": len(self.t), "warnings": list(self.warnings),
                "events": list(self.events)}


# -------------------------------------------------------------------------- the machine
class BumpTest:
    """The bump test of ``options.loop`` on ``runtime`` (a :class:`runtime.config.build.Runtime`).

    :meth:`run` adds the hook to the executive, runs it until the test has restored the loop
    (drivers must be open), removes the hook and returns the :class:`BumpTestRecord`.
    :meth:`abort` may be called from any thread or a signal handler.

    ``on_event(kind, message, data)`` is called on every phase change (from the scan thread);
    ``on_progress(phase, t, elapsed, limit, pv, op)`` at most once per second of scan time.
    """

    RESTORE_SCANS = 50
    """Scans allowed for the restore commands to be applied before giving up."""
    HELD_PHASES: tuple[str, ...] = ("settle", "record", "back")
    """Phases in which the test holds the loop in MANUAL at its output (a change by
    another party ends the test)."""

    def __init__(self, runtime, options: BumpTestOptions, *,
                 on_event: Callable[[str, str, dict], None] | None = None,
                 on_progress: Callable[..., None] | None = None, source: str = "bumptest"):
        if options.loop not in runtime.blocks:
            raise ValueError(f"no loop named {options.loop!r}; loops: "
                             f"{', '.join(runtime.blocks) or 'none'}")
        sel = runtime.executive.selection_of(options.loop)
        if sel:
            raise ValueError(f"loop {options.loop} is in selector {sel['selector']}: in MANUAL "
                             "it is out of the select and its output tracks the selector's, so "
                             "a step of it would not reach the valve")
        self.rt = runtime
        self.ex = runtime.executive
        self.block = runtime.blocks[options.loop]
        floor = MIN_WINDOW_SAMPLES * self.block.period
        if options.window < floor:
            from dataclasses import replace
            options = replace(options, window=floor)
        self.opt = options
        self.rec = BumpTestRecord(options.loop)
        self.on_event = on_event
        self.on_progress = on_progress
        self.source = source            # the commands' source in the executive's command log
        self.owns_executive = False     # run(): stop the executive when the test is done
        self._op_set = math.nan         # the output the test holds (settle, record, back)
        self.phase = "start"
        self._phase_t = 0.0
        self._pending: list[Command] = []
        self._abort_reason: str | None = None
        self._abort_status = "aborted"
        self._abort_lock = threading.Lock()
        self._executions = -1
        self._next_check = 0.0
        self._next_progress = 0.0
        self._check_every = max(self.block.period, options.window / 50.0)
        self._level = math.nan          # PV level at the start of the current segment
        self._expected = 0.0            # expected change (or slope) of the current segment
        self._restore_scans = 0
        self._mode_sent = False
        self.start_timeout = min(options.settle_timeout, 10.0 + 10 * self.block.period)

    # -- public ----------------------------------------------------------------------------
    def abort(self, reason: str, *, interrupted: bool = False) -> None:
        """Ask the test to restore the loop and stop (thread- and signal-safe)."""
        with self._abort_lock:
            if self._abort_reason is None:
                self._abort_reason = reason
                self._abort_status = "interrupted" if interrupted else "aborted"

    @property
    def done(self) -> bool:
        """The test has ended (restored, aborted or left to another party)."""
        return self.phase == "done"

    def progress(self) -> dict:
        """Plain data for an operator display (cheap: the scan thread's snapshot takes it):
        loop, phase, done, the record's status and reason (why it ended early), samples
        recorded, and the last event's message (``""`` before one)."""
        events = self.rec.events
        return {"loop": self.opt.loop, "phase": self.phase, "done": self.done,
                "status": self.rec.status, "reason": self.rec.reason,
                "samples": len(self.rec.t),
                "last_event": events[-1]["message"] if events else ""}

    def run(self) -> BumpTestRecord:
        """Run the executive (drivers open) until the test is done, then stop it. For a
        runtime that is already running, add :meth:`hook` with
        ``Executive.add_housekeeping`` instead and poll :attr:`done`."""
        self.owns_executive = True
        self.ex.housekeeping.append(self.hook)
        try:
            self.ex.run(open_drivers=False)
        finally:
            if self.hook in self.ex.housekeeping:
                self.ex.housekeeping.remove(self.hook)
            if self.rec.status == "incomplete" and not self.rec.reason:
                self.rec.reason = "the executive stopped before the loop was restored"
        return self.rec

    # -- helpers ---------------------------------------------------------------------------
    def _event(self, kind: str, t: float, message: str, **data) -> None:
        self.rec.events.append({"t": t, "kind": kind, "message": message, **data})
        if self.on_event is not None:
            try:
                self.on_event(kind, message, {"t": t, **data})
            except Exception:   # a display error never stops a restore
                pass

    def _submit(self, action: str, value) -> Command:
        cmd = self.ex.submit(Command(self.opt.loop, action, value, source=self.source))
        self._pending.append(cmd)
        return cmd

    def _commands_done(self) -> tuple[bool, list[Command]]:
        """(all pending applied, the refused ones)."""
        if any(not c.done.is_set() for c in self._pending):
            return False, []
        refused = [c for c in self._pending if not c.ok]
        return True, refused

    def _goto(self, phase: str, t: float) -> None:
        self.phase = phase
        self._phase_t = t
        self._next_check = t + self.opt.window

    def _window(self, t: float):
        tt, _, yy = self.rec.segment(t - self.opt.window, None)
        return tt, yy

    # -- the hook ----------------------------------------------------------------------------
    def hook(self, ex, t: float) -> None:
        b = self.block
        if self.phase == "done":
            return
        executed = b.executions != self._executions
        self._executions = b.executions
        if not executed and self.phase not in ("restore", "restore_mode"):
            return
        pv, q = b.pv_raw, b.pv_quality
        good = q is Quality.GOOD and isinstance(pv, float) and math.isfinite(pv)
        recording = self.phase not in ("start", "restore", "restore_mode")
        if recording and executed:
            self._sample(t, pv, good)
        # safety checks before anything else
        if self.phase not in ("restore", "restore_mode"):
            reason = self._abort_reason
            if reason is None and self.phase != "start":
                if not good:
                    reason = f"bad PV: quality {q.value}, value {pv!r}"
                elif self.opt.band is not None and not self.opt.band[0] <= pv <= self.opt.band[1]:
                    lo, hi = self.opt.band
                    reason = f"PV {pv:.6g} left the band [{lo:g}, {hi:g}]"
            if reason is not None:
                status = self._abort_status if self._abort_reason is not None else "aborted"
                self._begin_abort(t, reason, status)
                return
            if self.phase in self.HELD_PHASES and self._changed_by_another(t):
                return
        getattr(self, "_" + self.phase)(t, pv, good)
        if self.on_progress is not None and t >= self._next_progress:
            self._next_progress = t + 1.0
            limit = self._phase_limit()
            try:
                self.on_progress(self.phase, t, t - self._phase_t, limit, pv, b.op)
            except Exception:
                pass

    def _sample(self, t: float, pv: float, good: bool) -> None:
        """Record this execution (``t``, the output, the raw PV; NaN for a bad PV)."""
        self.rec.t.append(t)
        self.rec.u.append(self.block.op)
        self.rec.y.append(pv if good else math.nan)

    def _phase_limit(self) -> float | None:
        """The present phase's timeout (s), for the progress display; ``None``: none."""
        return {"settle": self.opt.settle_timeout, "record": self.opt.record_timeout,
                "back": self.opt.record_timeout}.get(self.phase)

    def _changed_by_another(self, t: float) -> bool:
        """The loop is not as the test holds it (MANUAL at ``_op_set``): someone else changed
        it. Stop without restoring (the other party's setting stands); True if so."""
        b = self.block
        op = self._op_set
        if b.mode is Mode.MANUAL and abs(b.op - op) <= 1e-12 * max(1.0, abs(op)):
            return False
        how = "the scan watchdog tripped" if b.watchdog_tripped else "another command"
        reason = (f"the loop was changed during the test ({how}: mode {b.mode.value}, OP "
                  f"{b.op:.6g}, the test held MANUAL at {op:.6g}); not restored, left as it is")
        self.rec.status, self.rec.reason = "aborted", reason
        self.rec.t_end = t
        self.rec.restored = {"ok": False, "output_ok": False, "op": b.op, "mode": b.mode.value,
                             "messages": ["not restored: changed by another party during the "
                                          "test"]}
        self._event("abort", t, f"aborted: {reason}")
        self._pending.clear()
        self._finish(t)
        return True

    def _begin_abort(self, t: float, reason: str, status: str) -> None:
        self.rec.status = status
        self.rec.reason = reason
        self._event("abort", t, f"{status}: {reason}")
        if self.phase == "start" or self.rec.t_manual is None and not self._pending:
            # nothing was changed yet
            self.rec.restored = {"ok": True, "output_ok": True, "op": self.block.op,
                                 "mode": self.block.mode.value,
                                 "messages": ["nothing to restore: the loop was not touched"]}
            self._finish(t)
            return
        self._start_restore(t)

    # phases --------------------------------------------------------------------------------
    def _start(self, t: float, pv: float, good: bool) -> None:
        b = self.block
        if not good:
            if t - self._phase_t > self.start_timeout:
                self._begin_abort(t, f"PV is {b.pv_quality.value} at the start "
                                     f"(no GOOD value for {self.start_timeout:g} s)", "aborted")
            return
        if b.watchdog_tripped:
            self._begin_abort(t, "the loop's watchdog is tripped: acknowledge it first",
                              "aborted")
            return
        self.rec.original = {"mode": b.mode.value, "sp": b.sp_target, "op": b.op}
        self._event("start", t, f"loop {b.name}: {b.mode.value}, SP {b.sp_target:.6g}, "
                                f"PV {pv:.6g}, OP {b.op:.6g}")
        if b.mode is not Mode.MANUAL:
            self._submit("mode", "manual")
        self._goto("manual", t)

    def _manual(self, t: float, pv: float, good: bool) -> None:
        done, refused = self._commands_done()
        if not done:
            return
        if refused:
            self._begin_abort(t, f"MANUAL refused: {refused[0].message}", "aborted")
            return
        self._pending.clear()
        b = self.block
        self.rec.t_manual = t
        self.rec.u0 = self._op_set = b.op
        self._event("manual", t, f"MANUAL at OP {b.op:.6g} (was {self.rec.original['mode']})",
                    op=b.op)
        self._held(t)

    def _held(self, t: float) -> None:
        """The loop is in MANUAL at ``u0``: check the step, then wait for PV to settle."""
        b = self.block
        lo, hi = b.config.op_low, b.config.op_high
        target = b.op + self.opt.step
        if not lo <= target <= hi:
            self._begin_abort(t, f"the step {self.opt.step:+.6g} from OP {b.op:.6g} gives "
                                 f"{target:.6g}, outside [op_low, op_high] = [{lo:g}, {hi:g}]: "
                                 f"use a smaller step or the other sign", "aborted")
            return
        self._expected = self.opt.expected_gain * self.opt.step
        self._event("settle", t, f"waiting for PV to settle (window {self.opt.window:g} s, "
                                 f"timeout {self.opt.settle_timeout:g} s)")
        self._goto("settle", t)

    def _tolerance(self, change: float) -> float:
        if self.opt.tolerance is not None:
            return self.opt.tolerance
        scale = abs(change) * (self.opt.window if self.opt.integrating else 1.0)
        return max(REL_TOLERANCE * scale, 1e-12)

    def _settle(self, t: float, pv: float, good: bool) -> None:
        elapsed = t - self._phase_t
        if t + 1e-9 >= self._next_check:
            self._next_check = t + self._check_every
            tt, yy = self._window(t)
            if len(tt) >= MIN_WINDOW_SAMPLES:
                c = settle_check(tt, yy, self._tolerance(self._expected))
                if c.settled:
                    self.rec.settle = {"settled": True, "t": t, "elapsed": elapsed,
                                       "check": c.describe(), "level": float(np.mean(yy))}
                    self._step(t, f"PV settled at {np.mean(yy):.6g} ({c.describe()})")
                    return
        if elapsed >= self.opt.settle_timeout:
            tt, yy = self._window(t)
            msg = (f"PV did not settle within {self.opt.settle_timeout:g} s; stepping anyway "
                   f"(the model may be biased by the drift)")
            self.rec.warnings.append(msg)
            self.rec.settle = {"settled": False, "t": t, "elapsed": elapsed,
                               "level": float(np.mean(yy)) if len(yy) else pv}
            self._step(t, msg)

    def _step(self, t: float, why: str) -> None:
        b = self.block
        self._event("settled", t, why)
        tt, yy = self._window(t)
        self._level = float(np.mean(yy[-max(1, len(yy) // 10):])) if len(yy) else b.pv_raw
        target = self.rec.u0 + self.opt.step
        self._submit("output", target)
        self.rec.du = self.opt.step
        self._goto("stepping", t)

    def _stepping(self, t: float, pv: float, good: bool) -> None:
        done, refused = self._commands_done()
        if not done:
            return
        if refused:
            self._begin_abort(t, f"output step refused: {refused[0].message}", "aborted")
            return
        self._pending.clear()
        self._op_set = self.rec.u0 + self.opt.step
        self.rec.t_step = t
        self._event("step", t, f"step OP {self.rec.u0:.6g} -> {self.block.op:.6g} "
                               f"(du {self.opt.step:+.6g}); recording")
        self._goto("record", t)

    def _segment_settled(self, t: float, *, ramp: bool, expected: float) -> tuple[bool, str]:
        if t - self._phase_t < self.opt.window:
            return False, ""
        tt, yy = self._window(t)
        if len(tt) < MIN_WINDOW_SAMPLES:
            return False, ""
        level = float(np.mean(yy))
        if ramp:
            c = settle_check(tt, yy, self._tolerance(expected), ramp=True)
            moved = abs(c.slope) >= MOVED_FRACTION * abs(expected) and \
                abs(yy[-1] - self._level) > 10.0 * c.sigma
        else:
            change = level - self._level
            tol = self.opt.tolerance if self.opt.tolerance is not None else \
                max(REL_TOLERANCE * abs(change), 1e-12)
            c = settle_check(tt, yy, tol)
            moved = abs(change) >= MOVED_FRACTION * abs(expected) and \
                abs(change) > 10.0 * c.sigma
        return c.settled and moved, c.describe()

    def _record(self, t: float, pv: float, good: bool) -> None:
        integrating = self.opt.integrating
        if t + 1e-9 >= self._next_check:
            self._next_check = t + self._check_every
            ok, why = self._segment_settled(t, ramp=integrating, expected=self._expected)
            if ok:
                self.rec.response = {"settled": True, "t": t, "elapsed": t - self._phase_t,
                                     "check": why}
                self._event("recorded", t, ("ramp straight" if integrating else "settled")
                            + f" {t - self._phase_t:.4g} s after the step ({why})")
                self._after_record(t)
                return
        if t - self._phase_t >= self.opt.record_timeout:
            msg = (f"response not settled within the record timeout "
                   f"{self.opt.record_timeout:g} s; identifying from what was recorded")
            self.rec.warnings.append(msg)
            self.rec.response = {"settled": False, "t": t, "elapsed": t - self._phase_t}
            self._event("recorded", t, msg)
            self._after_record(t)

    def _after_record(self, t: float) -> None:
        if not self.opt.step_back:
            self._start_restore(t)
            return
        tt, yy = self._window(t)
        if self.opt.integrating:
            c = settle_check(tt, yy, self._tolerance(self._expected), ramp=True)
            self._expected = -c.slope      # the slope goes back to zero
        else:
            self._expected = self._level - float(np.mean(yy))
        self._level = float(np.mean(yy[-max(1, len(yy) // 10):]))
        self._submit("output", self.rec.u0)
        self._goto("stepping_back", t)

    def _stepping_back(self, t: float, pv: float, good: bool) -> None:
        done, refused = self._commands_done()
        if not done:
            return
        if refused:
            self._begin_abort(t, f"step back refused: {refused[0].message}", "aborted")
            return
        self._pending.clear()
        self._op_set = self.rec.u0
        self.rec.t_back = t
        self._event("back", t, f"step back OP -> {self.block.op:.6g}; recording")
        self._goto("back", t)

    def _back(self, t: float, pv: float, good: bool) -> None:
        if t + 1e-9 >= self._next_check:
            self._next_check = t + self._check_every
            if self.opt.integrating:
                # the ramp stops: a flat record again
                if t - self._phase_t >= self.opt.window:
                    tt, yy = self._window(t)
                    tol = self.opt.tolerance if self.opt.tolerance is not None else \
                        max(REL_TOLERANCE * abs(self._expected) * self.opt.window, 1e-12)
                    c = settle_check(tt, yy, tol)
                    ok, why = c.settled, c.describe()
                else:
                    ok, why = False, ""
            else:
                ok, why = self._segment_settled(t, ramp=False, expected=self._expected)
            if ok:
                self.rec.back = {"settled": True, "t": t, "elapsed": t - self._phase_t,
                                 "check": why}
                self._event("recorded", t, f"settled {t - self._phase_t:.4g} s after the step "
                                           f"back ({why})")
                self._start_restore(t)
                return
        if t - self._phase_t >= self.opt.record_timeout:
            msg = f"step-back response not settled within {self.opt.record_timeout:g} s"
            self.rec.warnings.append(msg)
            self.rec.back = {"settled": False, "t": t, "elapsed": t - self._phase_t}
            self._event("recorded", t, msg)
            self._start_restore(t)

    # restore -----------------------------------------------------------------------------
    def _start_restore(self, t: float) -> None:
        b = self.block
        self.rec.t_end = t
        self._pending = [c for c in self._pending if not c.done.is_set()]
        orig = self.rec.original
        u0 = self.rec.u0 if math.isfinite(self.rec.u0) else orig.get("op", b.op)
        self.rec.restored = {"op": u0, "mode": None, "ok": False, "messages": []}
        if b.mode is not Mode.MANUAL:
            self._submit("mode", "manual")      # a pending MANUAL not yet applied, or a shed
        self._submit("output", u0)
        if orig and orig.get("sp") is not None and b.sp_target != orig["sp"] \
                and b.mode is not Mode.CASCADE:
            self._submit("sp", orig["sp"])
        self._restore_scans = 0
        self._mode_sent = False
        self.phase = "restore"

    def _restore(self, t: float, pv: float, good: bool) -> None:
        self._restore_scans += 1
        done, refused = self._commands_done()
        r = self.rec.restored
        if not done:
            if self._restore_scans > self.RESTORE_SCANS:
                r["messages"].append("restore commands not applied in time")
                self._finish(t)
            return
        r["messages"] += [f"{c.action} {c.value!r} refused: {c.message}" for c in refused]
        self._pending.clear()
        b = self.block
        if b.op != r["op"]:
            if self._restore_scans > self.RESTORE_SCANS:
                r["messages"].append(f"output is {b.op:.6g}, not {r['op']:.6g}")
                self._finish(t)
            return
        r["output_ok"] = True
        mode = self.rec.original.get("mode", "manual")
        if mode != "manual":
            self._submit("mode", mode)
        self.phase = "restore_mode"

    def _restore_mode(self, t: float, pv: float, good: bool) -> None:
        self._restore_scans += 1
        done, refused = self._commands_done()
        r = self.rec.restored
        if not done and self._restore_scans <= self.RESTORE_SCANS:
            return
        if refused:
            r["messages"] += [f"mode {c.value} refused: {c.message}; the loop stays in MANUAL "
                              f"at OP {self.block.op:.6g}" for c in refused]
        elif not done:
            r["messages"].append("mode command not applied in time")
        self._pending.clear()
        b = self.block
        r["mode"] = b.mode.value
        r["op_now"] = b.op
        r["ok"] = (b.mode.value == self.rec.original.get("mode", "manual")
                   and r.get("output_ok", False) and not refused)
        self._event("restored", t, f"restored: OP {r['op']:.6g}, mode {b.mode.value}"
                    + (f" ({'; '.join(r['messages'])})" if r["messages"] else ""))
        if self.rec.status == "incomplete":
            self.rec.status = "ok" if r["ok"] else "aborted"
            if not r["ok"]:
                self.rec.reason = "; ".join(r["messages"]) or "the loop was not restored"
        self._finish(t)

    def _finish(self, t: float) -> None:
        if self.rec.status == "incomplete":
            self.rec.status = "aborted"
            self.rec.reason = "; ".join(self.rec.restored.get("messages", [])) or \
                "the loop was not restored"
        if self.rec.t_end is None:
            self.rec.t_end = t
        self.phase = "done"
        if self.owns_executive:
            self.ex.stop()


# ---------------------------------------------------------------------- identification
def identify_record(rec: BumpTestRecord, kind: str, *, window: float, refine: bool = False,
                    method: str = "least_squares"):
    """Identify ``kind`` (``foptd``/``ifoptd``) from the first step of ``rec``; and, when the
    test stepped back, from the step back as a check. Returns ``(result, check_or_None)``
    (:class:`runtime.identify.IdentificationResult`); ``ValueError`` when the data do not
    allow it (too short, no response, a bad PV inside the record).

    The record used starts one settling ``window`` before the step (the settled baseline) and
    ends at the step back (or the end of the test)."""
    from runtime.identify import identify

    if rec.t_step is None:
        raise ValueError("no step was made: nothing to identify")
    options = {"refine": refine} if kind == "foptd" else {"method": method}
    t, u, y = rec.segment(rec.t_step - window, rec.t_back if rec.t_back is not None
                          else (rec.t_end + 1e-6 if rec.t_end is not None else None))
    result = identify(t, u, y, kind, **options)
    check = None
    if rec.t_back is not None and rec.t_end is not None:
        tb, ub, yb = rec.segment(rec.t_back - window, rec.t_end + 1e-6)
        if kind == "ifoptd":
            pass        # the step back of an integrator starts from a ramp, not a steady state
        else:
            try:
                check = identify(tb, ub, yb, kind, **options)
            except ValueError as exc:
                rec.warnings.append(f"the step-back response could not be identified: {exc}")
    return result, check


def alternative_laws(model_kind: str) -> list[str]:
    """Built-in law kinds with a tuning rule that accept a ``model_kind`` model, in registry
    order."""
    from runtime.laws import LAWS, law_class

    out = []
    for kind in LAWS:
        try:
            cls = law_class(kind)
        except (ImportError, ValueError):
            continue
        if cls.tuner is not None and model_kind in cls.model_kinds:
            out.append(kind)
    return out


def tune_all(model, law: str, tuner_options: dict | None = None, ts: float | None = None
             ) -> tuple[dict, dict]:
    """Tuning of ``law`` (with the loop's ``tuner_options``) and of every alternative law for
    ``model``: ``({law: TuningResult}, {law: error message})``; the loop's law first. Each
    rule is given the sample period ``ts`` when given (a rule may bound a setting by it) and
    each tuning is checked by building the law at it."""
    from runtime.laws import create_law
    from runtime.tuning import tune

    results, errors = {}, {}
    laws = [law] + [k for k in alternative_laws(model.kind) if k != law]
    for k in laws:
        opts = dict(tuner_options or {}) if k == law else {}
        try:
            r = tune(k, model, ts=ts, **opts)
            if ts is not None:
                create_law(k, model, ts, **r.params)
        except (TypeError, ValueError) as exc:
            errors[k] = str(exc)
            continue
        results[k] = r
    return results, errors
