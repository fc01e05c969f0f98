"""SPSMC: Smith-predictor sliding mode controller for integrating processes (Section 3.3,
eqs 26-35, Fig. 5).

Model: IFOPTD ``K e^{-theta s}/(s (tau s + 1))``. Two exact ZOH copies run inside the law: the
delay-free ``y_m^-`` (states ``y_m^-`` and ``v = dy_m^-/dt``, eq 27) and the delayed ``y_m``.

Structure (Fig. 5, in the modified-Smith-predictor form of Matausek & Micic, whose disturbance
filter the paper adopts):

* the SMC output ``u_r`` (eqs 28-29) drives the internal model;
* the model error ``e_m = y - y_m`` passes through the PD disturbance filter
  ``G_d = Ko (tau_d s + 1)`` (eq 26) and is subtracted: ``u = u_r - G_d e_m``. Because the model
  sees only ``u_r``, ``e_m`` carries the load response, and the ``G_d`` loop rejects it; a
  constant load ``d`` at the plant input settles with ``Ko e_m = d``.
* with ``error_reading="predictor"`` (default) the SMC's error is
  ``e = r - (y_m^- + e_m)``: the set-point loop then also sees ``e_m``, and the output settles
  at ``y = r`` even under a constant load (with the literal ``e = r - y_m^-`` it settles at
  ``r + d/Ko``).

Per sample ``k``::

    e_m  = y - y_m
    D    = filtered d e_m/dt  (first order, time constant tau_d / derivative_filter_n)
    u_d  = Ko (e_m + tau_d D)                                  (eq 26)
    e    = r - (y_m^- + e_m)      (predictor)   |   r - y_m^-  (literal)
    I   += e Ts
    S    = sign(K) (-v + lam1 e + lam0 I)                       (eq 29)
    u_r  = (1/K) ((1 - tau lam1) v + tau lam0 e) + KD S/(|S| + delta)   (eq 28)
    u    = u_r - u_d

``dy_m^-/dt`` is the model state ``v``, not a difference. Tuning (``runtime.tuning.spsmc``):
eqs 30-35 (eq 31 read as ``lam0 = lam1^2/8``, docs/paper-notes.md, 'Eq 31').

Units: ``lam1`` 1/s, ``lam0`` 1/s^2, ``KD`` OP units, ``delta`` PV units/s (the units of
``S``), ``Ko`` OP units per PV unit (a magnitude), ``tau_d`` s.

Anti-windup: the model is driven by the part of the applied output attributable to the SMC,
``u_applied + u_d``; when the applied output differs from the request the integral is
re-balanced with a limited reset, ``S`` no deeper than ``delta``
(:func:`runtime.laws.base.tracking_s`; at the bound where the boundary layer cannot express
the applied output).
"""

from __future__ import annotations

import math

from runtime.laws.base import (
    ERROR_READINGS,
    ControlLaw,
    check_choice,
    check_finite,
    check_nonnegative,
    check_positive,
    inverse_sat,
    sat,
    tracking_s,
    tuned,
)
from runtime.models import IntegratingLagZOH, ProcessModel


