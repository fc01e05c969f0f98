"""The bump test of a disturbance step: the feedforward's model from a step the plant makes.

The loop must have a feedforward (``ff.input``: the measured disturbance ``d``). The test
does not move ``d`` (it is not the runtime's to move: the operator or the plant steps it; in
SIL the scenario does); it holds the loop's output and waits for the step::

    start      first execution with a GOOD PV: remember mode, set point and output
    manual     Command(mode=manual): bumpless, the output held at u0 (the base test's)
    wait_step  record t, op, d, PV; after MIN_WINDOW_SAMPLES executions the step threshold is
               fixed (``min_step``, else NOISE_STEPS noise standard deviations of d, at least
               STEP_FLOOR of max(|d|, 1)); a sample of d further than the threshold from the
               median of the last window is the step (phase ``record`` from there)
    record     until PV has moved (by more than 10 noise sigma) and settled again, or the
               record timeout (identification then uses what was recorded, with a warning)
    restore    the output u0 and the original mode (the base test's restore)

Aborts (each with its reason; the loop restored as the base test restores it): a bad PV or
PV outside the band, a bad disturbance input, no step within ``settle_timeout`` (here: the
wait for the step), an operator interrupt; a change of the loop by another party ends the
test without a restore (the base test's rule). The identification
(:func:`identify_disturbance_record`) is :func:`runtime.disturbance_id.identify_disturbance`
on the record from one window before the step to the end; the ``ff`` section comes from it
and the loop's configured process model (:func:`runtime.feedforward.ideal_feedforward`).

Units: ``d`` in its point's units, PV units for the band and tolerance, s of scan time.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from drivers.quality import Quality
from runtime.commission.bumptest import (MIN_WINDOW_SAMPLES, REL_TOLERANCE, BumpTest,
                                         BumpTestRecord, check_timing, options_from_dict,
                                         options_to_dict, settle_check)
from runtime.identify import noise_std

__all__ = ["DisturbanceRecord", "DisturbanceTest", "DisturbanceTestOptions",
           "identify_disturbance_record"]

NOISE_STEPS = 10.0
"""Default threshold of the step: this many noise standard deviations of ``d``."""

STEP_FLOOR = 1e-3
"""The default threshold is at least this fraction of ``max(|d|, 1)`` (a noise-free input)."""


@dataclass
class DisturbanceTestOptions:
    """What to do. ``window``: settling window (s, as the process test's); ``settle_timeout``:
    the longest wait for the step (s); ``record_timeout``: the longest record after it (s);
    ``min_step``: the step threshold (units of ``d``; ``None``: from its noise);
    ``tolerance``: PV settling tolerance (PV units; ``None``: 0.5 % of the observed change);
    ``band``: ``(low, high)`` PV band (leaving it aborts)."""

    integrating: ClassVar[bool] = False     # the base record's flat settling check

    loop: str
    window: float
    settle_timeout: float
    record_timeout: float
    min_step: float | None = None
    tolerance: float | None = None
    band: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        check_timing(self)
        if self.min_step is not None and not (self.min_step > 0
                                              and math.isfinite(self.min_step)):
            raise ValueError(f"min_step must be > 0, got {self.min_step!r}")

    def to_dict(self) -> dict:
        return options_to_dict(self)

    @classmethod
    def from_dict(cls, d) -> DisturbanceTestOptions:
        """Options from :meth:`to_dict` (off the control socket); ``ValueError`` otherwise."""
        return options_from_dict(cls, d, "disturbance-test", numbers=(
            "window", "settle_timeout", "record_timeout"), optional=("min_step", "tolerance"))


@dataclass
class DisturbanceRecord(BumpTestRecord):
    """The process test's record plus ``d`` (the disturbance input per sample, NaN when not
    GOOD), ``d0`` (its level before the step), ``d_step`` (the step's size at detection) and
    ``min_step`` (the threshold used)."""

    d: array = field(default_factory=lambda: array("d"))
    d0: float = math.nan
    d_step: float = 0.0
    min_step: float = math.nan
    input: str = ""

    def samples(self) -> dict:
        return {**super().samples(), "d": list(self.d)}

    def to_dict(self) -> dict:
        return {**super().to_dict(), "test": "disturbance", "input": self.input,
                "d0": self.d0, "d_step": self.d_step, "min_step": self.min_step}

    @classmethod
    def from_dict(cls, d: dict) -> DisturbanceRecord:
        rec = super().from_dict(d)
        rec.d.extend(math.nan if v is None else float(v) for v in d.get("d", ()))
        if len(rec.d) != len(rec.t):
            raise ValueError(f"record: d and t differ in length ({len(rec.d)}, {len(rec.t)})")
        for k in ("d0", "d_step", "min_step"):
            setattr(rec, k, math.nan if d.get(k) is None else float(d[k]))
        rec.input = d.get("input", "")
        return rec

    def columns(self, start: float | None = None) -> dict[str, np.ndarray]:
        """``t``, ``op``, ``d``, ``y`` arrays of the samples with ``t >= start``."""
        t = np.asarray(self.t, dtype=float)
        m = np.ones(len(t), bool) if start is None else t >= start - 1e-9
        return {"t": t[m], "op": np.asarray(self.u, dtype=float)[m],
                "d": np.asarray(self.d, dtype=float)[m], "y": np.asarray(self.y, dtype=float)[m]}


class DisturbanceTest(BumpTest):
    """The disturbance-step test of ``options.loop`` on ``runtime`` (see the module
    docstring); runs as :class:`BumpTest` does (:meth:`run`, or its :meth:`hook` in a running
    executive). ``ValueError`` for a loop without a feedforward."""

    HELD_PHASES = ("wait_step", "record")

    def __init__(self, runtime, options: DisturbanceTestOptions, **kw):
        block = runtime.blocks.get(options.loop)
        if block is not None and block.config.ff is None:
            raise ValueError(f"loop {options.loop} has no feedforward (ff.input): a "
                             f"disturbance bump test needs the measured disturbance as the "
                             f"loop's ff.input")
        super().__init__(runtime, options, **kw)
        self.rec = DisturbanceRecord(options.loop, input=self.block.config.ff.input)
        self._min_step = options.min_step
        self._wait_start = 0
        self._ref: float | None = None      # the level of d the step is measured from
        self._next_ref = 0.0

    def progress(self) -> dict:
        return {**super().progress(), "test": "disturbance"}

    def _phase_limit(self) -> float | None:
        return {"wait_step": self.opt.settle_timeout,
                "record": self.opt.record_timeout}.get(self.phase)

    def _d(self) -> tuple[float, bool]:
        d, q = self.block.ff_sample
        good = q is Quality.GOOD and isinstance(d, float) and math.isfinite(d)
        return d, good

    def _sample(self, t: float, pv: float, good: bool) -> None:
        super()._sample(t, pv, good)
        d, dgood = self._d()
        self.rec.d.append(d if dgood else math.nan)

    def _bad_d(self, t: float) -> bool:
        d, good = self._d()
        if good:
            return False
        q = self.block.ff_sample[1]
        self._begin_abort(t, f"bad disturbance input {self.rec.input}: quality {q.value}, "
                             f"value {d!r}", "aborted")
        return True

    def _held(self, t: float) -> None:
        self._wait_start = len(self.rec.t)
        what = (f"|change| > {self._min_step:.6g}" if self._min_step is not None else
                f"threshold from its noise after {MIN_WINDOW_SAMPLES} samples")
        self._event("wait", t, f"waiting for a disturbance step in {self.rec.input} ({what}; "
                               f"timeout {self.opt.settle_timeout:g} s); the test does not "
                               f"move it: the operator or the plant steps it")
        self._goto("wait_step", t)

    def _wait_step(self, t: float, pv: float, good: bool) -> None:
        """Bounded work per scan: the threshold is set once (from MIN_WINDOW_SAMPLES samples),
        the reference (median of the last window, this sample excluded) every
        ``_check_every`` s; each sample is compared with it."""
        if self._bad_d(t):
            return
        d = self.rec.d
        n = len(d) - self._wait_start
        if self._min_step is None and n > MIN_WINDOW_SAMPLES:
            base = np.asarray(d[self._wait_start:-1], dtype=float)
            sigma = noise_std(base)
            self._min_step = max(NOISE_STEPS * sigma,
                                 STEP_FLOOR * max(float(np.max(np.abs(base))), 1.0))
            self._event("threshold", t, f"waiting for a disturbance step in {self.rec.input}: "
                                        f"noise sigma {sigma:.3g}, step threshold "
                                        f"{self._min_step:.6g}")
        if self._min_step is not None and n > 1:
            if self._ref is None or t + 1e-9 >= self._next_ref:
                m = int(self.opt.window / self.block.period) + 1
                self._ref = float(np.median(np.asarray(
                    d[max(self._wait_start, len(d) - 1 - m):-1], dtype=float)))
                self._next_ref = t + self._check_every
            if abs(d[-1] - self._ref) > self._min_step:
                self._detected(t, self._ref, float(d[-1]))
                return
        if t - self._phase_t >= self.opt.settle_timeout:
            self._begin_abort(t, f"no step in {self.rec.input} larger than "
                                 f"{self._min_step if self._min_step is not None else 0:.6g} "
                                 f"within {self.opt.settle_timeout:g} s (timeout)", "aborted")

    def _detected(self, t: float, ref: float, d: float) -> None:
        rec = self.rec
        rec.t_step, rec.d0, rec.d_step, rec.min_step = t, ref, d - ref, self._min_step
        tt, yy = self._window(t)
        yy = yy[tt < t - 1e-9]
        self._level = float(np.mean(yy[-max(1, len(yy) // 10):])) if len(yy) else self.block.pv_raw
        self._event("step", t, f"disturbance step {rec.input} {ref:.6g} -> {d:.6g} "
                               f"({d - ref:+.6g}); recording until PV settles")
        self._goto("record", t)

    def _record(self, t: float, pv: float, good: bool) -> None:
        """The base record (until PV has moved and settled, or the timeout: expected change
        0, so "moved" is more than 10 noise sigma), the disturbance input kept GOOD."""
        if not self._bad_d(t):
            super()._record(t, pv, good)

    def _after_record(self, t: float) -> None:
        self._recorded(t)

    def _recorded(self, t: float) -> None:
        """Was PV settled before the step (against 0.5 % of the change seen)? Then restore."""
        rec = self.rec
        c = rec.columns(rec.t_step - self.opt.window)
        before = c["t"] < rec.t_step - 1e-9
        if before.sum() >= 10:
            change = abs(float(np.mean(c["y"][-max(1, len(c["y"]) // 10):])) - self._level)
            tol = self.opt.tolerance or max(REL_TOLERANCE * change, 1e-12)
            chk = settle_check(c["t"][before], c["y"][before], tol)
            rec.settle = {"settled": chk.settled, "check": chk.describe(), "level": self._level}
            if not chk.settled:
                rec.warnings.append(f"PV was not settled when the disturbance stepped "
                                    f"({chk.describe()}): the model may be biased")
        self._start_restore(t)


def identify_disturbance_record(rec: DisturbanceRecord, window: float):
    """The disturbance path's FOPTD model (:class:`runtime.identify.IdentificationResult`,
    ``gain`` = Kd in PV units per unit of d) from one ``window`` (s) before the step to the
    end of ``rec``; ``ValueError`` when the record does not allow it."""
    from runtime.disturbance_id import identify_disturbance

    if rec.t_step is None:
        raise ValueError("no disturbance step was recorded: nothing to identify")
    c = rec.columns(rec.t_step - window)
    if not (np.all(np.isfinite(c["y"])) and np.all(np.isfinite(c["d"]))):
        raise ValueError("the record holds a bad PV or disturbance sample")
    result = identify_disturbance(c["t"], c["d"], c["y"], c["op"], refine=True)
    result.warnings += rec.warnings
    return result
