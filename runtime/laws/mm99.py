"""MM99: modified Smith predictor for integrating processes with long dead time.

M. R. Matausek, A. D. Micic, "A modified Smith predictor for controlling a process with an
integrator and long dead-time", IEEE TAC 41(8) (1996) 1199-1203, and "On the modified Smith
predictor for controlling a process with an integrator and long dead-time", IEEE TAC 44(8)
(1999) 1603-1606: the baseline "MM99" of Section 4.3 (Table 3, Figs 10-11) of Camacho, Rojas,
Garcia-Gabin (2007). The primary texts could not be read for this implementation; the structure
below is the one consistent with what the literature quotes and with the requirement that a
constant load on an integrating plant is rejected without offset (``docs/baselines-smc-mm99.md``
gives the derivation and what remains uncertain).

Signals (deviation variables; ``s = sign(Kv)``)::

    y_m^-  = Kv/s u_r                      delay-free model, driven by the set-point path
    y_m    = Kv e^{-L s}/s u_r             the same model with its dead time
    e_m    = y - y_m                       model error (load and model mismatch)
    u_d    = s Ko (1 + Td d/dt) e_m        disturbance controller Gd = Ko (1 + Td s)
    u_r    = s Kr (r - y_m^- - e_m)        set-point controller (Smith-predictor feedback)
    u      = u_r - u_d                     the output

With a perfect model ``e_m = 0`` for set-point changes, and the set-point response is the
first-order ``y/r = e^{-L s}/(Tr s + 1)`` with ``Kr = 1/(|Kv| Tr)``. A load ``d`` at the plant
input gives ``y/d = Gp (Tr s + 1 - e^{-L s}) / ((Tr s + 1)(1 + Gd Gp))``: the factor
``Tr s + 1 - e^{-L s}`` vanishes at ``s = 0`` and cancels the plant's integrator, so a constant
load leaves no offset (in steady state ``u_r = 0``, ``u_d = -u = d`` and ``y = r``).

The IFOPTD model ``Kv e^{-theta s}/(s (tau s + 1))`` enters through ``predictor``:

* ``"ipdt"`` (default, MM's own model): the lag is lumped into the dead time,
  ``Kv e^{-L s}/s`` with ``L = theta + tau`` (the usual integrator-plus-dead-time
  approximation; the same ``L = tau + theta`` as eqs 34-35 of the 2007 paper).
* ``"ifoptd"``: the predictor uses the IFOPTD model itself (delay-free part
  ``Kv/(s (tau s + 1))``); the set-point response is then second order,
  ``e^{-theta s}/(tau Tr s^2 + Tr s + 1)``.

Discretisation: both predictor models are exact ZOH realisations (fractional dead times by the
split-sample method of :mod:`runtime.models`). ``Td d/dt`` acts on ``e_m`` through
``Td s/(Tf s + 1)``: ``e_m`` passes through ``1/(Tf s + 1)`` (exact ZOH map, state ``e_f``) and
the derivative at the sample is ``(e_m - e_f)/Tf``. The filter is applied to ``e_m`` as a
whole, not to the measured ``y`` alone, so that with a perfect model ``e_m`` is exactly 0 and
set-point moves never leak into ``u_d`` (a filtered ``dy/dt`` minus an exact ``dy_m/dt`` would
not cancel). ``Tf`` is ``derivative_filter``, default ``Td/10`` (never below ``Ts``). The set
point enters only through ``u_r`` (proportional): a set-point step steps ``u`` by
``Kr`` times its size and puts no impulse into the output.

Anti-windup (``track``): the models are driven by ``u_applied + u_d``, the part of the applied
output the set-point path actually delivered. While the output is held at a limit the
predictor therefore follows what the plant received; MM99 has no other integrator (its integral
action is the model's integrator), so nothing else needs re-balancing.

Units: ``kr`` and ``ko`` in OP units per PV unit (magnitudes, > 0; the process action comes
from ``sign(Kv)``), ``td`` and ``derivative_filter`` in s.
"""

