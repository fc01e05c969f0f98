"""The paper's three SMC laws: IM-SMC, TDSMC, SPSMC (eqs 10-35)."""

from __future__ import annotations

import math

import pytest

from runtime.laws import create_law
from runtime.laws.base import sat
from runtime.laws.imsmc import IMSMC
from runtime.laws.spsmc import SPSMC
from runtime.laws.tdsmc import TDSMC
from runtime.models import FOPTD, IFOPTD
from sim_plant.plants import PAPER_PLANTS, lags
from tests.closed_loop import simulate, step

TS = 0.05

# Tables 1-3 (TDSMC with the eq-23/24 values, docs/paper-notes.md, 'Table 2')
IMSMC_T1 = dict(lam=0.10, kd=0.90, delta=0.69)
TDSMC_T2 = dict(ks=1.07, kd=0.145, delta=0.695)
SPSMC_T3 = dict(lam1=1.172, lam0=0.172, kd=0.09, delta=0.139, ko=0.033, tau_d=8.77)


def imsmc(k=1.0, tau=1.3, theta=5.68, **kw):
    return IMSMC(FOPTD(k, tau, theta), TS, **{**IMSMC_T1, **kw})


def tdsmc(k=1.0, tau=1.3, theta=10.68, **kw):
    return TDSMC(FOPTD(k, tau, theta), TS, **{**TDSMC_T2, **kw})


def spsmc(k=1.0, tau=1.28, theta=20.64, **kw):
    return SPSMC(IFOPTD(k, tau, theta), TS, **{**SPSMC_T3, **kw})


FACTORIES = {"imsmc": imsmc, "tdsmc": tdsmc, "spsmc": spsmc}


def matched_plant(name, k=1.0):
    law = FACTORIES[name](k=k)
    m = law.model
    return law, lags(m.gain, [m.tau], m.dead_time, integrator=m.integrating)


# -- steady state --------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["imsmc", "tdsmc"])
def test_zero_offset_matched_model_setpoint_and_load(name):
    law, plant = matched_plant(name)
    t, y, u = simulate(law, plant, TS, 400.0, step(0.0, 1.0), load=step(200.0, 0.2))
    i_before = int(199.0 / TS)
    assert y[i_before] == pytest.approx(1.0, abs=1e-6)
    assert y[-1] == pytest.approx(1.0, abs=1e-6)
    assert u[-1] == pytest.approx(1.0 - 0.2, abs=1e-6)   # the output cancels the load


def test_spsmc_rejects_constant_load_on_integrating_plant_without_offset():
    law, plant = matched_plant("spsmc")
    t, y, u = simulate(law, plant, TS, 900.0, step(0.0, 1.0), load=step(70.0, -0.1))
    assert y[-1] == pytest.approx(1.0, abs=1e-4)
    assert u[-1] == pytest.approx(0.1, abs=1e-4)         # u + load = 0 on an integrator


def test_spsmc_literal_reading_leaves_the_predicted_offset_under_load():
    # docs/paper-notes.md, 'Error reading': without e_m in the SMC's error the output
    # settles at r + d/Ko.
    law = spsmc(error_reading="literal")
    plant = lags(1.0, [1.28], 20.64, integrator=True)
    t, y, u = simulate(law, plant, TS, 900.0, step(0.0, 1.0), load=step(70.0, -0.1))
    assert y[-1] == pytest.approx(1.0 - 0.1 / 0.033, abs=1e-3)


@pytest.mark.parametrize("theta", [5.68, 5.0, 0.0, 0.07])
def test_fractional_dead_time_model_matches_plant_exactly(theta):
    # With model == plant, the model error e_m is zero to rounding at every sample, whatever
    # the fraction of a sample in the dead time: the delay is exact, not rounded.
    law = IMSMC(FOPTD(1.0, 1.3, theta), TS, **IMSMC_T1)
    plant = lags(1.0, [1.3], theta)
    em = []
    from sim_plant.plants import LTIPlant
    p = LTIPlant(plant, TS)
    y = 0.0
    for k in range(800):
        u = law.update(1.0, y)
        em.append(y - law._model.y)
        y = p.step(u)
    assert max(abs(e) for e in em) < 1e-12


# -- paper plants: stable, settling ---------------------------------------------------------

def test_imsmc_on_eq36_settles_and_predictor_reading_beats_literal():
    plant = PAPER_PLANTS["eq36"]
    _, y_p, _ = simulate(imsmc(), plant, TS, 200.0, step(0.0, 1.0), load=step(100.0, 0.1))
    _, y_l, _ = simulate(imsmc(error_reading="literal"), plant, TS, 200.0, step(0.0, 1.0),
                         load=step(100.0, 0.1))
    i100 = int(99.0 / TS)
    assert y_p[i100] == pytest.approx(1.0, abs=1e-3)
    assert y_p[-1] == pytest.approx(1.0, abs=1e-3)
    over_p = max(y_p[:i100]) - 1.0
    over_l = max(y_l[:i100]) - 1.0
    assert over_p < 0.2
    assert over_l > 2.0 * over_p     # the literal e = r - y integrates over the dead time


