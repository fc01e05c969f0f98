"""Exact ZOH models: against analytic step responses, with whole and fractional dead times."""

from __future__ import annotations

import math

import pytest

from runtime.models import (
    FOPTD,
    IFOPTD,
    DelayLine,
    IntegratingLagZOH,
    LagZOH,
    make_lag,
    split_dead_time,
)
from sim_plant.plants import LTIPlant, lags


def lag_step(t, k, tau, theta):
    return 0.0 if t <= theta else k * (1.0 - math.exp(-(t - theta) / tau))


def int_lag_step(t, k, tau, theta):
    s = t - theta
    return 0.0 if s <= 0 else k * (s - tau * (1.0 - math.exp(-s / tau)))


@pytest.mark.parametrize("theta", [0.0, 0.3, 0.25, 1.0, 5.68, 0.01])
def test_lag_step_response_is_exact_at_the_samples(theta):
    ts, k, tau = 0.1, 2.5, 1.3
    m = LagZOH(k, tau, ts, theta)
    for n in range(1, 120):
        assert m.step(1.0) == pytest.approx(lag_step(n * ts, k, tau, theta), abs=1e-12)


@pytest.mark.parametrize("theta", [0.0, 0.35, 2.0, 20.64])
def test_integrating_lag_step_response_is_exact_at_the_samples(theta):
    ts, k, tau = 0.2, -0.7, 1.28
    m = IntegratingLagZOH(k, tau, ts, theta)
    for n in range(1, 200):
        y = m.step(1.0)
        assert y == pytest.approx(int_lag_step(n * ts, k, tau, theta), abs=1e-10)


@pytest.mark.parametrize("theta", [0.0, 0.33, 3.0])
@pytest.mark.parametrize("integrating", [False, True])
def test_models_agree_with_the_state_space_plant_for_any_input(theta, integrating):
    ts = 0.1
    plant = LTIPlant(lags(1.7, [0.9], theta, integrator=integrating), ts)
    model = make_lag(IFOPTD(1.7, 0.9, theta) if integrating else FOPTD(1.7, 0.9, theta), ts, True)
    for k in range(300):
        u = math.sin(0.07 * k) + (0.5 if k % 37 < 5 else 0.0)
        assert model.step(u) == pytest.approx(plant.step(u), abs=1e-9)


def test_split_dead_time_rounds_float_noise_to_whole_samples():
    assert split_dead_time(5.0, 0.1) == (50, 0.0)
    assert split_dead_time(0.3, 0.1) == (3, 0.0)
    d, f = split_dead_time(5.68, 0.05)
    assert d == 113 and f == pytest.approx(0.6)


def test_delay_line():
    line = DelayLine(3, fill=9.0)
    out = [line.pop_push(float(i)) for i in range(6)]
    assert out == [9.0, 9.0, 9.0, 0.0, 1.0, 2.0]
    assert line.snapshot() == [3.0, 4.0, 5.0]
    assert DelayLine(0).pop_push(4.0) == 4.0


def test_set_steady_is_a_fixed_point():
    m = LagZOH(2.0, 1.0, 0.1, 0.55)
    m.set_steady(0.4)
    for _ in range(50):
        assert m.step(0.4) == pytest.approx(0.8, abs=1e-15)


@pytest.mark.parametrize("theta", [0.0, 0.3, 0.33, 5.68])
@pytest.mark.parametrize("integrating", [False, True])
def test_y_free_is_the_delay_free_model_to_the_last_bit(theta, integrating):
    """``y_free`` (and ``v_free``) of a model with dead time step exactly as the same model
    without it: the laws read the Smith predictor's two copies from one object."""
    cls = IntegratingLagZOH if integrating else LagZOH
    both, free = cls(-1.7, 0.9, 0.1, theta), cls(-1.7, 0.9, 0.1)
    if integrating:
        both.set_state(0.2, 0.05, 0.4, y_free=-0.3)
        free.set_state(-0.3, 0.05, 0.0)
    else:
        both.set_state(0.2, 0.4, y_free=-0.3)
        free.set_state(-0.3, 0.0)
    for k in range(200):
        u = math.sin(0.07 * k) + (0.5 if k % 37 < 5 else 0.0)
        both.step(u)
        assert both.y_free.hex() == free.step(u).hex()
        if integrating:
            assert both.v_free.hex() == free.v_free.hex()


def test_mm99_integrator_y_free_is_the_delay_free_integrator():
    from runtime.laws.mm99 import DelayedIntegratorZOH

    both, free = DelayedIntegratorZOH(0.8, 0.1, 2.06), DelayedIntegratorZOH(0.8, 0.1)
    both.set_state(1.0, 0.3, y_free=0.25)
    free.set_state(0.25, 0.0)
    for k in range(100):
        u = math.cos(0.11 * k)
        both.step(u)
        assert both.y_free.hex() == free.step(u).hex()
