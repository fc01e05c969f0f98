"""Tuning equations of the paper's laws (eqs 17-19, 23-25, 30-35) against hand formulas and Tables 1-3."""

import math

import pytest

from runtime.laws import create_law
from runtime.models import FOPTD, IFOPTD
from runtime.tuning import tune
from runtime.tuning.classic import dahlin_pid
from runtime.tuning.paper import (
    IMSMC_KD_FACTOR,
    IMSMC_LAM_FRACTION,
    compare_with_table,
    imsmc,
    is_paper_model,
    paper_table,
    spsmc,
    tdsmc,
)

EQ37 = FOPTD(1.0, 1.3, 5.68)
EQ39 = FOPTD(1.0, 1.3, 10.68)
EQ41 = IFOPTD(1.0, 1.28, 20.64)


def printed(case, param):
    return paper_table(case).value(param)


# ----------------------------------------------------------------------------- IM-SMC

def test_imsmc_defaults_follow_the_bounds_by_hand():
    m = FOPTD(2.0, 3.0, 4.0)
    r = imsmc(m)
    lam = IMSMC_LAM_FRACTION / (3.0 + 4.0)
    kd = IMSMC_KD_FACTOR * (0.8 / 2.0) * (3.0 / 4.0) ** 0.76
    assert r.params["lam"] == pytest.approx(lam, rel=1e-12)
    assert r.params["kd"] == pytest.approx(kd, rel=1e-12)
    assert r.params["delta"] == pytest.approx(0.68 + 0.12 * 2.0 * kd * lam, rel=1e-12)
    assert "eq 17" in r.sources["lam"] and "eq 18" in r.sources["kd"]
    assert r.sources["delta"].startswith("eq 19")
    assert r.table_differences == []   # not the paper's model: nothing to compare


def test_imsmc_defaults_reproduce_table1_on_eq37():
    r = imsmc(EQ37)
    assert r.table_differences == []
    t = paper_table("4.1")
    for p in ("lam", "kd", "delta"):
        assert round(r.params[p], 2) == pytest.approx(t.value(p))
    # the printed values satisfy the bounds (docs/paper-notes.md, 'Bounds printed as tuning rules')
    assert 0.10 <= 1 / (1.3 + 5.68) == pytest.approx(0.1433, abs=1e-4)
    assert 0.8 * (1.3 / 5.68) ** 0.76 == pytest.approx(0.261, abs=1e-3)


def test_imsmc_table1_choice_passed_explicitly():
    r = imsmc(EQ37, lam=0.10, kd=0.90)
    assert r.params["lam"] == 0.10 and r.params["kd"] == 0.90
    assert r.params["delta"] == pytest.approx(0.68 + 0.12 * 0.90 * 0.10)
    assert r.table_differences == []
    assert not any("exceeds" in n or "below" in n for n in r.notes)


def test_imsmc_flags_values_beyond_the_bounds():
    r = imsmc(EQ37, lam=0.2, kd=0.1)
    assert any("exceeds the eq-17 bound" in n for n in r.notes)
    assert any("below the eq-18 bound" in n for n in r.notes)
    diffs = {d.param for d in r.table_differences}
    assert {"lam", "kd"} <= diffs


def test_imsmc_reverse_acting_uses_abs_gain():
    a, b = imsmc(FOPTD(-2.0, 3.0, 4.0)), imsmc(FOPTD(2.0, 3.0, 4.0))
    assert a.params == b.params


@pytest.mark.parametrize("model, match", [
    (IFOPTD(1.0, 1.0, 5.0), "FOPTD"),
    (FOPTD(1.0, 1.0, 0.0), "dead time"),
])
def test_imsmc_rejects_models(model, match):
    with pytest.raises(ValueError, match=match):
        imsmc(model)


@pytest.mark.parametrize("kw, name", [({"lam": -0.1}, "lam"), ({"kd": 0.0}, "kd"),
                                      ({"lam": float("nan")}, "lam")])
def test_imsmc_rejects_bad_choices(kw, name):
    with pytest.raises(ValueError, match=name):
        imsmc(EQ37, **kw)


def test_invalid_model_parameters_are_named():
    with pytest.raises(ValueError, match="tau"):
        FOPTD(1.0, -1.0, 5.0)


# ----------------------------------------------------------------------------- TDSMC

def test_tdsmc_by_hand_on_eq39():
    r = tdsmc(EQ39)
    kd = 0.72 * (1.3 / 10.68) ** 0.76
    kp = 1.3 / (1.0 * (10.68 + 10.68))            # Dahlin series gain, tau_c = theta
    assert kp == pytest.approx(dahlin_pid(EQ39).params["kc"])
    assert r.params["kd"] == pytest.approx(kd, rel=1e-12)
    assert r.params["kd"] == pytest.approx(0.145, abs=5e-4)
    assert r.params["delta"] == pytest.approx(0.68 + 0.12 * kd * (10.68 + 1.3) / (10.68 * 1.3))
    assert r.params["ks"] == pytest.approx(15 * kp)
    assert [r.sources[p][:5] for p in ("ks", "kd", "delta")] == ["eq 25", "eq 23", "eq 24"]


