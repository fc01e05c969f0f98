"""IM-SMC: internal-model sliding mode controller (paper Section 3.1, eqs 10-19, Fig. 4).

The FOPTD model is split into ``G_m^+ = e^{-theta s}`` (eq 10) and ``G_m^- = K/(tau s + 1)``
(eq 11). Two exact ZOH copies of the model run inside the law: the delay-free ``y_m^-`` and the
delayed ``y_m``; the model error ``e_m = y - y_m`` closes the internal-model loop of Fig. 4.

Per sample ``k`` (``Ts`` seconds)::

    e_m^-  = r - y_m^-                                  (eq 13)
    e      = r - (y_m^- + e_m)   (error_reading="predictor", default)
           = r - y               (error_reading="literal", eq 14 as printed)
    I     += e * Ts                                     (integral of eq 16, rectangular rule)
    S      = sign(K) * (e_m^- + lam * I)                (eq 16)
    u      = (tau/K) * (y_m^-/tau + lam * e) + KD * S/(|S| + delta)     (eq 15)

Tuning (``runtime.tuning.imsmc``): ``lam <= 1/(tau + theta)`` (eq 17, a bound),
``KD >= (0.8/|K|)(tau/theta)^0.76`` (eq 18, a bound), ``delta = 0.68 + 0.12 |K| KD lam`` (eq 19).

Units: ``lam`` in 1/s, ``KD`` in OP units, ``delta`` in PV units (the units of ``S``).
Anti-windup: both models are driven by the applied output; when the applied output differs
from the request, the integral ``I`` is recalculated so that the law's output equals the applied
one (integrator tracking), with a limited reset: ``S`` is left no deeper than ``delta``
(:func:`runtime.laws.base.tracking_s`; at the bound where the boundary layer cannot express the
applied output), so a law held with a large error recovers within its closed-loop time once
released. ``initialize`` back-calculates through the whole boundary layer (exact, bumpless).
"""

from __future__ import annotations

from runtime.laws.base import (
    ERROR_READINGS,
    ControlLaw,
    check_choice,
    check_nonnegative,
    check_positive,
    inverse_sat,
    sat,
    tracking_s,
    tuned,
)
from runtime.models import LagZOH, ProcessModel


