"""Issue 18: why SPSMC behind the override example (eq 35's tuning, IFOPTD models of the valve)
oscillates after the hand-back, flow 53.12-56.88 m3/h with valve steps up to 17.8 % a scan.

It is a limit cycle of FIC1's loop itself, not something the tracking leaves wrong. FIC1's
law (IFOPTD 0.25, 1 s, 1 s; ``tuning: auto``: lam1 4, lam0 2, KD 3, delta 2.08, Ko 1.4478,
tau_d 0.8) on the flow it controls (a self-regulating FOPTD 1, 4 s, 1 s) has an unstable
equilibrium: at ``S = 0`` the boundary layer's slope ``KD/delta`` closes, with the integrating
model's mismatch, a loop that grows from any perturbation; the boundary layer
``S/(|S|+delta)`` then bounds it (its gain falls as ``|S|`` grows) on one orbit whatever the
start. On the integrating plant the law was designed for, the same tuning is stable.

"Before the limited reset it settled by 388 s" (docs/control-laws.md, 'Override selection')
was not settled: the exact back-calculation had left FIC1's sliding variable deep in the
boundary layer's tail while deselected (S = 127 at 360 s, measured), where its slope is
almost 0. The flow crept at 55.31-55.44 m3/h, 0.3-0.4 above its SP, while the integral
came back at ``lam0 e`` (S = 19 at 540 s, 0 at 580 s). Then it entered the same cycle. The limited
reset leaves S near ``delta`` (18.6 at 360 s), so the cycle starts sooner (about 440 s)."""

from __future__ import annotations

import pytest

from runtime.laws import create_law
from runtime.laws.spsmc import SPSMC
from runtime.models import IFOPTD
from runtime.tuning import tune
from sim_plant.plants import lags
from tests.closed_loop import simulate
from tests.test_override_handback_smc import IFOPTD_MODELS, example_runtime

TS = 0.25
MODEL = IFOPTD(0.25, 1.0, 1.0)            # FIC1's model in the example (IFOPTD_MODELS)
FLOW = lags(1.0, [4.0], 1.0)              # the flow FIC1 controls: FOPTD 1 m3/h per %, 4 s, 1 s
CYCLE = 1.88                              # the cycle's half amplitude, m3/h (53.12-56.88)


def _loop_alone(pulse: float, plant=FLOW, duration: float = 600.0, **tuning):
    """FIC1's law alone on ``plant``, started at its exact steady state and perturbed by an
    output pulse ``pulse`` (%) over the first scan. Deviation variables about the example's
    operating point (55 m3/h at 55 %): the law's equations are affine, so only the valve's
    limits 0-100 % (-55..45 here) depend on the point. Returns ``(t, y, u)``."""
    law = create_law("spsmc", MODEL, TS, **{**dict(tune("spsmc", MODEL).params), **tuning})
    law.initialize(0.0, 0.0, 0.0)
    return simulate(law, plant, TS, duration, lambda t: 0.0,
                    load=lambda t: pulse if t < TS else 0.0, u_limits=(-55.0, 45.0))


def _swing(t, y, u, after: float):
    """From ``after`` on: the PV's lowest and highest value and the largest output step."""
    ys = [yi for ti, yi in zip(t, y) if ti >= after]
    us = [ui for ti, ui in zip(t, u) if ti >= after]
    return min(ys), max(ys), max(abs(b - a) for a, b in zip(us, us[1:]))


def test_at_its_exact_steady_state_the_loop_stays_there():
    """Without a perturbation nothing moves: the steady state exists (it is not the
    initialization or the tracking that starts the cycle)."""
    _, y, u = _loop_alone(0.0)
    assert set(y) == {0.0} and set(u) == {0.0}


