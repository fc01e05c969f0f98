"""Reaction-curve identification of FOPTD and IFOPTD models from an open-loop step test.

Data convention (the one :class:`sim_plant.plants.LTIPlant` and a scan recorder follow): row
``k`` holds the time ``t[k]`` (s), the output ``u[k]`` applied (held) from ``t[k]`` to
``t[k+1]``, and the measurement ``y[k]`` taken at ``t[k]``.  The step instant is therefore the
time of the first row carrying the new output.  Samples need not be evenly spaced.

FOPTD, :func:`identify_fopdt` -- Smith's two-point method (C. L. Smith, *Digital Computer
Process Control*, Intext 1972; Smith & Corripio, *Principles and Practice of Automatic Process
Control*, "fit 3"): with ``t28`` and ``t63`` the times after the step at which the response has
completed 28.3 % and 63.2 % of its final change::

    tau = 1.5 (t63 - t28),   theta = t63 - tau,   K = dy/du

(the FOPTD step response reaches those fractions at ``theta + tau/3`` and ``theta + tau``).
The paper's "reaction curve procedure" is this method (it turns eq 36 into eq 37).

IFOPTD, :func:`identify_ifopdt` -- the step response of ``K e^{-theta s}/(s(tau s+1))`` to a
step ``du`` is, for ``t' = t - t_step - theta >= 0``::

    y - y0 = K du [t' - tau (1 - e^{-t'/tau})]

whose asymptote ``K du (t - t_step - (tau + theta))`` has slope ``K du`` and meets the
baseline ``tau + theta`` after the step (B. W. Bequette, *Process Control: Modeling, Design
and Simulation*, Prentice Hall 2003, Section 4.3, integrator + dead time).  At that instant
the response lies ``K du tau / e`` above the baseline, which separates ``tau`` from
``theta`` (derived from the formula above).  This graphical estimate then seeds a
least-squares fit of the exact response to the data over (K, tau, theta)
(``scipy.optimize.least_squares``, default), or Smith's two-point method is applied to the
slope ``dy/dt`` (``method="derivative"``, which turns eq 40 into eq 41);
``method="graphical"`` keeps the seed.

Both return an :class:`IdentificationResult`: the model, the fit quality of the model's
simulated step response against the data (normalised RMS error and R^2) and warnings.
Bad data (NaN, too few samples, no step in ``u``, time not increasing) raise ``ValueError``.
numpy/scipy are used freely: this is design-time code, not the scan's hot path.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runtime.models import FOPTD, IFOPTD, ProcessModel

MIN_SAMPLES = 20
"""Fewest samples accepted (and fewest after the step)."""

KIND_ALIASES = {"fopdt": "foptd", "foptd": "foptd", "ifopdt": "ifoptd", "ifoptd": "ifoptd"}

SNR_WARNING = 10.0
"""Warn when the response change is less than this many noise standard deviations."""


@dataclass
class IdentificationResult:
    """A model identified from a step test.

    Attributes:
        model: the identified model (``K`` in PV units per OP unit, per second for IFOPTD;
            ``tau`` and ``theta`` in the time unit of the data).
        method: the method used.
        nrmse: RMS of (data - model response) over the whole record, divided by the
            response's change (FOPTD: ``|dy|``; IFOPTD: the change of ``y`` over the record).
        r_squared: ``1 - SS_res/SS_tot`` of the model response against the data.
        warnings: conditions that make the model doubtful.
        details: intermediate figures (step time, levels, crossing times, noise, ...).
    """

    model: ProcessModel
    method: str
    nrmse: float
    r_squared: float
    warnings: list[str] = field(default_factory=list)
    details: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"model": self.model.to_dict(), "method": self.method, "nrmse": self.nrmse,
                "r_squared": self.r_squared, "warnings": list(self.warnings),
                "details": dict(self.details)}


# --------------------------------------------------------------------------- data handling

def _as_arrays(t, u, y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    arrays = []
    for name, v in (("t", t), ("u", u), ("y", y)):
        try:
            a = np.asarray(v, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"column {name!r} is not numeric: {exc}") from exc
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise ValueError(f"column {name!r} has a non-finite value (NaN or inf) at sample "
                             f"{int(bad[0])} ({bad.size} in all)")
        arrays.append(a)
    t, u, y = arrays
    if not (len(t) == len(u) == len(y)):
        raise ValueError(f"t, u and y must have the same length, got {len(t)}, {len(u)}, {len(y)}")
    if len(t) < MIN_SAMPLES:
        raise ValueError(f"too few samples: {len(t)}, need at least {MIN_SAMPLES}")
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise ValueError(f"time must increase strictly: t[{k}] = {t[k]!r} after {t[k - 1]!r}")
    return t, u, y


def load_step_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a step test from a CSV file with a header naming columns ``t``, ``u`` and ``y``.

    Other columns are ignored; column names are matched without case or surrounding blanks.
    ``ValueError`` names the missing column or the first bad row (1-based line number).
    """
    cols = load_csv_columns(path, ("t", "u", "y"))
    return cols["t"], cols["u"], cols["y"]


