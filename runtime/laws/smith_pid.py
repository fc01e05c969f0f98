"""Smith predictor with a PID primary controller: the paper's DTC (Section 4.2, Fig. 2, Table 2).

Structure of the paper's Fig. 2 (Smith, "Closer control of loops with dead time", Chem. Eng.
Progr. 53 (1957) 217-219), with two exact ZOH copies of the FOPTD model driven by the
*applied* output::

    y_m^- = K/(tau s + 1) u                  delay-free model (G_m^-, eq 11)
    y_m   = K e^{-theta s}/(tau s + 1) u     delayed model
    e_m   = y - y_m                          model error
    y_p   = y_m^- + e_m                      predicted (dead-time-free) PV
    u     = PID(r, y_p)                      i.e. the PID acts on e = r - (y_m^- + e_m)

With a perfect model ``y_p = y_m^-``: the PID controls the delay-free model and the dead time
is outside the loop (paper eq 4 with ``G_p = G_m``). A load shows up in ``e_m`` and is rejected
by the PID's integral action without offset.

The primary controller *is* :class:`runtime.laws.pid.PID` (composition, not a copy): its
settings, forms (``form="series"`` for Dahlin's settings, :func:`runtime.tuning.classic.smith_pid`),
set-point weights and the filtered derivative apply unchanged, with ``y_p`` as its PV. The
derivative acts on ``y_p`` (``c = 0``) and is filtered, which Table 2's long ``Td = 5.25`` needs
(docs/paper-notes.md, 'Derivative filter'); ``n`` defaults to 10.

Anti-windup: both models are driven by the applied output, and the PID back-calculates its
integral to the applied output (see :mod:`runtime.laws.pid`). ``initialize(sp, pv, u)`` sets
both models to the steady state of ``u`` (then ``y_p = pv``) and initialises the PID, so the
next ``update`` returns ``u`` exactly.

Direction: from ``sign(K)`` through the PID; the models carry ``K`` with its sign.
"""

from __future__ import annotations

from runtime.laws.base import ControlLaw, TuningSchema
from runtime.laws.pid import PID
from runtime.models import LagZOH, ProcessModel


class SmithPID(ControlLaw):
    """Smith predictor around a :class:`~runtime.laws.pid.PID` (the paper's DTC), FOPTD models.

    Args:
        model: the FOPTD model ``K e^{-theta s}/(tau s + 1)`` of the predictor.
        ts: sample period in seconds.
        **pid: the primary controller's settings, exactly as :class:`~runtime.laws.pid.PID`
            takes them (``kc``, ``ti``, ``td``, ``n``, ``b``, ``c``, ``form``,
            ``tracking_time``).
        bumpless_time: decay time (s) of the transfer bias, see :mod:`runtime.laws.base`.
    """

    # per-sample state first, the tuning after (runtime/laws/base.py: ControlLaw.__slots__)
    __slots__ = ("_advance", "_model", "_pid_compute", "pid")

    kind = "smith_pid"
    model_kinds = ("foptd",)
    tuner = "runtime.tuning.classic:smith_pid"

    @classmethod
    def tuning_schema(cls) -> TuningSchema:
        """The PID's keys (its ``bumpless_time`` is taken by the predictor)."""
        return PID.tuning_schema()

    def __init__(self, model: ProcessModel, ts: float, *, bumpless_time: float | None = None,
                 **pid):
        super().__init__(model, ts, bumpless_time=bumpless_time)
        self.pid = PID(model, ts, **pid)
        k, tau = model.gain, model.tau
        self._model = LagZOH(k, tau, self.ts, model.dead_time)     # y_m, and y_m^- as y_free
        self._advance = self._model.step     # both copies move with the applied output
        self._pid_compute = self.pid._compute

    def _compute(self, sp: float, pv: float) -> float:
        model = self._model
        return self._pid_compute(sp, model.y_free + (pv - model.y))

    def _back_calculate(self, u_applied: float) -> None:
        self.pid._back_calculate(u_applied)

    def _initialize(self, sp: float, pv: float, u: float) -> float:
        self._model.set_steady(u)
        return self.pid._initialize(sp, self.predicted_pv(pv), u)

    def _reset(self) -> None:
        self._model.set_steady(0.0)
        self.pid.reset()

    def predicted_pv(self, pv: float) -> float:
        """``y_p = y_m^- + (y - y_m)``, the PV the PID sees for measurement ``pv`` now."""
        return self._model.y_free + (pv - self._model.y)

    def describe(self) -> dict:
        d = super().describe()
        inner = self.pid.describe()
        for key in ("kind", "model", "ts"):
            inner.pop(key)
        d.update(pid=inner)
        return d


__all__ = ["SmithPID"]