class IMSMC(ControlLaw):
    """Internal-model SMC for FOPTD models.

    Args:
        model: the FOPTD model ``K e^{-theta s}/(tau s + 1)`` the law is built on.
        ts: sample period in seconds.
        lam: ``lambda`` of eq 16, 1/s, > 0 (eq 17 bounds it by ``1/(tau + theta)``).
        kd: ``KD`` of eq 15, OP units, >= 0: the reaching gain of the sliding term.
        delta: ``delta`` of eq 15, > 0: boundary-layer width that removes chattering.
        error_reading: ``"predictor"`` or ``"literal"``, see :data:`runtime.laws.base.ERROR_READINGS`.
        bumpless_time: decay time (s) of the transfer bias, see :mod:`runtime.laws.base`.
    """

    # per-sample state first (one or two cache lines read per sample), the tuning after
    __slots__ = ("_advance", "_coef", "_model", "_predictor", "_integral", "_integral_before",
                 "_sp", "_pv", "lam", "kd", "delta", "error_reading", "_sgn", "_inv_k", "_c_e")

    kind = "imsmc"
    model_kinds = ("foptd",)
    tuner = "runtime.tuning.paper:imsmc"

    def __init__(self, model: ProcessModel, ts: float, *, lam: float, kd: float, delta: float,
                 error_reading: str = "predictor", bumpless_time: float | None = None):
        super().__init__(model, ts, bumpless_time=bumpless_time)
        self.lam = tuned("lam", check_positive, lam, name="lam (lambda)")
        self.kd = tuned("kd", check_nonnegative, kd, name="kd (KD)")
        self.delta = tuned("delta", check_positive, delta)
        self.error_reading = tuned("error_reading", check_choice, error_reading, ERROR_READINGS)
        self._predictor = error_reading == "predictor"
        k, tau = model.gain, model.tau
        self._sgn = model.sign
        self._inv_k = 1.0 / k
        self._c_e = tau * self.lam / k           # (tau/K) * lam
        self._model = LagZOH(k, tau, self.ts, model.dead_time)     # y_m, and y_m^- as y_free
        self._advance = self._model.step     # both copies move with the applied output
        # The constants of _compute, in one tuple read per sample.
        self._coef = (self.ts, self._sgn, self.lam, self._inv_k, self._c_e, self.kd, self.delta)
        self._integral = 0.0
        self._integral_before = 0.0
        # the open sample's SP and PV (the block's own float objects, no new ones): a
        # back-calculation recomputes its errors from them and the model, which only the
        # close of the sample moves
        self._sp = 0.0
        self._pv = 0.0

    def _error(self, sp: float, pv: float, y_free: float) -> float:
        if self._predictor:
            return sp - (y_free + (pv - self._model.y))
        return sp - pv

    def _compute(self, sp: float, pv: float) -> float:
        ts, sgn, lam, inv_k, c_e, kd, delta = self._coef
        model = self._model
        y_free = model.y_free
        e = sp - (y_free + (pv - model.y)) if self._predictor else sp - pv
        e_free = sp - y_free
        integral = self._integral
        if kd == 0.0:       # kept for the back-calculation without a sliding term only
            self._integral_before = integral
        self._integral = integral = integral + e * ts
        s = sgn * (e_free + lam * integral)
        self._sp, self._pv = sp, pv
        return y_free * inv_k + c_e * e + kd * s / (abs(s) + delta)  # sat()

    def _sigma_for(self, u: float, y_free: float, e: float) -> float:
        """The ``S/(|S|+delta)`` that makes eq 15 return ``u`` (``kd > 0``)."""
        return (u - y_free * self._inv_k - self._c_e * e) / self.kd

    def _integral_for(self, u: float, y_free: float, e: float, e_free: float) -> float | None:
        """The integral that makes eq 15 return ``u``, or ``None`` if no value can."""
        if self.kd == 0.0:
            return None
        s = inverse_sat(self._sigma_for(u, y_free, e), self.delta)
        if s is None:
            return None
        return (self._sgn * s - e_free) / self.lam

    def _back_calculate(self, u_applied: float) -> None:
        if self.kd == 0.0:
            self._integral = self._integral_before
            return
        sp, y_free = self._sp, self._model.y_free      # as _compute read them (not moved)
        e, e_free = self._error(sp, self._pv, y_free), sp - y_free
        s_now = self._sgn * (e_free + self.lam * self._integral)
        s = tracking_s(self._sigma_for(u_applied, y_free, e), self.delta, s_now)
        self._integral = (self._sgn * s - e_free) / self.lam

    def _initialize(self, sp: float, pv: float, u: float) -> float:
        self._model.set_steady(u)
        y_free = self._model.y_free
        e = self._error(sp, pv, y_free)
        e_free = sp - y_free
        i = self._integral_for(u, y_free, e, e_free)
        if i is None:
            # The boundary layer cannot express the difference: freeze S at 0 and let the base
            # class carry the remainder as a decaying transfer bias.
            i = -e_free / self.lam
        self._integral = i - e * self.ts   # the next _compute adds e*Ts
        s = self._sgn * (e_free + self.lam * i)
        return y_free * self._inv_k + self._c_e * e + self.kd * sat(s, self.delta)

    def _reset(self) -> None:
        self._model.set_steady(0.0)
        self._integral = self._integral_before = 0.0

    def describe(self) -> dict:
        d = super().describe()
        d.update(lam=self.lam, kd=self.kd, delta=self.delta, error_reading=self.error_reading)
        return d
