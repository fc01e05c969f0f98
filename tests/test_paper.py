"""The Section 4 harness: it runs, the structural properties every loop must have hold, the
integral identities of the laws' integral action hold, the CLI's JSON has its schema, and two
runs are identical."""

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from runtime.metrics import integral
from runtime.paper.cases import Comparison, paper_cases
from runtime.paper.controllers import build, resolve
from runtime.paper.run import run_paper
from runtime.paper.simulate import simulate

TS = 0.1      # a short version of the harness: twice the default sample period
SMCRT = Path(sys.executable).with_name("smcrt")


@pytest.fixture(scope="module")
def report():
    return run_paper(TS, identification=False)


def _case(key):
    return next(c for c in paper_cases() if c.key == key)


def _comp(case, key):
    return next(c for c in case.comparisons if c.key == key)


def _run(case_key, comp_key, scenario=None, ts=TS):
    case = _case(case_key)
    comp = _comp(case, comp_key)
    sc = scenario or case.scenarios[0]
    params, _, _ = resolve(comp)
    return comp, params, simulate(build(comp, ts, params), sc, ts)


def _window(trend, t0, t1):
    m = (trend.t >= t0 - 1e-9) & (trend.t <= t1 + 1e-9)
    return trend.t[m], (trend.r - trend.y)[m]


def test_every_comparison_ran(report):
    assert report.missing == []
    assert {r.status for r in report.runs} <= {"ok"}
    assert len(report.runs) == sum(len(c.comparisons) * len(c.scenarios) for c in report.cases)
    assert {c["verdict"] for c in report.claims} <= {"reproduced", "not reproduced"}


# Long scenarios for the offset check: (load time, run length), UT. The SMC of case 4.1 and the
# integrating loops of 4.3 settle slowly; the default run lengths are for the comparisons.
LONG = {"4.1": (300.0, 1500.0), "4.2": (400.0, 800.0), "4.3": (300.0, 1500.0)}


@pytest.mark.parametrize("case_key,comp_key", [
    (case.key, comp.key) for case in paper_cases() for comp in case.comparisons
    if comp.error_reading in (None, "predictor")])
def test_no_steady_state_offset_after_setpoint_and_load(case_key, comp_key):
    case = _case(case_key)
    load_time, t_end = LONG[case_key]
    sc = replace(case.scenarios[0], load_time=load_time, t_end=t_end)
    _, _, trend = _run(case_key, comp_key, sc)
    e = trend.r - trend.y
    k_load = int(round(load_time / TS)) - 1
    scale = max(abs(sc.sp_step), abs(sc.load_step))
    assert abs(e[k_load]) < 1e-4 * scale, "offset after the set-point step"
    assert abs(e[-1]) < 1e-4 * scale, "offset after the load"


def test_literal_spsmc_leaves_the_offset_d_over_ko():
    """With e = r - y_m^- the SPSMC settles at y = r + d/Ko under a load d (docs/paper-notes.md,
    'Error reading')."""
    case = _case("4.3")
    sc = replace(case.scenarios[0], load_time=300.0, t_end=1500.0)
    _, params, trend = _run("4.3", "spsmc-table-literal", sc)
    assert trend.y[-1] - trend.r[-1] == pytest.approx(sc.load_step / params["ko"], rel=1e-3)


def test_literal_imsmc_overshoots_much_more_on_case41(report):
    pred = report.run("4.1", "nominal", "imsmc-table-predictor").metrics.setpoint
    lit = report.run("4.1", "nominal", "imsmc-table-literal").metrics.setpoint
    assert lit.overshoot_pct > 3.0 * pred.overshoot_pct
    assert lit.iae > pred.iae


# The integral identities (docs/paper-notes.md, 'Integral check': the IAE of a set-point step is
# the change of output over the integral gain, for monotone loops with integral action). With
# e = r - y, plant gain = model gain K = 1, a step dr at rest and a later load L, the steady
# state of each law fixes int e:
#   IMC:        u = C e with C ~ 1/(K (tau_f + t0m) s) at low frequency
#               -> int e = (tau_f + t0m) dr (set point), -(tau_f + t0m) K L (load)
#   Smith-PID:  the PID's input e' = e - (y_m^- - y_m) and int e' = du Ti/Kc (series PID)
#               -> int e = (Ti/Kc) dr/K + t0m dr
#   IM-SMC:     S -> 0 forces lambda int e_pred = -(r - K u), and int (y_m^- - y_m) = t0m K du
#               -> int e = t0m dr (set point), -(1/lambda + t0m) L (load)
# The discrete laws integrate with the rectangle rule and the metric with the trapezoid rule:
# the two differ by Ts e(0)/2 at a step, hence the tolerance.
def test_integral_identity_imc(report):
    r = report.run("4.1", "nominal", "imc-table")
    tau_f, t0m = r.params["tau_f"], r.comparison.model.dead_time
    sp, ld = r.metrics.setpoint, r.metrics.load
    assert sp.monotone                                  # IAE = int e: the integral check applies
    assert sp.iae == pytest.approx((tau_f + t0m) * 1.0, abs=TS)
    assert ld.integral_error == pytest.approx(-(tau_f + t0m) * 0.1, abs=TS * 0.1)


