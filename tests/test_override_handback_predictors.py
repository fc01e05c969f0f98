"""TDSMC and the Smith PID behind the override example (issue 18): with the rules' bounds of the
sample period (runtime/tuning/sampled.py) they take over and hand back once each way, and the
flow returns to its set point.

The cause measured on main: at the example's Ts = 0.25 s (theta/4 for the flow loop) the
continuous-time rules give settings the sampled law cannot follow, and each loop chatters on
its own, without a selector: TDSMC's boundary layer gain per sample is 3.8 (flow) and 19
(pressure), the Smith PID's flow loop (Tf = Td/10 = Ts/5) swings its output 0-100 %. Behind the
low select the chatter of one loop alternates the selection: 340 switches (TDSMC), 1181 (Smith
PID) in 600 s. ``tuning: auto`` now gives the rule the loop's period, and the rule bounds the
setting at fault (TDSMC's Ks, the Smith PID's N)."""

from __future__ import annotations

import math

import pytest

from runtime.laws import create_law
from runtime.models import FOPTD, IFOPTD, LagZOH
from runtime.tuning import tune, tuning_options
from runtime.tuning.sampled import tdsmc_layer_gain
from tests.test_override import EXAMPLES, _run_example, _switches

TS = 0.25                            # the example's scan period (s)
FLOW = FOPTD(1.0, 4.0, 1.0)          # the example's flow model (FIC1)
PRESSURE = FOPTD(0.1, 15.0, 3.0)     # its pressure model (PIC1)


def _example(tmp_path, law: str):
    text = (EXAMPLES / "override.yaml").read_text().replace("law: imc", f"law: {law}")
    path = tmp_path / f"override-{law}.yaml"
    path.write_text(text.replace("scenario: override.scenario.yaml",
                                 f"scenario: {EXAMPLES / 'override.scenario.yaml'}"))
    return _run_example(path)


# ------------------------------------------------------------------------- the rules' bounds
@pytest.mark.parametrize("model", [FLOW, PRESSURE])
def test_the_tdsmc_rule_bounds_ks_so_the_layer_gain_per_sample_is_one(model):
    free = tune("tdsmc", model)
    sampled = tune("tdsmc", model, ts=TS)
    p0, p1 = free.params, sampled.params
    assert p0["ks"] == 15.0 * tune("smith_pid", model).params["kc"]          # eq 25 unchanged
    assert tdsmc_layer_gain(model, p0["ks"], p0["kd"], p0["delta"], TS) > 3.0
    assert tdsmc_layer_gain(model, p1["ks"], p1["kd"], p1["delta"], TS) == pytest.approx(1.0)
    assert (p1["kd"], p1["delta"]) == (p0["kd"], p0["delta"])
    assert "sample period Ts = 0.25 s" in sampled.sources["ks"]


def test_a_sample_period_inside_the_bound_leaves_eq_25():
    """At Ts = 0.01 s the flow loop's eq-25 Ks (30) is below the bound (about 47)."""
    assert tune("tdsmc", FLOW, ts=0.01).params == tune("tdsmc", FLOW).params


def test_the_smith_pid_rule_keeps_the_derivative_filter_no_faster_than_the_sample():
    assert tune("smith_pid", FLOW).params["n"] == 10.0                     # Tf = 0.05 s
    sampled = tune("smith_pid", FLOW, ts=TS)
    assert sampled.params["n"] == 2.0                                      # Tf = Td/N = Ts
    assert sampled.params["td"] / sampled.params["n"] == TS
    assert "Tf = Td/N >= Ts" in sampled.sources["n"]
    assert tune("smith_pid", PRESSURE, ts=TS).params["n"] == 6.0           # Td 1.5 s


def test_the_sample_period_is_not_a_tuner_option():
    """It is the loop's own period, given by the configuration, not a free choice."""
    assert "ts" not in tuning_options("smith_pid") and "ts" not in tuning_options("mm99")
    assert "kp" in tuning_options("tdsmc")


def _alone(law: str, model, params, plant_model=None, sp_step: float = 15.0,
           seconds: float = 200.0):
    """One loop alone on ``plant_model`` (default: its own model), output 0-100 % from 40 %,
    a set-point step of ``sp_step`` % of the plant's gain at 0: the output's total variation
    over the last 50 s."""
    c = create_law(law, model, TS, **params)
    pm = plant_model or model
    plant = LagZOH(pm.gain, pm.tau, TS, pm.dead_time)
    plant.set_steady(40.0)
    c.initialize(plant.y, plant.y, 40.0)
    us = []
    for _ in range(int(seconds / TS)):
        u = min(100.0, max(0.0, c.update(pm.gain * (40.0 + sp_step), plant.y)))
        c.track(u)
        plant.step(u)
        us.append(u)
    last = us[-int(50.0 / TS):]
    return sum(abs(b - a) for a, b in zip(last, last[1:]))


