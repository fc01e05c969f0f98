"""Classical tuning rules for the baselines: Dahlin PID, Smith-predictor PID (DTC), IMC, PID.

Every function takes a reduced FOPTD model (``runtime.models.FOPTD``) and returns a
:class:`runtime.tuning.TuningResult` whose ``params`` are the constructor keyword arguments of
the matching law (``runtime.laws.pid.PID``, ``runtime.laws.smith_pid.SmithPID``,
``runtime.laws.imc.IMC``), with ``sources`` per parameter.

All rules here are continuous-time: the ``ts`` argument that :func:`runtime.tuning.tune`
may pass is accepted and ignored (the laws discretise exactly), except by :func:`smith_pid`,
whose derivative filter is bounded by the sample period (:mod:`runtime.tuning.sampled`).

Sign convention (all rules): the controller gain ``kc`` is returned as a **positive
magnitude**; the laws take the process action from ``sign(K)`` of their model, so a negative
process gain gives the mirrored controller without a negative ``kc``.

Dahlin's PID (Smith & Corripio, *Principles and Practice of Automatic Process Control*,
"controller synthesis" / Dahlin response for a first-order-plus-dead-time process), **series**
(interacting) form::

    Gc(s) = Kc (1 + 1/(Ti s)) (1 + Td s)
    Kc = tau / (|K| (tau_c + theta)),   Ti = tau,   Td = theta / 2

with the closed-loop time constant ``tau_c`` (default ``tau_c = theta``). (The same three
settings are the PID equivalent of IMC/direct synthesis with a first-order Pade approximation
of the dead time; in ISA form they read ``Kc' = (2 tau + theta)/(2 |K| (tau_c + theta))``,
``Ti' = tau + theta/2``, ``Td' = tau theta/(2 tau + theta)``.) The series settings
are converted exactly to the ISA/parallel ("standard") form
``Kc' (1 + 1/(Ti' s) + Td' s)`` with ``Kc' = Kc (Ti+Td)/Ti``, ``Ti' = Ti + Td``,
``Td' = Ti Td/(Ti + Td)``.
"""

from __future__ import annotations

import math

from runtime.models import FOPTD, ProcessModel
from runtime.tuning import TableDifference, TuningResult
from runtime.tuning.checks import TuningError, positive_or_none, tuned
from runtime.tuning.sampled import derivative_filter_bound

DAHLIN_SOURCE = (
    "Dahlin synthesis for FOPTD, series PID (Smith & Corripio, Principles and Practice of "
    "Automatic Process Control)"
)


def _check_foptd(model: ProcessModel, what: str) -> None:
    if not isinstance(model, ProcessModel):
        raise TypeError(f"model must be a ProcessModel, got {type(model).__name__}")
    if model.kind != "foptd":
        raise ValueError(f"{what} tuning needs an FOPTD model, got {model.kind.upper()}")


def series_to_isa(kc: float, ti: float, td: float) -> tuple[float, float, float]:
    """Exact conversion of series ``Kc(1+1/(Ti s))(1+Td s)`` to ISA ``Kc'(1+1/(Ti' s)+Td' s)``.

    Expanding the product: ``Kc[(Ti+Td)/Ti + 1/(Ti s) + Td s]``, hence
    ``Kc' = Kc (Ti+Td)/Ti``, ``Ti' = Ti + Td``, ``Td' = Ti Td/(Ti+Td)``.
    """
    f = (ti + td) / ti
    return kc * f, ti + td, ti * td / (ti + td)


def isa_to_parallel(kc: float, ti: float, td: float) -> tuple[float, float, float]:
    """ISA ``Kc(1 + 1/(Ti s) + Td s)`` to independent gains ``Kp + Ki/s + Kd s``."""
    return kc, kc / ti, kc * td


