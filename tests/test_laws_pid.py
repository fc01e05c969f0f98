"""Plain PID (runtime.laws.pid): ISA/series settings, filtered derivative, back-calculation."""

from __future__ import annotations

import math

import pytest

from runtime.laws import create_law
from runtime.laws.pid import PID
from runtime.models import FOPTD
from sim_plant.plants import PAPER_PLANTS, lags
from tests.closed_loop import run_with_limit_change, simulate, step

TS = 0.1
DAHLIN_T2 = dict(form="series", kc=0.07, ti=1.5, td=5.25)   # Table 2 (series settings)


def pi_simc(model=FOPTD(1.0, 1.3, 5.68)):
    """SIMC PI for eq 37: Kc = tau/(K 2 theta), Ti = tau."""
    return PID(model, TS, kc=model.tau / (abs(model.gain) * 2 * model.dead_time), ti=model.tau)


def test_zero_offset_on_matched_plant_with_load():
    law = pi_simc()
    t, y, u = simulate(law, lags(1.0, [1.3], 5.68), TS, 300.0, step(0.0, 1.0),
                       load=step(150.0, 0.2))
    assert abs(y[1499] - 1.0) < 1e-6            # before the load
    assert abs(y[-1] - 1.0) < 1e-6              # load rejected
    assert abs(u[-1] - 0.8) < 1e-6              # the output carries the load


@pytest.mark.parametrize("plant, model, tuning", [
    ("eq36", FOPTD(1.0, 1.3, 5.68), dict(kc=1.3 / 11.36, ti=1.3)),
    ("eq38", FOPTD(1.0, 1.3, 10.68), DAHLIN_T2),
])
def test_stable_settling_on_paper_plants(plant, model, tuning):
    law = PID(model, TS, **tuning)
    t, y, u = simulate(law, PAPER_PLANTS[plant], TS, 600.0, step(0.0, 1.0),
                       load=step(300.0, 0.05))
    e = [1.0 - v for v in y]
    assert max(abs(v) for v in e[2500:3000]) < 1e-3      # settled before the load
    assert max(abs(v) for v in e[5500:]) < 1e-3          # and after it
    assert max(y) < 1.3                                   # no wild overshoot


def test_negative_gain_is_mirrored_exactly():
    pos = PID(FOPTD(2.0, 1.3, 5.68), TS, kc=0.06, ti=1.5, td=0.6)
    neg = PID(FOPTD(-2.0, 1.3, 5.68), TS, kc=0.06, ti=1.5, td=0.6)
    _, yp, up = simulate(pos, lags(2.0, [1.0, 0.5], 5.0), TS, 200.0, step(0.0, 1.0),
                         u_limits=(-0.6, 0.6))
    _, yn, un = simulate(neg, lags(-2.0, [1.0, 0.5], 5.0), TS, 200.0, step(0.0, 1.0),
                         u_limits=(-0.6, 0.6))
    assert yp == pytest.approx(yn, abs=1e-12)
    assert up == pytest.approx([-v for v in un], abs=1e-12)
    assert abs(yp[-1] - 1.0) < 1e-3


@pytest.mark.parametrize("form", ["isa", "series"])
def test_setpoint_step_first_move_is_proportional_only(form):
    law = PID(FOPTD(1.0, 1.5, 10.5), TS, kc=0.5, ti=1.5, td=5.25, b=0.7, form=form)
    law.initialize(0.0, 0.0, 0.0)
    u = law.update(2.0, 0.0)
    assert u == pytest.approx(law.kp * 0.7 * 2.0, rel=1e-12)   # no integral, no kick
    assert abs(u) <= law.kc * 0.7 * 2.0 * (law.kp / law.kc) + 1e-12
    kicked = PID(FOPTD(1.0, 1.5, 10.5), TS, kc=0.5, ti=1.5, td=5.25, b=0.7, c=1.0, form=form)
    kicked.initialize(0.0, 0.0, 0.0)
    assert kicked.update(2.0, 0.0) > u + 1.0                     # c = 1 would kick


def test_series_settings_are_converted_exactly_filter_included():
    law = PID(FOPTD(1.0, 1.5, 10.5), TS, **DAHLIN_T2)
    kc, ti, td, tf = 0.07, 1.5, 5.25, 5.25 / 10
    for w in (1e-3, 0.05, 0.3, 1.0, 7.0, 100.0):
        s = 1j * w
        series = kc * (1 + 1 / (ti * s)) * (1 + td * s) / (1 + tf * s)
        parallel = law.kp + law.ki / s + law.kd * s / (law.tf * s + 1)
        assert abs(series - parallel) <= 1e-12 * abs(series)


def test_derivative_on_pv_is_filtered_and_bounded():
    law = PID(FOPTD(1.0, 1.5, 10.5), 0.01, kc=1.0, ti=math.inf, td=5.0, n=10)
    law.initialize(0.0, 0.0, 0.0)
    u1 = law.update(0.0, 1.0)            # PV step of 1: P = -1, D = -N Kc = -10
    assert u1 == pytest.approx(-1.0 - 10.0, rel=1e-12)
    u2 = law.update(0.0, 1.0)
    assert u2 == pytest.approx(-1.0 - 10.0 * math.exp(-0.01 / 0.5), rel=1e-12)