@pytest.mark.parametrize("pulse", [1e-6, 1e-2, 10.0])
def test_any_perturbation_of_the_loop_alone_ends_in_the_same_limit_cycle(pulse):
    """A pulse from 1e-6 % to 10 % on the valve grows (or settles) to one orbit: the flow
    within +-1.88 m3/h of the steady state, valve steps up to 17.8 % a scan (measured; the
    example's 53.12-56.88 m3/h and 17.7-17.8 % after the hand-back)."""
    lo, hi, step = _swing(*_loop_alone(pulse), after=300.0)
    assert lo == pytest.approx(-CYCLE, abs=0.02) and hi == pytest.approx(CYCLE, abs=0.02)
    assert 17.0 < step < 18.5, step


def test_the_sliding_term_on_the_self_regulating_plant_is_what_destabilizes():
    """The same pulse (1e-2 %): with ``KD = 0`` the loop decays (below 1e-9 from 300 s,
    measured 6e-15); with KD halved the cycle is a third (+-0.63 m3/h, steps 4.6 %); with
    ``tau_d = 0`` it is small (+-0.048 m3/h from 420 s; with it the example's flow ends
    within 0.05 of its SP, test_override_handback_smc). On the integrating plant the law was
    designed for (IFOPTD 0.25, 1 s, 1 s), eq 35's tuning decays (below 1e-9 from 120 s)."""
    lo, hi, _ = _swing(*_loop_alone(1e-2, kd=0.0), after=300.0)
    assert max(-lo, hi) < 1e-9
    lo, hi, step = _swing(*_loop_alone(1e-2, kd=1.5), after=300.0)
    assert 0.55 < max(-lo, hi) < 0.7 and 4.0 < step < 5.0, (lo, hi, step)
    lo, hi, _ = _swing(*_loop_alone(1e-2, tau_d=0.0), after=420.0)
    assert 0.03 < max(-lo, hi) < 0.06, (lo, hi)
    own = lags(0.25, [1.0], 1.0, integrator=True)
    lo, hi, _ = _swing(*_loop_alone(10.0, plant=own), after=120.0)
    assert max(-lo, hi) < 1e-9


def _exact_back_calculate(self, u_applied: float) -> None:
    """SPSMC's ``track`` before the limited reset (merge 6d10416): the integral
    back-calculated through the whole boundary layer, held where it cannot express the
    applied output."""
    i = self._integral_for(u_applied + self._u_d, self._v, self._e)
    self._integral = self._integral_before if i is None else i


@pytest.mark.parametrize("tracking", ["limited reset", "exact"])
def test_after_the_hand_back_the_example_enters_the_same_cycle_whatever_the_tracking(
        tmp_path, monkeypatch, tracking):
    """The override example with SPSMC and eq 35's tuning, run to 1200 s: FIC1 has the valve
    from the hand-back (354.75 s) and the flow is on the cycle of the loop alone from 900 s,
    with the limited reset and with the exact back-calculation of before. With the exact one
    the flow first creeps 0.3-0.4 above its SP (55.31-55.44 m3/h over 400-540 s, the integral
    coming back from the boundary layer's tail): the 'settled by 388 s' of before."""
    if tracking == "exact":
        monkeypatch.setattr(SPSMC, "_back_calculate", _exact_back_calculate)
    rt, rows = example_runtime(tmp_path, "spsmc", IFOPTD_MODELS)
    rt.executive.run(duration=600.0, report=False)
    assert rows[-1][0] >= 1199.0
    assert all(r[2] == "FIC1" for r in rows if r[0] >= 355.0)
    late = [r for r in rows if r[0] >= 900.0]
    flow = [r[5] for r in late]
    steps = [abs(b[1] - a[1]) for a, b in zip(late, late[1:])]
    assert min(flow) == pytest.approx(55.0 - CYCLE, abs=0.02), min(flow)
    assert max(flow) == pytest.approx(55.0 + CYCLE, abs=0.02), max(flow)
    assert 17.0 < max(steps) < 18.5, max(steps)
    creep = [r[5] for r in rows if 400.0 <= r[0] <= 540.0]
    if tracking == "exact":
        assert 55.25 < min(creep) and max(creep) < 55.45, (min(creep), max(creep))
    else:
        assert max(creep) - min(creep) > 2.0          # on the cycle already
