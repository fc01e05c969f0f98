"""TDSMC: time-delay sliding mode controller (paper Section 3.2, eqs 20-25).

A Smith-predictor structure around an SMC designed on the delay-free FOPTD model
``G_m^- = K/(tau s + 1)``. Two exact ZOH copies of the model run inside the law: the delay-free
``y_m^-`` and the delayed ``y_m``; ``e_m = y - y_m``.

Per sample ``k``::

    e_1 = r - (y_m^- + e_m)                       (SP-like error, below eq 20)
    S   = Ks * sign(K) * e_1                      (eq 22; proportional surface, eq 20)
    u   = (tau/K) * (dr/dt + y_m^-/tau) + KD * S/(|S| + delta)      (eq 21)

The law has no explicit integrator, yet no offset: at equilibrium the delay-free model demands
``y_m^- = K u``, which forces ``S = 0``, i.e. ``y = r``; the internal model integrates the
sliding term.

``dr/dt`` (``setpoint_derivative``):

* ``"none"`` (default): ``dr/dt = 0``. A step set point is piecewise constant, and its
  derivative is a Dirac impulse that a sampled controller would turn into a spike of
  ``tau*Delta r/(K Ts)``; the sliding term alone provides the reaching. A ramped set point
  (the loop block's SP ramp) converges with a lag of ``tau`` but no offset after the ramp ends.
* ``"filtered"``: ``dr/dt`` from a first-order filtered derivative with time constant
  ``setpoint_filter`` (s): a step gives a bounded, decaying feed-forward pulse of height
  ``tau*Delta r/(K*setpoint_filter)`` at most, and a ramp is tracked without lag.

Tuning (``runtime.tuning.tdsmc``): ``KD = (0.72/|K|)(tau/theta)^0.76`` (eq 23),
``delta = 0.68 + 0.12 |K| KD (theta + tau)/(theta tau)`` (eq 24), ``Ks = 15 Kp`` (eq 25).
Units: ``Ks`` in (OP-free) 1/PV-unit scaling of the surface, ``KD`` in OP units, ``delta`` in
the units of ``S``.
"""

from __future__ import annotations

from runtime.laws.base import (
    ControlLaw,
    check_choice,
    check_nonnegative,
    check_positive,
    sat,
    solve_bracketed,
    tuned,
)
from runtime.models import LagZOH, ProcessModel

SETPOINT_DERIVATIVES = ("none", "filtered")


class TDSMC(ControlLaw):
    """Time-delay SMC for FOPTD models.

    Args:
        model: FOPTD model ``K e^{-theta s}/(tau s + 1)``.
        ts: sample period in seconds.
        ks: ``Ks`` of eq 22, > 0: surface gain (controller aggressiveness).
        kd: ``KD`` of eq 21, OP units, >= 0.
        delta: ``delta`` of eq 21, > 0.
        setpoint_derivative: ``"none"`` or ``"filtered"`` (see the module docstring).
        setpoint_filter: time constant (s) of the filtered set-point derivative; default
            ``tau``.
        bumpless_time: decay time (s) of the transfer bias, see :mod:`runtime.laws.base`.
    """

    # per-sample state first, the tuning after (runtime/laws/base.py: ControlLaw.__slots__)
    __slots__ = ("_advance", "_model", "_gain_s", "_inv_k", "kd", "delta", "_use_drdt",
                 "_tau_k", "_drdt", "_sp_prev", "_df_a", "_df_b", "ks", "setpoint_derivative",
                 "setpoint_filter")

    kind = "tdsmc"
    model_kinds = ("foptd",)
    tuner = "runtime.tuning.paper:tdsmc"

    def __init__(self, model: ProcessModel, ts: float, *, ks: float, kd: float, delta: float,
                 setpoint_derivative: str = "none", setpoint_filter: float | None = None,
                 bumpless_time: float | None = None):
        super().__init__(model, ts, bumpless_time=bumpless_time)
        self.ks = tuned("ks", check_positive, ks, name="ks (Ks)")
        self.kd = tuned("kd", check_nonnegative, kd, name="kd (KD)")
        self.delta = tuned("delta", check_positive, delta)
        self.setpoint_derivative = tuned("setpoint_derivative", check_choice,
                                         setpoint_derivative, SETPOINT_DERIVATIVES)
        self.setpoint_filter = (model.tau if setpoint_filter is None
                                else tuned("setpoint_filter", check_positive, setpoint_filter))
        k, tau = model.gain, model.tau
        self._gain_s = self.ks * model.sign
        self._inv_k = 1.0 / k
        self._tau_k = tau / k
        self._model = LagZOH(k, tau, self.ts, model.dead_time)     # y_m, and y_m^- as y_free
        self._advance = self._model.step     # both copies move with the applied output
        self._use_drdt = setpoint_derivative == "filtered"
        # Filtered derivative, backward Euler: D = (Tf D_prev + (r - r_prev)) / (Tf + Ts)
        self._df_a = self.setpoint_filter / (self.setpoint_filter + self.ts)
        self._df_b = 1.0 / (self.setpoint_filter + self.ts)
        self._drdt = 0.0
        self._sp_prev: float | None = None

    def _setpoint_rate(self, sp: float) -> float:
        if not self._use_drdt:
            return 0.0
        prev = sp if self._sp_prev is None else self._sp_prev
        self._drdt = self._df_a * self._drdt + self._df_b * (sp - prev)
        self._sp_prev = sp
        return self._drdt

    def _compute(self, sp: float, pv: float) -> float:
        model = self._model
        y_free = model.y_free
        e1 = sp - (y_free + (pv - model.y))
        s = self._gain_s * e1
        u = y_free * self._inv_k + self.kd * (s / (abs(s) + self.delta))    # sat()
        if self._use_drdt:
            u += self._tau_k * self._setpoint_rate(sp)
        return u

    def _initialize(self, sp: float, pv: float, u: float) -> float:
        # Delayed model at the steady state of u; the delay-free model output is the one free
        # state: solve eq 21 for it (monotone in y_m^-), so the next update returns u exactly.
        self._model.set_steady(u)
        self._drdt = 0.0
        self._sp_prev = sp
        k = self.model.gain
        c = sp - (pv - self._model.y)            # e_1 = c - y_m^-

        def residual(y: float) -> float:
            return y * self._inv_k + self.kd * sat(self._gain_s * (c - y), self.delta) - u

        # |KD * sat| < KD, so the root lies where |y/K - u| < KD: the ends below bracket it.
        lo, hi = sorted((k * (u - self.kd) - abs(k), k * (u + self.kd) + abs(k)))
        self._model.y_free = y_free = solve_bracketed(residual, lo, hi)
        return y_free * self._inv_k + self.kd * sat(self._gain_s * (c - y_free), self.delta)

    def _reset(self) -> None:
        self._model.set_steady(0.0)
        self._drdt = 0.0
        self._sp_prev = None

    def describe(self) -> dict:
        d = super().describe()
        d.update(ks=self.ks, kd=self.kd, delta=self.delta,
                 setpoint_derivative=self.setpoint_derivative,
                 setpoint_filter=self.setpoint_filter)
        return d
