"""Closed-loop performance metrics computed from a sampled trend (pure numpy, design time).

A trend is four equal-length arrays sampled every ``Ts`` seconds:

* ``t``: sample instants, s (strictly increasing);
* ``r``: set point at each instant, PV units;
* ``y``: measured process output at each instant (before the law's update), PV units;
* ``u``: controller output computed at that instant and held until the next one, OP units.

The tracking error is ``e = r - y`` (the sign convention of the laws, paper eq 5).

Integrals use the trapezoidal rule on the samples of ``e`` (second-order accurate in ``Ts``
for the continuous output of a ZOH loop). Definitions, per window ``[t_start, t_end)``:

* ``IAE = int |e| dt`` over the closed window ``[t_start, t_end]``; ``ISE = int e^2 dt``; ``integral_error = int e dt`` (signed; equals the
  IAE when the error does not change sign, i.e. for a monotone response);
* ``overshoot``: for a set-point step of size ``dr`` from ``y0``, the largest excursion of ``y``
  beyond the new set point, in per cent of ``|dr|``: ``100 max(0, max(sign(dr)(y - r1)))/|dr|``;
* ``rise time``: for a set-point step, the time from the first crossing of 10 % of the step to
  the first crossing of 90 % (``None`` when 90 % is never reached);
* ``settling time``: the time, counted from ``t_start``, after which ``|e|`` stays within the
  band until the end of the window; the band is 2 % of ``|dr|`` for a set-point step and 2 % of
  the peak ``|e|`` for a load response (a load has no natural "size" in PV units on an
  integrating plant). ``None`` if the error is outside the band at the last sample, and in
  :func:`phase_metrics` also when it settles only in the last 10 % of the window (the window
  ends too soon to tell a settled error from an oscillation passing through the band);
* ``total variation of the controller output`` ``TV = sum |u_k - u_{k-1}|`` over the window,
  the first difference taken from the last sample before the window (from ``u_initial`` for a
  window that starts the trend): a measure of control effort and chattering;
* ``crossings``: how many times the error changes sign with hysteresis: it must leave the
  settling band on the other side to count (a damped oscillation gives several, an overdamped
  response none);
* ``final_peak``: ``max |e|`` over the last quarter of the window, and ``envelope_ratio``:
  that peak over the peak of the quarter before it (make the window several oscillation
  periods long for this to mean something; ``None`` when the quarter before is exactly zero
  and the last is not). A response whose final peak is outside the band
  and whose envelope ratio exceeds 1 is flagged ``growing`` (an unstable loop).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

SETTLING_FRACTION = 0.02
"""The settling band, as a fraction of the step (set point) or of the peak error (load)."""


LATE_SETTLING = 0.10
"""A window's settling time in its last 10 % is not reported (see the module docstring)."""


def _as_arrays(*arrays) -> list[np.ndarray]:
    out = [np.asarray(a, dtype=float).reshape(-1) for a in arrays]
    n = out[0].size
    for a in out[1:]:
        if a.size != n:
            raise ValueError(f"trend arrays must have equal lengths, got {[x.size for x in out]}")
    return out


def integral(t, x) -> float:
    """``int x dt`` by the trapezoidal rule on samples ``(t, x)``; 0 for fewer than 2 samples."""
    t, x = _as_arrays(t, x)
    if t.size < 2:
        return 0.0
    return float(np.sum(0.5 * (x[1:] + x[:-1]) * np.diff(t)))


def iae(t, e) -> float:
    """Integral of the absolute error ``int |e| dt`` (PV units x s)."""
    return integral(t, np.abs(np.asarray(e, dtype=float)))


def ise(t, e) -> float:
    """Integral of the squared error ``int e^2 dt`` (PV units^2 x s)."""
    e = np.asarray(e, dtype=float)
    return integral(t, e * e)


def overshoot(y, y0: float, r1: float) -> float:
    """Overshoot of ``y`` beyond the new set point ``r1`` after a step from ``y0``, % of the step.

    0 when ``y`` never passes ``r1``; ``ValueError`` for a step of size zero.
    """
    step = float(r1) - float(y0)
    if step == 0.0:
        raise ValueError("overshoot needs a step of non-zero size (r1 != y0)")
    y = np.asarray(y, dtype=float)
    excess = np.max(math.copysign(1.0, step) * (y - r1)) if y.size else 0.0
    return 100.0 * max(0.0, float(excess)) / abs(step)


