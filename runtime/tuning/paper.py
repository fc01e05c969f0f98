"""Tuning equations of the paper's three laws (Camacho, Rojas, Garcia-Gabin 2007).

* :func:`imsmc` -- IM-SMC, eqs 17-19 (FOPTD model).
* :func:`tdsmc` -- TDSMC, eqs 23-25 (FOPTD model), ``Kp`` from Dahlin's PID gain.
* :func:`spsmc` -- SPSMC, eqs 30-35 (IFOPTD model).

Each function returns a :class:`runtime.tuning.TuningResult` whose ``params`` are the keyword
arguments of the law's constructor, with the equation behind every value in ``sources`` and
the choices made in ``notes``.  When the model is the paper's own reduced model (eq 37, 39 or
41, within :data:`PAPER_MODEL_RTOL`), ``table_differences`` lists every printed value of
Tables 1-3 that the computed one does not reproduce to the printed digits.
:func:`paper_table` returns the printed tables themselves, so comparisons can be made
explicitly.

Symbols (paper notation -> ``ProcessModel``): ``Km`` = ``gain`` (PV units per OP unit; for an
IFOPTD model per OP unit per second), ``tau_m`` = ``tau`` (s), ``t0m`` = ``dead_time`` (s).
The paper's time unit ("UT") is used unchanged as seconds.  Gains that multiply ``1/Km`` use
``|Km|``; the process action enters the laws through ``sign(Km)`` (eq 5), except ``Ko`` of
eq 34, which divides by ``Km`` itself and so carries its sign.

Choices where the paper gives a bound or is ambiguous (see ``docs/tuning-and-identification.md``):

* Eq 17 is an upper bound ``lambda <= 1/(tau+theta)``.  Default ``lambda = 0.70`` times the
  bound (:data:`IMSMC_LAM_FRACTION`): the proportion Table 1 used (0.10 of 0.143); it keeps a
  30 % margin, so the bound still holds when ``tau + theta`` is over-estimated by up to 43 %.
* Eq 18 is a lower bound ``KD >= (0.8/|K|)(tau/theta)^0.76``.  Default ``KD = 3.45`` times the
  bound (:data:`IMSMC_KD_FACTOR`): the proportion of Table 1 (0.90 against 0.261), the only
  published IM-SMC tuning.  Both defaults reproduce Table 1 to its printed digits on eq 37.
* Eq 30 has two branches that overlap at ``CR = 4``; ``CR >= 4`` takes ``1.5/tau`` (the
  smaller, more cautious gain), ``CR < 4`` takes ``4/tau``.
* Eq 31, garbled in the text, is read ``lambda0 = lambda1^2/8`` (matches Table 3).
"""

from __future__ import annotations

from dataclasses import dataclass

from runtime.models import FOPTD, IFOPTD, ProcessModel
from runtime.tuning import TableDifference, TuningResult
from runtime.tuning.classic import DAHLIN_SOURCE, dahlin_pid
from runtime.tuning.checks import positive_or_none as _positive
from runtime.tuning.checks import require_model as _require
from runtime.tuning.checks import tuned
from runtime.tuning.sampled import tdsmc_ks_bound

IMSMC_LAM_FRACTION = 0.70
"""Default ``lambda`` as a fraction of the eq-17 bound ``1/(tau + theta)`` (Table 1: 0.10/0.143)."""

IMSMC_KD_FACTOR = 3.45
"""Default ``KD`` as a multiple of the eq-18 bound ``(0.8/|K|)(tau/theta)^0.76`` (Table 1: 0.90/0.261)."""

TDSMC_KS_FACTOR = 15.0
"""``Ks = 15 Kp`` (eq 25)."""

SPSMC_CR_BOUNDARY = 4.0
"""Eq 30's branch boundary on ``CR = theta/tau``; ``CR >= 4`` takes ``lambda1 = 1.5/tau``."""

PAPER_MODEL_RTOL = 0.02
"""Relative tolerance on ``K``, ``tau`` and ``theta`` for "this is the paper's model"."""

PARAM_UNITS: dict[str, dict[str, str]] = {
    "imsmc": {"lam": "1/s", "kd": "OP", "delta": "PV"},
    "tdsmc": {"ks": "OP/PV", "kd": "OP", "delta": "OP (units of S)"},
    "spsmc": {"lam1": "1/s", "lam0": "1/s^2", "kd": "OP", "delta": "PV/s (units of S)",
              "ko": "OP/PV", "tau_d": "s"},
}
"""Units of each parameter (``OP``: output units, ``PV``: process-variable units)."""