def test_tdsmc_on_eq38_is_overdamped_and_settles():
    _, y, _ = simulate(tdsmc(), PAPER_PLANTS["eq38"], TS, 800.0, step(0.0, 0.1),
                       load=step(400.0, 0.05))
    i400 = int(399.0 / TS)
    assert max(y[:i400]) <= 0.1 * 1.02
    assert y[i400] == pytest.approx(0.1, abs=1e-4)
    assert y[-1] == pytest.approx(0.1, abs=1e-4)


@pytest.mark.parametrize("delta", [0.139, 1.385])
def test_spsmc_on_eq40_settles(delta):
    _, y, _ = simulate(spsmc(delta=delta), PAPER_PLANTS["eq40"], TS, 600.0, step(0.0, 1.0),
                       load=step(70.0, -0.1))
    assert y[-1] == pytest.approx(1.0, abs=1e-3)
    assert max(abs(v - 1.0) for v in y[int(400 / TS):]) < 5e-3


# -- sign(K) ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["imsmc", "tdsmc", "spsmc"])
def test_negative_gain_mirrors_the_response(name):
    law_p, plant_p = matched_plant(name, k=1.0)
    law_n, plant_n = matched_plant(name, k=-1.0)
    _, y_p, u_p = simulate(law_p, plant_p, TS, 500.0, step(0.0, 1.0), load=step(60.0, 0.1))
    _, y_n, u_n = simulate(law_n, plant_n, TS, 500.0, step(0.0, 1.0), load=step(60.0, -0.1))
    assert max(abs(a - b) for a, b in zip(y_p, y_n)) < 1e-12
    assert max(abs(a + b) for a, b in zip(u_p, u_n)) < 1e-12
    assert y_n[-1] == pytest.approx(1.0, abs=2e-2)


# -- bumpless initialize ---------------------------------------------------------------------

@pytest.mark.parametrize("name", ["imsmc", "tdsmc", "spsmc"])
@pytest.mark.parametrize("sp,pv,u", [(1.0, 1.0, 0.7), (1.0, 0.2, 0.4), (-3.0, 5.0, 2.5),
                                     (0.0, 0.0, 0.0), (50.0, -20.0, -7.0)])
def test_initialize_then_update_returns_u(name, sp, pv, u):
    law = FACTORIES[name]()
    for _ in range(30):                      # some history first
        law.update(0.3, 0.1)
    law.initialize(sp, pv, u)
    assert law.update(sp, pv) == pytest.approx(u, abs=1e-9)


@pytest.mark.parametrize("name", ["imsmc", "tdsmc", "spsmc"])
def test_initialize_uses_states_not_bias_for_moderate_errors(name):
    law = FACTORIES[name]()
    law.initialize(1.0, 0.8, 0.6)
    assert law.transfer_bias == 0.0


def test_transfer_bias_decays_when_no_state_can_absorb_the_difference():
    law = imsmc()
    law.initialize(100.0, 0.0, 1.0)          # boundary layer cannot express e = 100
    assert law.transfer_bias != 0.0
    assert law.update(100.0, 0.0) == pytest.approx(1.0, abs=1e-9)
    b0 = abs(law.transfer_bias)
    for _ in range(int(10 * law.bumpless_time / TS)):
        law.update(100.0, 0.0)
    assert abs(law.transfer_bias) < 1e-3 * b0


# -- anti-windup through track ---------------------------------------------------------------

def _windup_figure(law, plant, use_track):
    """How far the loop strays after a long saturation (larger: more windup).

    Self-regulating: a load the actuator cannot compensate holds the output at its limit for
    200 s; the figure is the IAE after the load goes (the overshoot itself is capped by the
    actuator limit). Integrating: a set-point step of 10 with the output limited to +-0.3;
    the figure is the overshoot.
    """
    if law.model.integrating:
        _, y, _ = simulate(law, plant, TS, 600.0, step(0.0, 10.0), u_limits=(-0.3, 0.3),
                           use_track=use_track)
        return max(y) - 10.0
    load = lambda t: -1.5 if 100.0 <= t < 300.0 else 0.0
    _, y, _ = simulate(law, plant, TS, 700.0, step(0.0, 1.0), load=load, u_limits=(-0.5, 1.5),
                       use_track=use_track)
    return sum(abs(v - 1.0) for v in y[int(300.0 / TS):]) * TS


@pytest.mark.parametrize("name,bound", [("imsmc", 30.0), ("tdsmc", 30.0), ("spsmc", 0.5)])
def test_track_bounds_recovery_after_long_saturation(name, bound):
    law_t, plant = matched_plant(name)
    law_w, _ = matched_plant(name)
    with_track = _windup_figure(law_t, plant, True)
    without = _windup_figure(law_w, plant, False)
    assert with_track < bound
    assert without > 4.0 * max(with_track, bound / 4.0)