def dahlin_pid(model: ProcessModel, tau_c: float | None = None,
               ts: float | None = None) -> TuningResult:
    """Dahlin's PID settings for an FOPTD model, series form, with parallel/ISA equivalents.

    Args:
        model: FOPTD ``K e^{-theta s}/(tau s+1)``; ``theta > 0`` (``theta = 0`` would give an
            infinite gain with the default ``tau_c = theta``; pass ``tau_c`` then).
        tau_c: desired closed-loop time constant in seconds (default ``theta``).

    Returns:
        ``params`` for ``runtime.laws.pid.PID`` in series form: ``form="series"``, ``kc``
        (positive magnitude, OP units per PV unit), ``ti`` and ``td`` (seconds). ``notes`` give
        the ISA (standard) and independent-gain equivalents, clearly labelled.
    """
    _check_foptd(model, "Dahlin PID")
    tau, theta, k = model.tau, model.dead_time, abs(model.gain)
    tc = tuned("tau_c", positive_or_none, tau_c)
    if tc is None:
        if theta <= 0.0:
            raise TuningError(("tau_c",), "must be given when the model has no dead time "
                                          "(theta = 0)")
        tc = theta
        tc_src = "default tau_c = theta"
    else:
        tc_src = "tau_c given"
    kc = tau / (k * (tc + theta))
    ti = tau
    td = theta / 2.0
    kc_i, ti_i, td_i = series_to_isa(kc, ti, td)
    _, ki, kd = isa_to_parallel(kc_i, ti_i, td_i)
    params: dict[str, float | str] = {"form": "series", "kc": kc, "ti": ti, "td": td}
    sources = {
        "form": "Dahlin's rule gives series (interacting) settings",
        "kc": f"Kc = tau/(|K| (tau_c + theta)), {tc_src}; {DAHLIN_SOURCE}",
        "ti": f"Ti = tau; {DAHLIN_SOURCE}",
        "td": f"Td = theta/2; {DAHLIN_SOURCE}",
    }
    notes = [
        f"series settings: Kc = {kc:.6g}, Ti = {ti:.6g} s, Td = {td:.6g} s (tau_c = {tc:.6g} s)",
        f"ISA/standard (non-interacting) equivalent, Kc'(1 + 1/(Ti' s) + Td' s): "
        f"Kc' = {kc_i:.6g}, Ti' = {ti_i:.6g} s, Td' = {td_i:.6g} s",
        f"independent-gain (parallel) equivalent, Kp + Ki/s + Kd s: "
        f"Kp = {kc_i:.6g}, Ki = {ki:.6g} /s, Kd = {kd:.6g} s",
        "series settings entered unchanged into an ISA PID give a different controller; "
        "use form='series' or the converted values",
        "kc is a positive magnitude: the law takes the action from sign(K) of its model",
    ]
    diffs = _table2_differences(model, params) if tau_c is None else []
    return TuningResult(law="pid", model=model, params=params, sources=sources, notes=notes,
                        table_differences=diffs)




# -- the paper's models, for the table comparisons -----------------------------------------------
def _near(model: ProcessModel, gain: float, tau: float, theta: float, rel: float = 0.02) -> bool:
    return (model.kind == "foptd"
            and abs(model.gain - gain) <= rel * abs(gain)
            and abs(model.tau - tau) <= rel * tau
            and abs(model.dead_time - theta) <= rel * theta)


def is_eq37(model: ProcessModel) -> bool:
    """The model of case 4.1, eq 37: ``e^{-5.68 s}/(1.3 s + 1)`` (within 2 %)."""
    return _near(model, 1.0, 1.3, 5.68)


def is_eq39(model: ProcessModel) -> bool:
    """The model of case 4.2, eq 39: ``e^{-10.68 s}/(1.3 s + 1)`` (within 2 %)."""
    return _near(model, 1.0, 1.3, 10.68)


TABLE2_DTC = {"kc": 0.07, "ti": 1.5, "td": 5.25}
"""Table 2's DTC (Smith predictor + PID) settings as printed, series form."""

TABLE2_RESOLUTION = {"kc": 0.005, "ti": 0.05, "td": 0.005}
"""Half a unit of the last printed digit of Table 2: closer values are the printed ones."""