def test_p_only_leaves_the_textbook_offset():
    law = PID(FOPTD(2.0, 1.0, 1.0), TS, kc=0.4)       # ti None: P only
    _, y, _ = simulate(law, lags(2.0, [1.0], 1.0), TS, 100.0, step(0.0, 1.0))
    assert y[-1] == pytest.approx(0.8 / 1.8, rel=1e-9)    # K Kc/(1 + K Kc)


@pytest.mark.parametrize("kw", [
    dict(kc=0.3, ti=2.0), dict(kc=0.3, ti=2.0, td=1.0, b=0.5), DAHLIN_T2, dict(kc=0.3),
    dict(kc=0.3, td=1.0, form="series"),
])
def test_initialize_then_update_returns_u(kw):
    law = PID(FOPTD(-1.5, 1.5, 10.5), TS, **kw)
    for _ in range(5):
        law.update(1.0, 0.3)
    law.initialize(2.0, 1.1, 0.37)
    assert law.update(2.0, 1.1) == pytest.approx(0.37, abs=1e-9)
    assert law.transfer_bias == 0.0


def test_initialize_is_a_steady_state_at_zero_error():
    law = PID(FOPTD(1.0, 1.5, 10.5), TS, **DAHLIN_T2)
    law.initialize(1.0, 1.0, 0.6)
    assert [law.update(1.0, 1.0) for _ in range(20)] == pytest.approx([0.6] * 20, abs=1e-12)


def _saturation_run(use_track, tracking_time=None):
    # SP 1 needs u = 1; the output is held at 0.8 for 150 s (e = 0.2 all along), then freed
    law = PID(FOPTD(1.0, 1.3, 5.68), TS, kc=0.1144, ti=1.3, tracking_time=tracking_time)
    ys, _ = run_with_limit_change(law, PAPER_PLANTS["eq36"], 1.0, 0.8, 3.0, 150.0, 400.0,
                                  use_track)
    return ys


def test_back_calculation_bounds_windup_and_recovers():
    y_t = _saturation_run(True)
    y_n = _saturation_run(False)
    over_t = max(y_t[1500:]) - 1.0
    over_n = max(y_n[1500:]) - 1.0
    assert over_t < 0.05                  # with track: recovery without a windup overshoot
    assert over_n > 4 * max(over_t, 0.05)  # without: visibly worse
    assert abs(y_t[-1] - 1.0) < 1e-3


def test_tracking_time_gives_intermediate_windup():
    y_fast = _saturation_run(True)
    y_slow = _saturation_run(True, tracking_time=20.0)
    y_none = _saturation_run(False)
    peak = [max(y[1500:]) for y in (y_fast, y_slow, y_none)]
    assert peak[0] < peak[1] < peak[2]


def test_deterministic():
    runs = [simulate(PID(FOPTD(1.0, 1.3, 10.68), TS, **DAHLIN_T2), PAPER_PLANTS["eq38"], TS,
                     120.0, step(0.0, 1.0), u_limits=(-0.5, 1.2)) for _ in range(2)]
    assert runs[0] == runs[1]


@pytest.mark.parametrize("kw, name", [
    (dict(kc=0.0), "kc"), (dict(kc=-0.2), "kc"), (dict(kc=math.nan), "kc"),
    (dict(kc=0.2, ti=0.0), "ti"), (dict(kc=0.2, ti=-1.0), "ti"),
    (dict(kc=0.2, td=-1.0), "td"), (dict(kc=0.2, td=1.0, n=0.0), "n"),
    (dict(kc=0.2, td=1.0, n=math.inf), "n"), (dict(kc=0.2, b=-0.1), "b"),
    (dict(kc=0.2, c=-1.0), "c"), (dict(kc=0.2, form="parallel"), "form"),
    (dict(kc=0.2, tracking_time=0.0), "tracking_time"),
])
def test_invalid_parameters_name_the_parameter(kw, name):
    with pytest.raises(ValueError, match=name):
        PID(FOPTD(1.0, 1.0, 1.0), TS, **kw)


@pytest.mark.parametrize("kw", [dict(kc=0.03, ti=1.3), dict(kc=0.03, ti=1.3, td=0.4),
                                dict(kc=0.04, ti=2.0, td=0.4, form="series")])
def test_iae_of_a_monotone_setpoint_step_is_du_over_integral_gain(kw):
    """IAE = (change of output)/(integral gain), whatever P and D are (docs/paper-notes.md,
    'Integral check')."""
    k = 2.0
    law = PID(FOPTD(k, 1.3, 5.68), TS, **kw)
    dr = 0.5
    _, y, u = simulate(law, lags(k, [1.0, 0.3], 5.0), TS, 800.0, step(0.0, dr))
    e = [dr - v for v in y]
    assert min(e) >= -1e-9                                # monotone: |e| = e
    iae = TS * sum(e[:-1]) + TS * (dr - 0.0)              # the error at t=0 is dr (y = 0)
    du = u[-1] - 0.0
    assert du == pytest.approx(dr / k, rel=1e-6)
    assert iae == pytest.approx(du / law.ki, rel=1e-5)


def test_registry_builds_the_pid():
    law = create_law("pid", FOPTD(1.0, 1.3, 5.68), TS, kc=0.2, ti=1.3)
    assert isinstance(law, PID) and law.describe()["kind"] == "pid"
