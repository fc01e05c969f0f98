"""Law kinds from outside ``runtime/laws``, for the tests that register one (``register``
puts them into :data:`runtime.laws.LAWS`, as an entry point would): a proportional law with a
bias and no tuning rule, the same law for IFOPTD models only, and one with a tuning rule."""

from __future__ import annotations

from runtime.laws import LAWS
from runtime.laws.base import ControlLaw, check_finite, check_positive, tuned
from runtime.models import ProcessModel
from runtime.tuning import TuningResult


class Proportional(ControlLaw):
    """``u = sign(K) kp (sp - pv) + bias``: ``kp`` > 0 (OP per PV unit), ``bias`` (OP)."""

    kind = "proportional"
    model_kinds = ("foptd", "ifoptd")

    def __init__(self, model: ProcessModel, ts: float, *, kp: float, bias: float = 0.0,
                 bumpless_time: float | None = None):
        super().__init__(model, ts, bumpless_time=bumpless_time)
        self.kp = tuned("kp", check_positive, kp)
        self.bias = tuned("bias", check_finite, bias)
        self._gain = model.sign * self.kp

    def _compute(self, sp: float, pv: float) -> float:
        return self._gain * (sp - pv) + self.bias

    def _advance(self, u_applied: float) -> None:
        """No states."""

    def _initialize(self, sp: float, pv: float, u: float) -> float:
        return self._gain * (sp - pv) + self.bias     # the base carries the rest as its bias

    def _reset(self) -> None:
        """No states."""


class IntegratingOnly(Proportional):
    kind = "proportional_ifoptd"
    model_kinds = ("ifoptd",)


class TunedProportional(Proportional):
    kind = "proportional_tuned"
    tuner = "tests.config.plugin_law:tune_proportional"


def tune_proportional(model: ProcessModel, speed: float = 1.0) -> TuningResult:
    """``kp = speed/|K|``; ``speed`` > 0."""
    v = tuned("speed", check_positive, speed)
    return TuningResult("proportional_tuned", model, {"kp": v / abs(model.gain)},
                        {"kp": "kp = speed/|K|"})


def register(monkeypatch, *classes: type[ControlLaw]) -> None:
    """Register ``classes`` under their kinds for one test."""
    for cls in classes:
        monkeypatch.setitem(LAWS, cls.kind, f"{__name__}:{cls.__name__}")
