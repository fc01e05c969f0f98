"""PID: ISA (standard) form with set-point weights, filtered derivative and back-calculation.

Continuous-time law (ISA standard, "non-interacting" form), deviation variables::

    u = sigma * Kc * [ (b r - y) + (1/Ti) * integral(e dt) + Td * dD/dt ]
    e = r - y,     D = filter of (c r - y) with time constant Tf = Td/N:  Tf dD/dt = (c r - y) - D

``sigma = sign(K)`` of the model: ``kc`` is a positive **magnitude** and the law takes the
action from the process. A direct-acting process (``K > 0``: PV rises with OP) gets
``sigma = +1`` (OP rises when the PV is below the set point); a reverse-acting process
(``K < 0``) gets the mirrored law ``sigma = -1``. The model supplies nothing else.

``form="series"`` accepts interacting (series) settings, as given by Dahlin's rule
(:func:`runtime.tuning.classic.dahlin_pid`) and by the paper's Table 2::

    Gc(s) = Kc (1 + 1/(Ti s)) (1 + Td s) / (1 + Tf s),      Tf = Td/N

and converts them *exactly, filter included*, to the parallel realisation used below:
expanding in partial fractions,

    Kp = Kc (Ti + Td - Tf)/Ti,   Ki = Kc/Ti,   Kd = Kc (Td - Tf)(Ti - Tf)/Ti,   same Tf,

so that ``Kp + Ki/s + Kd s/(Tf s + 1)`` equals the series transfer function identically. The
set-point weights ``b`` and ``c`` then act on the converted proportional and derivative terms.
(For ``form="isa"``: ``Kp = Kc``, ``Ki = Kc/Ti``, ``Kd = Kc Td``.)

Discretisation (sample period ``Ts``), the ZOH (step-invariant) equivalent of each term, so the
whole controller is exact for signals held between samples, like every model in
:mod:`runtime.models`:

* integral, ZOH equivalent of ``Ki/s`` = ``Ki Ts/(z - 1)`` (forward rectangle)::

      u_k uses I_k;   I_{k+1} = I_k + sigma Ki Ts e_k

  so the output at sample ``k`` holds the integral of the held error up to ``k``. A set-point
  step therefore moves the output on its first sample by exactly ``Kp b dr`` (with ``c = 0``).
* filtered derivative, ZOH equivalent of ``s/(Tf s + 1)`` = ``(1 - z^-1)/(Tf (1 - a z^-1))``,
  ``a = exp(-Ts/Tf)``::

      D_k = a D_{k-1} + (sigma Kd / Tf) (v_k - v_{k-1}),     v = c r - y

  A PV step ``dy`` gives a first derivative move of ``Kd dy/Tf = N Kc dy`` (ISA) that decays
  with ``a``; it is bounded for any ``Ts``. ``N`` must be finite: it bounds the derivative's
  move per sample, which a long ``Td`` (5.25 in Table 2) needs (docs/paper-notes.md,
  'Derivative filter').
* proportional: ``P_k = sigma Kp (b r_k - y_k)``;  ``u_k = P_k + I_k + D_k``.

Anti-windup (``track``): back-calculation. When the applied output ``u_a`` differs from the
request ``u_k``, the integral is re-balanced so that the law's output at this sample equals
the applied one, then the sample's error is integrated as usual::

    I_{k+1} = I_k + g (u_a - u_k) + sigma Ki Ts e_k,     g = 1 - exp(-Ts/Tt)

with the tracking time ``Tt = tracking_time``; by default (``None``) ``g = 1``: full
re-balance at every sample (integrator tracking), so a saturated PID never holds more than one
sample of integral beyond the limit. P and PD controllers (``ti=None`` or ``inf``) have no
integrator to wind up; ``I`` is then the constant manual-reset bias set by ``initialize``.

Bumpless transfer (``initialize(sp, pv, u)``): the derivative state is set to rest on the
current ``c sp - pv`` and ``I = u - P``, so the next ``update(sp, pv)`` returns ``u``
exactly (also for P/PD). In manual mode (``track`` without ``update``) nothing moves; call
``initialize`` before returning to automatic.

Hot path: ``_compute`` reads one tuple of precomputed coefficients and a few float states;
no numpy, no allocation beyond Python floats.
"""

from __future__ import annotations

import math

from runtime.laws.base import (
    ControlLaw,
    check_choice,
    check_nonnegative,
    check_number,
    check_positive,
    tuned,
)
from runtime.models import ProcessModel

PID_FORMS = ("isa", "series")


def _optional_time(name: str, value: float | None) -> float:
    """``None`` or ``inf`` -> ``inf`` (term off); else a finite value > 0."""
    if value is None:
        return math.inf
    v = check_number(name, value)
    if v == math.inf:
        return v
    return check_positive(name, v)


def parallel_gains(form: str, kc: float, ti: float, td: float, n: float
                   ) -> tuple[float, float, float, float]:
    """``(Kp, Ki, Kd, Tf)`` of the realisation ``Kp + Ki/s + Kd s/(Tf s + 1)``.

    ``ti = inf`` means no integral action, ``td = 0`` no derivative (``Tf = 0``).
    Exact for both forms, filter included (see the module docstring).
    """
    tf = td / n if td > 0.0 else 0.0
    ki = 0.0 if math.isinf(ti) else kc / ti
    if form == "isa":
        return kc, ki, kc * td, tf
    if math.isinf(ti):  # series PD: Kc (1 + Td s)/(1 + Tf s) = Kc [1 + (Td - Tf) s/(1 + Tf s)]
        return kc, 0.0, kc * (td - tf), tf
    return kc * (ti + td - tf) / ti, ki, kc * (td - tf) * (ti - tf) / ti, tf


