"""Metrics against signals whose integrals and features are known in closed form."""

import math

import numpy as np
import pytest

from runtime.metrics import (
    SETTLING_FRACTION,
    crossings,
    iae,
    integral,
    ise,
    loop_metrics,
    overshoot,
    phase_metrics,
    rise_time,
    settling_time,
    total_variation,
)

TS = 0.001


def first_order(delta=2.0, tau=1.5, t_end=40.0):
    t = np.arange(0.0, t_end, TS)
    y = delta * (1.0 - np.exp(-t / tau))
    return t, np.full_like(t, delta), y


def test_first_order_step_iae_ise():
    delta, tau = 2.0, 1.5
    t, r, y = first_order(delta, tau)
    e = r - y
    assert iae(t, e) == pytest.approx(tau * delta, rel=1e-5)          # int D e^{-t/tau}
    assert ise(t, e) == pytest.approx(tau * delta**2 / 2.0, rel=1e-5)  # int D^2 e^{-2t/tau}
    assert integral(t, e) == pytest.approx(iae(t, e))


def test_first_order_step_settling_and_overshoot():
    delta, tau = 2.0, 1.5
    t, r, y = first_order(delta, tau)
    assert overshoot(y, 0.0, delta) == 0.0
    ts = settling_time(t, r - y, SETTLING_FRACTION * delta)
    assert ts == pytest.approx(tau * math.log(1.0 / SETTLING_FRACTION), abs=2 * TS)
    # a negative step is measured the same way
    assert settling_time(t, y - r, SETTLING_FRACTION * delta) == pytest.approx(ts)


def test_first_order_rise_time():
    delta, tau = 2.0, 1.5
    t, r, y = first_order(delta, tau)
    assert rise_time(t, y, 0.0, delta) == pytest.approx(tau * math.log(9.0), abs=1e-6)
    assert rise_time(t, -y, 0.0, -delta) == pytest.approx(tau * math.log(9.0), abs=1e-6)
    assert rise_time(t, 0.5 * y, 0.0, delta) is None     # never reaches 90 %


def test_second_order_overshoot_matches_formula():
    zeta, wn = 0.3, 2.0
    t = np.arange(0.0, 30.0, TS)
    wd = wn * math.sqrt(1 - zeta**2)
    phi = math.acos(zeta)
    y = 1 - np.exp(-zeta * wn * t) * np.sin(wd * t + phi) / math.sqrt(1 - zeta**2)
    expected = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    assert overshoot(y, 0.0, 1.0) == pytest.approx(expected, rel=1e-4)
    assert overshoot(-y, 0.0, -1.0) == pytest.approx(expected, rel=1e-4)
    # the error changes sign: IAE exceeds |int e|, and int e = 2 zeta / wn for this system
    e = 1 - y
    assert integral(t, e) == pytest.approx(2 * zeta / wn, rel=1e-4)
    assert iae(t, e) > integral(t, e) * 1.5


def test_crossings_count_damped_oscillation_with_hysteresis():
    t = np.arange(0.0, 20.0, 0.001)
    e = np.exp(-0.2 * t) * np.cos(math.pi * t)    # sign change every 1 s, decaying
    band = 0.5 * math.exp(-0.2 * 5.0)
    # extrema at t = n with |e| ~ exp(-0.2 n): those above the band are n = 0 .. floor(t_band),
    # and each one after the first is a counted sign change
    t_band = math.log(1.0 / band) / 0.2           # 8.47
    assert crossings(e, band) == math.floor(t_band)
    assert crossings(np.exp(-t), 0.01) == 0
    assert crossings(1e-3 * np.sin(50 * t), 0.01) == 0   # chatter inside the band is ignored


def test_overshoot_rejects_zero_step():
    with pytest.raises(ValueError, match="non-zero"):
        overshoot([0.0, 1.0], 1.0, 1.0)


def test_settling_time_edge_cases():
    t = np.arange(0.0, 1.0, 0.1)
    assert settling_time(t, np.zeros_like(t), 0.01) == 0.0
    e = np.zeros_like(t)
    e[-1] = 1.0
    assert settling_time(t, e, 0.01) is None
    e = np.zeros_like(t)
    e[3] = 1.0
    assert settling_time(t, e, 0.01, t_start=0.0) == pytest.approx(0.4)
    with pytest.raises(ValueError, match="band"):
        settling_time(t, e, -1.0)


