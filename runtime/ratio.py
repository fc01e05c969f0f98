"""Ratio station: a loop's set point as a ratio of a measured (wild) flow.

    ratio SP = ratio * wild + bias

``wild``: the wild-flow input (its point's units), ``ratio``: the loop's PV units per wild
unit (dimensionless for two flows in the same units), ``bias``: PV units. The ratio is the
operator's (command ``ratio``, refused outside ``limits`` like an SP outside its limits) and
is retained across a restart like the SP. :class:`RatioStation` is pure: the block hands it
each execution's wild-flow sample; it never reads a clock or a driver.

How the block uses it (:class:`runtime.block.LoopBlock`): in CASCADE the ratio SP is the
loop's cascade set point (clamped to the SP limits, ramped by ``sp_ramp`` like any cascade
SP). Outside CASCADE (AUTO with its local SP, MANUAL) the ratio *tracks*: it is
back-calculated from the loop's SP target, ``ratio = (SP - bias) / wild`` within the limits,
so the ratio SP equals the SP when the operator closes the cascade and the switch to CASCADE
does not move the SP (as a DeltaV ratio block back-calculates its ratio from the downstream
set point while the downstream loop is not in cascade). A back-calculated ratio held at a
limit (or a wild flow of 0, where nothing can be back-calculated) does leave a step at the
switch: the loop's ``sp_ramp`` then ramps the working SP to the ratio SP. For the same reason
the ``ratio`` command is accepted in CASCADE only (outside it the ratio follows the SP: set
the SP instead).

A wild flow that is not GOOD (or not finite) makes the ratio SP bad: a loop in CASCADE sheds
to AUTO at its last SP with the alarm ``cascade_source_bad``, as for a bad cascade source,
and the ratio is held (nothing to back-calculate from) until the wild flow is good again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["RatioConfig", "RatioStation"]


@dataclass(frozen=True)
class RatioConfig:
    """``input``: the wild-flow input signal; ``initial``: the ratio at a cold start;
    ``limits``: ``(low, high)`` the operator's ratio is kept in; ``bias``: PV units added."""

    input: str
    initial: float
    limits: tuple[float, float]
    bias: float = 0.0

    def __post_init__(self) -> None:
        lo, hi = self.limits
        for what, v in (("initial ratio", self.initial), ("ratio limit", lo), ("ratio limit", hi),
                        ("ratio bias", self.bias)):
            if not math.isfinite(v):
                raise ValueError(f"{what} must be finite, got {v!r}")
        if not lo < hi:
            raise ValueError(f"ratio limits must be [low, high] with low < high, got "
                             f"[{lo:g}, {hi:g}]")
        if not lo <= self.initial <= hi:
            raise ValueError(f"initial ratio {self.initial:g} outside [{lo:g}, {hi:g}]")


class RatioStation:
    """The ratio, the wild flow last seen and the ratio SP (see the module docstring)."""

    __slots__ = ("config", "ratio", "wild", "good")

    def __init__(self, config: RatioConfig):
        self.config = config
        self.ratio = float(config.initial)
        self.wild = math.nan        # the last wild-flow sample (as sampled, even if bad)
        self.good = False           # that sample was GOOD and finite

    def observe(self, wild: float, good: bool) -> None:
        """This execution's wild-flow sample; ``good``: its quality is GOOD."""
        self.wild = wild
        self.good = good and wild - wild == 0.0

    @property
    def sp(self) -> float:
        """``ratio * wild + bias`` (NaN while the wild flow is bad)."""
        return self.ratio * self.wild + self.config.bias if self.good else math.nan

    def track(self, sp: float) -> None:
        """Back-calculate the ratio from the loop's SP (outside CASCADE): the ratio that gives
        ``sp`` at the current wild flow, within the limits; held while the wild flow is bad
        or 0."""
        w = self.wild
        if self.good and w != 0.0:
            lo, hi = self.config.limits
            r = (sp - self.config.bias) / w
            self.ratio = lo if r < lo else hi if r > hi else r

    def status(self) -> dict:
        """Plain data for the loop's status: input, ratio, wild flow, ratio SP, good, limits,
        bias."""
        c = self.config
        return {"input": c.input, "ratio": self.ratio, "wild": self.wild,
                "sp": self.sp, "good": self.good, "limits": list(c.limits), "bias": c.bias}
