"""Tuning equations, each value tagged with the equation that produced it.

``tune(law, model) -> TuningResult``: the tuning for a registered law kind from a reduced
process model, by the rule the law's class names (``ControlLaw.tuner``, :mod:`runtime.laws`).
``result.params`` are the keyword arguments the law's constructor takes;
``result.sources`` names, per parameter, the equation (or rule) that produced it;
``result.notes`` lists choices made (a bound taken as a value, a free parameter defaulted) and
``result.table_differences`` where the paper's printed tables differ from the equations.

Modules: :mod:`runtime.tuning.paper` (eqs 17-19, 23-25, 30-35), :mod:`runtime.tuning.baselines`
(classical SMC, MM99), :mod:`runtime.tuning.classic` (Dahlin PID, IMC, plain PID).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field

from drivers.lazy_registry import load_target
from runtime.models import ProcessModel, check_sample_period


@dataclass
class TableDifference:
    """A value printed in one of the paper's tables that the equations do not give."""

    param: str
    printed: float
    computed: float
    table: str
    explanation: str

    def to_dict(self) -> dict:
        return dict(param=self.param, printed=self.printed, computed=self.computed,
                    table=self.table, explanation=self.explanation)


@dataclass
class TuningResult:
    """Tuning of one law for one model.

    Attributes:
        law: registry kind of the law (:mod:`runtime.laws`).
        model: the model the tuning was computed from.
        params: constructor keyword arguments of the law (units in the law's docstring).
        sources: for each key of ``params``, the equation or rule that produced it
            (e.g. ``"eq 19"``, ``"Dahlin (Smith & Corripio), series form"``).
        notes: choices and caveats a commissioning engineer should read.
        table_differences: where the paper's tables differ from the equations.
    """

    law: str
    model: ProcessModel
    params: dict[str, float | str]
    sources: dict[str, str]
    notes: list[str] = field(default_factory=list)
    table_differences: list[TableDifference] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "law": self.law,
            "model": self.model.to_dict(),
            "params": dict(self.params),
            "sources": dict(self.sources),
            "notes": list(self.notes),
            "table_differences": [d.to_dict() for d in self.table_differences],
        }


def tuning_rule(law: str) -> Callable[..., TuningResult]:
    """The tuning rule the law kind ``law`` declares (its class's ``tuner``, imported now);
    ``ValueError`` for an unknown kind or a law without one."""
    from runtime.laws import law_class

    target = law_class(law).tuner
    if target is None:
        raise ValueError(f"no tuning rule for law {law!r}: give its tuning as numbers")
    return load_target(target)


def _rule_parameters(f) -> list[str]:
    params = list(inspect.signature(f).parameters.values())[1:]
    return [p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]


def tuning_options(law: str) -> tuple[str, ...]:
    """The free choices (``options`` of :func:`tune`) the tuning rule of ``law`` takes: its
    parameters after the model, except ``ts`` (the loop's sample period, given by
    :func:`tune`'s caller, not a choice)."""
    return tuple(p for p in _rule_parameters(tuning_rule(law)) if p != "ts")


def tune(law: str, model: ProcessModel, ts: float | None = None, **options) -> TuningResult:
    """Tuning for law ``law`` from ``model``; ``options`` are the tuner's free choices; ``ts``
    the loop's sample period (s) when known, passed to a rule that takes it (a rule may bound
    a setting by it: :mod:`runtime.tuning.sampled`)."""
    f = tuning_rule(law)
    if ts is not None:
        ts = check_sample_period(ts)
    if ts is None or "ts" not in _rule_parameters(f):
        return f(model, **options)
    return f(model, ts=ts, **options)


__all__ = ["TableDifference", "TuningResult", "tune", "tuning_options", "tuning_rule"]
