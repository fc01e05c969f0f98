"""Where each loop's output starts after a (re)start: decided here, in one place.

``smcrt run`` applies the plan after the drivers are open and before the first scan
(:meth:`runtime.config.build.Runtime.start_outputs`); ``smcrt run --check-restart`` prints the
same plan without writing anything. Per loop the starting output is taken from the first
source of :data:`SOURCES` that gives a usable value (engineering units of the output point):

``track``
    the loop's track input (``loops.NAME.track.input``, :mod:`runtime.track`): the final
    element's actual output as another controller reports it (a PLC that drove the valve
    while the runtime was down, ``docs/plc-handover.md``), when GOOD and within
    ``[op_low, op_high]``; read once with the driver's inputs before the first scan.
``read-back``
    the value the device has for the output (:meth:`drivers.base.Driver.read_outputs`: a
    Modbus holding register read back), when the driver can read it, its quality is GOOD and
    it lies within ``[op_low, op_high]``. An output held on a planned stop (``on_stop: hold``)
    or moved locally while the runtime was down is continued from here. A split-range loop's
    is the loop output that gives every split output read back
    (:func:`runtime.split_range.loop_op_of`; none when they disagree, with why); a selector
    member's is the selector's output read back (every member starts from it: the selected
    loop continues, the others are re-initialized where their reset feedback would have them).
``retained``
    the retained output of the retained state (``op`` in AUTO/CASCADE, ``manual_op`` in
    MANUAL), when finite and within the output limits.
``initial``
    the configured ``initial_output`` (always usable: the configuration checks its limits).

The mode is the retained one when there is a retained state with a known mode, else
``initial_mode``. A cold start (``--cold-start``, ``retain.cold_start``) uses neither the
retained state nor the read-back nor the track input: the configured values, as a cold start
always meant (a loop whose ``track.active`` says the PLC is in control still follows the PLC
from its first scan).

The law starts bumplessly from the chosen output (:meth:`runtime.block.LoopBlock.start_from`:
the law is initialised from it at the first automatic execution), so the first output written
after a restart equals the starting output.

Adding a source: write ``def from_x(facts: StartFacts) -> tuple[float | None, str]`` (the value,
or ``None`` and why not; ``""`` when the source does not apply to the loop, which is then not
listed among the skipped ones), give :class:`StartFacts` the field it reads, and insert
``("x", from_x)`` into :data:`SOURCES` at its precedence.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from drivers.base import Sample
from drivers.quality import Quality
from runtime.block import LoopConfig, Mode

__all__ = ["SOURCES", "StartFacts", "StartPlan", "from_initial", "from_read_back",
           "from_retained", "from_track", "plan_start", "retained_mode", "split_read_back"]


@dataclass(frozen=True)
class StartFacts:
    """What the sources may look at for one loop.

    loop, output, driver: the loop's name, its output signal and the driver owning it.
    config: the loop's :class:`~runtime.block.LoopConfig` (limits, initial values).
    retained: the loop's entry of the retained state (``mode``, ``op``, ``manual_op``, ...),
        ``None`` when there is none (cold start, no file, loop not in it).
    read_back: the device's value of the output, ``None`` when the driver cannot read back
        (or a cold start does not ask).
    track: the loop's track input as read before the first scan, ``None`` when the loop has
        none (or a cold start does not ask).
    """

    loop: str
    output: str
    driver: str | None
    config: LoopConfig
    retained: Mapping | None = None
    read_back: Sample | None = None
    track: Sample | None = None
    #: why a read-back that was read gives no output (a split's outputs disagree), else ""
    read_back_note: str = ""


@dataclass(frozen=True)
class StartPlan:
    """One loop's start: the output's ``source`` (a name of :data:`SOURCES`), its ``value``
    (output units), the ``mode`` it starts in, and ``skipped``: why each source before the
    chosen one gave nothing (``(source, reason)``)."""

    loop: str
    output: str
    driver: str | None
    source: str
    value: float
    mode: Mode
    skipped: tuple[tuple[str, str], ...] = ()

    def describe(self) -> str:
        """One line for the log and ``--check-restart``."""
        why = "; ".join(f"{s}: {r}" for s, r in self.skipped)
        return (f"loop {self.loop}: {self.mode.value}, output {self.output} starts at "
                f"{self.value:.6g} from {self.source}" + (f" ({why})" if why else ""))


def _within(config: LoopConfig, v) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            and config.op_low <= v <= config.op_high)


def retained_mode(facts: StartFacts) -> Mode:
    """The retained mode when known, else the configured ``initial_mode`` (as
    :meth:`runtime.block.LoopBlock.restore` decides)."""
    entry = facts.retained
    if entry is not None:
        try:
            return Mode(entry.get("mode"))
        except ValueError:
            pass
    return facts.config.initial_mode


def from_track(facts: StartFacts) -> tuple[float | None, str]:
    # None: the loop has no track input (or a cold start): not a source for it
    return _good_within(facts, facts.track, "")


def from_read_back(facts: StartFacts) -> tuple[float | None, str]:
    if facts.read_back_note:
        return None, facts.read_back_note
    return _good_within(facts, facts.read_back, "not available")


def split_read_back(split, samples: Mapping[str, Sample]) -> tuple[Sample | None, str]:
    """A split loop's read-back (its loop output, :func:`runtime.split_range.loop_op_of`) from
    each split output's ``samples``; the first that is missing or not GOOD stands for all;
    ``(None, why)`` when the outputs disagree."""
    from runtime.split_range import loop_op_of

    got = [samples.get(e.output) for e in split]
    for s in got:
        if s is None or s.quality is not Quality.GOOD:
            return s, ""
    op, why = loop_op_of(split, {e.output: s.value for e, s in zip(split, got)})
    if op is None:
        return None, why
    return Sample(op, Quality.GOOD, got[0].reason, got[0].timestamp), ""


def _good_within(facts: StartFacts, s: Sample | None, missing: str) -> tuple[float | None, str]:
    if s is None:
        return None, missing
    if s.quality is not Quality.GOOD:
        return None, f"{s.quality.value} ({s.reason.value})"
    if not _within(facts.config, s.value):
        c = facts.config
        return None, f"{s.value:.6g} outside [{c.op_low:g}, {c.op_high:g}]"
    return float(s.value), ""


def from_retained(facts: StartFacts) -> tuple[float | None, str]:
    entry = facts.retained
    if entry is None:
        return None, "no retained state"
    key = "manual_op" if retained_mode(facts) is Mode.MANUAL else "op"
    v = entry.get(key)
    if not _within(facts.config, v):
        return None, f"retained {key} {v!r} not a number within the output limits"
    return float(v), ""


def from_initial(facts: StartFacts) -> tuple[float | None, str]:
    return float(facts.config.initial_output), ""


Source = Callable[[StartFacts], tuple[float | None, str]]

SOURCES: list[tuple[str, Source]] = [
    ("track", from_track),
    ("read-back", from_read_back),
    ("retained", from_retained),
    ("initial", from_initial),
]
"""The sources of a starting output, highest precedence first."""


def plan_start(facts: StartFacts) -> StartPlan:
    """The start of one loop: the first source of :data:`SOURCES` giving a value."""
    skipped = []
    for name, source in SOURCES:
        value, why = source(facts)
        if value is not None:
            return StartPlan(facts.loop, facts.output, facts.driver, name, value,
                             retained_mode(facts), tuple(skipped))
        if why:                     # "": the source does not apply to this loop
            skipped.append((name, why))
    raise AssertionError("the last source always gives a value")   # from_initial