@dataclass(frozen=True)
class PaperTable:
    """One law's column of the paper's Tables 1-3, as printed.

    Attributes:
        law: law kind (``"imsmc"``, ``"tdsmc"``, ``"spsmc"``).
        table: ``"Table 1"`` ...
        case: section of the paper (``"4.1"`` ...).
        model: the reduced model the paper tuned on.
        model_source: where the model is printed (``"eq 37"`` ...).
        printed: parameter name (the law's keyword) -> value as printed, as a string so that
            the number of printed digits is kept.
    """

    law: str
    table: str
    case: str
    model: ProcessModel
    model_source: str
    printed: dict[str, str]

    def value(self, param: str) -> float:
        return float(self.printed[param])

    def resolution(self, param: str) -> float:
        """Half a unit of the last printed digit: the rounding a printed value carries."""
        text = self.printed[param]
        decimals = len(text.split(".")[1]) if "." in text else 0
        return 0.5 * 10.0 ** (-decimals)


PAPER_TABLES: dict[str, PaperTable] = {
    "imsmc": PaperTable("imsmc", "Table 1", "4.1", FOPTD(1.0, 1.3, 5.68), "eq 37",
                        {"lam": "0.10", "kd": "0.90", "delta": "0.69"}),
    "tdsmc": PaperTable("tdsmc", "Table 2", "4.2", FOPTD(1.0, 1.3, 10.68), "eq 39",
                        {"ks": "1.07", "kd": "0.164", "delta": "0.695"}),
    "spsmc": PaperTable("spsmc", "Table 3", "4.3", IFOPTD(1.0, 1.28, 20.64), "eq 41",
                        {"lam1": "1.172", "lam0": "0.172", "kd": "0.09", "delta": "0.139",
                         "ko": "0.033", "tau_d": "8.77"}),
}

_CASES = {t.case: t.law for t in PAPER_TABLES.values()}

# Why a printed value differs from the equations, per (law, param).  Established by hand:
# Table 2's KD, Ks and delta all fit eqs 23-25 on FOPTD(1, 1.5, 10.5), the model Table 2's
# DTC column (Kc 0.07, Ti 1.5, Td 5.25) was tuned on, rather than on eq 39.
_EXPLANATIONS: dict[tuple[str, str], str] = {
    ("imsmc", "lam"): "eq 17 is an upper bound (1/(tau+theta)); Table 1 chose 0.10, 0.70 of it; "
                      "the value here is the chosen fraction of the bound",
    ("imsmc", "kd"): "eq 18 is a lower bound; Table 1 chose 0.90, 3.45 times it; the value here "
                     "is the chosen multiple of the bound",
    ("imsmc", "delta"): "eq 19 with the lambda and KD chosen here, not Table 1's",
    ("tdsmc", "kd"): "eq 23 on eq 39's model gives 0.145; the printed 0.164 is eq 23 on "
                     "FOPTD(K=1, tau=1.5, theta=10.5), the model Table 2's DTC column fits",
    ("tdsmc", "ks"): "15 Kp with Dahlin's Kc = tau/(K(tau_c+theta)), tau_c = theta, on eq 39 "
                     "gives 15*0.0609 = 0.913; the printed 1.07 is 15*0.0714, Dahlin's Kc for "
                     "FOPTD(1, 1.5, 10.5) (Table 2 prints Kc = 0.07)",
    ("tdsmc", "delta"): "eq 24 depends weakly on the model: 0.695 both with KD = 0.145 on eq 39 "
                        "and with KD = 0.164 on FOPTD(1, 1.5, 10.5)",
    ("spsmc", "delta"): "eq 33 gives 2[0.68 + 0.12 |K| KD lambda1] = 1.385; the printed 0.139 is "
                        "that value divided by 10 to the printed digits (0.1385): a shifted "
                        "decimal point, or a factor 0.2 instead of 2 in eq 33; which one the "
                        "simulations of Figs 10-11 used cannot be told from the text",
}