def load_csv_columns(path: str | Path, required: tuple[str, ...],
                     optional: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """The numeric columns ``required`` (and those of ``optional`` the header has) of a CSV
    file with a header, by name (matched without case or surrounding blanks); other columns
    are ignored. ``ValueError`` names the missing column or the first bad row (1-based line
    number)."""
    path = Path(path)
    try:
        fh = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"cannot read {path}: {exc.strerror or exc}") from exc
    need = ",".join(required)
    with fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            raise ValueError(f"{path}: empty file; expected a header with columns {need}")
        names = [h.strip().lower() for h in header]
        index = {}
        for col in required + optional:
            if col not in names:
                if col in optional:
                    continue
                raise ValueError(f"{path}: missing column {col!r} in header {header!r} "
                                 f"(need {need})")
            index[col] = names.index(col)
        cols: dict[str, list[float]] = {c: [] for c in index}
        for lineno, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            for col, i in index.items():
                try:
                    cols[col].append(float(row[i]))
                except (IndexError, ValueError):
                    cell = row[i] if i < len(row) else "<missing>"
                    raise ValueError(f"{path}, line {lineno}: column {col!r} is not a number: "
                                     f"{cell!r}") from None
    return {c: np.array(v) for c, v in cols.items()}


@dataclass
class _Step:
    k: int            # index of the first sample with the new output
    t_step: float
    u0: float
    du: float
    warnings: list[str]


