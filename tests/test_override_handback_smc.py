"""Issue 18: the SMC laws whose integral is back-calculated through the boundary layer (IM-SMC,
classical SMC, SPSMC) hand back cleanly behind the override selector and after an output limit:
integrator tracking with a limited reset (:func:`runtime.laws.base.tracking_s`, ``|S| <=
delta`` while the applied output differs from the request). Before it, a law held with a large
error was left deep in the boundary layer's tail (IM-SMC behind the override: S = -645) and
needed hundreds of seconds to integrate back once released. Figures: docs/control-laws.md
("Anti-windup and bumpless transfer", "Override selection")."""

from __future__ import annotations

import pytest

from runtime.laws import create_law
from runtime.laws.base import TRACKING_DEPTH, inverse_sat, sat, tracking_s
from runtime.models import FOPTD, IFOPTD
from runtime.tuning import tune
from sim_plant.plants import lags
from tests.closed_loop import simulate
from tests.test_override import EXAMPLES, _run_example, _switches

TS = 0.25


def _example(tmp_path, law: str, edits=()):
    """The override example's rows with ``law`` as both loops' law and ``edits`` (old, new)
    applied (:func:`example_runtime`)."""
    return example_runtime(tmp_path, law, edits)[1]


def example_runtime(tmp_path, law: str, edits=()):
    """The override example with ``law`` as both loops' law and ``edits`` (old, new) applied,
    run to 600 s: ``(runtime, rows)`` (rows as ``test_override._run_example``'s; running the
    runtime's executive further appends to them)."""
    text = (EXAMPLES / "override.yaml").read_text().replace("law: imc", f"law: {law}")
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    text = text.replace("scenario: override.scenario.yaml",
                        f"scenario: {EXAMPLES / 'override.scenario.yaml'}")
    path = tmp_path / f"override-{law}.yaml"
    path.write_text(text)
    return _run_example(path)


def _bumps(rows):
    """The switches after the set-point ramp (50 s) whose valve step is larger than every one
    of the valve's steps in the second around it (4 scans each side): the criterion of
    test_override.test_imc_and_pid_hand_back_to_the_flow_set_point_without_a_bump."""
    steps = [abs(r[1] - q[1]) for q, r in zip(rows, rows[1:])]
    out = []
    for t, _, _, step in _switches(rows):
        if t < 50.0:
            continue
        k = next(i for i, r in enumerate(rows) if r[0] == t) - 1
        around = steps[max(0, k - 4):k] + steps[k + 1:k + 5]
        if abs(step) > max(around) + 1e-9:
            out.append((t, step, max(around)))
    return out


@pytest.mark.parametrize("law, back_by", [("imsmc", 400.0), ("smc", 560.0)])
def test_the_smc_laws_hand_back_to_the_flow_set_point_without_a_bump(tmp_path, law, back_by):
    """FIC1 takes the valve back after the restriction (IM-SMC at 390 s, classical SMC at
    536 s, measured) and its flow is at the SP 55 within 0.01 m3/h at 600 s (as IMC and PID);
    no switch steps the valve more than its own steps around it. Before the limited reset:
    IM-SMC's flow was 40.9 at 600 s, classical SMC's PIC1 never handed back (50.4 m3/h)."""
    rows = _example(tmp_path, law)
    assert rows[-1][2] == "FIC1" and rows[-1][5] == pytest.approx(55.0, abs=0.01), rows[-1]
    back = [t for t, _, new, _ in _switches(rows) if 350.0 < t and new == "FIC1"]
    assert back and back[0] < back_by, back
    assert all(r[2] == "FIC1" for r in rows if r[0] >= back_by), law
    assert _bumps(rows) == [], law


IFOPTD_MODELS = (("model: {kind: foptd, gain: 1.0, tau: 4.0",
                  "model: {kind: ifoptd, gain: 0.25, tau: 1.0"),
                 ("model: {kind: foptd, gain: 0.1, tau: 15.0",
                  "model: {kind: ifoptd, gain: 0.0067, tau: 1.0"))
"""The IFOPTD models of the valve test_override gives the integrating-process laws."""
SPSMC_NO_TAU_D = ("tuning: auto", "tuning: {lam1: auto, lam0: auto, kd: auto, delta: auto, "
                  "ko: auto, tau_d: 0.0}")


def test_spsmc_hands_back_without_a_bump_with_a_proportional_disturbance_filter(tmp_path):
    """SPSMC behind the override with its disturbance filter a pure gain (``tau_d: 0``): the
    eq-35 derivative ``Ko tau_d d(e_m)/dt`` is filtered at ``tau_d/10`` (0.08 s, 0.16 s), below
    the scan period 0.25 s, so each scan's change of the measured flow or pressure reaches the
    valve through ``Ko tau_d/Ts`` (4.6 % per m3/h, 173 % per bar): the valve's steps of
    20-40 % at the switches (docs/control-laws.md, "Override selection"). Without it: no switch
    steps the valve more than its own steps around it, FIC1 has the valve from 355 s, its
    flow stays within 54.95-55.4 m3/h from 420 s (measured 54.99-55.33) and within 0.05 of
    the SP 55 at 600 s (54.991, after coming from above)."""
    rows = _example(tmp_path, "spsmc", IFOPTD_MODELS + (SPSMC_NO_TAU_D,))
    assert _bumps(rows) == []
    back = [t for t, _, new, _ in _switches(rows) if 350.0 < t and new == "FIC1"]
    assert back and back[0] < 360.0, back
    assert all(r[2] == "FIC1" for r in rows if r[0] >= 360.0)
    late = [r[5] for r in rows if r[0] >= 420.0]
    assert min(late) > 54.95 and max(late) < 55.4, (min(late), max(late))
    assert rows[-1][5] == pytest.approx(55.0, abs=0.05)