# -- set-point step: no impulse --------------------------------------------------------------

def test_setpoint_step_moves_the_output_by_a_bounded_amount():
    law = imsmc()
    law.update(0.0, 0.0)
    u = law.update(1.0, 0.0)                 # unit step in r
    assert abs(u) <= 1.3 * 0.10 * 1.0 + 0.90 + 1e-12
    law = tdsmc()
    law.update(0.0, 0.0)
    assert abs(law.update(1.0, 0.0)) <= 0.145 + 1e-12
    law = tdsmc(setpoint_derivative="filtered", setpoint_filter=2.0)
    law.update(0.0, 0.0)
    assert abs(law.update(1.0, 0.0)) <= 0.145 + 1.3 * 1.0 / 2.0 + 1e-12
    law = spsmc()
    law.update(0.0, 0.0)
    assert abs(law.update(1.0, 0.0)) <= 1.28 * 0.172 * 1.0 + 0.09 + 1e-12


# -- determinism -----------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["imsmc", "tdsmc", "spsmc"])
def test_two_runs_are_bit_identical(name):
    runs = []
    for _ in range(2):
        law, plant = matched_plant(name)
        runs.append(simulate(law, plant, TS, 100.0, step(0.0, 1.0), load=step(50.0, 0.1),
                             u_limits=(-1.0, 1.2)))
    assert runs[0] == runs[1]


def test_reset_returns_to_rest_state():
    law = imsmc()
    first = [law.update(1.0, 0.0) for _ in range(50)]
    law.reset()
    again = [law.update(1.0, 0.0) for _ in range(50)]
    assert first == again


# -- invalid parameters ----------------------------------------------------------------------

@pytest.mark.parametrize("make,word", [
    (lambda: FOPTD(1.0, 0.0, 1.0), "tau"),
    (lambda: FOPTD(1.0, -1.0, 1.0), "tau"),
    (lambda: FOPTD(1.0, 1.0, -0.1), "dead_time"),
    (lambda: FOPTD(0.0, 1.0, 1.0), "gain"),
    (lambda: FOPTD(math.nan, 1.0, 1.0), "gain"),
    (lambda: IMSMC(FOPTD(1, 1, 1), 0.0, **IMSMC_T1), "Ts"),
    (lambda: IMSMC(FOPTD(1, 1, 1), TS, lam=0.1, kd=0.9, delta=0.0), "delta"),
    (lambda: IMSMC(FOPTD(1, 1, 1), TS, lam=-0.1, kd=0.9, delta=0.7), "lam"),
    (lambda: IMSMC(FOPTD(1, 1, 1), TS, lam=0.1, kd=-0.9, delta=0.7), "kd"),
    (lambda: IMSMC(FOPTD(1, 1, 1), TS, error_reading="x", **IMSMC_T1), "error_reading"),
    (lambda: IMSMC(IFOPTD(1, 1, 1), TS, **IMSMC_T1), "FOPTD"),
    (lambda: TDSMC(FOPTD(1, 1, 1), TS, ks=0.0, kd=0.1, delta=0.7), "ks"),
    (lambda: TDSMC(FOPTD(1, 1, 1), TS, ks=1.0, kd=0.1, delta=-1.0), "delta"),
    (lambda: TDSMC(FOPTD(1, 1, 1), TS, setpoint_derivative="raw", **TDSMC_T2),
     "setpoint_derivative"),
    (lambda: SPSMC(IFOPTD(1, 1, 1), TS, **{**SPSMC_T3, "delta": 0.0}), "delta"),
    (lambda: SPSMC(IFOPTD(1, 1, 1), TS, **{**SPSMC_T3, "ko": -0.03}), "ko"),
    (lambda: SPSMC(IFOPTD(1, 1, 1), TS, **{**SPSMC_T3, "tau_d": -1.0}), "tau_d"),
    (lambda: SPSMC(FOPTD(1, 1, 1), TS, **SPSMC_T3), "IFOPTD"),
])
def test_invalid_parameters_raise_value_error_naming_them(make, word):
    with pytest.raises(ValueError, match=word):
        make()


def test_track_rejects_nan():
    law = imsmc()
    law.update(1.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        law.track(math.nan)


def test_registry_builds_the_paper_laws():
    law = create_law("imsmc", FOPTD(1.0, 1.3, 5.68), TS, **IMSMC_T1)
    assert isinstance(law, IMSMC)
    with pytest.raises(ValueError, match="unknown law kind"):
        create_law("nope", FOPTD(1.0, 1.3, 5.68), TS)


def test_sat_is_the_boundary_layer_of_eq9():
    assert sat(0.0, 0.7) == 0.0
    assert sat(0.7, 0.7) == 0.5
    assert -1.0 < sat(-1e9, 0.7) < -0.999