def rise_time(t, y, y0: float, r1: float, low: float = 0.1, high: float = 0.9) -> float | None:
    """Time from the first crossing of ``low`` to the first of ``high`` (fractions of the step).

    Crossing instants are interpolated linearly between samples. ``None`` when ``y`` never
    reaches the ``high`` fraction.
    """
    t, y = _as_arrays(t, y)
    step = float(r1) - float(y0)
    if step == 0.0:
        raise ValueError("rise_time needs a step of non-zero size (r1 != y0)")
    if not 0.0 <= low < high <= 1.0:
        raise ValueError(f"need 0 <= low < high <= 1, got low={low!r}, high={high!r}")
    f = (y - y0) / step

    def crossing(level: float) -> float | None:
        above = np.flatnonzero(f >= level)
        if above.size == 0:
            return None
        i = int(above[0])
        if i == 0:
            return float(t[0])
        f0, f1 = f[i - 1], f[i]
        return float(t[i - 1] + (t[i] - t[i - 1]) * (level - f0) / (f1 - f0))

    t_low, t_high = crossing(low), crossing(high)
    if t_low is None or t_high is None:
        return None
    return t_high - t_low


def settling_time(t, e, band: float, t_start: float | None = None) -> float | None:
    """Time from ``t_start`` (default ``t[0]``) after which ``|e| <= band`` up to the last sample.

    Returns ``None`` when the last sample is outside the band (not settled in the window), 0
    when the error never leaves the band.
    """
    t, e = _as_arrays(t, e)
    if band < 0 or not math.isfinite(band):
        raise ValueError(f"band must be a finite number >= 0, got {band!r}")
    if t.size == 0:
        return None
    t0 = float(t[0]) if t_start is None else float(t_start)
    outside = np.flatnonzero(np.abs(e) > band)
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last == t.size - 1:
        return None
    return float(t[last + 1]) - t0


def crossings(e, band: float) -> int:
    """Sign changes of ``e`` counted with hysteresis ``band``: each must reach ``|e| > band``."""
    e = np.asarray(e, dtype=float).reshape(-1)
    sign = 0
    count = 0
    for v in e[np.abs(e) > band]:
        s = 1 if v > 0 else -1
        if sign and s != sign:
            count += 1
        sign = s
    return count


def total_variation(u, u_initial: float | None = None) -> float:
    """``sum |u_k - u_{k-1}|``; the first difference from ``u_initial`` when given."""
    u = np.asarray(u, dtype=float).reshape(-1)
    if u_initial is not None and u.size:
        u = np.concatenate(([float(u_initial)], u))
    return float(np.sum(np.abs(np.diff(u)))) if u.size > 1 else 0.0


@dataclass(frozen=True)
class PhaseMetrics:
    """Metrics of one window of a trend (a set-point response or a load response).

    Units: ``iae`` and ``integral_error`` in PV x s, ``ise`` in PV^2 x s, times in s,
    ``overshoot_pct`` in % of the set-point step and ``rise_time`` in s (both ``None`` for a load
    window), ``peak_error`` and
    ``final_peak`` and ``settling_band`` in PV units, ``total_variation_u`` in OP units,
    ``crossings`` a count.
    """

    phase: str
    t_start: float
    t_end: float
    iae: float
    ise: float
    integral_error: float
    overshoot_pct: float | None
    rise_time: float | None
    peak_error: float
    settling_band: float
    settling_time: float | None
    crossings: int
    total_variation_u: float
    final_peak: float
    envelope_ratio: float | None
    growing: bool

    @property
    def monotone(self) -> bool:
        """True when the error keeps one sign in the window (``|int e| == IAE`` to 1e-9)."""
        return abs(abs(self.integral_error) - self.iae) <= 1e-9 * max(1.0, self.iae)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["monotone"] = self.monotone
        return d


def _window(t: np.ndarray, t_start: float, t_end: float) -> np.ndarray:
    idx = np.flatnonzero((t >= t_start - 1e-9) & (t < t_end - 1e-9))
    if idx.size < 2:
        raise ValueError(f"window [{t_start}, {t_end}) holds fewer than 2 samples")
    return idx


def _require_finite(t: np.ndarray, r: np.ndarray, y: np.ndarray, u: np.ndarray,
                    idx: np.ndarray) -> None:
    """Refuse samples ``idx`` when one is not finite (a NaN PV before the first good reading):
    the window's metrics would be NaN or wrong."""
    bad = ~(np.isfinite(r[idx]) & np.isfinite(y[idx]) & np.isfinite(u[idx]))
    if bad.any():
        i = int(idx[np.flatnonzero(bad)[0]])
        raise ValueError(f"trend sample at t={t[i]:g} s is not finite (r={r[i]!r}, y={y[i]!r}, "
                         f"u={u[i]!r}; {int(bad.sum())} such sample(s) in the window): "
                         "metrics need finite samples")


