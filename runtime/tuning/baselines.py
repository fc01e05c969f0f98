"""Tuning of the research baselines: classical SMC (Camacho & Smith 2000) and MM99.

* :func:`classic_smc` -- :class:`runtime.laws.smc_classic.ClassicSMC` from a FOPTD model.
* :func:`mm99` -- :class:`runtime.laws.mm99.MM99` from an IFOPTD model.

Each returns a :class:`runtime.tuning.TuningResult` whose ``params`` are the law's constructor
keyword arguments, with ``sources`` per parameter. When the model is the paper's own reduced
model (eq 37 for the SMC of Table 1, eq 41 for the MM99 of Table 3; within
:data:`runtime.tuning.paper.PAPER_MODEL_RTOL`), ``table_differences`` lists the printed values
the equations do not reproduce to their printed digits, each with its explanation.

Classical SMC (Camacho & Smith, ISA Trans. 39 (2000) 205-218; the equations as quoted in the
later literature, see ``docs/baselines-smc-mm99.md``), model ``K e^{-t0 s}/(tau s + 1)``::

    lambda1 = (t0 + tau)/(t0 tau)                 [1/s]
    lambda0 = r lambda1^2,  r <= 1/4 (bound)      [1/s^2]   default r = 1/4 (critical damping)
    KD      = (0.51/|K|) (tau/t0)^0.76            [OP]
    delta   = 0.68 + 0.12 |K| KD lambda1          [PV/s]

MM99 (Matausek & Micic, IEEE TAC 41(8) 1996 and 44(8) 1999), model
``Kv e^{-theta s}/(s (tau s + 1))`` with the lumped time ``L`` (default ``tau + theta``)::

    Kr = 1/(|Kv| Tr)          Tr: the desired set-point time constant (a free choice)
    Ko = 0.7239/(|Kv| L)      as quoted by Camacho et al. 2007, eq 34
    Td = 0.4 L                eq 35

Gains are magnitudes; the laws take the process action from ``sign(K)``.
"""

from __future__ import annotations

from runtime.laws.base import check_positive as _positive
from runtime.models import FOPTD, IFOPTD, ProcessModel
from runtime.tuning import TuningResult
from runtime.tuning.paper import PAPER_MODEL_RTOL, PaperTable, compare_with_table
from runtime.tuning.checks import TuningError, tuned
from runtime.tuning.checks import require_model as _require

CS2000 = "Camacho & Smith, ISA Trans. 39 (2000) 205-218"
MM96 = "Matausek & Micic, IEEE TAC 41(8) (1996) 1199-1203"
MM99_REF = "Matausek & Micic, IEEE TAC 44(8) (1999) 1603-1606"
CRG2007 = "Camacho, Rojas, Garcia-Gabin, ISA Trans. 46 (2007) 95-101"

SMC_LAM0_BOUND = 0.25
"""``lambda0 <= lambda1^2/4``: the surface ``s^2 + lambda1 s + lambda0`` is not oscillatory."""

SMC_KD_COEFFICIENT = 0.51
SMC_KD_EXPONENT = 0.76
SMC_DELTA = (0.68, 0.12)

MM99_KO_COEFFICIENT = 0.7239
MM99_TD_FACTOR = 0.4

MM99_TR_FRACTION = 0.1
"""Default ``Tr`` as a fraction of ``L`` (chosen here; Table 3 used 2.4 = 0.11 L)."""

BASELINE_TABLES: dict[str, PaperTable] = {
    "smc": PaperTable("smc", "Table 1", "4.1", FOPTD(1.0, 1.3, 5.68), "eq 37",
                      {"lam0": "0.19", "lam1": "0.87", "kd": "0.21", "delta": "0.70"}),
    "mm99": PaperTable("mm99", "Table 3", "4.3", IFOPTD(1.0, 1.28, 20.64), "eq 41",
                       {"kr": "0.417", "ko": "0.027", "td": "10.56"}),
}
"""The baselines' columns of the paper's Tables 1 and 3, as printed (Table 3 also prints
``Tr = 2.4``, not a law parameter)."""

