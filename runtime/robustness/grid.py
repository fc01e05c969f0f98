"""Factor lists of a robustness sweep and the cells they span.

A factor list is text, either explicit factors ``"0.8,0.9,1,1.2"`` or a range ``"lo:hi:n"``
(``n`` factors from ``lo`` to ``hi`` inclusive, evenly spaced). Factors multiply the true
plant's gain, time constants or dead time (dimensionless, > 0; 1 is the nominal plant). A
dead-time factor multiplies the nominal plant's dead time, so with a dead-time-free plant it
has no effect (refused: see :func:`check_dead_time_axis`).
"""

from __future__ import annotations

import itertools
import math

AXES = ("gain", "tau", "dead_time")
"""The three axes of a sweep, in the order cells are enumerated (dead time fastest)."""

MAX_FACTORS = 1000
"""The most factors one list may hold (a 1000x1000x1000 grid is never meant)."""


class GridError(ValueError):
    """A factor list that does not parse, with the axis and the offending text."""


def _factor(axis: str, text: str, whole: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise GridError(f"{axis}: {text.strip()!r} in {whole!r} is not a number") from None
    if not math.isfinite(v) or v <= 0:
        raise GridError(f"{axis}: factor {text.strip()!r} in {whole!r} must be a finite "
                        f"number > 0 (1 is the nominal plant)")
    return v


def parse_factors(axis: str, text: str) -> tuple[float, ...]:
    """The factors of ``text`` for ``axis`` (``"0.8,1,1.2"`` or ``"lo:hi:n"``), in the order
    given; :class:`GridError` naming the axis and the part that is wrong."""
    whole = text
    text = text.strip()
    if not text:
        raise GridError(f"{axis}: empty factor list (give e.g. 0.8,1,1.2 or 0.5:2:7)")
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise GridError(f"{axis}: range {whole!r} must be lo:hi:n (3 parts, got "
                            f"{len(parts)})")
        lo, hi = _factor(axis, parts[0], whole), _factor(axis, parts[1], whole)
        try:
            n = int(parts[2])
        except ValueError:
            raise GridError(f"{axis}: n {parts[2].strip()!r} in {whole!r} must be a whole "
                            f"number >= 2") from None
        if not 2 <= n <= MAX_FACTORS:
            raise GridError(f"{axis}: n in {whole!r} must be between 2 and {MAX_FACTORS}, "
                            f"got {n}")
        if not lo < hi:
            raise GridError(f"{axis}: range {whole!r} needs lo < hi")
        # lo + i (hi - lo)/(n - 1), the ends exact
        values = [lo + i * (hi - lo) / (n - 1) for i in range(n - 1)] + [hi]
        return tuple(round(v, 12) for v in values)
    values = tuple(_factor(axis, p, whole) for p in text.split(","))
    if len(values) > MAX_FACTORS:
        raise GridError(f"{axis}: {len(values)} factors, at most {MAX_FACTORS}")
    if len(set(values)) != len(values):
        dup = next(v for v in values if values.count(v) > 1)
        raise GridError(f"{axis}: factor {dup:g} is given twice in {whole!r}")
    return values


def cells(gain: tuple[float, ...], tau: tuple[float, ...],
          dead_time: tuple[float, ...]) -> list[tuple[float, float, float]]:
    """Every ``(gain, tau, dead_time)`` factor triple, dead time varying fastest."""
    return list(itertools.product(gain, tau, dead_time))


__all__ = ["AXES", "GridError", "MAX_FACTORS", "cells", "parse_factors"]
