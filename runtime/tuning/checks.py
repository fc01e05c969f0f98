"""Argument checks shared by the tuning rules (one place, one wording of each error)."""

from __future__ import annotations

from runtime.checks import positive_or_none  # noqa: F401 - re-exported for the tuners
from runtime.laws.base import TuningError, tuned  # noqa: F401 - re-exported for the tuners
from runtime.models import ProcessModel


def require_model(model: ProcessModel, kind: str, law: str) -> None:
    """The model must be a ``ProcessModel`` of ``kind`` with a dead time > 0."""
    if not isinstance(model, ProcessModel):
        raise TypeError(f"model must be a runtime.models.ProcessModel, got {type(model).__name__}")
    if model.kind != kind:
        raise ValueError(f"{law} tuning needs an {kind.upper()} model, got {model.kind.upper()}")
    if model.dead_time <= 0.0:
        raise ValueError(f"{law} tuning needs a dead time (theta) > 0: the tuning equations "
                         f"divide by it, got {model.dead_time!r}")
