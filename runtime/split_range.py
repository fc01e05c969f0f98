"""Split range: one loop's output driving two or more outputs over configured ranges.

A loop configured with ``split:`` (``loops.NAME.split``, instead of ``op``) has a *loop
output* (OP, e.g. 0-100 %) that no point carries; each split entry maps a range of it onto
one output point::

    split:
      - {output: TV_COOL, op_range: [0, 45], out_range: [100, 0]}    # cooling valve closes
      - {output: TV_HEAT, op_range: [55, 100], out_range: [0, 100], out_limits: [0, 80]}

* ``op_range: [a, b]`` (loop OP units, ``a < b``): over it the output moves linearly from
  ``out_range[0]`` (at ``a``) to ``out_range[1]`` (at ``b``); below ``a`` it stays at
  ``out_range[0]``, above ``b`` at ``out_range[1]``. Ranges may leave a *gap* (no output moves:
  the dead zone between heating and cooling) or *overlap* (both move).
* ``out_limits: [low, high]`` (the output's units; default the span of ``out_range``): the
  output is clamped there.
* The loop's OP limits are *derived*: the union of the op intervals over which some output
  moves inside its limits (``op_low``/``op_high`` are not given with ``split``). So the law's
  anti-windup (``law.track`` of the applied, clamped OP) sees the combined limits: when every
  output in the direction of travel is saturated, the loop OP is at its limit and the law does
  not wind up.
* Each output keeps its own safe value (its point's ``safe_value``; without one, the loop's
  ``safe_output`` mapped through its range). A failed write is the driver's, as for any output
  (``comms:<driver>``).

The mapping is a pure function of the loop OP: the executive writes :meth:`SplitOutput.value`
of each entry every execution, and the loop's status shows each value (``split``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["SplitOutput", "SplitWriter", "live_op_range", "loop_op_of", "point_safe_values"]


@dataclass(frozen=True)
class SplitOutput:
    """One split entry: ``output`` point, ``op_range`` (loop OP units), ``out_range`` (the
    output's value at each end of ``op_range``) and ``out_limits`` (``None``: the span of
    ``out_range``). Raises ``ValueError`` on settings that leave the output unable to move."""

    output: str
    op_range: tuple[float, float]
    out_range: tuple[float, float]
    out_limits: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        for key in ("op_range", "out_range", "out_limits"):
            v = getattr(self, key)
            if v is not None:
                object.__setattr__(self, key, tuple(float(x) for x in v))
        a, b = self.op_range
        s, e = self.out_range
        if not all(math.isfinite(x) for x in (a, b, s, e)):
            raise ValueError(f"split {self.output}: ranges must be finite numbers")
        if not a < b:
            raise ValueError(f"split {self.output}: op_range must be [low, high] with "
                             f"low < high, got [{a:g}, {b:g}]")
        if s == e:
            raise ValueError(f"split {self.output}: out_range [{s:g}, {e:g}] does not move "
                             "the output")
        if self.out_limits is None:
            object.__setattr__(self, "out_limits", (min(s, e), max(s, e)))
        lo, hi = self.out_limits
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"split {self.output}: out_limits must be [low, high] with "
                             f"low < high, got [{lo:g}, {hi:g}]")
        if self.live_range() is None:
            raise ValueError(f"split {self.output}: out_limits [{lo:g}, {hi:g}] leave no part "
                             f"of out_range [{s:g}, {e:g}] where the output moves")

    def value(self, op: float) -> float:
        """The output for loop output ``op`` (linear over ``op_range``, flat outside it,
        clamped to ``out_limits``)."""
        a, b = self.op_range
        s, e = self.out_range
        if op <= a:
            v = s
        elif op >= b:
            v = e
        else:
            v = s + (op - a) * (e - s) / (b - a)
        lo, hi = self.out_limits      # type: ignore[misc]
        return hi if v > hi else lo if v < lo else v

    def live_range(self) -> tuple[float, float] | None:
        """The loop-OP interval over which this output moves inside its limits (``None``:
        nowhere)."""
        a, b = self.op_range
        s, e = self.out_range
        lo, hi = self.out_limits      # type: ignore[misc]
        at = [a + (v - s) * (b - a) / (e - s) for v in (lo, hi)]
        x, y = max(a, min(at)), min(b, max(at))
        return (x, y) if x < y else None


def live_op_range(split: tuple[SplitOutput, ...]) -> tuple[float, float]:
    """The loop's OP limits of a split: from the lowest to the highest loop OP at which some
    output still moves inside its limits (gaps between the ranges included)."""
    ranges = [s.live_range() for s in split]
    return min(r[0] for r in ranges), max(r[1] for r in ranges)   # type: ignore[index]


def loop_op_of(split: tuple[SplitOutput, ...], values: dict[str, float],
               rel_tol: float = 1e-4) -> tuple[float | None, str]:
    """The loop output that gives each split entry's output ``values[output]`` (read back
    from the devices at a restart, :mod:`runtime.restart`), within ``rel_tol`` of each
    output's ``out_limits`` span (the read-back's resolution); where several do (outputs at
    the flat ends of their ranges: a gap), the middle of that interval, which gives the same
    outputs. ``(None, why)`` when no loop output within the combined limits gives them all
    (an output moved on its own while the runtime was down)."""
    lo, hi = live_range = live_op_range(split)
    why = ("the outputs read back (" + ", ".join(f"{e.output} {values[e.output]:.6g}"
                                                  for e in split)
           + f") are given by no one loop output in [{live_range[0]:g}, {live_range[1]:g}]")
    for s in split:
        v = values[s.output]
        tol = rel_tol * (s.out_limits[1] - s.out_limits[0])    # type: ignore[index]
        sign = 1.0 if s.value(hi) >= s.value(lo) else -1.0

        def f(op: float, s=s, sign=sign) -> float:             # non-decreasing in op
            return sign * s.value(op)

        target = sign * v
        if f(hi) < target - tol or f(lo) > target + tol:
            return None, why
        first = lo if f(lo) >= target - tol else _bisect(f, lo, hi, target - tol, True)
        last = hi if f(hi) <= target + tol else _bisect(f, lo, hi, target + tol, False)
        lo, hi = max(lo, first), min(hi, last)
        if lo > hi:
            return None, why
    return 0.5 * (lo + hi), ""


def _bisect(f, lo: float, hi: float, level: float, first: bool) -> float:
    """For non-decreasing ``f``: the first ``op`` in ``[lo, hi]`` with ``f(op) >= level``
    (``first``), else the last with ``f(op) <= level`` (to 1e-12 of the span)."""
    a, b = lo, hi
    for _ in range(100):
        if b - a <= 1e-12 * max(1.0, hi - lo):
            break
        m = 0.5 * (a + b)
        if (f(m) >= level) if first else (f(m) > level):
            b = m
        else:
            a = m
    return b if first else a


def point_safe_values(op: str | None, split: tuple[SplitOutput, ...],
                      safe_output: float | None) -> dict[str, float]:
    """The safe value a loop's ``safe_output`` gives each output point it writes (for the
    points without a ``safe_value`` of their own): ``op`` gets it as it is, each split entry
    its mapping of it; ``{}`` without a safe output."""
    if safe_output is None:
        return {}
    if op is not None:
        return {op: safe_output}
    return {s.output: s.value(safe_output) for s in split}


class SplitWriter:
    """The output image entry of a split loop: ``writer[key] = op`` (the executive's write of
    the loop output, ``key`` unused) writes each entry's :meth:`SplitOutput.value` into the
    output image of the driver owning its point (``images``: point -> that driver's dict)."""

    __slots__ = ("_targets",)

    def __init__(self, split: tuple[SplitOutput, ...], images: dict[str, dict[str, float]]):
        self._targets = [(images[s.output], s.output, s.value) for s in split]

    def __setitem__(self, _key, op: float) -> None:
        for image, name, value in self._targets:
            image[name] = value(op)