def _envelope(e: np.ndarray) -> tuple[float, float]:
    n = e.size
    m = max(1, n // 4)
    last = float(np.max(np.abs(e[n - m:])))
    before = float(np.max(np.abs(e[max(0, n - 2 * m):n - m]))) if n > m else last
    if before == 0.0:
        return last, (None if last > 0.0 else 0.0)
    return last, last / before


def phase_metrics(t, r, y, u, t_start: float, t_end: float, *, phase: str,
                  step: float | None = None, u_initial: float | None = None) -> PhaseMetrics:
    """Metrics of the window ``[t_start, t_end)`` of a trend.

    Args:
        t, r, y, u: the trend (see the module docstring).
        t_start, t_end: the window, s.
        phase: ``"setpoint"`` (needs ``step``, the size of the set-point step in PV units) or
            ``"load"``.
        u_initial: output before the first sample of the trend (for the total variation of a
            window that starts the trend; e.g. 0 for a loop starting at rest). Ignored when the
            window has a sample before it.

    Every sample of the window (and the one closing it at ``t_end``) must be finite:
    ``ValueError`` naming the first that is not (drop a bad PV's samples first).
    """
    t, r, y, u = _as_arrays(t, r, y, u)
    if phase not in ("setpoint", "load"):
        raise ValueError(f"phase must be 'setpoint' or 'load', got {phase!r}")
    idx = _window(t, t_start, t_end)
    i0 = int(idx[0])
    tw, rw, yw, uw = t[idx], r[idx], y[idx], u[idx]
    e = rw - yw
    # The integrals run over the closed window [t_start, t_end] (the sample at t_end, when the
    # trend has one, closes the last interval), so the integrals of adjacent windows add up.
    j = int(idx[-1]) + 1
    closed = j < t.size and abs(t[j] - t_end) <= 1e-9
    _require_finite(t, r, y, u, np.arange(i0, j + 1) if closed else idx)
    ti, ei = (t[i0:j + 1], r[i0:j + 1] - y[i0:j + 1]) if closed else (tw, e)
    peak = float(np.max(np.abs(e)))
    if phase == "setpoint":
        if step is None or step == 0.0:
            raise ValueError("a set-point phase needs the non-zero step size 'step'")
        r1 = float(rw[-1])
        over = overshoot(yw, r1 - step, r1)
        rise = rise_time(tw, yw, r1 - step, r1)
        band = SETTLING_FRACTION * abs(step)
    else:
        over = rise = None
        band = SETTLING_FRACTION * peak
    settled = settling_time(tw, e, band, t_start)
    if settled is not None and settled > (1.0 - LATE_SETTLING) * (float(tw[-1]) - t_start):
        settled = None
    before = float(u[i0 - 1]) if i0 > 0 else u_initial
    final_peak, ratio = _envelope(e)
    return PhaseMetrics(
        phase=phase,
        t_start=float(t_start),
        t_end=float(t_end),
        iae=iae(ti, ei),
        ise=ise(ti, ei),
        integral_error=integral(ti, ei),
        overshoot_pct=over,
        rise_time=rise,
        peak_error=peak,
        settling_band=band,
        settling_time=settled,
        crossings=crossings(e, band),
        total_variation_u=total_variation(uw, before),
        final_peak=final_peak,
        envelope_ratio=ratio,
        growing=bool(final_peak > band and (ratio is None or ratio > 1.0)),
    )


@dataclass(frozen=True)
class LoopMetrics:
    """The metrics of a set-point-then-load trend: one :class:`PhaseMetrics` per window."""

    setpoint: PhaseMetrics
    load: PhaseMetrics | None

    @property
    def growing(self) -> bool:
        """The run ends with a growing oscillation (an unstable loop): the last window's flag.

        (The set-point window of a run with a load is too short to judge growth: its last
        quarter may hold the first overshoot.)"""
        return (self.setpoint if self.load is None else self.load).growing

    def to_dict(self) -> dict:
        return {
            "setpoint": self.setpoint.to_dict(),
            "load": None if self.load is None else self.load.to_dict(),
            "growing": self.growing,
        }


def loop_metrics(t, r, y, u, *, sp_time: float, sp_step: float, load_time: float | None,
                 t_end: float | None = None, u_initial: float = 0.0) -> LoopMetrics:
    """Set-point window ``[sp_time, load_time)`` and load window ``[load_time, t_end)``.

    ``t_end`` defaults to one sample past the last; without ``load_time`` only the set-point
    window is computed (up to ``t_end``).
    """
    t = np.asarray(t, dtype=float)
    end = float(t[-1]) + (float(t[-1] - t[-2]) if t.size > 1 else 1.0) if t_end is None else t_end
    split = end if load_time is None else float(load_time)
    sp = phase_metrics(t, r, y, u, sp_time, split, phase="setpoint", step=sp_step,
                       u_initial=u_initial)
    ld = None if load_time is None else phase_metrics(t, r, y, u, split, end, phase="load")
    return LoopMetrics(sp, ld)


__all__ = [
    "LATE_SETTLING", "SETTLING_FRACTION", "LoopMetrics", "PhaseMetrics", "crossings", "iae", "integral", "ise",
    "loop_metrics", "overshoot", "phase_metrics", "rise_time", "settling_time", "total_variation",
]
