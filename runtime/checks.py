"""Parameter checks shared by models, laws and tuning rules: one wording for each error.

Each returns the value as a float (or the choice) and raises :class:`CheckError` (a
``ValueError``) naming the parameter otherwise, so a commissioning engineer reads *which* value
is wrong and why; its attributes let a caller place the error (a config key) without parsing
text.
"""

from __future__ import annotations

import math


class CheckError(ValueError):
    """A parameter refused: its ``name``, the ``requirement`` it fails (``"a finite number >
    0"``) and the ``value`` given. ``str()``: ``"NAME must be REQUIREMENT, got VALUE"``."""

    def __init__(self, name: str, requirement: str, value) -> None:
        super().__init__(f"{name} must be {requirement}, got {value!r}")
        self.name, self.requirement, self.value = name, requirement, value


def check_number(name: str, value) -> float:
    """``float(value)``: any number, infinities and NaN included; a word that is no number
    is a :class:`CheckError`."""
    try:
        return float(value)
    except ValueError:
        raise CheckError(name, "a number", value) from None


def check_positive(name: str, value: float) -> float:
    """A finite number > 0."""
    v = check_number(name, value)
    if not math.isfinite(v) or v <= 0.0:
        raise CheckError(name, "a finite number > 0", value)
    return v


def check_nonnegative(name: str, value: float) -> float:
    """A finite number >= 0."""
    v = check_number(name, value)
    if not math.isfinite(v) or v < 0.0:
        raise CheckError(name, "a finite number >= 0", value)
    return v


def check_nonzero(name: str, value: float) -> float:
    """A finite, non-zero number."""
    v = check_number(name, value)
    if not math.isfinite(v) or v == 0.0:
        raise CheckError(name, "a finite, non-zero number", value)
    return v


def check_finite(name: str, value: float) -> float:
    """Any finite number."""
    v = check_number(name, value)
    if not math.isfinite(v):
        raise CheckError(name, "a finite number", value)
    return v


def check_choice(name: str, value: str, choices: tuple[str, ...]) -> str:
    """One of ``choices``."""
    if value not in choices:
        raise CheckError(name, f"one of {', '.join(map(repr, choices))}", value)
    return value


def positive_or_none(name: str, value: float | None) -> float | None:
    """``None`` (a default applies) or a finite number > 0."""
    return None if value is None else check_positive(name, value)
