"""Gain scheduling: a loop's law parameter set (model and tuning) chosen by the range of a
scheduling variable, switched bumplessly with hysteresis.

Sets ``0 .. n-1`` cover the variable's range in increasing order: set ``i < n-1`` holds while
the variable is below ``below[i]``, the last set above the last boundary. With hysteresis
``H`` (the variable's units) the active set ``i`` moves up when the variable reaches
``below[i] + H`` and down when it falls below ``below[i-1] - H``, so a variable dwelling on a
boundary does not chatter between two sets (the boundaries must be more than ``2 H`` apart).
The first selection (no set active yet) takes the plain range, without hysteresis.

The variable is a signal (an input point, sampled each scan) or the loop's own ``pv``
(filtered PV), ``sp`` (working SP) or ``op`` (the last output). Laws are pure: every set's law
object is built once, when the block is built, at the loop's period; a switch puts the set's
law in service through :meth:`runtime.block.LoopBlock.install_law`, the block's one way to
swap a law (initialized from the current SP, PV and output at the next automatic execution:
the output does not jump). A scheduling signal that is not GOOD (or not finite) holds the
active set and raises the alarm ``schedule_bad``. Each switch is logged and recorded as an
event (kind ``schedule``) in the executive's event list (the alarm journal).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from runtime.block import LawSpec

__all__ = ["BLOCK_VARIABLES", "GainSchedule", "ScheduleConfig", "ScheduleSet"]

#: scheduling variables the block itself provides (anything else names an input signal)
BLOCK_VARIABLES = ("pv", "sp", "op")

_SET_LABELS = tuple(f"SET{i}" for i in range(16))    # trend labels, made once


@dataclass(frozen=True)
class ScheduleSet:
    """One parameter set: ``law`` (a :class:`runtime.block.LawSpec`: the loop's law kind with
    this set's model and tuning), in service while the variable is below ``below`` (``None``:
    the last set, above every boundary)."""

    law: LawSpec
    below: float | None = None


@dataclass(frozen=True)
class ScheduleConfig:
    """``variable``: ``pv``, ``sp``, ``op`` or an input signal; ``hysteresis`` (variable's
    units, >= 0); ``sets``: at least two, boundaries increasing, the last without one."""

    variable: str
    sets: tuple[ScheduleSet, ...]
    hysteresis: float = 0.0

    def __post_init__(self) -> None:
        h = self.hysteresis
        if not (h >= 0 and math.isfinite(h)):
            raise ValueError(f"schedule hysteresis must be >= 0, got {h!r}")
        if len(self.sets) < 2:
            raise ValueError("a schedule needs at least two sets")
        if self.sets[-1].below is not None:
            raise ValueError("the last set of a schedule has no 'below' (it holds above the "
                             "last boundary)")
        bounds = [s.below for s in self.sets[:-1]]
        if any(b is None or not math.isfinite(b) for b in bounds):
            raise ValueError("every set but the last needs a finite 'below'")
        for a, b in zip(bounds, bounds[1:]):
            if not b - a > 2 * h:
                raise ValueError(f"schedule boundaries {a:g} and {b:g} must be more than 2 x "
                                 f"hysteresis ({2 * h:g}) apart, in increasing order")

    @property
    def bounds(self) -> list[float]:
        return [s.below for s in self.sets[:-1]]  # type: ignore[misc]


class GainSchedule:
    """The sets' laws (built once at ``period``) and the selection with hysteresis."""

    __slots__ = ("config", "laws", "active", "value", "switches", "_bounds")

    def __init__(self, config: ScheduleConfig, period: float):
        self.config = config
        self.laws = [s.law.build(period) for s in config.sets]
        self._bounds = config.bounds
        self.active: int | None = None      # the set in service (None: none chosen yet)
        self.value = math.nan               # the variable at the last selection
        self.switches = 0

    def select(self, v: float) -> int | None:
        """The set for variable value ``v`` (finite); returns its index when it differs from
        the active one (the caller installs it), else ``None``."""
        self.value = v
        b, h = self._bounds, self.config.hysteresis
        i = self.active
        if i is None:
            new = bisect_right(b, v)
        else:
            new = i
            while new < len(b) and v >= b[new] + h:
                new += 1
            while new > 0 and v < b[new - 1] - h:
                new -= 1
            if new == i:
                return None
        self.active = new
        self.switches += i is not None
        return new

    def trend_row(self) -> tuple[float, float, str]:
        """The trend row's fields of the schedule (:class:`runtime.housekeeping.TrendHook`):
        ``pv`` the variable at the last selection, ``op`` the active set's index (NaN before
        the first selection) and ``mode`` ``SET<i>`` (``NONE``)."""
        i = self.active
        if i is None:
            return self.value, math.nan, "NONE"
        return self.value, float(i), _SET_LABELS[i] if i < len(_SET_LABELS) else f"SET{i}"

    def status(self) -> dict:
        """Plain data: variable, its value, the active set (index, ``below``, its model and
        tuning), the boundaries, hysteresis and the switches since start."""
        c = self.config
        i = self.active
        cur = c.sets[i] if i is not None else None
        return {"variable": c.variable, "value": self.value, "active": i,
                "below": cur.below if cur else None, "bounds": list(self._bounds),
                "hysteresis": c.hysteresis, "switches": self.switches}