@pytest.mark.parametrize("law, model", [("tdsmc", FLOW), ("tdsmc", PRESSURE),
                                        ("smith_pid", FLOW)])
def test_the_loop_alone_chatters_with_the_continuous_rule_and_settles_with_the_bound(law,
                                                                                     model):
    assert _alone(law, model, tune(law, model).params) > 50.0
    assert _alone(law, model, tune(law, model, ts=TS).params) < 1e-6


@pytest.mark.parametrize("plant, model", [(FLOW, IFOPTD(0.25, 1.0, 1.0)),
                                          (PRESSURE, IFOPTD(0.0067, 1.0, 3.0))])
def test_mm99_on_the_examples_ifoptd_models_is_unstable_alone_with_its_default_tr(plant, model):
    """MM99's trouble behind the override is not the selector's: on the IFOPTD models of the
    self-regulating valve that test_override.py gives it, the default Tr = L/10 (0.2 s, 0.4 s)
    swings the output over its range with no selector at all (output variation > 100 % in
    the last 50 s of 200); Tr = 4 s settles (< 0.01 %; not made a
    default: the sample period is not the cause, the model's mismatch is)."""
    assert _alone("mm99", model, tune("mm99", model, ts=TS).params, plant) > 100.0
    assert _alone("mm99", model, tune("mm99", model, tr=4.0).params, plant) < 0.01


def test_tuning_auto_gives_the_rule_the_loops_period(tmp_path):
    rt, _ = _example(tmp_path, "tdsmc")
    assert rt.blocks["FIC1"].law.ks == tune("tdsmc", FLOW, ts=TS).params["ks"]
    assert rt.blocks["PIC1"].law.ks == tune("tdsmc", PRESSURE, ts=TS).params["ks"]


# ------------------------------------------------------------------- behind the override
def _after_ramp(rows):
    return [s for s in _switches(rows) if s[0] > 50.0]


def _common(rows):
    """The flow is back at its set point 55 within 0.01 m3/h by 600 s with FIC1 selected (both
    laws reject offset: TDSMC's delay-free model, the Smith PID's integral; measured 55.0000
    for both; the tolerance of the IMC/PID test); the pressure stays below 6.45 bar during the
    restriction (its limit 6; 8 without the override; measured 6.40 TDSMC, 6.35 Smith PID)."""
    assert rows[-1][2] == "FIC1" and rows[-1][5] == pytest.approx(55.0, abs=0.01)
    assert max(r[6] for r in rows if 100.0 <= r[0] < 350.0) < 6.45
    assert all(math.isfinite(r[1]) and 0.0 <= r[1] <= 100.0 for r in rows)


def test_tdsmc_takes_over_and_hands_back_once_each_way(tmp_path):
    """PIC1 takes over when the restriction comes (106.5 s), FIC1 takes back when it goes
    (353.25 s), no other switch after the set-point ramp (main: 340 switches)."""
    _, rows = _example(tmp_path, "tdsmc")
    sw = _after_ramp(rows)
    assert [(a, b) for _, a, b, _ in sw] == [("FIC1", "PIC1"), ("PIC1", "FIC1")], sw[:6]
    assert 100.0 < sw[0][0] < 110.0 and 350.0 < sw[1][0] < 360.0, sw
    _common(rows)


def test_the_smith_pid_takes_over_once_and_hands_back_within_fifteen_seconds(tmp_path):
    """PIC1 takes over once (103.25 s) and holds the valve through the restriction; the
    hand-back (350-365 s) has one retake by PIC1 (353.75-363 s: after FIC1 takes the valve,
    FIC1's candidate rises faster than PIC1's, which is below it again for 9 s); no other
    switch after the set-point ramp (main: 1181 switches)."""
    _, rows = _example(tmp_path, "smith_pid")
    sw = _after_ramp(rows)
    assert [(a, b) for _, a, b, _ in sw[:1]] == [("FIC1", "PIC1")] and 100.0 < sw[0][0] < 110.0
    assert all(350.0 < t < 365.0 for t, _, _, _ in sw[1:]) and len(sw) <= 4, sw
    assert sw[-1][2] == "FIC1"
    _common(rows)


# ----------------------------------------------------------------------------- smcrt tune
def test_smcrt_tune_with_ts_gives_what_tuning_auto_gives():
    import json

    from tests.test_cli_tune_identify import smcrt

    r = smcrt("tune", "tdsmc", "--gain", 1, "--tau", 4, "--dead-time", 1, "--ts", TS, "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["params"] == tune("tdsmc", FLOW, ts=TS).params
    r = smcrt("tune", "imsmc", "--gain", 1, "--tau", 4, "--dead-time", 1, "--ts", -1)
    assert r.returncode == 2 and "Ts must be a finite number > 0" in r.stderr
