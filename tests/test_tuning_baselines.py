"""Tuning of the baselines: classical SMC (Table 1) and MM99 (Table 3)."""

from __future__ import annotations

import pytest

from runtime.laws import create_law
from runtime.models import FOPTD, IFOPTD
from runtime.tuning import tune
from runtime.tuning.baselines import BASELINE_TABLES, classic_smc, mm99

EQ37 = FOPTD(1.0, 1.3, 5.68)
EQ41 = IFOPTD(1.0, 1.28, 20.64)


def rounds_to(value: float, printed: str) -> bool:
    decimals = len(printed.split(".")[1])
    return abs(value - float(printed)) <= 0.5 * 10.0 ** (-decimals) + 1e-12


# -- classical SMC ------------------------------------------------------------------------

@pytest.mark.parametrize("k", [2.0, -2.0])
def test_classic_smc_hand_computed(k):
    # K = +-2, tau = 3, t0 = 1.5: lambda1 = 4.5/4.5 = 1, lambda0 = 1/4,
    # KD = 0.51/2 * 2^0.76, delta = 0.68 + 0.12*2*KD*1
    r = classic_smc(FOPTD(k, 3.0, 1.5))
    kd = 0.255 * 2.0 ** 0.76
    assert r.params["lam1"] == pytest.approx(1.0, rel=1e-15)
    assert r.params["lam0"] == pytest.approx(0.25, rel=1e-15)
    assert r.params["kd"] == pytest.approx(kd, rel=1e-15)
    assert r.params["delta"] == pytest.approx(0.68 + 0.24 * kd, rel=1e-15)
    assert set(r.sources) == set(r.params)
    assert r.table_differences == []          # not the paper's model: nothing compared


def test_classic_smc_lam0_ratio():
    r = classic_smc(EQ37, lam0_ratio=0.1)
    assert r.params["lam0"] == pytest.approx(0.1 * r.params["lam1"] ** 2)
    for bad in (0.0, 0.3, -1.0):
        with pytest.raises(ValueError, match="lam0_ratio"):
            classic_smc(EQ37, lam0_ratio=bad)


def test_classic_smc_against_table1_on_eq37():
    r = classic_smc(EQ37)
    diffs = {d.param: d for d in r.table_differences}
    # eq 37 reproduces delta only; lambda1, lambda0 and KD differ (docs/paper-notes.md, 'Table 1')
    assert set(diffs) == {"lam1", "lam0", "kd"}
    assert rounds_to(r.params["delta"], "0.70")
    assert diffs["lam1"].printed == 0.87 and diffs["lam1"].computed == pytest.approx(0.9453, abs=1e-4)
    assert diffs["lam0"].computed == pytest.approx(0.2234, abs=1e-4)
    assert diffs["kd"].computed == pytest.approx(0.1663, abs=1e-4)
    assert all(d.table == "Table 1" and "1.5" in d.explanation for d in diffs.values())


def test_table1_smc_values_fit_the_equations_on_tau_1p5_t0_4p85():
    r = classic_smc(FOPTD(1.0, 1.5, 4.85))
    for param, printed in BASELINE_TABLES["smc"].printed.items():
        assert rounds_to(r.params[param], printed), (param, r.params[param], printed)


# -- MM99 ---------------------------------------------------------------------------------

@pytest.mark.parametrize("kv", [0.5, -0.5])
def test_mm99_hand_computed(kv):
    r = mm99(IFOPTD(kv, 2.0, 8.0), tr=3.0)       # L = 10
    assert r.params["kr"] == pytest.approx(1.0 / (0.5 * 3.0), rel=1e-15)
    assert r.params["ko"] == pytest.approx(0.7239 / (0.5 * 10.0), rel=1e-15)
    assert r.params["td"] == pytest.approx(4.0, rel=1e-15)
    assert r.params["predictor"] == "ipdt"
    assert set(r.sources) == set(r.params)


def test_mm99_defaults_and_options():
    r = mm99(IFOPTD(1.0, 2.0, 8.0))
    assert r.params["kr"] == pytest.approx(1.0 / 1.0)            # Tr = L/10 = 1
    r = mm99(IFOPTD(1.0, 2.0, 8.0), lumped_time=20.0, predictor="ifoptd",
             derivative_filter=0.5)
    assert r.params["td"] == pytest.approx(8.0)
    assert r.params["predictor"] == "ifoptd"
    assert r.params["derivative_filter"] == 0.5
    for kw, name in ((dict(tr=0.0), "tr"), (dict(lumped_time=-1.0), "lumped_time"),
                     (dict(predictor="x"), "predictor"), (dict(derivative_filter=0.0),
                                                          "derivative_filter")):
        with pytest.raises(ValueError, match=name):
            mm99(EQ41, **kw)


def test_mm99_against_table3_on_eq41():
    r = mm99(EQ41)
    diffs = {d.param: d for d in r.table_differences}
    assert set(diffs) == {"kr", "ko", "td"}
    # with L = tau + theta the rules give the SPSMC column's Ko and tau_d (eqs 34-35)
    assert rounds_to(r.params["ko"], "0.033")
    assert rounds_to(r.params["td"], "8.77")
    assert all(d.table == "Table 3" for d in diffs.values())
    assert "26.4" in diffs["ko"].explanation and "26.4" in diffs["td"].explanation


def test_table3_mm99_values_with_tr_2p4_and_l_26p4():
    r = mm99(EQ41, tr=2.4, lumped_time=26.4)
    assert r.table_differences == []
    for param, printed in BASELINE_TABLES["mm99"].printed.items():
        assert rounds_to(r.params[param], printed)
    assert r.params["td"] == pytest.approx(10.56, rel=1e-12)


# -- both ---------------------------------------------------------------------------------

def test_model_kind_and_dead_time_are_checked():
    with pytest.raises(ValueError, match="FOPTD"):
        classic_smc(EQ41)
    with pytest.raises(ValueError, match="IFOPTD"):
        mm99(EQ37)
    with pytest.raises(ValueError, match="dead time"):
        classic_smc(FOPTD(1.0, 1.0, 0.0))
    with pytest.raises(TypeError):
        mm99("eq41")


@pytest.mark.parametrize("kind,model", [("smc", EQ37), ("mm99", EQ41)])
def test_registry_tunes_and_the_result_builds_the_law(kind, model):
    r = tune(kind, model, ts=0.1)
    assert r.law == kind
    law = create_law(kind, model, 0.1, **r.params)
    law.initialize(1.0, 1.0, 0.0)
    assert law.update(1.0, 1.0) == pytest.approx(0.0, abs=1e-12)
    d = r.to_dict()
    assert d["params"] == r.params and len(d["sources"]) == len(r.params)