def _find_step(t: np.ndarray, u: np.ndarray) -> _Step:
    """Locate the single step in ``u``: levels from medians at both ends, instant at half way."""
    n = len(u)
    m = max(3, n // 20)
    u0 = float(np.median(u[:m]))
    u1 = float(np.median(u[-m:]))
    du = u1 - u0
    scale = max(abs(u0), abs(u1), 1.0)
    spread = float(np.median(np.abs(u[:m] - u0))) + float(np.median(np.abs(u[-m:] - u1)))
    if abs(du) <= 1e-9 * scale or abs(du) <= 10.0 * spread:
        raise ValueError(f"no step in u: the output changes by {du:.6g} from the start of the "
                         f"record to its end (a step test needs samples at the old output, then the "
                         f"step, then samples at the new one)")
    k = int(np.argmax(np.abs(u - u0) > 0.5 * abs(du)))
    if k == 0:
        raise ValueError("no samples before the step in u: record a baseline before stepping")
    warnings = []
    after = u[k:]
    if np.any(np.abs(after - u1) > 0.1 * abs(du)):
        warnings.append("u is not a single clean step (it moves by more than 10 % of the step "
                        "after the step instant); the model assumes one step")
    if np.any(np.abs(u[:k] - u0) > 0.1 * abs(du)):
        warnings.append("u moves by more than 10 % of the step before the step instant")
    return _Step(k, float(t[k]), u0, du, warnings)


def _smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over ``window`` samples (odd), shrinking at the ends: no lag."""
    if window <= 1:
        return y.copy()
    h = window // 2
    c = np.concatenate(([0.0], np.cumsum(y)))
    i = np.arange(len(y))
    lo = np.maximum(i - h, 0)
    hi = np.minimum(i + h + 1, len(y))
    return (c[hi] - c[lo]) / (hi - lo)


def noise_std(y: np.ndarray) -> float:
    """Noise standard deviation from second differences (insensitive to smooth trends)."""
    if len(y) < 4:
        return 0.0
    d2 = np.diff(y, 2)
    # median absolute deviation of white noise's second difference: sigma * sqrt(6) * 0.6745
    return float(np.median(np.abs(d2 - np.median(d2))) / (0.6745 * math.sqrt(6.0)))


def _first_last_crossing(t: np.ndarray, z: np.ndarray, level: float) -> float:
    """Mid-point of the first upward and the last downward crossing of ``level`` (interpolated)."""
    above = z >= level
    if not above.any():
        raise ValueError(f"the response never reaches {100 * level:.1f} % of its final change")
    i = int(np.argmax(above))
    if i == 0:
        first = float(t[0])
    else:
        first = float(t[i - 1] + (level - z[i - 1]) / (z[i] - z[i - 1]) * (t[i] - t[i - 1]))
    below = np.flatnonzero(~above)
    j = int(below[-1]) if below.size else -1
    if j < i or j + 1 >= len(z):
        return first
    last = float(t[j] + (level - z[j]) / (z[j + 1] - z[j]) * (t[j + 1] - t[j]))
    return 0.5 * (first + last)


CROSSING_BAND = 0.15
"""Half-width, as a fraction of the change, of the data fitted around a level crossing."""


def _crossing(t: np.ndarray, z: np.ndarray, zs: np.ndarray, level: float) -> float:
    """Time at which the normalised rising response crosses ``level``.

    A first estimate from the smoothed data ``zs`` (mid-point of the first and last crossing,
    linear interpolation between samples) is refined by a quadratic least-squares fit of the
    raw data ``z`` over a time window centred on it, as wide as the response needs to move
    ``CROSSING_BAND`` of its change on the nearer side.  The fit averages the noise of every
    sample in the window; the quadratic term removes the curvature bias of a straight line, and
    the window's symmetry makes the odd (cubic) terms cancel at its centre.  The window is
    re-centred once on the refined estimate.  On clean, finely sampled data both estimates
    agree to interpolation accuracy.
    """
    rough = _first_last_crossing(t, zs, level)
    try:
        t_lo = _first_last_crossing(t, zs, level - CROSSING_BAND) if level > CROSSING_BAND \
            else float(t[0])
        t_hi = _first_last_crossing(t, zs, level + CROSSING_BAND)
    except ValueError:
        return rough
    h = min(rough - t_lo, t_hi - rough)
    est = rough
    for _ in range(2):
        sel = np.abs(t - est) <= h
        if sel.sum() < 7 or h <= 0.0:
            return est
        tt = t[sel] - est
        c2, c1, c0 = np.polyfit(tt, z[sel] - level, 2)
        if c1 <= 0.0:
            return est
        disc = c1 * c1 - 4.0 * c2 * c0
        if disc < 0.0:
            x = -c0 / c1
        else:
            x = (-2.0 * c0) / (c1 + math.sqrt(disc))   # the root nearest 0, numerically stable
        if not -h <= x <= h:
            return est
        est = float(est + x)
    return est


def _auto_window(sigma: float, change: float, n_after: int) -> int:
    """Moving-average length bringing the noise to 0.5 % of the change, at most 2 % of the record."""
    if sigma <= 0.0 or change == 0.0:
        return 1
    n = math.ceil((sigma / (0.005 * abs(change))) ** 2)
    n = min(n, max(1, n_after // 50))
    return n | 1  # odd


def step_response(model: ProcessModel, t, t_step: float, du: float, y0: float = 0.0) -> np.ndarray:
    """Exact response of ``model`` at times ``t`` to a step ``du`` at ``t_step`` from ``y0``."""
    t = np.asarray(t, dtype=float)
    s = np.clip(t - t_step - model.dead_time, 0.0, None)
    e = np.exp(-s / model.tau)
    if model.integrating:
        return y0 + model.gain * du * (s - model.tau * (1.0 - e))
    return y0 + model.gain * du * (1.0 - e)


def _quality(y: np.ndarray, yhat: np.ndarray, scale: float) -> tuple[float, float]:
    res = y - yhat
    nrmse = float(math.sqrt(np.mean(res * res)) / abs(scale)) if scale else float("inf")
    ss_tot = float(np.sum((y - np.mean(y)) ** 2))
    r2 = 1.0 - float(np.sum(res * res)) / ss_tot if ss_tot > 0 else float("nan")
    return nrmse, r2


def _least_squares(kind: str, t, y, t_step, du, y0, x0) -> tuple[float, float, float]:
    from scipy.optimize import least_squares

    k0, tau0, th0 = x0

    def resid(x):
        return step_response(ProcessModel(kind, x[0], x[1], x[2]), t, t_step, du, y0) - y

    # K keeps its sign; tau > 0; theta >= 0
    k_bounds = (-np.inf, -1e-12 * abs(k0)) if k0 < 0 else (1e-12 * abs(k0), np.inf)
    tau_min = 1e-6 * max(tau0, 1e-3)
    lo, hi = [k_bounds[0], tau_min, 0.0], [k_bounds[1], np.inf, np.inf]
    start = [k0, max(tau0, 2.0 * tau_min), max(th0, 0.0)]
    r = least_squares(resid, start, bounds=(lo, hi),
                      x_scale=[abs(k0), max(tau0, 1e-3), max(th0, tau0, 1e-3)])
    return float(r.x[0]), float(r.x[1]), float(r.x[2])


def _baseline(y: np.ndarray, k: int) -> tuple[float, float]:
    """Level before the step (mean of the pre-step samples) and their noise estimate."""
    pre = y[:k]
    return float(np.mean(pre)), noise_std(pre) if len(pre) >= 4 else 0.0


# --------------------------------------------------------------------------- FOPTD

def identify_fopdt(t, u, y, *, final_window: float = 0.1, smoothing: int | None = None,
                   refine: bool = False) -> IdentificationResult:
    """FOPTD model by Smith's two-point method (28.3 % / 63.2 %) from an open-loop step test.

    Args:
        t, u, y: time (s, strictly increasing), controller output and measurement (see the
            module docstring for the sample convention).  A baseline before the step and a
            settled end of record are needed.
        final_window: fraction of the post-step record, at its end, averaged for the final
            value (0 < final_window <= 0.5).
        smoothing: moving-average length in samples before the crossings are read; ``None``
            chooses one from the measured noise (1 on clean data), ``1`` disables smoothing.
            The average is centred, so it does not delay the response.
        refine: follow the two-point estimate with a least-squares fit of the exact FOPTD
            step response (``method`` then says so).

    Returns:
        :class:`IdentificationResult`; ``K`` is negative for a reverse-acting process.
    """
    t, u, y = _as_arrays(t, u, y)
    if not 0.0 < final_window <= 0.5:
        raise ValueError(f"final_window must be in (0, 0.5], got {final_window!r}")
    step = _find_step(t, u)
    warnings = list(step.warnings)
    k = step.k
    n_after = len(t) - k
    if n_after < MIN_SAMPLES:
        raise ValueError(f"too few samples after the step: {n_after}, need {MIN_SAMPLES}")
    y0, sigma_pre = _baseline(y, k)
    sigma = max(sigma_pre, noise_std(y[k:]))
    t_end = float(t[-1])
    t_win = t_end - final_window * (t_end - step.t_step)
    win = t >= t_win
    if win.sum() < 5:
        win = np.zeros(len(t), bool)
        win[-5:] = True
    y_final = float(np.mean(y[win]))
    dy = y_final - y0
    if dy == 0.0 or abs(dy) <= 3.0 * sigma / math.sqrt(win.sum()):
        raise ValueError(f"no response in y to the step in u (change {dy:.6g}, noise {sigma:.3g})")
    if abs(dy) < SNR_WARNING * sigma:
        warnings.append(f"step too small against noise: change {abs(dy):.4g} is "
                        f"{abs(dy) / sigma:.1f} noise standard deviations (< {SNR_WARNING:g})")
    if k < 5:
        warnings.append(f"only {k} samples before the step: the baseline is poorly known")
    # settling: drift over the final window, from a straight-line fit, against the change
    tw, yw = t[win], y[win]
    if len(tw) >= 3 and tw[-1] > tw[0]:
        slope = float(np.polyfit(tw - tw[0], yw, 1)[0])
        drift = slope * (tw[-1] - tw[0])
        if abs(drift) > 0.02 * abs(dy) + 3.0 * sigma / math.sqrt(len(tw)):
            warnings.append(f"response not settled: it still drifts by {100 * drift / abs(dy):.1f} "
                            f"% of its change over the final window; the gain and time constant "
                            f"are under-estimated")
    if smoothing is None:
        window = _auto_window(sigma, dy, n_after)
    else:
        if int(smoothing) != smoothing or smoothing < 1:
            raise ValueError(f"smoothing must be a whole number of samples >= 1, got {smoothing!r}")
        window = int(smoothing) | 1
    z = (y - y0) / dy                           # normalised: 0 before, 1 at the end, rising
    zs = (_smooth(y, window) - y0) / dy
    ta, za, zsa = t[k:], z[k:], zs[k:]
    t28 = _crossing(ta, za, zsa, 0.283) - step.t_step
    t63 = _crossing(ta, za, zsa, 0.632) - step.t_step
    tau = 1.5 * (t63 - t28)
    if tau <= 0.0:
        raise ValueError("the 28.3 % and 63.2 % points coincide: not a first-order-like response")
    theta = t63 - tau
    if theta < 0.0:
        warnings.append(f"two-point method gave a negative dead time ({theta:.4g}); set to 0 "
                        f"(the response is faster than an FOPTD at its start)")
        theta = 0.0
    gain = dy / step.du
    method = "Smith two-point (28.3 %/63.2 %)"
    if refine:
        gain, tau, theta = _least_squares("foptd", t, y, step.t_step, step.du, y0,
                                          (gain, tau, theta))
        method += " + least squares"
    model = FOPTD(gain, tau, theta)
    if t_end - step.t_step < theta + 4.0 * tau:
        warnings.append(f"record ends {t_end - step.t_step:.4g} after the step, less than "
                        f"theta + 4 tau = {theta + 4 * tau:.4g}: the final value is uncertain")
    yhat = step_response(model, t, step.t_step, step.du, y0)
    nrmse, r2 = _quality(y, yhat, dy)
    details = {"t_step": step.t_step, "u0": step.u0, "du": step.du, "y0": y0,
               "y_final": y_final, "dy": dy, "t28": t28, "t63": t63, "noise_std": sigma,
               "smoothing_samples": float(window)}
    return IdentificationResult(model, method, nrmse, r2, warnings, details)


# --------------------------------------------------------------------------- IFOPTD

IFOPTD_METHODS = ("least_squares", "derivative", "graphical")


def _velocity(t: np.ndarray, y: np.ndarray, width: float) -> np.ndarray:
    """``dy/dt`` at every sample by a local straight-line fit over ``width`` seconds.

    Computed on a uniform grid (the data are linearly interpolated onto it when the sampling
    is uneven) with a Savitzky-Golay derivative filter and interpolated back to ``t``.
    """
    from scipy.signal import savgol_filter

    dt = float(np.median(np.diff(t)))
    grid = np.arange(t[0], t[-1] + 0.5 * dt, dt)
    yg = np.interp(grid, t, y)
    w = max(3, int(round(width / dt)) | 1)
    w = min(w, (len(grid) - 1) | 1 if len(grid) % 2 == 0 else len(grid))
    vg = savgol_filter(yg, w, 1, deriv=1, delta=dt, mode="interp")
    return np.interp(t, grid, vg)


def identify_ifopdt(t, u, y, *, ramp_window: float = 0.3, method: str = "least_squares",
                    ) -> IdentificationResult:
    """IFOPTD model from an open-loop step test of an integrating process.

    Steps: a straight line fitted to the last ``ramp_window`` of the post-step record gives
    the slope ``K du`` and the time ``L = tau + theta`` at which it meets the baseline; the
    response at that instant, ``K du tau/e`` above the baseline, gives ``tau`` and
    ``theta = L - tau``; then (``method="least_squares"``, default) the exact IFOPTD step
    response is fitted to all post-step data starting from that estimate.

    ``method="derivative"`` (default) instead applies Smith's two-point method to the slope
    ``dy/dt`` of the response: the slope of an IFOPTD response to a step is the FOPTD step
    response ``K du (1 - e^{-t'/tau})`` with the same ``tau`` and ``theta``.  On eq 40 this
    reproduces the paper's eq 41 (the least-squares fit of the output gives a smaller ``tau``
    with the same ``tau + theta``; see ``docs/tuning-and-identification.md``).  The slope is
    taken by a local straight-line fit (Savitzky-Golay) over a window no wider than a fifth of
    the graphical ``tau``, chosen from the noise.

    A baseline drifting before the step (the output was not at the process's balance) is
    removed as a straight line when the drift is significant, with a warning.

    Args:
        t, u, y: see :func:`identify_fopdt`.
        ramp_window: fraction of the post-step record (at its end) taken as the final ramp.
        method: ``"derivative"``, ``"least_squares"`` or ``"graphical"``.
    """
    t, u, y = _as_arrays(t, u, y)
    if method not in IFOPTD_METHODS:
        raise ValueError(f"method must be one of {', '.join(IFOPTD_METHODS)}, got {method!r}")
    if not 0.0 < ramp_window <= 0.8:
        raise ValueError(f"ramp_window must be in (0, 0.8], got {ramp_window!r}")
    step = _find_step(t, u)
    warnings = list(step.warnings)
    k = step.k
    if len(t) - k < MIN_SAMPLES:
        raise ValueError(f"too few samples after the step: {len(t) - k}, need {MIN_SAMPLES}")
    y = y.copy()
    y0, sigma = _baseline(y, k)
    sigma = max(sigma, noise_std(y[k:]))
    if k >= 10 and t[k - 1] > t[0]:
        b_pre, a_pre = np.polyfit(t[:k] - step.t_step, y[:k], 1)
        span = t[k - 1] - t[0]
        # significant when the line moves more than 3 noise deviations of its mean over the baseline
        if abs(b_pre) * span > 3.0 * sigma * math.sqrt(12.0 / k) + 1e-12 * max(abs(a_pre), 1.0):
            y = y - b_pre * (t - step.t_step)
            y0 = float(a_pre)
            warnings.append(f"baseline drifts before the step ({b_pre:.4g} per time unit): "
                            f"removed as a straight line")
    t_end = float(t[-1])
    t_win = t_end - ramp_window * (t_end - step.t_step)
    win = t >= t_win
    tw, yw = t[win], y[win]
    if len(tw) < 5:
        raise ValueError("too few samples in the final ramp window; record longer")
    slope, intercept = np.polyfit(tw - step.t_step, yw, 1)
    slope = float(slope)
    rise = slope * (tw[-1] - tw[0])
    change = float(intercept + slope * (t_end - step.t_step)) - y0   # fitted change at the end
    # a ramp rises over the final window by at least ramp_window of the whole change
    if abs(rise) <= 3.0 * sigma or abs(rise) < 0.5 * ramp_window * abs(change):
        raise ValueError("no ramp in y after the step in u: the response levels off (a "
                         "self-regulating process: use fopdt) or the record is too short")
    # straightness: slopes of the two halves of the window
    half = len(tw) // 2
    if half >= 3:
        s1 = np.polyfit(tw[:half], yw[:half], 1)[0]
        s2 = np.polyfit(tw[half:], yw[half:], 1)[0]
        if abs(s2 - s1) > 0.05 * abs(slope):
            warnings.append(f"the final ramp is not yet straight (slope changes by "
                            f"{100 * abs(s2 - s1) / abs(slope):.1f} % across the window): "
                            f"record longer or the process is not integrating")
    if abs(change) < SNR_WARNING * sigma:
        warnings.append(f"step too small against noise: change {abs(change):.4g} is "
                        f"{abs(change) / sigma:.1f} noise standard deviations")
    gain = slope / step.du
    lag = (y0 - float(intercept)) / slope           # L = tau + theta, after the step
    if lag <= 0.0:
        raise ValueError(f"the final ramp meets the baseline {lag:.4g} after the step: "
                         f"not an integrator with lag and dead time")
    # response at t_step + L, read from the (smoothed) data
    window = _auto_window(sigma, change, len(t) - k)
    ys = _smooth(y, window)
    y_at_l = float(np.interp(step.t_step + lag, t, ys)) - y0
    tau = math.e * y_at_l / slope
    warn_tau = None
    if not 0.0 < tau < lag:
        warn_tau = (f"graphical tau ({tau:.4g}) outside (0, L = {lag:.4g}); started the fit "
                    f"from tau = L/10")
        tau = 0.1 * lag
    theta = lag - tau
    name = "IFOPTD asymptote + e^-1 point"
    if method == "least_squares":
        m = t >= step.t_step
        gain, tau, theta = _least_squares("ifoptd", t[m], y[m], step.t_step, step.du, y0,
                                          (gain, tau, theta))
        name += " + least squares"
    elif method == "derivative":
        # slope noise of a straight-line fit over w samples: sqrt(12) sigma / (dt w^1.5);
        # aim at 0.5 % of the ramp slope, no wider than tau/5
        dt = float(np.median(np.diff(t)))
        w = (math.sqrt(12.0) * sigma / (dt * 0.005 * abs(slope))) ** (2.0 / 3.0) if sigma else 3
        width = min(max(w, 3.0) * dt, 0.2 * tau)
        v = _velocity(t, y, width)
        sub = identify_fopdt(t, u, v)
        gain, tau, theta = sub.model.gain, sub.model.tau, sub.model.dead_time
        warnings += [f"slope response: {w_}" for w_ in sub.warnings]
        name = "Smith two-point on the slope dy/dt"
    if warn_tau:
        warnings.append(warn_tau)
    model = IFOPTD(gain, tau, theta)
    if t_end - step.t_step < model.dead_time + 5.0 * model.tau:
        warnings.append("record shorter than theta + 5 tau after the step: the ramp slope is "
                        "uncertain")
    yhat = step_response(model, t, step.t_step, step.du, y0)
    nrmse, r2 = _quality(y, yhat, change)
    details = {"t_step": step.t_step, "u0": step.u0, "du": step.du, "y0": y0,
               "ramp_slope": slope, "lag_L": lag, "y_at_L": y_at_l, "noise_std": sigma,
               "smoothing_samples": float(window)}
    return IdentificationResult(model, name, nrmse, r2, warnings, details)


def identify(t, u, y, kind: str, **options) -> IdentificationResult:
    """Dispatch on ``kind``: ``"fopdt"``/``"foptd"`` or ``"ifopdt"``/``"ifoptd"``."""
    k = KIND_ALIASES.get(str(kind).lower())
    if k is None:
        raise ValueError(f"kind must be one of fopdt, foptd, ifopdt, ifoptd, got {kind!r}")
    return identify_fopdt(t, u, y, **options) if k == "foptd" else identify_ifopdt(t, u, y, **options)


__all__ = ["IdentificationResult", "KIND_ALIASES", "identify", "identify_fopdt", "noise_std",
           "identify_ifopdt", "load_csv_columns", "load_step_csv", "step_response"]