def paper_table(case: str) -> PaperTable:
    """The printed tuning of one of the paper's laws.

    Args:
        case: a law kind (``"imsmc"``, ``"tdsmc"``, ``"spsmc"``), a section number
            (``"4.1"``, ``"4.2"``, ``"4.3"``) or a table name (``"table1"`` ... ``"table3"``).
    """
    key = str(case).strip().lower().replace(" ", "")
    if key.startswith("table") and key[5:] in ("1", "2", "3"):
        key = ("imsmc", "tdsmc", "spsmc")[int(key[5:]) - 1]
    key = _CASES.get(key, key)
    if key not in PAPER_TABLES:
        raise ValueError(f"no paper table for {case!r}; known: imsmc, tdsmc, spsmc, 4.1, 4.2, "
                         f"4.3, table1, table2, table3")
    return PAPER_TABLES[key]


def is_paper_model(model: ProcessModel, law: str, rtol: float = PAPER_MODEL_RTOL) -> bool:
    """True when ``model`` is the reduced model the paper tuned ``law`` on (within ``rtol``)."""
    ref = PAPER_TABLES[law].model
    if model.kind != ref.kind:
        return False
    pairs = ((model.gain, ref.gain), (model.tau, ref.tau), (model.dead_time, ref.dead_time))
    return all(abs(a - b) <= rtol * abs(b) for a, b in pairs)


def compare_with_table(result: TuningResult, table: PaperTable | None = None) -> list[TableDifference]:
    """Printed values of ``table`` (default: the law's own) that ``result`` does not reproduce.

    A value counts as reproduced when it rounds to the printed digits, i.e. differs from the
    printed value by at most half a unit of its last digit.
    """
    table = table or PAPER_TABLES[result.law]
    out: list[TableDifference] = []
    for param in table.printed:
        computed = float(result.params[param])
        printed = table.value(param)
        if abs(computed - printed) > table.resolution(param) + 1e-12:
            why = _EXPLANATIONS.get((table.law, param),
                                    "the equations with the choices made here give another value")
            out.append(TableDifference(param=param, printed=printed, computed=computed,
                                       table=table.table, explanation=why))
    return out


def _finish(result: TuningResult) -> TuningResult:
    law = result.law
    if is_paper_model(result.model, law):
        t = PAPER_TABLES[law]
        result.notes.append(f"the model is the paper's {t.model_source} (case {t.case}); "
                            f"printed {t.table}: " +
                            ", ".join(f"{k} = {v}" for k, v in t.printed.items()))
        result.table_differences.extend(compare_with_table(result, t))
    return result


def imsmc(model: ProcessModel, lam: float | None = None, kd: float | None = None) -> TuningResult:
    """IM-SMC tuning, eqs 17-19, for an FOPTD model.

    ``lambda <= 1/(tau+theta)`` (eq 17) and ``KD >= (0.8/|K|)(tau/theta)^0.76`` (eq 18) are
    bounds; without ``lam``/``kd`` the values are :data:`IMSMC_LAM_FRACTION` times the first
    and :data:`IMSMC_KD_FACTOR` times the second.  ``delta = 0.68 + 0.12 |K| KD lambda``
    (eq 19) always follows from the chosen values.

    Args:
        model: FOPTD ``K e^{-theta s}/(tau s + 1)`` with ``theta > 0``.
        lam: ``lambda`` in 1/s to use instead of the default (Table 1: ``0.10``).  A value above
            the eq-17 bound is accepted and flagged in ``notes``.
        kd: ``KD`` in OP units instead of the default (Table 1: ``0.90``); a value below the
            eq-18 bound is accepted and flagged.

    Returns:
        ``params`` ``lam``, ``kd``, ``delta`` for :class:`runtime.laws.imsmc.IMSMC`.
    """
    _require(model, "foptd", "IM-SMC")
    lam_v = tuned("lam", _positive, lam, name="lam (lambda)")
    kd_v = tuned("kd", _positive, kd, name="kd (KD)")
    k, tau, theta = abs(model.gain), model.tau, model.dead_time
    lam_bound = 1.0 / (tau + theta)
    kd_bound = (0.8 / k) * (tau / theta) ** 0.76
    notes: list[str] = []
    if lam_v is None:
        lam_v = IMSMC_LAM_FRACTION * lam_bound
        lam_src = (f"eq 17 bound lambda <= 1/(tau+theta) = {lam_bound:.4g}; "
                   f"value = {IMSMC_LAM_FRACTION} x bound (Table 1's proportion)")
    else:
        lam_src = f"given; eq 17 bound 1/(tau+theta) = {lam_bound:.4g}"
        if lam_v > lam_bound:
            notes.append(f"lam = {lam_v:.4g} exceeds the eq-17 bound {lam_bound:.4g}")
    if kd_v is None:
        kd_v = IMSMC_KD_FACTOR * kd_bound
        kd_src = (f"eq 18 bound KD >= (0.8/|K|)(tau/theta)^0.76 = {kd_bound:.4g}; "
                  f"value = {IMSMC_KD_FACTOR} x bound (Table 1's proportion)")
    else:
        kd_src = f"given; eq 18 bound (0.8/|K|)(tau/theta)^0.76 = {kd_bound:.4g}"
        if kd_v < kd_bound:
            notes.append(f"kd = {kd_v:.4g} is below the eq-18 bound {kd_bound:.4g}")
    delta = 0.68 + 0.12 * k * kd_v * lam_v
    notes.append("eqs 17 and 18 are bounds from a Nelder-Mead search (first estimates); "
                 "lambda sets the speed of the sliding surface, KD the reaching gain")
    return _finish(TuningResult(
        law="imsmc", model=model,
        params={"lam": lam_v, "kd": kd_v, "delta": delta},
        sources={"lam": lam_src, "kd": kd_src,
                 "delta": "eq 19: delta = 0.68 + 0.12 |K| KD lambda"},
        notes=notes))


