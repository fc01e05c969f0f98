"""The pydantic building blocks every driver's config schema shares: the strict model base,
numbers, names, the scaling mapping and the keys every point has; and :func:`suggest`, the
"did you mean" hint of every config error (the validator's, the plant grammar's, the scenario
format's: one home all of them may import).

Every model forbids extra keys (a misspelt key is the most common commissioning error and
must not be ignored) and is *strict*: a number is a YAML number (``1``, ``0.5``, ``1e-3``),
never a string or ``true``; floats must be finite. Times are in seconds.
:mod:`runtime.config.schema` builds the other sections from the same blocks.
"""

from __future__ import annotations

import difflib
import re
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

__all__ = ["NAME_RE", "ConfigModel", "InputMixin", "Name", "Num", "OutputMixin", "Pair",
           "PointSchema", "ScalingSchema", "Seconds", "int_to_str", "suggest"]

NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")
"""Names of drivers, points, loops and tasks: a letter or ``_``, then letters, digits, ``_.-``
(no spaces, commas or quotes: they appear in trend files and log lines)."""


def suggest(word: Any, choices) -> str:
    """`` (did you mean 'x'?)`` for a close match of ``word`` in ``choices``, else ``""``."""
    m = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=0.6)
    return f" (did you mean {m[0]!r}?)" if m else ""


Num = Annotated[float, Field(allow_inf_nan=False)]
Seconds = Annotated[float, Field(gt=0, allow_inf_nan=False)]


def _name(v: Any) -> Any:
    if isinstance(v, str) and not NAME_RE.match(v):
        raise ValueError("must start with a letter or '_' and hold only letters, digits and "
                         f"'_', '.', '-' (got {v!r})")
    return v


Name = Annotated[str, BeforeValidator(_name)]


def int_to_str(v: Any) -> Any:
    """A YAML integer where a name is expected (a CAN channel ``0``) as its string."""
    return str(v) if isinstance(v, int) and not isinstance(v, bool) else v


Pair = Annotated[list[Num], Field(min_length=2, max_length=2)]
"""``[low, high]``: a list of two numbers."""

_NAMED_RANGES = {"0-27648": (0.0, 27648.0), "0-32767": (0.0, 32767.0),
                 "0-65535": (0.0, 65535.0)}


def _named_range(v: Any) -> Any:
    if isinstance(v, str):
        if v in _NAMED_RANGES:
            return list(_NAMED_RANGES[v])
        raise ValueError(f"must be [min, max] or one of {', '.join(_NAMED_RANGES)} (got {v!r})")
    return v


class ConfigModel(BaseModel):
    """Base of every config model: unknown keys refused, strict types, immutable."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class ScalingSchema(ConfigModel):
    """Raw <-> engineering units (:func:`drivers.scaling.scaling_from_config`)."""

    type: Literal["identity", "linear", "4-20mA", "milliamp", "s7"] = "linear"
    raw: Annotated[Pair, BeforeValidator(_named_range)] | None = None
    eu: Pair | None = None
    clamp: bool | None = None
    valid: Pair | None = None
    fault: Pair | None = None
    raw_limits: Pair | None = None
    namur: bool | None = None


class PointSchema(ConfigModel):
    """The keys of every point: its signal name, unit (display only) and scaling."""

    name: Name
    unit: str = ""
    scaling: ScalingSchema | None = None


class InputMixin(ConfigModel):
    """An input's own key: ``max_age`` (s; older values are ``STALE``)."""

    max_age: Seconds | None = None


class OutputMixin(ConfigModel):
    """An output's own keys: ``safe_value`` (engineering units; shutdown and watchdog) and
    ``on_stop`` (``safe``: a planned stop writes ``safe_value``; ``hold``: a planned stop
    leaves the device at its last value; a watchdog trip writes ``safe_value`` either way)."""

    safe_value: Num | None = None
    on_stop: Literal["safe", "hold"] = "safe"
