"""argparse ``type=`` converters shared by the commands (one wording for each error)."""

from __future__ import annotations

import argparse
import math


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def positive(text: str) -> float:
    """A finite number > 0 (durations, tolerances)."""
    v = _number(text)
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def nonzero(text: str) -> float:
    """A finite, non-zero number (a step size)."""
    v = _number(text)
    if not math.isfinite(v) or v == 0.0:
        raise argparse.ArgumentTypeError(f"must be a finite, non-zero number, got {text!r}")
    return v


def nonnegative(text: str) -> float:
    """A finite number >= 0 (a noise SD)."""
    v = _number(text)
    if not (v >= 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return v


def whole(minimum: int):
    """A converter for a whole number >= ``minimum`` (a count, a seed)."""
    def convert(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {minimum}, "
                                             f"got {text!r}") from None
        if n < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {text!r}")
        return n
    return convert