def tdsmc(model: ProcessModel, kp: float | None = None, ts: float | None = None
          ) -> TuningResult:
    """TDSMC tuning, eqs 23-25, for an FOPTD model.

    ``KD = (0.72/|K|)(tau/theta)^0.76`` (eq 23), ``delta = 0.68 + 0.12 |K| KD (theta+tau)/
    (theta tau)`` (eq 24), ``Ks = 15 Kp`` (eq 25) with ``Kp`` the gain of a PID controller;
    the paper used Dahlin's equations (Section 4.2), so the default ``Kp`` is Dahlin's series
    gain ``tau/(|K|(tau_c + theta))`` with ``tau_c = theta``
    (:func:`runtime.tuning.classic.dahlin_pid`).

    Args:
        model: FOPTD model with ``theta > 0``.
        kp: PID gain (OP per PV unit, positive magnitude) to use instead of Dahlin's, e.g. a
            Ziegler-Nichols gain for a more aggressive loop (the paper's remark under eq 25).
        ts: the loop's sample period (s), when known: ``Ks`` is then lowered to the bound of
            :func:`runtime.tuning.sampled.tdsmc_ks_bound` where eq 25 exceeds it (the
            boundary layer's gain per sample at most 1, no chatter; ``sources`` say so).

    Returns:
        ``params`` ``ks``, ``kd``, ``delta`` for :class:`runtime.laws.tdsmc.TDSMC`.
    """
    _require(model, "foptd", "TDSMC")
    kp_v = tuned("kp", _positive, kp)
    k, tau, theta = abs(model.gain), model.tau, model.dead_time
    if kp_v is None:
        kp_v = float(dahlin_pid(model).params["kc"])
        kp_src = f"Dahlin Kc = tau/(|K| 2 theta) = {kp_v:.4g} (tau_c = theta; {DAHLIN_SOURCE})"
    else:
        kp_src = f"Kp = {kp_v:.4g} given"
    kd = (0.72 / k) * (tau / theta) ** 0.76
    delta = 0.68 + 0.12 * k * kd * (theta + tau) / (theta * tau)
    ks = TDSMC_KS_FACTOR * kp_v
    ks_src = f"eq 25: Ks = 15 Kp; {kp_src}"
    if ts is not None:
        ks_max = tdsmc_ks_bound(model, kd, delta, ts)
        if ks > ks_max:
            ks_src = (f"{ks_max:.4g}, the bound of the sample period Ts = {ts:g} s (boundary "
                      f"layer gain per sample Ks KD |K| (1 - exp(-Ts/tau))/delta <= 1; eq 25's "
                      f"{ks:.4g} chatters at this Ts; runtime.tuning.sampled)")
            ks = ks_max
    return _finish(TuningResult(
        law="tdsmc", model=model,
        params={"ks": ks, "kd": kd, "delta": delta},
        sources={"ks": ks_src,
                 "kd": "eq 23: KD = (0.72/|K|)(tau/theta)^0.76",
                 "delta": "eq 24: delta = 0.68 + 0.12 |K| KD (theta+tau)/(theta tau)"},
        notes=["Ks sets the aggressiveness (eq 25 remark): a Ziegler-Nichols Kp gives a faster, "
               "less robust loop than Dahlin's"]))