def _table2_differences(model: ProcessModel, params: dict) -> list[TableDifference]:
    """Table 2 (DTC, Dahlin PID) against Dahlin's rule on eq 39, parameter by parameter."""
    if not is_eq39(model):
        return []
    expl = ("Table 2 fits Dahlin's rule with tau_c = theta for a model near tau = 1.5, "
            "theta = 10.5 (Kc = 1.5/21 = 0.0714, Ti = 1.5, Td = 5.25), not eq 39's "
            "tau = 1.3, theta = 10.68")
    return [TableDifference(key, printed, float(params[key]), "Table 2", expl)
            for key, printed in TABLE2_DTC.items()
            if abs(float(params[key]) - printed) > TABLE2_RESOLUTION[key]]


TABLE1_IMC = {"tau_q": 1.5, "gain": 1.0, "tau_f": 1.8}
"""Table 1's IMC settings as printed (``tau_m`` inverted by ``q``, ``Km``, ``tau_f``)."""


# -- Smith predictor + PID (the paper's DTC) ------------------------------------------------------
SMITH_THETA_RULES = ("model", "delay_free")


def smith_pid(model: ProcessModel, tau_c: float | None = None, theta_rule: str = "model",
              n: float = 10.0, ts: float | None = None) -> TuningResult:
    """Dahlin settings for the PID inside a Smith predictor (``runtime.laws.smith_pid``).

    With a perfect predictor the PID sees the delay-free model ``K/(tau s + 1)``, so a rule
    derived for that loop would use ``theta = 0`` (``theta_rule="delay_free"``: Dahlin then
    reduces to the PI ``Kc = tau/(|K| tau_c)``, ``Ti = tau``, ``Td = 0``; ``tau_c`` must be
    given). The paper's Table 2 did not do that: ``Td = 5.25 = theta/2`` and
    ``Kc = 0.07 = tau/(2 theta |K|)`` show that Dahlin's rule was applied with the model's full
    dead time (``theta ~ 10.5``) and ``tau_c = theta``. That is the default
    (``theta_rule="model"``): a deliberately detuned primary controller, which keeps the DTC
    tolerant of the model error of the predictor. ``tau_c`` defaults to the ``theta`` the rule
    uses.

    Args:
        model: FOPTD model of the predictor.
        tau_c: closed-loop time constant (s) of Dahlin's rule; default ``theta`` (model rule).
        theta_rule: ``"model"`` (default, as the paper) or ``"delay_free"``.
        n: derivative filter factor of the PID (``Tf = Td/N``), default 10; the paper's
            ``Td = 5.25`` must be filtered (docs/paper-notes.md, 'Derivative filter').
        ts: the loop's sample period (s), when known: ``N`` is then lowered to
            :func:`runtime.tuning.sampled.derivative_filter_bound` where ``Td/N`` would be
            shorter than the sample (the loop chatters; ``sources`` say so).
    """
    _check_foptd(model, "Smith predictor PID")
    if theta_rule not in SMITH_THETA_RULES:
        raise TuningError.refused("theta_rule", f"one of {SMITH_THETA_RULES}", theta_rule)
    n = tuned("n", positive_or_none, n)
    if n is None:
        raise TuningError.refused("n", "a finite number > 0", None)
    if theta_rule == "model":
        base = dahlin_pid(model, tau_c)
        theta_src = "the model's dead time theta (as the paper's Table 2)"
    else:
        if tau_c is None:
            raise TuningError(("tau_c",), "must be given with theta_rule='delay_free'")
        base = dahlin_pid(FOPTD(model.gain, model.tau, 0.0), tau_c)
        theta_src = "theta = 0: the delay-free model the PID sees through the predictor"
    params = dict(base.params)
    params["n"] = float(n)
    sources = dict(base.sources)
    sources["n"] = ("derivative filter Tf = Td/N, N = 10 default "
                    "(docs/paper-notes.md, 'Derivative filter')")
    if ts is not None:
        n_max = derivative_filter_bound(float(params["td"]), ts)
        if n > n_max:
            params["n"] = n_max
            sources["n"] = (f"{n_max:.4g}, the bound of the sample period Ts = {ts:g} s "
                            f"(Tf = Td/N >= Ts; N = {n:g} chatters at this Ts; "
                            "runtime.tuning.sampled)")
    notes = [f"Dahlin's rule applied with {theta_src}"] + list(base.notes)
    diffs = list(base.table_differences) if theta_rule == "model" else []
    return TuningResult(law="smith_pid", model=model, params=params, sources=sources,
                        notes=notes, table_differences=diffs)


