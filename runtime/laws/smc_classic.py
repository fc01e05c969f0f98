"""Classical SMC for FOPTD models (Camacho & Smith, ISA Trans. 39 (2000) 205-218).

The baseline "SMC" of Section 4.1 of Camacho, Rojas, Garcia-Gabin (2007), Table 1. The FOPTD
model ``K e^{-t0 s}/(tau s + 1)`` is turned into a delay-free second-order model with the
first-order Taylor approximation ``e^{-t0 s} ~ 1/(t0 s + 1)``::

    X(s)/U(s) = K / ((tau s + 1)(t0 s + 1))   i.e.   t0 tau X'' + (t0 + tau) X' + X = K U

Sliding surface (PID-like; ``-dX/dt`` instead of ``de/dt`` so that a set-point step puts no
impulse into ``S``)::

    S = sign(K) * (-dX/dt + lam1 e + lam0 Int(e dt)),      e = r - X

Continuous part from ``dS/dt = 0`` on the second-order model (for a constant ``r``)::

    U_C = (1/K) * (X + (t0 + tau - t0 tau lam1) dX/dt + t0 tau lam0 e)

With the tuning ``lam1 = (t0 + tau)/(t0 tau)`` the ``dX/dt`` coefficient is zero and ``U_C`` is
the form quoted in the literature, ``(t0 tau/K) [X/(t0 tau) + lam0 e]``; the general form is
kept so that a hand-set ``lam1`` still gives the equivalent control of the model.

Control law (paper eq 7 and 9 of Camacho et al. 2007)::

    U = U_C + KD * S/(|S| + delta)

Tuning (``runtime.tuning.baselines.classic_smc``): ``lam1 = (t0 + tau)/(t0 tau)``,
``lam0 <= lam1^2/4`` (critical damping of the surface), ``KD = (0.51/|K|)(tau/t0)^0.76``,
``delta = 0.68 + 0.12 |K| KD lam1``. See ``docs/baselines-smc-mm99.md`` for the sources and for
what could not be confirmed from the primary text.

Discretisation (sample period ``Ts``):

* ``Int(e dt)``: rectangular rule, ``I += e Ts`` at each sample (as in :mod:`runtime.laws.imsmc`).
* ``dX/dt``: the measured PV passes through ``s/(Tf s + 1)``. The filter state ``x_f`` (PV
  through ``1/(Tf s + 1)``) is advanced with the exact ZOH map ``x_f+ = a x_f + (1 - a) X``,
  ``a = exp(-Ts/Tf)``, and the derivative at the sample is ``(X - x_f)/Tf``. ``Tf`` is the
  ``derivative_filter`` argument, default ``tau/10`` (never below ``Ts``).

There is no internal model in this law: the classical SMCr works on the measured ``X`` and its
derivative; the FOPTD parameters enter only through ``U_C`` and the tuning.

Units: ``lam1`` in 1/s, ``lam0`` in 1/s^2, ``KD`` in OP units, ``delta`` in PV/s (the units of
``S``), ``derivative_filter`` in s. ``e = sp - pv``; ``K < 0`` (reverse acting) is handled by
``1/K`` in ``U_C`` and ``sign(K)`` in ``S``, so the output is the exact mirror image.

Limitation (structural, not a bug): the integral action lives inside the boundary layer, so a
constant load is rejected without offset only while the output it needs beyond ``U_C`` is
smaller than ``KD`` (``|KD S/(|S|+delta)| < KD``). A larger load leaves an offset.

Anti-windup (``track``): when the applied output differs from the request, ``Int(e dt)`` is
recalculated so that the law's output equals the applied one, with a limited reset: ``S`` is
left no deeper than ``delta`` (:func:`runtime.laws.base.tracking_s`; at the bound where the
boundary layer cannot express the applied output). The integral's own windup inside the
boundary layer while a load larger than ``KD`` leaves an offset (no output limit involved) is
the limitation above: choose ``KD`` above the largest load to reject.

Operating point (``initialize(sp, pv, u)``): the law is written in deviation variables, so a
loop entering automatic at ``(pv, u)`` in absolute units takes that point as its operating
point, ``u_op = u - pv/K``, added to ``U_C`` until ``reset``; the integral then only has to
carry deviations from it, which the boundary layer can express. An error at the transfer with
``|c_e e| >= KD`` cannot be expressed. The base's transfer bias carries it and ramps out, so
the output moves afterwards. ``u_op`` taking it would make the error a permanent offset
(docs/baselines-smc-mm99.md, 'Re-initialized with an error').
"""