def test_tdsmc_table2_differences_recorded():
    r = tdsmc(EQ39)
    diffs = {d.param: d for d in r.table_differences}
    assert set(diffs) == {"ks", "kd"}                   # delta = 0.695 is reproduced
    assert round(r.params["delta"], 3) == printed("tdsmc", "delta")
    assert diffs["kd"].printed == 0.164 and diffs["kd"].computed == pytest.approx(0.1453, abs=1e-4)
    assert diffs["ks"].printed == 1.07 and diffs["ks"].computed == pytest.approx(0.913, abs=1e-3)
    assert all(d.table == "Table 2" and d.explanation for d in diffs.values())


def test_table2_fits_eqs_23_25_on_the_dtc_model():
    """Table 2's whole TDSMC column follows from eqs 23-25 on FOPTD(1, 1.5, 10.5)."""
    r = tdsmc(FOPTD(1.0, 1.5, 10.5))
    assert compare_with_table(r, paper_table("table2")) == []
    assert dahlin_pid(FOPTD(1.0, 1.5, 10.5)).params["kc"] == pytest.approx(0.0714, abs=1e-4)


def test_tdsmc_kp_given():
    r = tdsmc(EQ39, kp=0.0713)
    assert r.params["ks"] == pytest.approx(15 * 0.0713)
    assert round(r.params["ks"], 2) == printed("tdsmc", "ks")
    with pytest.raises(ValueError, match="kp"):
        tdsmc(EQ39, kp=0.0)
    with pytest.raises(ValueError, match="FOPTD"):
        tdsmc(EQ41)


# ----------------------------------------------------------------------------- SPSMC

def test_spsmc_by_hand_and_table3():
    r = spsmc(EQ41)
    lam1 = 1.5 / 1.28
    kd = 0.75 * (20.64 / 1.28) ** -0.76
    p = r.params
    assert p["lam1"] == pytest.approx(lam1) and p["lam0"] == pytest.approx(lam1 ** 2 / 8)
    assert p["kd"] == pytest.approx(kd)
    assert p["delta"] == pytest.approx(2 * (0.68 + 0.12 * kd * lam1))
    assert p["ko"] == pytest.approx(0.7239 / 21.92) and p["tau_d"] == pytest.approx(0.4 * 21.92)
    t = paper_table("4.3")
    for name in ("lam1", "lam0", "kd", "ko", "tau_d"):
        assert abs(p[name] - t.value(name)) <= t.resolution(name), name
    # the one difference: eq 33 gives ten times the printed delta
    assert [d.param for d in r.table_differences] == ["delta"]
    assert p["delta"] == pytest.approx(1.385, abs=1e-3)
    assert round(p["delta"] / 10, 3) == t.value("delta")


def test_spsmc_cr_boundary():
    assert spsmc(IFOPTD(1.0, 2.0, 8.0)).params["lam1"] == pytest.approx(1.5 / 2.0)      # CR = 4
    assert spsmc(IFOPTD(1.0, 2.0, 7.99)).params["lam1"] == pytest.approx(4.0 / 2.0)     # CR < 4
    assert spsmc(IFOPTD(1.0, 2.0, 7.99)).params["lam0"] == pytest.approx(2.0 ** 2 / 8)


def test_spsmc_sign_conventions_and_override():
    r = spsmc(IFOPTD(-0.5, 1.28, 20.64))
    assert r.params["ko"] == pytest.approx(0.7239 / (0.5 * 21.92))   # a magnitude
    assert r.params["kd"] > 0 and r.params["kd"] == pytest.approx(2 * spsmc(EQ41).params["kd"])
    r = spsmc(EQ41, delta=0.139)
    assert r.params["delta"] == 0.139 and r.table_differences == []
    with pytest.raises(ValueError, match="IFOPTD"):
        spsmc(EQ39)
    with pytest.raises(ValueError, match="delta"):
        spsmc(EQ41, delta=-1.0)


# ----------------------------------------------------------------------------- tables, registry

def test_paper_table_aliases_and_unknown():
    assert paper_table("imsmc") is paper_table("4.1") is paper_table("Table 1")
    assert paper_table("table3").model == EQ41
    with pytest.raises(ValueError, match="no paper table"):
        paper_table("4.4")


def test_table_comparison_only_near_the_paper_model():
    assert is_paper_model(FOPTD(1.0, 1.31, 5.70), "imsmc")
    assert not is_paper_model(FOPTD(1.0, 1.4, 5.68), "imsmc")
    assert tdsmc(FOPTD(1.0, 1.4, 10.68)).table_differences == []


@pytest.mark.parametrize("law, model", [("imsmc", EQ37), ("tdsmc", EQ39), ("spsmc", EQ41)])
def test_registry_and_law_constructors_accept_the_params(law, model):
    r = tune(law, model)
    assert r.law == law and set(r.sources) == set(r.params)
    d = r.to_dict()
    assert d["params"] == r.params and all(math.isfinite(v) for v in r.params.values())
    create_law(law, model, 0.1, **r.params)      # the keys are the law's keywords
