"""Override (selector) control: a low or high select of several loops' outputs onto one output.

A ``selectors:`` section (top level) names, per selector, the loops whose outputs compete for
one output point::

    selectors:
      FV1:
        select: low              # low | high
        loops: [FIC1, PIC1]      # a flow controller limited by a pressure override
        output: fv1
        safe_output: 0.0         # optional: the output when no loop can be selected

The member loops have no ``op`` (nor ``split``): each executes as usual and its output is its
*candidate*; the selector, run after its loops in the same scan (they share a task), writes
the lowest (``low``) or highest (``high``) candidate of the *eligible* loops to ``output``.
The selector's output is ``value`` (OP units, the members' output units).

**External reset feedback** (as DeltaV's and PIDE's): every member's law closes its sample
with the selected, applied output (``LoopBlock.reset_from``), not with its own candidate. A
deselected law's integrators and internal models thus follow what the final element does:
they do not creep while deselected, and its next candidate is the applied output plus its
own correction, so whichever loop takes over does so without a bump. The same mechanism is
the anti-windup of the block's own limits (``law.track`` of the applied output).

**Eligible** members: in AUTO or CASCADE with a GOOD PV, no bad-PV fallback latched, not
held by the start-up grace, no watchdog trip. A member that is not eligible (its PV bad, in
MANUAL) is excluded from the select, so a loop cannot win by its fallback output; its output
tracks the selected output (``block.track_output``, the external-tracking path of
:mod:`runtime.track`, in every mode: a MANUAL member's manual output follows it), so its
return to the select is bumpless too. Its own alarms (``bad_pv``, ``fallback``) say why.
When no member is eligible the output goes to ``safe_output`` (or, without one, holds its
last value) and the runtime alarm ``selector:NAME`` (high) is active until a member is
eligible again; while a member's start-up grace holds it (its first PV not yet read, at a
start) the output holds instead, as a loop holds its own. At a (re)start the output starts at
the select of the members' starting outputs (:meth:`Selector.start_from`, after
:mod:`runtime.restart` set them: from the output's read-back, the retained state, ...). Ties keep the loop already selected (no flapping between equal candidates).

Status (:meth:`Selector.status`, the executive's ``selectors``): the kind, output, value,
the ``selected`` loop (``None`` when none is eligible) and each member's candidate (``None``
when excluded); each member's loop status carries ``selector`` and ``selected``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from drivers.quality import Quality
from runtime.alarms import AlarmSet
from runtime.block import LoopBlock, Mode

log = logging.getLogger("runtime.selector")

__all__ = ["Selector", "SelectorConfig"]


@dataclass(frozen=True)
class SelectorConfig:
    """``name``; ``select`` ``low``/``high``; ``loops`` (names, >= 2); ``output`` point;
    ``safe_output`` (OP units, ``None``: hold the last output when no loop is eligible)."""

    name: str
    select: str
    loops: tuple[str, ...]
    output: str
    safe_output: float | None = None

    def __post_init__(self) -> None:
        if self.select not in ("low", "high"):
            raise ValueError(f"selector {self.name}: select must be low or high, got "
                             f"{self.select!r}")
        if len(self.loops) < 2 or len(set(self.loops)) != len(self.loops):
            raise ValueError(f"selector {self.name}: needs two or more different loops, got "
                             f"{list(self.loops)}")


def eligible(block: LoopBlock) -> bool:
    """The block's candidate may be selected (see the module docstring)."""
    return (block.mode is not Mode.MANUAL and block.fallback is None
            and block.pv_quality is Quality.GOOD and not block.awaiting_pv
            and not block.watchdog_tripped and block.tracking is None)


class Selector:
    """A running selector over ``blocks`` (in configured order) writing ``image[output]``
    (the output image of the driver owning the point); ``alarms``: the runtime's."""

    def __init__(self, config: SelectorConfig, blocks: list[LoopBlock],
                 image: dict[str, float], alarms: AlarmSet, initial: float):
        self.config = config
        self.name = config.name
        self.blocks = blocks
        self._image = image
        self._alarms = alarms
        self._low = config.select == "low"
        self.value = float(initial)
        self.selected: str | None = None
        self.candidates: dict[str, float | None] = dict.fromkeys(config.loops)
        for b in blocks:
            b.external_reset = True
        image[config.output] = self.value

    def start_from(self) -> None:
        """A (re)start: the output starts at the select of the members' starting outputs
        (:mod:`runtime.restart`: each member's ``op`` after ``start_from``), so the first
        scan continues from it instead of the configured initial value."""
        ops = [b.op for b in self.blocks]
        self.value = float(min(ops) if self._low else max(ops))
        self._image[self.config.output] = self.value

    def apply(self, t: float) -> float:
        """After the members executed this scan (scan thread): select, write the output,
        close every member's law sample with it; returns the output (OP units)."""
        best: LoopBlock | None = None
        cand = self.candidates
        low = self._low
        current = self.selected
        for b in self.blocks:
            if eligible(b):
                u = b.op
                cand[b.name] = u
                if best is None or (u < best.op if low else u > best.op) or (
                        u == best.op and b.name == current):
                    best = b
            else:
                cand[b.name] = None
        alarm = f"selector:{self.name}"
        if best is not None:
            value = best.op
            if alarm in self._alarms.active:
                self._alarms.set(alarm, False, t)
        elif any(b.awaiting_pv for b in self.blocks):
            value = self.value      # a member's start-up grace: hold, as the loop holds its own
        else:
            value = self.config.safe_output if self.config.safe_output is not None else self.value
            if alarm not in self._alarms.active:
                self._alarms.set(alarm, True, t, f"selector {self.name}: no loop can be "
                                 "selected (each has a bad PV, a fallback or is in MANUAL): "
                                 + ("output at its safe value" if self.config.safe_output
                                    is not None else "output held") + f" {value:.6g}")
        name = best.name if best is not None else None
        if name != current:
            log.info("t=%.3f selector %s: %s selected (%s select), output %.9g", t, self.name,
                     name or "no loop", self.config.select, value)
            self.selected = name
        self.value = value
        self._image[self.config.output] = value
        for b in self.blocks:
            b.reset_from(value)
            b.track_output = None if cand[b.name] is not None else value
        return value

    def trip(self) -> None:
        """A watchdog trip: the output to ``safe_output`` (without one it holds)."""
        if self.config.safe_output is not None:
            self.value = self.config.safe_output
        self._image[self.config.output] = self.value

    def status(self) -> dict:
        return {"select": self.config.select, "loops": list(self.config.loops),
                "output": self.config.output, "value": self.value, "selected": self.selected,
                "candidates": dict(self.candidates)}