_EXPLANATIONS: dict[tuple[str, str], str] = {
    ("smc", "lam1"): "(t0+tau)/(t0 tau) on eq 37 gives 0.945; Table 1's 0.87 is the value for "
                     "FOPTD(1, 1.5, 4.85) (0.873), the model near which all four printed SMC "
                     "values fit (Table 1's IMC column also uses tau = 1.5)",
    ("smc", "lam0"): "lambda1^2/4 on eq 37 gives 0.223; Table 1's 0.19 is lambda1^2/4 with the "
                     "printed lambda1 = 0.87 (0.189), i.e. FOPTD(1, 1.5, 4.85)",
    ("smc", "kd"): "(0.51/|K|)(tau/t0)^0.76 on eq 37 gives 0.166; Table 1's 0.21 is the value "
                   "for FOPTD(1, 1.5, 4.85) (0.209)",
    ("smc", "delta"): "0.68 + 0.12 |K| KD lambda1 is insensitive to the model: 0.699 on eq 37, "
                      "0.702 on FOPTD(1, 1.5, 4.85)",
    ("mm99", "kr"): "Kr = 1/(|Kv| Tr) depends on the free choice Tr; Table 3's 0.417 is "
                    "Tr = 2.4 (pass tr=2.4)",
    ("mm99", "ko"): "0.7239/(|Kv| L) with L = tau + theta = 21.92 gives 0.0330 (the SPSMC column "
                    "of Table 3 prints exactly this, 0.033); the MM99 column's 0.027 fits "
                    "L = 26.4, whose origin is not known (pass lumped_time=26.4)",
    ("mm99", "td"): "0.4 L with L = tau + theta = 21.92 gives 8.77 (the SPSMC column's tau_d); "
                    "the MM99 column's 10.56 is exactly 0.4 * 26.4 (pass lumped_time=26.4)",
}


def _is_table_model(model: ProcessModel, table: PaperTable) -> bool:
    ref = table.model
    if model.kind != ref.kind:
        return False
    pairs = ((model.gain, ref.gain), (model.tau, ref.tau), (model.dead_time, ref.dead_time))
    return all(abs(a - b) <= PAPER_MODEL_RTOL * abs(b) for a, b in pairs)


def _with_table(result: TuningResult) -> TuningResult:
    table = BASELINE_TABLES[result.law]
    if _is_table_model(result.model, table):
        diffs = compare_with_table(result, table)
        for d in diffs:
            d.explanation = _EXPLANATIONS.get((result.law, d.param), d.explanation)
        result.table_differences = diffs
        result.notes.append(f"the model is the paper's {table.model_source}: compared with the "
                            f"printed {table.table} ({len(diffs)} value(s) differ)")
    return result


def classic_smc(model: ProcessModel, *, lam0_ratio: float = SMC_LAM0_BOUND,
                derivative_filter: float | None = None, ts: float | None = None) -> TuningResult:
    """Tuning of the classical SMC (Camacho & Smith 2000) for a FOPTD model.

    Args:
        model: FOPTD ``K e^{-t0 s}/(tau s + 1)``, ``t0 > 0``.
        lam0_ratio: ``lambda0 / lambda1^2``, in ``(0, 1/4]``; default ``1/4``, the bound taken as
            the value (critical damping of the sliding surface).
        derivative_filter: ``Tf`` (s) of the law's ``dX/dt`` filter; default: the law's own
            (``tau/10``). Only passed on when given.
        ts: sample period (s); accepted for the registry's signature, not used by the rules.
    """
    _require(model, "foptd", "classical SMC")
    r = tuned("lam0_ratio", _positive, lam0_ratio)
    if r > SMC_LAM0_BOUND:
        raise TuningError.refused("lam0_ratio", "<= 1/4 (lambda0 <= lambda1^2/4)", lam0_ratio)
    k, tau, t0 = abs(model.gain), model.tau, model.dead_time
    lam1 = (t0 + tau) / (t0 * tau)
    lam0 = r * lam1 * lam1
    kd = (SMC_KD_COEFFICIENT / k) * (tau / t0) ** SMC_KD_EXPONENT
    delta = SMC_DELTA[0] + SMC_DELTA[1] * k * kd * lam1
    params: dict[str, float | str] = {"lam1": lam1, "lam0": lam0, "kd": kd, "delta": delta}
    sources = {
        "lam1": f"lambda1 = (t0 + tau)/(t0 tau), cancels dX/dt in U_C ({CS2000})",
        "lam0": f"lambda0 = {r:g} lambda1^2 (bound lambda0 <= lambda1^2/4, {CS2000})",
        "kd": f"KD = (0.51/|K|)(tau/t0)^0.76 ({CS2000})",
        "delta": f"delta = 0.68 + 0.12 |K| KD lambda1 ({CS2000})",
    }
    notes = [
        "equations as quoted in the literature; the primary text could not be read "
        "(docs/baselines-smc-mm99.md)",
        "the integral action sits inside the boundary layer: a constant load is rejected "
        f"without offset only while the output it needs beyond U_C stays below KD = {kd:.4g}",
    ]
    if r == SMC_LAM0_BOUND:
        notes.append("lambda0 is its bound lambda1^2/4 taken as the value (critical damping)")
    if derivative_filter is not None:
        params["derivative_filter"] = tuned("derivative_filter", _positive, derivative_filter)
        sources["derivative_filter"] = "given"
    return _with_table(TuningResult("smc", model, params, sources, notes))