# -- IMC (Marlin) --------------------------------------------------------------------------------
def imc_filter_time(model: ProcessModel, gain_error: float = 0.25,
                    dead_time_error: float = 0.25) -> float:
    """Smallest ``tau_f`` for which the IMC loop is robustly stable for the given model errors.

    Small-gain condition of IMC (Morari & Zafiriou, *Robust Process Control*, 1989, ch. 4):
    the loop is stable for every plant ``G_m (1 + l)`` with ``|l(jw) q(jw) G_m(jw)| < 1``.
    Here ``q G_m = e^{-theta s}/(tau_f s + 1)``. A gain error ``eK`` (< 1) together with a
    dead-time error ``d = dead_time_error * theta`` gives
    ``|l| <= eK + (1 + eK) w d``, and ``(eK + (1+eK) w d)^2 < 1 + w^2 tau_f^2`` for all ``w``
    iff ``tau_f > d sqrt((1 + eK)/(1 - eK))``. Time-constant errors are not covered.
    """
    if not 0.0 <= gain_error < 1.0:
        raise TuningError.refused("gain_error", "in [0, 1)", gain_error)
    if not (math.isfinite(dead_time_error) and dead_time_error >= 0.0):
        raise TuningError.refused("dead_time_error", "a finite number >= 0", dead_time_error)
    d = dead_time_error * model.dead_time
    return d * math.sqrt((1.0 + gain_error) / (1.0 - gain_error))


def imc(model: ProcessModel, tau_f: float | None = None, tau_q: float | None = None,
        gain_error: float = 0.25, dead_time_error: float = 0.25,
        ts: float | None = None) -> TuningResult:
    """IMC with a first-order filter for an FOPTD model (``runtime.laws.imc.IMC``).

    ``q(s) = (tau_q s + 1)/(K (tau_f s + 1))`` inverts the model's invertible part (Marlin,
    Process Control, IMC chapter; the paper's ref. [2]); ``tau_f`` is the one tuning value,
    chosen (Marlin's guidance) for robustness to the expected model error and noise: larger
    errors and a larger dead-time fraction need a larger ``tau_f``.

    Default ``tau_f``: :func:`imc_filter_time`, the smallest filter that keeps the loop
    robustly stable for a ``gain_error`` (default 25 %) and a ``dead_time_error`` (default
    25 % of ``theta``) at the same time, ``tau_f = 0.25 theta sqrt(1.25/0.75) = 0.323 theta``
    (1.83 for eq 37, next to Table 1's 1.8). A model without dead time gets ``tau_f = tau/5``
    unless ``tau_f`` is given.

    Args:
        model: FOPTD model.
        tau_f: filter time constant (s); default as above.
        tau_q: time constant inverted by ``q`` (s); default the model's ``tau``.
        gain_error, dead_time_error: relative model errors for the default ``tau_f``.
    """
    _check_foptd(model, "IMC")
    tf = tuned("tau_f", positive_or_none, tau_f)
    tq = tuned("tau_q", positive_or_none, tau_q)
    notes = []
    if tf is None:
        tf = imc_filter_time(model, gain_error, dead_time_error)
        if tf > 0.0:
            tf_src = (f"robust stability for {gain_error:.0%} gain and {dead_time_error:.0%} "
                      "dead-time error: tau_f = d sqrt((1+eK)/(1-eK)), d = error * theta "
                      "(small-gain condition, Morari & Zafiriou 1989)")
        else:
            tf = model.tau / 5.0
            tf_src = "no dead time (or no error given): tau_f = tau/5, a noise filter only"
    else:
        tf_src = "tau_f given"
    params: dict[str, float | str] = {"tau_f": tf}
    sources = {"tau_f": tf_src}
    if tq is not None:
        params["tau_q"] = tq
        sources["tau_q"] = "tau_q given"
    else:
        notes.append(f"q inverts the model's time constant tau = {model.tau:.6g} s")
    notes.append("internal model driven by the applied output: IMC's natural anti-windup")
    diffs: list[TableDifference] = []
    if is_eq37(model):
        expl_q = ("Table 1's IMC uses tau_m = 1.5, not the identified 1.3 of eq 37; pass "
                  "tau_q=1.5 (or a model with tau = 1.5) to reproduce it")
        if tq is None or abs(tq - TABLE1_IMC["tau_q"]) > 1e-9:
            diffs.append(TableDifference("tau_q", TABLE1_IMC["tau_q"],
                                         tq if tq is not None else model.tau, "Table 1", expl_q))
        if abs(tf - TABLE1_IMC["tau_f"]) > 1e-9:
            diffs.append(TableDifference(
                "tau_f", TABLE1_IMC["tau_f"], tf, "Table 1",
                "Table 1's filter is a choice (Marlin gives guidance, not a formula); the "
                "default here is the robust-stability bound for 25 % gain and dead-time error"))
    return TuningResult(law="imc", model=model, params=params, sources=sources, notes=notes,
                        table_differences=diffs)