# ---------------------------------------------------------------- one loop at its limit
def _law(kind: str, model):
    return create_law(kind, model, TS, **dict(tune(kind, model).params))


def _settling_time(t, y, target, tol, after):
    """Seconds from ``after`` until ``y`` stays within ``tol`` of ``target`` (None: never)."""
    last = max((ti for ti, yi in zip(t, y) if ti >= after and abs(yi - target) >= tol),
               default=after - TS)
    return None if last >= t[-1] else last + TS - after


@pytest.mark.parametrize("kind, bound", [("imsmc", 45.0), ("smc", 20.0)])
def test_held_at_a_limit_with_a_large_error_the_law_recovers_once_released(kind, bound):
    """The flow loop's model (FOPTD 1, 4 s, 1 s), SP 30: the high limit is lowered slowly from
    30 to 10 (50-250 s), so the error grows to 20 and the output is held there until 400 s;
    then the limit goes to 100. The PV is within 0.4 (2 % of the error) of the SP within
    ``bound`` s: measured 29.25 s (IM-SMC) and 9.5 s (classical SMC); before the limited reset
    578 s and never (29.07 at 600 s after the release)."""
    model = FOPTD(1.0, 4.0, 1.0)
    law = _law(kind, model)
    release = 400.0

    def limits(t):
        if t >= release:
            return (-100.0, 100.0)
        return (-100.0, max(10.0, 30.0 - 0.1 * max(0.0, t - 50.0)))

    t, y, u = simulate(law, lags(1.0, [4.0], 1.0), TS, release + 600.0, lambda t: 30.0,
                       u_limits=limits)
    k = int(release / TS) - 1
    assert u[k] == 10.0 and y[k] == pytest.approx(10.0, abs=1e-6)       # held, error 20
    settle = _settling_time(t, y, 30.0, 0.4, release)
    assert settle is not None and settle < bound, (kind, settle)


def test_spsmc_held_at_a_limit_with_a_large_error_leaves_it_once_released():
    """An integrating loop (IFOPTD 0.25, 1 s, 1 s) whose output, at its high limit 0.5, just
    balances a load of -0.5: the PV stays at 0 with SP 40 for 300 s. Then the SP goes to -2
    (below the limit's reach): the output leaves the limit at once and the PV is within 0.05
    of -2 within 25 s: measured 13.0 s; before the limited reset 65.25 s (the integral left
    deep by the long hold)."""
    model = IFOPTD(0.25, 1.0, 1.0)
    law = _law("spsmc", model)
    hold = 300.0
    t, y, u = simulate(law, lags(0.25, [1.0], 1.0, integrator=True), TS, hold + 300.0,
                       lambda t: 40.0 if t < hold else -2.0, load=lambda t: -0.5,
                       u_limits=(-5.0, 0.5))
    k = int(hold / TS)
    assert u[k - 1] == 0.5 and abs(y[k - 1]) < 1e-6                      # held, error 40
    assert u[k] < 0.5                                                    # leaves at once
    settle = _settling_time(t, y, -2.0, 0.05, hold)
    assert settle is not None and settle < 25.0, settle


@pytest.mark.parametrize("kind, model", [("imsmc", FOPTD(1.0, 4.0, 1.0)),
                                          ("smc", FOPTD(1.0, 4.0, 1.0)),
                                          ("spsmc", IFOPTD(0.25, 1.0, 1.0))])
def test_initialize_keeps_its_exact_bumpless_output(kind, model):
    """The limited reset is ``track``'s only: ``initialize(sp, pv, u)`` still back-calculates
    through the whole boundary layer, so the next ``update`` returns ``u`` to 1e-9 where the
    boundary layer can express it, with no transfer bias (here ``S`` far beyond ``delta``)."""
    law = _law(kind, model)
    kd, delta = law.kd, law.delta
    for u in (3.0, -2.0, 0.2):
        law.initialize(10.0, 9.9, u)
        assert law.transfer_bias == 0.0, (kind, u, kd, delta)
        assert law.update(10.0, 9.9) == pytest.approx(u, abs=1e-9)


def test_tracking_s_limits_the_reset_to_the_bound_on_the_side_of_the_request():
    """Inside the bound: exactly :func:`inverse_sat`. Beyond it (or unreachable): the bound
    on ``sigma``'s side when that moves ``S`` towards the law's own ``s_now`` (the request
    stays on its side of the applied output); otherwise the exact value (no sawtooth below a
    limit the law's own sliding term holds it at)."""
    delta = 0.8
    bound = TRACKING_DEPTH * delta
    assert tracking_s(0.3, delta, 5.0) == inverse_sat(0.3, delta)
    assert sat(tracking_s(0.3, delta, 5.0), delta) == pytest.approx(0.3, abs=1e-15)
    assert tracking_s(-0.99, delta, 0.0) == -bound           # deep, the request above: bound
    assert tracking_s(-1.5, delta, 0.0) == -bound            # unreachable
    assert tracking_s(2.0, delta, 0.0) == bound
    assert tracking_s(0.99, delta, 0.0) == bound              # request below the applied
    deep = inverse_sat(0.99, delta)
    assert tracking_s(0.99, delta, deep + 1.0) == deep        # request above: exact tracking
    assert tracking_s(-0.99, delta, -deep - 1.0) == -deep