from __future__ import annotations

import math

from runtime.laws.base import (
    ControlLaw,
    check_choice,
    check_nonnegative,
    check_positive,
    tuned,
)
from runtime.models import DelayLine, IntegratingLagZOH, ProcessModel, split_dead_time

PREDICTORS = ("ipdt", "ifoptd")
"""How the IFOPTD model's ``tau`` enters the predictor (see the module docstring)."""

DERIVATIVE_FILTER_FRACTION = 0.1
"""Default derivative filter ``Tf`` as a fraction of ``Td`` (the classic ``N = 10``)."""


class DelayedIntegratorZOH:
    """Exact ZOH realisation of ``K e^{-L s}/s`` (``L`` may be a fraction of samples).

    ``step(u)`` holds ``u`` over the next sample (after the dead time) and returns the output
    at the next sample instant. With ``L = (d + f) Ts`` the delayed input is ``u[k-d-1]`` for
    the first ``f Ts`` of the sample and ``u[k-d]`` for the rest, integrated exactly.
    ``y_free`` is the output of the same integrator without the dead time, stepped with the
    same input (as in :class:`runtime.models.LagZOH`).
    """

    __slots__ = ("gain", "ts", "y", "y_free", "_delay", "_frac", "_c_old", "_c_new", "_c_free")

    def __init__(self, gain: float, ts: float, dead_time: float = 0.0) -> None:
        self.gain = float(gain)
        self.ts = float(ts)
        self.y = self.y_free = 0.0
        d, f = split_dead_time(dead_time, ts)
        self._frac = f
        self._c_old = self.gain * f * self.ts
        self._c_new = self.gain * (1.0 - f) * self.ts
        self._c_free = self.gain * self.ts
        self._delay = DelayLine(d + (1 if f > 0.0 else 0))

    def set_state(self, y: float, u_history: float, *, y_free: float | None = None) -> None:
        """Set the output to ``y``, the delay-free output to ``y_free`` (default ``y``) and
        the delay line to the constant input ``u_history``."""
        self.y = float(y)
        self.y_free = self.y if y_free is None else float(y_free)
        self._delay.fill(u_history)

    def step(self, u: float) -> float:
        self.y_free += self._c_free * u
        if self._frac == 0.0:
            self.y += self._c_new * self._delay.pop_push(u)
        else:
            u_old = self._delay.pop_push(u)
            self.y += self._c_old * u_old + self._c_new * self._delay.peek_oldest()
        return self.y