def test_total_variation():
    t = np.arange(0.0, 2 * math.pi, 1e-4)
    assert total_variation(3.0 * np.sin(t)) == pytest.approx(12.0, rel=1e-4)
    assert total_variation([1.0, 1.0, 1.0], u_initial=0.0) == 1.0
    assert total_variation([2.0]) == 0.0


def test_phase_metrics_flags_growing_oscillation():
    t = np.arange(0.0, 100.0, 0.01)
    zeros = np.zeros_like(t)
    grow = phase_metrics(t, zeros, np.exp(0.05 * t) * np.sin(t), zeros, 0.0, 100.0, phase="load")
    decay = phase_metrics(t, zeros, np.exp(-0.05 * t) * np.sin(t), zeros, 0.0, 100.0,
                          phase="load")
    assert grow.growing and not decay.growing
    assert grow.envelope_ratio > 1.0 > decay.envelope_ratio
    assert decay.settling_band == pytest.approx(SETTLING_FRACTION * decay.peak_error)


def test_loop_metrics_windows_add_up_and_to_dict():
    tau, k, load = 1.0, 1.0, 0.5
    t = np.arange(0.0, 40.0, TS)
    # unit SP step at 0 (first-order), then a load at 20 rejected as e = -L s e^{-s/tau}/tau
    # (s = t - 20), whose integral is -L tau: e = exp(-t) on the first window
    s = np.maximum(t - 20.0, 0.0)
    y = np.where(t < 20.0, 1 - np.exp(-t / tau), 1 + k * load * s * np.exp(-s / tau) / tau)
    r = np.ones_like(t)
    u = np.where(t < 20.0, 1.0, 1.0 - load)
    m = loop_metrics(t, r, y, u, sp_time=0.0, sp_step=1.0, load_time=20.0)
    assert m.setpoint.iae == pytest.approx(tau, rel=1e-4)
    assert m.load.iae == pytest.approx(k * load * tau, rel=1e-3)
    assert m.load.integral_error == pytest.approx(-k * load * tau, rel=1e-3)
    assert m.setpoint.integral_error + m.load.integral_error == pytest.approx(integral(t, r - y))
    assert m.setpoint.total_variation_u == 1.0   # the initial kick from rest
    assert m.load.total_variation_u == pytest.approx(load)
    assert m.setpoint.monotone and m.load.monotone
    d = m.to_dict()
    assert set(d) == {"setpoint", "load", "growing"}
    assert d["setpoint"]["overshoot_pct"] == 0.0 and d["load"]["overshoot_pct"] is None
    assert d["growing"] is False


def test_phase_metrics_validates():
    t = np.arange(0.0, 1.0, 0.1)
    z = np.zeros_like(t)
    with pytest.raises(ValueError, match="phase"):
        phase_metrics(t, z, z, z, 0.0, 1.0, phase="other")
    with pytest.raises(ValueError, match="step"):
        phase_metrics(t, z, z, z, 0.0, 1.0, phase="setpoint")
    with pytest.raises(ValueError, match="fewer than 2"):
        phase_metrics(t, z, z, z, 5.0, 6.0, phase="load")
    with pytest.raises(ValueError, match="equal lengths"):
        iae(t, z[:-1])


def test_phase_metrics_refuses_a_window_with_a_nan_sample_by_its_time():
    t = np.arange(0.0, 10.0, 0.5)
    r = np.ones_like(t)
    y = 1.0 - np.exp(-t)
    y[2] = math.nan                     # no good reading at t = 1 s
    with pytest.raises(ValueError, match=r"t=1 s is not finite .*1 such sample"):
        phase_metrics(t, r, y, np.zeros_like(t), 0.0, 10.0, phase="load")
    # the same window without the bad sample is measured
    ok = np.isfinite(y)
    m = phase_metrics(t[ok], r[ok], y[ok], np.zeros_like(t)[ok], 0.0, 10.0, phase="load")
    assert math.isfinite(m.settling_band) and m.iae > 0