class PID(ControlLaw):
    """Discrete PID, ISA or series settings, derivative on PV by default.

    Args:
        model: the process model; only ``sign(K)`` is used (the controller action).
        ts: sample period in seconds.
        kc: controller gain ``Kc``, a positive magnitude, OP units per PV unit.
        ti: integral (reset) time ``Ti`` in seconds; ``None`` or ``inf`` for P/PD control.
        td: derivative time ``Td`` in seconds, >= 0 (0: no derivative).
        n: derivative filter factor ``N`` (``Tf = Td/N``), finite, > 0; default 10.
        b: set-point weight of the proportional term, >= 0 (1: error feedback).
        c: set-point weight of the derivative term, >= 0; default 0 (derivative on PV only,
            no derivative kick on set-point steps).
        form: ``"isa"`` (standard, default) or ``"series"`` (interacting settings, converted
            exactly).
        tracking_time: back-calculation time ``Tt`` in seconds; ``None`` (default) re-balances
            the integral fully at every sample the output is limited.
        bumpless_time: see :mod:`runtime.laws.base` (unused by the PID: its integral absorbs
            every transfer).
    """

    # per-sample state first, the tuning after (runtime/laws/base.py: ControlLaw.__slots__)
    __slots__ = ("_coef", "_i", "_d", "_v", "_pd", "_de", "_g", "_integrating", "_sgn", "kc",
                 "ti", "td", "n", "b", "c", "form", "tracking_time", "kp", "ki", "kd", "tf")

    kind = "pid"
    model_kinds = ("foptd", "ifoptd")
    tuner = "runtime.tuning.classic:pid"

    def __init__(self, model: ProcessModel, ts: float, *, kc: float, ti: float | None = None,
                 td: float = 0.0, n: float = 10.0, b: float = 1.0, c: float = 0.0,
                 form: str = "isa", tracking_time: float | None = None,
                 bumpless_time: float | None = None):
        super().__init__(model, ts, bumpless_time=bumpless_time)
        self.kc = tuned("kc", check_positive, kc)
        self.ti = tuned("ti", _optional_time, ti)
        self.td = tuned("td", check_nonnegative, td)
        self.n = tuned("n", check_positive, n)
        self.b = tuned("b", check_nonnegative, b)
        self.c = tuned("c", check_nonnegative, c)
        self.form = tuned("form", check_choice, form, PID_FORMS)
        self.tracking_time = None if tracking_time is None else tuned(
            "tracking_time", check_positive, tracking_time)
        kp, ki, kd, tf = parallel_gains(self.form, self.kc, self.ti, self.td, self.n)
        self.kp, self.ki, self.kd, self.tf = kp, ki, kd, tf
        sgn = model.sign
        self._sgn = sgn
        if tf > 0.0:
            a = math.exp(-self.ts / tf)
            cd = sgn * kd / tf
        else:
            a, cd = 0.0, 0.0
        self._g = 1.0 if self.tracking_time is None else -math.expm1(-self.ts / self.tracking_time)
        self._integrating = ki != 0.0
        # (sigma Kp, b, c, a, sigma Kd/Tf, sigma Ki Ts): one tuple read per sample.
        self._coef = (sgn * kp, self.b, self.c, a, cd, sgn * ki * self.ts)
        self._i = 0.0      # I_k, OP units (sigma folded in)
        self._d = 0.0      # D_k, OP units
        self._v = 0.0      # v_{k-1} = c r - y at the previous sample
        self._pd = 0.0     # P_k + D_k of the open sample (for back-calculation)
        self._de = 0.0     # sigma Ki Ts e_k of the open sample

    def _compute(self, sp: float, pv: float) -> float:
        kp, b, c, a, cd, kits = self._coef
        v = c * sp - pv
        d = a * self._d + cd * (v - self._v)
        self._d = d
        self._v = v
        pd = kp * (b * sp - pv) + d
        i = self._i
        de = kits * (sp - pv)
        self._i = i + de
        self._pd = pd
        self._de = de
        return pd + i

    # _advance: the base's, nothing to move: the PID has no model; its states advanced in
    # _compute.

    def _back_calculate(self, u_applied: float) -> None:
        if not self._integrating:
            return
        i_k = self._i - self._de                      # the integral the request used
        self._i += self._g * (u_applied - (self._pd + i_k))

    def _initialize(self, sp: float, pv: float, u: float) -> float:
        kp, b, c, _a, _cd, _kits = self._coef
        self._d = 0.0
        self._v = c * sp - pv
        self._i = u - kp * (b * sp - pv)
        return u

    def _reset(self) -> None:
        self._i = self._d = self._v = self._pd = self._de = 0.0

    @property
    def integral(self) -> float:
        """The integral term ``I`` (OP units) the next ``update`` will use."""
        return self._i

    def describe(self) -> dict:
        d = super().describe()
        d.update(kc=self.kc, ti=self.ti, td=self.td, n=self.n, b=self.b, c=self.c,
                 form=self.form, tracking_time=self.tracking_time,
                 parallel=dict(kp=self.kp, ki=self.ki, kd=self.kd, tf=self.tf))
        return d


__all__ = ["PID", "PID_FORMS", "parallel_gains"]