def mm99(model: ProcessModel, *, tr: float | None = None, lumped_time: float | None = None,
         predictor: str = "ipdt", derivative_filter: float | None = None,
         ts: float | None = None) -> TuningResult:
    """Tuning of MM99 (Matausek & Micic) for an IFOPTD model.

    Args:
        model: IFOPTD ``Kv e^{-theta s}/(s (tau s + 1))``, ``theta > 0``.
        tr: desired set-point time constant ``Tr`` (s); default ``L/10`` (chosen here, see
            :data:`MM99_TR_FRACTION`). Table 3 used 2.4.
        lumped_time: ``L`` (s) of the ``Ko`` and ``Td`` rules; default ``tau + theta``, the
            integrator-plus-dead-time approximation of the IFOPTD model (and eqs 34-35).
        predictor: passed to the law, ``"ipdt"`` (default) or ``"ifoptd"``.
        derivative_filter: ``Tf`` (s); default: the law's own (``Td/10``). Only passed on
            when given.
        ts: sample period (s); accepted for the registry's signature, not used by the rules.
    """
    _require(model, "ifoptd", "MM99")
    if predictor not in ("ipdt", "ifoptd"):
        raise TuningError.refused("predictor", "'ipdt' or 'ifoptd'", predictor)
    kv = abs(model.gain)
    lumped = (model.tau + model.dead_time if lumped_time is None
              else tuned("lumped_time", _positive, lumped_time))
    t_r = MM99_TR_FRACTION * lumped if tr is None else tuned("tr", _positive, tr)
    kr = 1.0 / (kv * t_r)
    ko = MM99_KO_COEFFICIENT / (kv * lumped)
    td = MM99_TD_FACTOR * lumped
    params: dict[str, float | str] = {"kr": kr, "ko": ko, "td": td, "predictor": predictor}
    l_src = "L = tau + theta" if lumped_time is None else "L given"
    sources = {
        "kr": f"Kr = 1/(|Kv| Tr), Tr = {t_r:g} s ({'L/10, chosen here' if tr is None else 'given'};"
              f" {MM96})",
        "ko": f"Ko = 0.7239/(|Kv| L), {l_src} ({MM99_REF} as quoted in {CRG2007}, eq 34)",
        "td": f"Td = 0.4 L, {l_src} ({CRG2007}, eq 35)",
        "predictor": ("MM's model Kv e^{-L s}/s with L = theta + tau" if predictor == "ipdt"
                      else "the IFOPTD model itself in the predictor"),
    }
    notes = [
        f"Tr = {t_r:g} s (the set-point closed-loop time constant; Kr = {kr:.4g})",
        "the MM96/MM99 texts could not be read; the structure and the Ko/Td rules are those "
        "quoted by the 2007 paper and the literature (docs/baselines-smc-mm99.md)",
        "Ko of eq 34 divides by Km; the law takes magnitudes and applies sign(Kv) itself",
    ]
    if derivative_filter is not None:
        params["derivative_filter"] = tuned("derivative_filter", _positive, derivative_filter)
        sources["derivative_filter"] = "given"
    return _with_table(TuningResult("mm99", model, params, sources, notes))


__all__ = ["BASELINE_TABLES", "classic_smc", "mm99"]
