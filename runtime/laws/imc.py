"""IMC: internal model control of an FOPTD process with a first-order filter (paper Fig. 1).

The structure of the paper's Fig. 1 and Section 2.2.1, as in Marlin (*Process Control:
Designing Processes and Control Systems for Dynamic Performance*, McGraw-Hill, 2nd ed. 2000,
the chapter on IMC) and Morari & Zafiriou (*Robust Process Control*, 1989)::

    y_m   = K e^{-theta s}/(tau s + 1) u          internal model, driven by the APPLIED u
    e_m   = y - y_m                               model error (feedback signal)
    w     = r - e_m                               the IMC controller's input
    u     = q(s) w,   q(s) = (tau_q s + 1)/(K (tau_f s + 1))

``q`` inverts the invertible part of the model (``G_m^- = K/(tau s+1)``, eq 3) with the
filter ``1/(tau_f s + 1)`` that makes it proper; ``tau_q`` is the time constant it inverts
(default: the model's ``tau``; Table 1's IMC inverts ``tau_m = 1.5``, see
:func:`runtime.tuning.classic.imc`). With a perfect model ``y = e^{-theta s} r/(tau_f s+1)``;
``q(0) = 1/K`` gives zero offset for steps in ``r`` and constant loads, whatever the model
error, as long as the loop is stable.

Exact discretisation. ``q`` is biproper (equal degrees), so it is realised as a direct term
plus a first-order lag::

    (tau_q s + 1)/(tau_f s + 1) = tau_q/tau_f + (1 - tau_q/tau_f) / (tau_f s + 1)

and with ``w`` held between samples (ZOH) the lag ``x`` is integrated exactly::

    u_k     = (1/K) [ (tau_q/tau_f) w_k + (1 - tau_q/tau_f) x_k ]
    x_{k+1} = a x_k + (1 - a) w_k,           a = exp(-Ts/tau_f)

This is the step-invariant (ZOH) equivalent of ``q``: for a step in ``w`` the output equals the
continuous ``q``'s step response at every sample. The internal model is the exact ZOH
realisation of :class:`runtime.models.LagZOH`, fractional dead time included.

Anti-windup: the internal model is driven by the *applied* output (``track``). This is IMC's
natural anti-windup: while the output is limited, model and plant receive the same input, so
with a good model ``e_m`` carries only the load and the model error, and ``q`` (a stable
filter, no integrator) cannot wind up. Nothing else is re-balanced; the filter state ``x``
follows ``w`` as usual. (The price: ``q`` does not know about the limit, so the recovery from a
long saturation is that of the open-loop ``q`` -- slower than an optimal conditioning, but with
no overshoot caused by windup.)

Bumpless transfer (``initialize(sp, pv, u)``): the internal model is set to the steady state of
``u`` (``y_m = K u``, delay line full of ``u``) and ``x`` is solved so that the next
``update(sp, pv)`` returns ``u``; when ``tau_q == tau_f`` (``q`` is a pure gain) the base
class carries the difference as a decaying transfer bias.

Direction: ``q`` contains ``1/K``, so a reverse-acting process (``K < 0``) gives the mirrored
output with no sign convention to apply.
"""

from __future__ import annotations

import math

from runtime.laws.base import ControlLaw, check_positive, tuned
from runtime.models import LagZOH, ProcessModel


class IMC(ControlLaw):
    """Internal model controller for FOPTD models, first-order filter.

    Args:
        model: the FOPTD model ``K e^{-theta s}/(tau s + 1)``: the internal model, and the
            gain ``K`` inverted by ``q``.
        ts: sample period in seconds.
        tau_f: filter time constant ``tau_f`` in seconds, > 0 (robustness to model error and
            noise; :func:`runtime.tuning.classic.imc` gives a default).
        tau_q: the time constant ``q`` inverts, seconds, > 0; default the model's ``tau``.
        bumpless_time: decay time (s) of the transfer bias, see :mod:`runtime.laws.base`.
    """

    # per-sample state first, the tuning after (runtime/laws/base.py: ControlLaw.__slots__)
    __slots__ = ("_delayed", "_w", "_x", "_c_w", "_c_x", "_a", "_b", "tau_f", "tau_q")

    kind = "imc"
    model_kinds = ("foptd",)
    tuner = "runtime.tuning.classic:imc"

    def __init__(self, model: ProcessModel, ts: float, *, tau_f: float,
                 tau_q: float | None = None, bumpless_time: float | None = None):
        super().__init__(model, ts, bumpless_time=bumpless_time)
        self.tau_f = tuned("tau_f", check_positive, tau_f)
        self.tau_q = model.tau if tau_q is None else tuned("tau_q", check_positive, tau_q)
        k = model.gain
        r = self.tau_q / self.tau_f
        self._c_w = r / k                  # direct term on w
        self._c_x = (1.0 - r) / k          # term on the lag state x
        self._a = math.exp(-self.ts / self.tau_f)
        self._b = 1.0 - self._a
        self._delayed = LagZOH(k, model.tau, self.ts, model.dead_time)   # y_m
        self._x = 0.0
        self._w = 0.0

    def _compute(self, sp: float, pv: float) -> float:
        w = sp - (pv - self._delayed.y)
        self._w = w
        return self._c_w * w + self._c_x * self._x

    def _advance(self, u_applied: float) -> None:
        self._delayed.step(u_applied)
        self._x = self._a * self._x + self._b * self._w

    def _initialize(self, sp: float, pv: float, u: float) -> float:
        self._delayed.set_steady(u)
        w = sp - (pv - self._delayed.y)
        self._w = w
        if self._c_x != 0.0:
            self._x = (u - self._c_w * w) / self._c_x
        else:
            self._x = w
        return self._c_w * w + self._c_x * self._x

    def _reset(self) -> None:
        self._delayed.set_steady(0.0)
        self._x = self._w = 0.0

    @property
    def model_output(self) -> float:
        """The internal model output ``y_m`` (PV units) the next ``update`` compares with ``y``."""
        return self._delayed.y

    def describe(self) -> dict:
        d = super().describe()
        d.update(tau_f=self.tau_f, tau_q=self.tau_q)
        return d


__all__ = ["IMC"]