def spsmc(model: ProcessModel, delta: float | None = None) -> TuningResult:
    """SPSMC tuning, eqs 30-35, for an IFOPTD model ``K e^{-theta s}/(s(tau s + 1))``.

    With ``CR = theta/tau``::

        lambda1 = 4/tau if CR < 4, 1.5/tau if CR >= 4          (eq 30)
        lambda0 = lambda1^2 / 8                                 (eq 31, read from Table 3)
        KD      = (0.75/|K|) CR^-0.76                           (eq 32)
        delta   = 2 [0.68 + 0.12 |K| KD lambda1]                (eq 33)
        |Ko|    = 0.7239 / (|K| (tau + theta))                  (eq 34; the law applies sign(K))
        tau_d   = 0.4 (tau + theta)                             (eq 35)

    Args:
        model: IFOPTD model with ``theta > 0``; ``K`` in PV units per OP unit per second.
        delta: boundary layer to use instead of eq 33 (Table 3 prints 0.139, see notes).

    Returns:
        ``params`` ``lam1``, ``lam0``, ``kd``, ``delta``, ``ko``, ``tau_d`` for
        :class:`runtime.laws.spsmc.SPSMC`.
    """
    _require(model, "ifoptd", "SPSMC")
    delta_v = tuned("delta", _positive, delta)
    km, tau, theta = model.gain, model.tau, model.dead_time
    k = abs(km)
    cr = theta / tau
    if cr >= SPSMC_CR_BOUNDARY:
        lam1, lam1_src = 1.5 / tau, f"eq 30, CR = theta/tau = {cr:.4g} >= 4: lambda1 = 1.5/tau"
    else:
        lam1, lam1_src = 4.0 / tau, f"eq 30, CR = theta/tau = {cr:.4g} < 4: lambda1 = 4/tau"
    lam0 = lam1 * lam1 / 8.0
    kd = (0.75 / k) * cr ** -0.76
    delta_eq = 2.0 * (0.68 + 0.12 * k * kd * lam1)
    ko = 0.7239 / (k * (tau + theta))
    tau_d = 0.4 * (tau + theta)
    notes = [
        "eq 30's branches overlap at CR = 4; CR = 4 takes the CR >= 4 branch (1.5/tau, the "
        "smaller gain)",
        "eq 31 is garbled in the text; read as lambda0 = lambda1^2/8, which reproduces Table 3",
        "Ko is given as a magnitude, 0.7239/(|K| (tau + theta)): the law applies sign(K), "
        "which is the sign eq 34's division by K gives; KD uses |K|",
    ]
    if delta_v is None:
        delta_v, delta_src = delta_eq, "eq 33: delta = 2 [0.68 + 0.12 |K| KD lambda1]"
        notes.append("Table 3 prints delta = 0.139, eq 33 / 10; pass delta to use another value")
    else:
        delta_src = f"given (eq 33 would give {delta_eq:.4g})"
    return _finish(TuningResult(
        law="spsmc", model=model,
        params={"lam1": lam1, "lam0": lam0, "kd": kd, "delta": delta_v, "ko": ko,
                "tau_d": tau_d},
        sources={"lam1": lam1_src,
                 "lam0": "eq 31 (as read): lambda0 = lambda1^2/8",
                 "kd": "eq 32: KD = (0.75/|K|) (theta/tau)^-0.76",
                 "delta": delta_src,
                 "ko": "eq 34: |Ko| = 0.7239/(|K| (tau + theta)) (Matausek & Micic 1999)",
                 "tau_d": "eq 35: tau_d = 0.4 (tau + theta) (Matausek & Micic 1999)"},
        notes=notes))


__all__ = ["IMSMC_KD_FACTOR", "IMSMC_LAM_FRACTION", "PAPER_MODEL_RTOL", "PAPER_TABLES",
           "PARAM_UNITS", "PaperTable", "SPSMC_CR_BOUNDARY", "TDSMC_KS_FACTOR",
           "compare_with_table", "imsmc", "is_paper_model", "paper_table", "spsmc", "tdsmc"]