from __future__ import annotations

import math

from runtime.laws.base import (
    ControlLaw,
    check_nonnegative,
    check_positive,
    inverse_sat,
    sat,
    tracking_s,
    tuned,
)
from runtime.models import ProcessModel

DERIVATIVE_FILTER_FRACTION = 0.1
"""Default derivative filter time constant as a fraction of the model's ``tau``."""


class ClassicSMC(ControlLaw):
    """Classical sliding mode controller of Camacho & Smith (2000) for FOPTD models.

    Args:
        model: the FOPTD model ``K e^{-t0 s}/(tau s + 1)``.
        ts: sample period in seconds.
        lam1: ``lambda1`` of the surface, 1/s, > 0.
        lam0: ``lambda0`` of the surface, 1/s^2, >= 0 (``<= lam1^2/4`` for a non-oscillating
            surface; not enforced, a hand tuning may choose otherwise).
        kd: ``KD``, OP units, >= 0: reaching gain of the sliding term.
        delta: ``delta``, > 0, PV/s: boundary-layer width.
        derivative_filter: ``Tf`` (s) of the filter ``s/(Tf s + 1)`` on the measured PV; default
            ``max(tau/10, Ts)``.
        bumpless_time: decay time (s) of the transfer bias, see :mod:`runtime.laws.base`.
    """

    # per-sample state first, the tuning after (runtime/laws/base.py: ControlLaw.__slots__)
    __slots__ = ("_coef", "_xf", "_integral", "_integral_before", "_u_op", "_pre", "_s_rest",
                 "lam1", "lam0", "kd", "delta", "derivative_filter", "_sgn", "_inv_k", "_c_dx",
                 "_c_e", "_a_f", "_inv_tf")

    kind = "smc"
    model_kinds = ("foptd",)
    tuner = "runtime.tuning.baselines:classic_smc"

    def __init__(self, model: ProcessModel, ts: float, *, lam1: float, lam0: float, kd: float,
                 delta: float, derivative_filter: float | None = None,
                 bumpless_time: float | None = None):
        super().__init__(model, ts, bumpless_time=bumpless_time)
        if model.dead_time <= 0.0:
            raise ValueError("dead_time (t0) of the model must be > 0 for the classical SMC: "
                             "its second-order model comes from the dead time, 1/(t0 s + 1)")
        self.lam1 = tuned("lam1", check_positive, lam1, name="lam1 (lambda1)")
        self.lam0 = tuned("lam0", check_nonnegative, lam0, name="lam0 (lambda0)")
        self.kd = tuned("kd", check_nonnegative, kd, name="kd (KD)")
        self.delta = tuned("delta", check_positive, delta)
        if derivative_filter is None:
            derivative_filter = max(DERIVATIVE_FILTER_FRACTION * model.tau, self.ts)
        self.derivative_filter = tuned("derivative_filter", check_positive, derivative_filter,
                                       name="derivative_filter (Tf)")
        k, tau, t0 = model.gain, model.tau, model.dead_time
        self._sgn = model.sign
        self._inv_k = 1.0 / k
        self._c_dx = (t0 + tau - t0 * tau * self.lam1) / k   # dX/dt coefficient of U_C
        self._c_e = t0 * tau * self.lam0 / k                  # e coefficient of U_C
        self._a_f = math.exp(-self.ts / self.derivative_filter)
        self._inv_tf = 1.0 / self.derivative_filter
        self._xf = 0.0            # PV through 1/(Tf s + 1)
        self._u_op = 0.0          # operating-point output offset, set by initialize()
        self._integral = 0.0
        self._integral_before = 0.0
        self._pre = 0.0           # U_C of the open sample
        self._s_rest = 0.0        # S without the integral term (sign(K) applied later)
        # The constants of _compute, in one tuple read per sample.
        self._coef = (self._inv_tf, self._a_f, 1.0 - self._a_f, self.ts, self.lam1, self._sgn,
                      self.lam0, self._inv_k, self._c_dx, self._c_e, self.kd, self.delta)

    def _compute(self, sp: float, pv: float) -> float:
        inv_tf, a_f, b_f, ts, lam1, sgn, lam0, inv_k, c_dx, c_e, kd, delta = self._coef
        xf = self._xf
        dx = (pv - xf) * inv_tf
        self._xf = a_f * xf + b_f * pv
        e = sp - pv
        self._integral_before = integral = self._integral
        self._integral = integral = integral + e * ts
        s_rest = lam1 * e - dx
        s = sgn * (s_rest + lam0 * integral)
        pre = pv * inv_k + self._u_op + c_dx * dx + c_e * e
        self._pre, self._s_rest = pre, s_rest
        return pre + kd * (s / (abs(s) + delta))             # sat()

    # _advance: the base's, nothing to move: no internal model; the filter and the integral
    # advance in _compute.

    def _integral_for(self, u: float, pre: float, s_rest: float) -> float | None:
        """The integral that makes the law return ``u``, or ``None`` if no value can."""
        if self.kd == 0.0 or self.lam0 == 0.0:
            return None
        s = inverse_sat((u - pre) / self.kd, self.delta)
        if s is None:
            return None
        return (self._sgn * s - s_rest) / self.lam0

    def _back_calculate(self, u_applied: float) -> None:
        if self.kd == 0.0 or self.lam0 == 0.0:
            self._integral = self._integral_before
            return
        s_rest = self._s_rest
        s_now = self._sgn * (s_rest + self.lam0 * self._integral)
        s = tracking_s((u_applied - self._pre) / self.kd, self.delta, s_now)
        self._integral = (self._sgn * s - s_rest) / self.lam0

    def _initialize(self, sp: float, pv: float, u: float) -> float:
        self._xf = pv                         # PV at rest: dX/dt = 0 at the next sample
        # The law is written in deviation variables (X/K is the steady-state output of PV X).
        # A loop that starts or returns to automatic at (pv, u) in absolute units takes that
        # point as its operating point: u_op = u - pv/K, so U = u at rest whatever the units.
        # Without it the integral, which acts only through the boundary layer (|KD S/(|S|+delta)|
        # < KD), could not hold an offset larger than KD.
        self._u_op = u - pv * self._inv_k
        e = sp - pv
        pre = pv * self._inv_k + self._u_op + self._c_e * e
        s_rest = self.lam1 * e
        i = self._integral_for(u, pre, s_rest)
        if i is None:
            # Unreachable through the boundary layer: S = 0, the base class carries the rest.
            i = -s_rest / self.lam0 if self.lam0 > 0.0 else 0.0
        self._integral = i - e * self.ts      # the next _compute adds e*Ts
        s = self._sgn * (s_rest + self.lam0 * i)
        return pre + self.kd * sat(s, self.delta)

    def _reset(self) -> None:
        self._u_op = 0.0
        self._xf = 0.0
        self._integral = self._integral_before = 0.0
        self._pre = self._s_rest = 0.0

    def describe(self) -> dict:
        d = super().describe()
        d.update(lam1=self.lam1, lam0=self.lam0, kd=self.kd, delta=self.delta,
                 derivative_filter=self.derivative_filter)
        return d
