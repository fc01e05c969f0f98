"""The stability verdict on constructed error signals: each case can fail."""

import numpy as np
import pytest

from runtime.robustness.verdict import ENVELOPE_TOLERANCE, band_for, verdict

T = np.arange(0.0, 400.0, 0.05)
BAND = band_for(1.0)            # 0.02 for a unit set-point step


def test_growing_envelope_is_growing():
    e = 0.1 * np.exp(0.004 * T) * np.sin(2 * np.pi * T / 20.0)
    v = verdict(e, BAND)
    assert v.verdict == "growing" and not v.stable
    assert v.swing_ratio > 1.0 + ENVELOPE_TOLERANCE


def test_sustained_oscillation_is_a_limit_cycle():
    e = 0.3 * np.sin(2 * np.pi * T / 20.0)
    v = verdict(e, BAND)
    assert v.verdict == "limit_cycle" and not v.stable
    assert abs(v.swing_ratio - 1.0) < ENVELOPE_TOLERANCE


def test_decayed_oscillation_is_converged():
    e = np.exp(-T / 20.0) * np.sin(2 * np.pi * T / 20.0)
    v = verdict(e, BAND)
    assert v.verdict == "converged" and v.stable
    assert v.swing <= BAND


def test_slowly_decaying_oscillation_is_decaying_not_converged():
    e = np.exp(-T / 300.0) * np.sin(2 * np.pi * T / 20.0)
    v = verdict(e, BAND)
    assert v.verdict == "decaying" and v.stable
    assert v.swing > BAND and v.swing_ratio < 1.0 - ENVELOPE_TOLERANCE


def test_large_oscillation_whose_segment_means_differ_is_not_a_drift():
    # 2.6 periods per segment: the segment means differ by a fraction of the swing
    e = 2.0 * np.sin(2 * np.pi * T / 38.5) + 0.05
    v = verdict(e, BAND)
    assert v.verdict == "limit_cycle"


def test_error_drifting_away_is_growing():
    e = 0.01 * T           # an integrating plant the output cannot hold
    assert verdict(e, BAND).verdict == "growing"


def test_constant_offset_outside_the_band_is_not_converged():
    e = np.full(T.size, 0.5)          # stable, but not at the set point
    v = verdict(e, BAND)
    assert v.verdict == "decaying" and v.level == pytest.approx(0.5)


def test_noise_widens_the_band():
    assert band_for(1.0, 0.1) == pytest.approx(0.4)
    assert band_for(-2.0) == pytest.approx(0.04)


def test_too_few_or_non_finite_samples_are_refused():
    with pytest.raises(ValueError, match="at least 4 samples"):
        verdict([0.0, 0.1, 0.2], BAND)
    with pytest.raises(ValueError, match="finite"):
        verdict([0.0, 0.1, float("nan"), 0.2, 0.3], BAND)