def test_integral_identity_smith_pid(report):
    r = report.run("4.2", "nominal", "smith_pid-table")
    p, m = r.params, r.comparison.model
    dr = r.scenario.sp_step
    sp = r.metrics.setpoint
    assert sp.monotone
    assert sp.iae == pytest.approx(p["ti"] / p["kc"] * dr / m.gain + m.dead_time * dr,
                                   abs=TS * dr)


@pytest.mark.parametrize("tuning", ["table", "equations"])
def test_integral_identity_imsmc(report, tuning):
    r = report.run("4.1", "nominal", f"imsmc-{tuning}-predictor")
    lam, t0m = r.params["lam"], r.comparison.model.dead_time
    sc = r.scenario
    assert r.metrics.setpoint.integral_error == pytest.approx(t0m * sc.sp_step, abs=TS)
    assert r.metrics.load.integral_error == pytest.approx(
        -(1.0 / lam + t0m) * sc.load_step, abs=TS * sc.load_step)


def test_sample_period_halved_changes_little():
    _, _, coarse = _run("4.1", "imsmc-table-predictor", ts=TS)
    _, _, fine = _run("4.1", "imsmc-table-predictor", ts=TS / 2)
    a = integral(*_window(coarse, 0.0, 100.0))
    b = integral(*_window(fine, 0.0, 100.0))
    assert a == pytest.approx(b, rel=0.02)


def test_mm99_grows_and_spsmc_decays_with_longer_dead_time(report):
    assert report.run("4.3", "dead_time_error", "mm99-table").metrics.growing
    assert not report.run("4.3", "dead_time_error", "spsmc-equations-predictor").metrics.growing
    assert not report.run("4.3", "nominal", "mm99-table").metrics.growing


def test_unknown_law_is_an_error_not_a_result():
    comp = Comparison("nothing", "no_such_law", "table", _case("4.1").model, "eq 37")
    with pytest.raises(ValueError, match="no_such_law"):
        resolve(comp)
    from runtime.paper.run import _run_one
    case = _case("4.1")
    with pytest.raises(ValueError, match="no_such_law"):
        _run_one(case, case.scenarios[0], comp, TS, {})


def test_runs_are_deterministic():
    a = run_paper(TS, cases=("4.1",), identification=False)
    b = run_paper(TS, cases=("4.1",), identification=False)
    assert json.dumps(a.to_dict(), sort_keys=True) == json.dumps(b.to_dict(), sort_keys=True)
    for ra, rb in zip(a.runs, b.runs):
        assert np.array_equal(ra.trend.u, rb.trend.u) and np.array_equal(ra.trend.y, rb.trend.y)


def test_figures_are_written(tmp_path):
    from runtime.paper.figures import write_figures

    rep = run_paper(TS, cases=("4.2",), identification=False)
    paths = write_figures(rep, tmp_path)
    names = {Path(p).name for p in paths}
    assert names == {"fig08_case42_setpoint.png", "fig09_case42_load.png"}
    assert all(Path(p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)


def test_cli_json_schema(tmp_path):
    proc = subprocess.run(
        [str(SMCRT), "paper", "--json", "--no-figures", "--ts", str(TS), "--case", "4.1",
         "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "[" in proc.stderr                     # progress lines went to stderr
    doc = json.loads(proc.stdout)
    assert set(doc) >= {"ts", "identification", "cases", "tunings", "runs", "claims",
                        "missing", "figures"}
    assert doc["ts"] == TS and doc["missing"] == [] and doc["figures"] == []
    assert [c["case"] for c in doc["cases"]] == ["4.1"]
    ident = {r["plant"]: r for r in doc["identification"]}
    assert ident["eq 36"]["identified"]["dead_time"] == pytest.approx(5.69, abs=0.01)
    assert ident["eq 36"]["identified"]["tau"] == pytest.approx(1.297, abs=0.01)
    run = doc["runs"][0]
    assert set(run) >= {"case", "scenario", "key", "law", "tuning", "error_reading", "model",
                        "status", "params", "metrics"}
    assert set(run["metrics"]) == {"setpoint", "load", "growing"}
    assert set(run["metrics"]["setpoint"]) >= {"iae", "ise", "overshoot_pct", "rise_time",
                                               "settling_time", "total_variation_u"}
    for t in doc["tunings"]:
        assert set(t) == {"case", "law", "table", "equations"}
    assert {c["verdict"] for c in doc["claims"]} <= {"reproduced", "not reproduced"}


def test_cli_rejects_bad_sample_period():
    proc = subprocess.run([str(SMCRT), "paper", "--ts", "0"], capture_output=True, text=True,
                          timeout=60, check=False)
    assert proc.returncode == 2 and "sample period" in proc.stderr
