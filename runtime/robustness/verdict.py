"""The stability verdict of a cell, from the error at the end of its run.

Criterion (applied to ``e = r - y``, the true process output, over the last window of the
run: the load window when there is a load step, else the set-point window):

1. the window's last half is split into two equal segments, ``A`` (earlier) and ``B``
   (the last quarter of the window); per segment the *swing* is ``max(e) - min(e)`` and the
   *level* is ``mean(e)``;
2. ``converged``: ``B``'s swing and ``|level|`` are both within the band (the error has
   stopped moving, at the set point);
3. ``growing``: ``B``'s swing exceeds the band and ``A``'s by more than
   :data:`ENVELOPE_TOLERANCE` (a growing oscillation), or the level runs away from the set
   point (``|level_B| > |level_A| + band + 0.5 swing_B``: a drift, such as an integrating
   plant the output limits cannot hold; a ramp moves its level by its whole swing, while an
   oscillation's segment mean wanders by a fraction of its swing), or the run diverged
   (stopped, see :mod:`.cell`);
4. ``limit_cycle``: ``B``'s swing exceeds the band and is within
   :data:`ENVELOPE_TOLERANCE` of ``A``'s (a sustained oscillation, e.g. against an output
   limit or a dead band);
5. ``decaying``: otherwise (still moving, but towards rest: the swing shrinks by more than
   the tolerance, or the error approaches an offset or the set point without oscillating).

``converged`` and ``decaying`` are *stable*. The band is :data:`BAND_FRACTION` of the
set-point step (PV units), at least :data:`NOISE_BANDS` measurement-noise standard deviations.
The segments must be several oscillation periods long for the envelope comparison to mean
something: the run length (``--duration``) sets that.
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np

ENVELOPE_TOLERANCE = 0.05
"""Relative change of the swing from segment A to B below which an oscillation is called
sustained (a limit cycle) rather than growing or decaying."""

DRIFT_SWING = 0.5
"""A level change counts as a drift only beyond this fraction of the last segment's swing."""

BAND_FRACTION = 0.02
"""The band, as a fraction of the set-point step (the settling band of :mod:`runtime.metrics`)."""

NOISE_BANDS = 4.0
"""With measurement noise of standard deviation ``sd`` the band is at least ``4 sd``."""

STABLE = ("converged", "decaying")
VERDICTS = ("converged", "decaying", "limit_cycle", "growing")


@dataclass(frozen=True)
class Verdict:
    """``verdict`` one of :data:`VERDICTS`; ``swing_ratio`` B's swing over A's (``None`` when
    A's is 0); ``swing`` B's swing and ``level`` B's mean error (PV units); ``band`` the band
    used (PV units)."""

    verdict: str
    swing_ratio: float | None
    swing: float
    level: float | None
    band: float

    @property
    def stable(self) -> bool:
        return self.verdict in STABLE

    def to_dict(self) -> dict:
        return {"verdict": self.verdict, "stable": self.stable, "swing_ratio": self.swing_ratio,
                "final_swing": self.swing if math.isfinite(self.swing) else None, "final_level": self.level, "band": self.band}


def band_for(sp_step: float, noise_sd: float = 0.0) -> float:
    """The verdict's band (PV units) for a set-point step and a measurement noise SD."""
    return max(BAND_FRACTION * abs(sp_step), NOISE_BANDS * noise_sd)


def verdict(e, band: float) -> Verdict:
    """The verdict for the error samples ``e`` of the last window (see the module docstring);
    ``ValueError`` for fewer than 4 samples or a non-finite sample."""
    e = np.asarray(e, dtype=float).reshape(-1)
    if e.size < 4:
        raise ValueError(f"the verdict needs at least 4 samples of the last window, got {e.size}")
    if not np.all(np.isfinite(e)):
        raise ValueError("the verdict needs finite error samples")
    m = e.size // 4
    a, b = e[e.size - 2 * m:e.size - m], e[e.size - m:]
    swing_a, swing_b = float(a.max() - a.min()), float(b.max() - b.min())
    level_a, level_b = float(a.mean()), float(b.mean())
    ratio = None if swing_a == 0.0 else swing_b / swing_a
    if swing_b <= band and abs(level_b) <= band:
        v = "converged"
    elif abs(level_b) > abs(level_a) + band + DRIFT_SWING * swing_b:
        v = "growing"
    elif swing_b > band and (ratio is None or ratio > 1.0 + ENVELOPE_TOLERANCE):
        v = "growing"
    elif swing_b > band and ratio >= 1.0 - ENVELOPE_TOLERANCE:
        v = "limit_cycle"
    else:
        v = "decaying"
    return Verdict(v, ratio, swing_b, level_b, band)


def diverged(band: float) -> Verdict:
    """The verdict of a run stopped for divergence."""
    return Verdict("growing", None, math.inf, None, band)


__all__ = ["BAND_FRACTION", "DRIFT_SWING", "ENVELOPE_TOLERANCE", "NOISE_BANDS", "STABLE", "VERDICTS", "Verdict",
           "band_for", "diverged", "verdict"]
