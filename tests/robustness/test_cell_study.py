"""A cell is the runtime's loop in lockstep; the sweep is set up from the configuration."""

from pathlib import Path

import numpy as np
import pytest

from runtime.clock import VirtualClock
from runtime.config import build, load_config
from runtime.config.scenario import load_scenario, run_scenario
from runtime.robustness.cell import run_cell, simulate
from runtime.robustness.study import StudyError, build_study

EXAMPLES = Path(__file__).resolve().parents[2] / "config" / "examples"
CASE41 = EXAMPLES / "paper-4.1-imsmc.yaml"
CASE43 = EXAMPLES / "paper-4.3-spsmc.yaml"


def _nominal(study, law):
    return next(s for s in study.specs if s.law == law and s.factors == (1.0, 1.0, 1.0))


def test_nominal_cell_is_the_runtime_lockstep_run_bit_for_bit():
    """The cell against `smcrt sim`'s path: config -> drivers (sim) -> executive on a virtual
    clock -> the loop block, with the scenario's set point and load."""
    cfg = load_config(CASE41)
    study = build_study(cfg, "tic1", laws=["imsmc"])
    t, r, y, u, gone = simulate(_nominal(study, "imsmc"))
    assert not gone
    rt = build(cfg, clock=VirtualClock(), history=True, use_retain=False,
               use_config_trend=False, use_journal=False)
    rt.open()
    try:
        run_scenario(rt, load_scenario(EXAMPLES / "paper-4.1-imsmc.scenario.yaml", cfg), 200.0)
    finally:
        rt.shutdown()
    h = rt.history.loops["tic1"]
    np.testing.assert_allclose(np.asarray(h["t"]), t, rtol=0, atol=1e-9)   # scan clock
    assert np.array_equal(np.asarray(h["pv"]), y)
    assert np.array_equal(np.asarray(h["op"]), u)
    assert np.array_equal(np.asarray(h["sp"]), r)


def test_mismatched_cell_runs_the_scaled_plant():
    cfg = load_config(CASE41)
    study = build_study(cfg, "tic1", laws=["imc"], dead_time=(1.0, 1.4))
    slow = next(s for s in study.specs if s.factors == (1.0, 1.0, 1.4))
    assert slow.plant.dead_time == pytest.approx(7.0)
    a, b = run_cell(_nominal(study, "imc")), run_cell(slow)
    assert a["iae_sp"] != b["iae_sp"]
    assert a["verdict"] == "converged" and a["overshoot_pct"] == 0.0


def test_case43_dead_time_error_mm99_unstable_spsmc_stable():
    """The paper's Fig. 11 claim on the example's loop (output limits +-1 as configured):
    +20 % dead time makes MM99 unstable (its oscillation grows until the +-1 output limits
    hold it in a limit cycle); SPSMC's (eq 33 delta) decays."""
    cfg = load_config(CASE43)
    study = build_study(cfg, "lic1", laws=["spsmc", "mm99"], dead_time=(1.0, 1.2))
    out = {(s.law, s.factors[2]): run_cell(s) for s in study.specs}
    assert out["spsmc", 1.0]["verdict"] == "converged"
    assert out["mm99", 1.0]["verdict"] == "converged"
    assert out["spsmc", 1.2]["stable"], out["spsmc", 1.2]
    mm = out["mm99", 1.2]
    assert not mm["stable"] and mm["verdict"] in ("growing", "limit_cycle"), mm
    assert mm["limited_fraction"] > 0.05 and mm["final_swing"] > 1.0


def test_study_defaults_and_refusals(tmp_path):
    cfg = load_config(CASE41)
    study = build_study(cfg, "tic1", gain=(0.8, 1.25))
    labels = [lv.label for lv in study.laws]
    assert labels[0] == "imsmc" and "imc" in labels and "spsmc" not in labels
    # the grid holds no nominal cell: one per law is added, off the grid
    extra = [s for s in study.specs if not s.grid]
    assert len(extra) == len(labels) and all(s.factors == (1.0, 1.0, 1.0) for s in extra)
    assert [s.index for s in study.specs] == list(range(len(study.specs)))
    with pytest.raises(StudyError, match="no loop named 'tic9'; loops: tic1"):
        build_study(cfg, "tic9")
    with pytest.raises(StudyError, match="spsmc is designed for IFOPTD models"):
        build_study(cfg, "tic1", laws=["spsmc"])
    with pytest.raises(StudyError, match="'lamda' is not a tuning key of imsmc"):
        build_study(cfg, "tic1", laws=["imsmc:lamda=0.1"])
    with pytest.raises(StudyError, match="must be KEY=VALUE"):
        build_study(cfg, "tic1", laws=["imsmc:0.1"])
    bad = tmp_path / "bad.scenario.yaml"
    bad.write_text("duration: 100\nevents:\n  - {at: 0, loop: tic1, sp: 1.0}\n"
                   "  - {at: 50, loop: tic1, mode: manual}\n")
    with pytest.raises(StudyError, match=r"events\[1\]: a mode event on loop tic1"):
        build_study(cfg, "tic1", scenario=str(bad))
    late = tmp_path / "late.scenario.yaml"
    late.write_text("duration: 100\nevents:\n  - {at: 0, loop: tic1, sp: 1.0}\n"
                    "  - {at: 50, sensor: y, load: 0.1}\n")
    with pytest.raises(StudyError, match="the load at 50 s is not before the end of the run"):
        build_study(cfg, "tic1", scenario=str(late), duration=40.0)


def test_default_laws_leave_out_a_rule_that_refuses_the_model_with_a_note():
    study = build_study(load_config(CASE43), "lic1", dead_time=(1.0,))
    assert [lv.label for lv in study.laws] == ["spsmc", "mm99"]
    assert any(n.startswith("law pid left out: the pid tuning rule refused the model")
               for n in study.notes), study.notes


def test_override_keeps_the_rest_of_the_tuning():
    cfg = load_config(CASE43)
    study = build_study(cfg, "lic1", laws=["spsmc", "spsmc:delta=0.139"])
    a, b = study.laws
    assert b.tuning["delta"] == 0.139 and b.sources["delta"] == "override"
    assert {k: v for k, v in a.tuning.items() if k != "delta"} == \
        {k: v for k, v in b.tuning.items() if k != "delta"}


def test_noise_is_seeded_per_cell_and_changes_the_run():
    cfg = load_config(CASE41)
    study = build_study(cfg, "tic1", laws=["imc"], gain=(1.0, 1.1), noise_sd=0.01, seed=3)
    s0, s1 = study.specs[0], study.specs[1]
    y0a, y0b = simulate(s0)[2], simulate(s0)[2]
    assert np.array_equal(y0a, y0b)                         # same cell, same bits
    quiet = build_study(cfg, "tic1", laws=["imc"], gain=(1.0, 1.1)).specs[0]
    assert not np.array_equal(simulate(quiet)[2], y0a)      # the noise acts
    assert run_cell(s0)["band"] == pytest.approx(0.04)      # 4 SD