# -- plain PID -----------------------------------------------------------------------------------
PID_RULES = ("simc", "dahlin")


def pid(model: ProcessModel, rule: str = "simc", tau_c: float | None = None,
        ts: float | None = None) -> TuningResult:
    """Settings for a plain PID/PI (``runtime.laws.pid.PID``) on an FOPTD model.

    Rules:

    * ``"simc"`` (default): Skogestad's SIMC PI rule (S. Skogestad, "Simple analytic rules for
      model reduction and PID controller tuning", J. Process Control 13 (2003) 291-309) for
      ``K e^{-theta s}/(tau s + 1)``: ``Kc = tau/(|K| (tau_c + theta))``,
      ``Ti = min(tau, 4 (tau_c + theta))``, recommended ``tau_c = theta`` (default). ISA form.
    * ``"dahlin"``: :func:`dahlin_pid` (series form).
    """
    _check_foptd(model, "PID")
    if rule not in PID_RULES:
        raise TuningError.refused("rule", f"one of {PID_RULES}", rule)
    if rule == "dahlin":
        return dahlin_pid(model, tau_c)
    tau, theta, k = model.tau, model.dead_time, abs(model.gain)
    tc = tuned("tau_c", positive_or_none, tau_c)
    if tc is None:
        if theta <= 0.0:
            raise TuningError(("tau_c",), "must be given when the model has no dead time "
                                          "(theta = 0)")
        tc, tc_src = theta, "SIMC recommendation tau_c = theta"
    else:
        tc_src = "tau_c given"
    src = "SIMC (Skogestad, J. Process Control 13 (2003) 291-309)"
    kc = tau / (k * (tc + theta))
    ti = min(tau, 4.0 * (tc + theta))
    params: dict[str, float | str] = {"form": "isa", "kc": kc, "ti": ti, "td": 0.0}
    sources = {
        "form": "SIMC gives ISA (PI) settings",
        "kc": f"Kc = tau/(|K| (tau_c + theta)), {tc_src}; {src}",
        "ti": f"Ti = min(tau, 4 (tau_c + theta)); {src}",
        "td": "PI: SIMC gives no derivative for a first-order model",
    }
    notes = [f"tau_c = {tc:.6g} s",
             "kc is a positive magnitude: the law takes the action from sign(K) of its model"]
    return TuningResult(law="pid", model=model, params=params, sources=sources, notes=notes)


__all__ = ["DAHLIN_SOURCE", "PID_RULES", "SMITH_THETA_RULES", "TABLE1_IMC", "TABLE2_DTC",
           "dahlin_pid", "imc", "imc_filter_time", "is_eq37", "is_eq39", "isa_to_parallel",
           "pid", "series_to_isa", "smith_pid"]