class MM99(ControlLaw):
    """Matausek-Micic modified Smith predictor (1996 structure, 1999 PD disturbance loop).

    Args:
        model: the IFOPTD model ``Kv e^{-theta s}/(s (tau s + 1))`` (``Kv`` in PV units per OP
            unit per second).
        ts: sample period in seconds.
        kr: set-point gain ``Kr`` (> 0, OP/PV); MM: ``Kr = 1/(|Kv| Tr)``.
        ko: disturbance gain ``Ko`` (> 0, OP/PV).
        td: derivative time ``Td`` (>= 0, s) of ``Gd = Ko (1 + Td s)``; 0 gives MM96's P loop.
        derivative_filter: ``Tf`` (s) of ``Td s/(Tf s + 1)``; default ``max(Td/10, Ts)``.
        predictor: ``"ipdt"`` or ``"ifoptd"``, see :data:`PREDICTORS`.
        bumpless_time: decay time (s) of the transfer bias, see :mod:`runtime.laws.base`.
    """

    # per-sample state first, the tuning after (runtime/laws/base.py: ControlLaw.__slots__)
    __slots__ = ("_coef", "_model", "_ef", "_u_d", "kr", "ko", "td", "predictor",
                 "derivative_filter", "_sgn", "_kr", "_ko", "_kod", "_a_f",
                 "predictor_dead_time")

    kind = "mm99"
    model_kinds = ("ifoptd",)
    tuner = "runtime.tuning.baselines:mm99"

    def __init__(self, model: ProcessModel, ts: float, *, kr: float, ko: float, td: float,
                 derivative_filter: float | None = None, predictor: str = "ipdt",
                 bumpless_time: float | None = None):
        super().__init__(model, ts, bumpless_time=bumpless_time)
        self.kr = tuned("kr", check_positive, kr, name="kr (Kr)")
        self.ko = tuned("ko", check_positive, ko, name="ko (Ko)")
        self.td = tuned("td", check_nonnegative, td, name="td (Td)")
        self.predictor = tuned("predictor", check_choice, predictor, PREDICTORS)
        if derivative_filter is None:
            derivative_filter = max(DERIVATIVE_FILTER_FRACTION * self.td, self.ts)
        self.derivative_filter = tuned("derivative_filter", check_positive, derivative_filter,
                                       name="derivative_filter (Tf)")
        k = model.gain
        self._sgn = model.sign
        self._kr = self._sgn * self.kr
        self._ko = self._sgn * self.ko
        self._kod = self._ko * self.td / self.derivative_filter
        self._a_f = math.exp(-self.ts / self.derivative_filter)
        # y_m, and y_m^- as y_free
        if self.predictor == "ipdt":
            self.predictor_dead_time = model.dead_time + model.tau
            self._model = DelayedIntegratorZOH(k, self.ts, self.predictor_dead_time)
        else:
            self.predictor_dead_time = model.dead_time
            self._model = IntegratingLagZOH(k, model.tau, self.ts, model.dead_time)
        # The constants of _compute, in one tuple read per sample.
        self._coef = (self._a_f, 1.0 - self._a_f, self._ko, self._kod, self._kr)
        self._ef = 0.0      # e_m through 1/(Tf s + 1)
        self._u_d = 0.0     # disturbance part of the last output (held in manual)

    @property
    def disturbance_output(self) -> float:
        """``u_d``, the disturbance controller's part of the last output (OP units)."""
        return self._u_d

    def _compute(self, sp: float, pv: float) -> float:
        a_f, b_f, ko, kod, kr = self._coef
        model = self._model
        e_m = pv - model.y
        ef = self._ef
        self._ef = a_f * ef + b_f * e_m
        u_d = ko * e_m + kod * (e_m - ef)
        self._u_d = u_d
        return kr * (sp - model.y_free - e_m) - u_d

    def _advance(self, u_applied: float) -> None:
        self._model.step(u_applied + self._u_d)

    def _set_models(self, y_free: float, y_delayed: float, u_r: float) -> None:
        if self.predictor == "ipdt":
            self._model.set_state(y_delayed, u_r, y_free=y_free)
        else:
            self._model.set_state(y_delayed, self.model.gain * u_r, u_r, y_free=y_free)

    def _initialize(self, sp: float, pv: float, u: float) -> float:
        # The model ramps with a constant input u_r0 (the set-point path's next output), so
        # y_m^- - y_m = Kv L u_r0; e_m0 and u_r0 are solved so that u = u_r0 - u_d exactly.
        k = self.model.gain
        lp = self.predictor_dead_time
        u_r0 = (sp - pv) / (1.0 / self._kr + k * lp)
        e_m0 = (u_r0 - u) / self._ko
        y_free = sp - u_r0 / self._kr - e_m0
        y_delayed = y_free - k * lp * u_r0
        self._set_models(y_free, y_delayed, u_r0)
        e_m = pv - self._model.y
        self._ef = e_m                        # no derivative at the next sample
        self._u_d = self._ko * e_m
        return self._kr * (sp - self._model.y_free - e_m) - self._u_d

    def _reset(self) -> None:
        self._set_models(0.0, 0.0, 0.0)
        self._ef = 0.0
        self._u_d = 0.0

    def describe(self) -> dict:
        d = super().describe()
        d.update(kr=self.kr, ko=self.ko, td=self.td, derivative_filter=self.derivative_filter,
                 predictor=self.predictor, predictor_dead_time=self.predictor_dead_time)
        return d