class SPSMC(ControlLaw):
    """Smith-predictor SMC for IFOPTD (integrating) models.

    Args:
        model: IFOPTD model ``K e^{-theta s}/(s (tau s + 1))``.
        ts: sample period in seconds.
        lam1, lam0: surface weights of eq 29 (1/s and 1/s^2), > 0.
        kd: ``KD`` of eq 28, OP units, >= 0.
        delta: ``delta`` of eq 28, > 0.
        ko: ``|Ko|`` of eq 26, OP units per PV unit, >= 0: a magnitude like every gain in this
            package; the law applies ``sign(K)`` (eq 34's ``Ko`` has the sign of ``K``). 0
            disables the disturbance filter, and with it load rejection.
        tau_d: ``tau_d`` of eq 26, s, >= 0.
        derivative_filter_n: the derivative of ``e_m`` (a measured signal) is filtered with
            time constant ``tau_d / n``; default 10.
        error_reading: ``"predictor"`` or ``"literal"``, see
            :data:`runtime.laws.base.ERROR_READINGS`.
        bumpless_time: decay time (s) of the transfer bias, see :mod:`runtime.laws.base`.
    """

    # per-sample state first, the tuning after (runtime/laws/base.py: ControlLaw.__slots__)
    __slots__ = ("_coef", "_model", "_em_prev", "_d_em", "_predictor", "_integral",
                 "_integral_before", "_u_d", "_e", "_v", "lam1", "lam0", "kd", "delta", "ko",
                 "tau_d", "derivative_filter_n", "error_reading", "_sgn", "_ko", "_c_v",
                 "_c_e", "_df_a", "_df_b")

    kind = "spsmc"
    model_kinds = ("ifoptd",)
    tuner = "runtime.tuning.paper:spsmc"

    def __init__(self, model: ProcessModel, ts: float, *, lam1: float, lam0: float, kd: float,
                 delta: float, ko: float, tau_d: float, derivative_filter_n: float = 10.0,
                 error_reading: str = "predictor", bumpless_time: float | None = None):
        super().__init__(model, ts, bumpless_time=bumpless_time)
        self.lam1 = tuned("lam1", check_positive, lam1, name="lam1 (lambda1)")
        self.lam0 = tuned("lam0", check_positive, lam0, name="lam0 (lambda0)")
        self.kd = tuned("kd", check_nonnegative, kd, name="kd (KD)")
        self.delta = tuned("delta", check_positive, delta)
        self.ko = tuned("ko", check_nonnegative, ko,
                        name="ko (Ko, a magnitude: the law applies sign(K))")
        self.tau_d = tuned("tau_d", check_nonnegative, tau_d)
        self.derivative_filter_n = tuned("derivative_filter_n", check_positive,
                                         derivative_filter_n)
        self.error_reading = tuned("error_reading", check_choice, error_reading, ERROR_READINGS)
        self._predictor = error_reading == "predictor"
        k, tau = model.gain, model.tau
        self._sgn = model.sign
        self._ko = self.ko * model.sign        # eq 34's Ko carries the sign of K
        self._c_v = (1.0 - tau * self.lam1) / k
        self._c_e = tau * self.lam0 / k
        self._model = IntegratingLagZOH(k, tau, self.ts, model.dead_time)  # y_m; y_m^-, v free
        # Filtered derivative of e_m, exact ZOH of s/(Tf s + 1) on a sampled input:
        #   D = a D_prev + (1 - a) (e_m - e_m_prev)/Ts, a = exp(-Ts/Tf)
        tf = self.tau_d / self.derivative_filter_n
        self._df_a = math.exp(-self.ts / tf) if tf > 0.0 else 0.0
        self._df_b = (1.0 - self._df_a) / self.ts
        self._d_em = 0.0
        self._em_prev: float | None = None
        self._integral = 0.0
        self._integral_before = 0.0
        self._u_d = 0.0
        self._e = 0.0
        self._v = 0.0
        # The constants of _compute, in one tuple read per sample. sign(K) of eq 29 is carried
        # by KD: sign(K) KD sat(S') == KD sat(sign(K) S') exactly (sat is odd, and negation is
        # exact in floating point), one multiplication less per sample.
        self._coef = (self._df_a, self._df_b, self._ko, self.tau_d, self.ts, self.lam1,
                      self.lam0, self._c_v, self._c_e, self._sgn * self.kd, self.delta)

    def _error(self, sp: float, y_free: float, em: float) -> float:
        return sp - (y_free + em) if self._predictor else sp - y_free

    def _compute(self, sp: float, pv: float) -> float:
        df_a, df_b, ko, tau_d, ts, lam1, lam0, c_v, c_e, skd, delta = self._coef
        model = self._model
        y_free, v = model.y_free, model.v_free
        em = pv - model.y
        prev = self._em_prev
        if prev is None:
            prev = em
        self._d_em = d_em = df_a * self._d_em + df_b * (em - prev)
        self._em_prev = em
        u_d = ko * (em + tau_d * d_em)
        e = sp - (y_free + em) if self._predictor else sp - y_free
        self._integral_before = integral = self._integral
        self._integral = integral = integral + e * ts
        s = lam1 * e + lam0 * integral - v                    # S/sign(K), eq 29
        u_r = c_v * v + c_e * e + skd * s / (abs(s) + delta)  # eq 28, sat() inline
        self._u_d, self._e, self._v = u_d, e, v
        return u_r - u_d

    def _advance(self, u_applied: float) -> None:
        self._model.step(u_applied + self._u_d)

    def _sigma_for(self, u_r: float, v: float, e: float) -> float:
        """The ``S/(|S|+delta)`` that makes eq 28 return ``u_r`` (``kd > 0``)."""
        return (u_r - self._c_v * v - self._c_e * e) / self.kd

    def _integral_for(self, u_r: float, v: float, e: float) -> float | None:
        if self.kd == 0.0:
            return None
        s = inverse_sat(self._sigma_for(u_r, v, e), self.delta)
        if s is None:
            return None
        return (self._sgn * s + v - self.lam1 * e) / self.lam0

    def _back_calculate(self, u_applied: float) -> None:
        if self.kd == 0.0:
            self._integral = self._integral_before
            return
        v, e = self._v, self._e
        s_now = self._sgn * (self.lam1 * e + self.lam0 * self._integral - v)
        s = tracking_s(self._sigma_for(u_applied + self._u_d, v, e), self.delta, s_now)
        self._integral = (self._sgn * s + v - self.lam1 * e) / self.lam0

    def _initialize(self, sp: float, pv: float, u: float) -> float:
        # Steady state of an integrating loop holding output u: the model at rest (u_r = 0,
        # v = 0) and the disturbance filter carrying the whole output, Ko e_m = -u, i.e. the
        # load the output is balancing. With Ko = 0 nothing can carry it: the base class's
        # transfer bias does.
        em = -u / self._ko if self._ko != 0.0 else 0.0
        y_model = pv - em
        self._model.set_state(y_model, 0.0, 0.0)
        self._d_em = 0.0
        self._em_prev = em
        u_d = self._ko * em
        e = self._error(sp, y_model, em)
        i = self._integral_for(0.0, 0.0, e)
        if i is None:
            i = -self.lam1 * e / self.lam0        # S = 0
        self._integral = i - e * self.ts
        s = self._sgn * (self.lam1 * e + self.lam0 * i)
        self._u_d = u_d
        return self._c_e * e + self.kd * sat(s, self.delta) - u_d

    def _reset(self) -> None:
        self._model.set_state(0.0, 0.0, 0.0)
        self._d_em = 0.0
        self._em_prev = None
        self._integral = self._integral_before = 0.0
        self._u_d = 0.0

    def describe(self) -> dict:
        d = super().describe()
        d.update(lam1=self.lam1, lam0=self.lam0, kd=self.kd, delta=self.delta, ko=self.ko,
                 tau_d=self.tau_d, derivative_filter_n=self.derivative_filter_n,
                 error_reading=self.error_reading)
        return d
