"""Factor lists (text in, precise errors) and the scaling of a true plant."""

import numpy as np
import pytest

from runtime.robustness.grid import GridError, cells, parse_factors
from runtime.robustness.mismatch import scaled_plant
from sim_plant.plants import LTIPlant, lags


def test_lists_and_ranges():
    assert parse_factors("gain", "0.8, 1,1.25") == (0.8, 1.0, 1.25)
    assert parse_factors("tau", "0.5:1.5:5") == (0.5, 0.75, 1.0, 1.25, 1.5)
    assert parse_factors("tau", "1:2:2") == (1.0, 2.0)
    assert cells((1.0, 2.0), (1.0,), (3.0, 4.0)) == [(1.0, 1.0, 3.0), (1.0, 1.0, 4.0),
                                                    (2.0, 1.0, 3.0), (2.0, 1.0, 4.0)]


@pytest.mark.parametrize("text, message", [
    ("", "empty factor list"),
    ("0.8,,1", "'' in '0.8,,1' is not a number"),
    ("0.8,x", "'x' in '0.8,x' is not a number"),
    ("0.8,-1", "factor '-1' in '0.8,-1' must be a finite number > 0"),
    ("0,1", "factor '0' in '0,1' must be a finite number > 0"),
    ("inf", "must be a finite number > 0"),
    ("1:2", "must be lo:hi:n (3 parts, got 2)"),
    ("1:2:1", "n in '1:2:1' must be between 2 and 1000, got 1"),
    ("1:2:2.5", "n '2.5' in '1:2:2.5' must be a whole number"),
    ("2:1:3", "range '2:1:3' needs lo < hi"),
    ("1,1.2,1", "factor 1 is given twice"),
])
def test_bad_lists_name_the_axis_and_the_part(text, message):
    with pytest.raises(GridError) as err:
        parse_factors("--dead-time-error", text)
    assert str(err.value).startswith("--dead-time-error: ")
    assert message in str(err.value)


def test_foptd_scaled_is_the_foptd_with_scaled_parameters():
    tf = scaled_plant(lags(2.0, [3.0], 4.0), gain=1.5, tau=2.0, dead_time=1.2)
    want = lags(3.0, [6.0], 4.8)
    assert tf.dead_time == pytest.approx(want.dead_time)
    # same transfer function: num/den proportional with the same normalisation
    np.testing.assert_allclose(np.array(tf.num) / tf.den[-1], np.array(want.num) / want.den[-1])
    np.testing.assert_allclose(np.array(tf.den) / tf.den[-1], np.array(want.den) / want.den[-1])


def test_time_factor_keeps_the_integrator_gain():
    base = lags(1.0, [1.0, 0.5], 2.0, integrator=True)
    tf = scaled_plant(base, tau=2.0)
    want = lags(1.0, [2.0, 1.0], 2.0, integrator=True)
    a, b = LTIPlant(tf, 0.1), LTIPlant(want, 0.1)
    ya = [a.step(1.0) for _ in range(600)]
    yb = [b.step(1.0) for _ in range(600)]
    np.testing.assert_allclose(ya, yb, rtol=1e-9, atol=1e-12)
    # the slope at the end is the velocity gain 1 (not 1/2 or 2)
    assert (ya[-1] - ya[-11]) / 1.0 == pytest.approx(1.0, rel=1e-3)


def test_unit_factors_change_nothing_and_bad_factors_are_refused():
    base = lags(1.0, [1.0, 0.5, 0.25, 0.125], 5.0)
    assert scaled_plant(base) == base
    with pytest.raises(ValueError, match="tau factor must be > 0"):
        scaled_plant(base, tau=0.0)
