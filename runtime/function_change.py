"""Online change of a running loop's functions (:mod:`runtime.online_change`): a feedforward's
gain and filter, a ratio station's limits and bias, a gain schedule's sets and hysteresis.

:func:`prepare` runs outside the scan (the reload's thread): it compares the loop's running
:class:`~runtime.block.LoopConfig` with the new one and builds what the change needs (a new
:class:`~runtime.feedforward.LeadLag`, a new :class:`~runtime.gain_schedule.GainSchedule`
with every set's law built at the loop's period). :meth:`FunctionChange.apply` runs in the scan
thread, at the scan boundary that applies the reload, after
:meth:`~runtime.block.LoopBlock.reconfigure` swapped the loop's static settings; it cannot
fail. What stays as it was wired (the functions' inputs, a function added or removed, the
scheduling variable) needs a restart: :mod:`runtime.online_change` refuses it before this.

Bumpless, per function:

* **feedforward** (same input; ``gain``, ``lead``, ``lag``, ``dead_time`` changed): the new
  filter starts at its steady state at the last disturbance sample, the term of the next
  execution is the new filter's, and the law is re-initialized with the output minus the new
  term (as when the feedforward engages): the applied output does not step, the law takes up
  the difference between the old and the new term and its integrators never see the change.
  The history of the disturbance inside the old dead time is not carried (the new filter
  starts as if the disturbance had been constant). While the disturbance input is bad (alarm
  ``ff_bad``) the held term stays and the new filter starts when the input is good again.
* **ratio** (same wild flow; ``limits``, ``bias``, ``initial`` changed): the running ratio is
  kept, clamped into new limits (a log line and an event ``ratio`` in the alarm journal). In
  CASCADE a new bias or a clamped ratio moves the ratio SP like the operator's ``ratio``
  command does (the SP limits and ``sp_ramp`` apply, the law follows the SP); outside CASCADE
  the ratio is back-calculated from the SP with the new bias at the next execution (nothing
  moves). ``initial`` is the next cold start's.
* **schedule** (same variable; the sets' models, tunings and boundaries, their number, the
  hysteresis changed): the new sets are selected from the variable's last value, the
  hysteresis counted from the set that was active (its index, or the last set when there are
  fewer sets now). When the set in service keeps its index and its model and tuning, its law
  object (and state) is carried; otherwise the new set's law is put in service through
  :meth:`~runtime.block.LoopBlock.install_law` as the schedule's switch does (initialized
  from the current output at the next automatic execution), logged, with an event
  ``schedule``. A schedule that has not selected a set yet selects at its next good sample.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

from runtime.alarms import AlarmEvent
from runtime.feedforward import LeadLag
from runtime.gain_schedule import GainSchedule
from runtime.ratio import RatioConfig

log = logging.getLogger("runtime.online")

__all__ = ["FunctionChange", "keep_wiring", "prepare", "scheduled_set_in_service"]


@dataclass
class FunctionChange:
    """What :func:`prepare` built for one loop: ``ff`` the new filter, ``ratio`` the new ratio
    station's config, ``schedule`` the new gain schedule (``None``: that function unchanged)."""

    loop: str
    ff: LeadLag | None = None
    ratio: RatioConfig | None = None
    schedule: GainSchedule | None = None

    def apply(self, block, now: float) -> list[str]:
        """Put the changes in service in ``block`` (scan thread, after its ``reconfigure``);
        returns the notes (values clamped, sets switched) for the reload's answer."""
        notes: list[str] = []
        if self.ff is not None:
            _swap_feedforward(block, self.ff)
        if self.ratio is not None:
            notes += _swap_ratio(block, self.ratio, now)
        if self.schedule is not None:
            notes += _swap_schedule(block, self.schedule, now)
        return notes


def keep_wiring(running, new):
    """``new`` (a LoopConfig) with what only a restart changes taken from ``running``: a
    function added or removed, a function's input (feedforward, ratio station) or variable
    (gain schedule), and the split outputs (with the OP limits they give). So a
    ``--partial`` reload leaves those as they run (they are listed in ``restart_pending``)
    and applies the rest; a reload without ``--partial`` was refused before this."""
    keep = {}
    for key, wire in (("ff", "input"), ("ratio", "input"), ("schedule", "variable")):
        a, b = getattr(running, key), getattr(new, key)
        if (a is None) != (b is None):
            keep[key] = a                   # added or removed: as it runs
        elif a is not None and getattr(a, wire) != getattr(b, wire):
            keep[key] = replace(b, **{wire: getattr(a, wire)})    # its other settings new
    if new.split != running.split:
        keep.update(split=running.split, op_low=running.op_low, op_high=running.op_high)
    return replace(new, **keep) if keep else new


def scheduled_set_in_service(block) -> str:
    """Why a reloaded loop-level law must not go in service in ``block`` (``""``: it may): a
    gain schedule with a set selected runs that set's law, and the loop's own model and
    tuning are the law before the first selection (:mod:`runtime.gain_schedule`)."""
    gs = block.schedule
    if gs is None or gs.active is None:
        return ""
    return (f"{block.name}: gain-scheduled, set {gs.active} in service: the loop's model and "
            f"tuning apply before the schedule's first selection (set {gs.active} kept)")


def _restart_needed(loop: str, what: str) -> ValueError:
    return ValueError(f"loop {loop}: {what}: restart")


def prepare(block, new) -> FunctionChange | None:
    """The :class:`FunctionChange` from ``block``'s running config to ``new`` (a LoopConfig of
    the same loop), its objects built here (outside the scan); ``None`` when no function
    changes. ``ValueError`` when a change cannot be made online (the reload is refused)."""
    old, name = block.config, block.name
    fc = FunctionChange(name)
    if new.ff != old.ff:
        if old.ff is None or new.ff is None:
            raise _restart_needed(name, "feedforward added or removed")
        if new.ff.input != old.ff.input:
            raise _restart_needed(name, "the feedforward input is wired when the loop is built")
        fc.ff = LeadLag(new.ff, block.period)
    if new.ratio != old.ratio:
        if old.ratio is None or new.ratio is None:
            raise _restart_needed(name, "ratio station added or removed")
        if new.ratio.input != old.ratio.input:
            raise _restart_needed(name, "the wild flow is wired when the loop is built")
        fc.ratio = new.ratio
    if new.schedule != old.schedule:
        if old.schedule is None or new.schedule is None:
            raise _restart_needed(name, "gain schedule added or removed")
        if new.schedule.variable != old.schedule.variable:
            raise _restart_needed(name, "the scheduling variable is wired when the loop is "
                                        "built")
        fc.schedule = GainSchedule(new.schedule, block.period)
    return fc if (fc.ff or fc.ratio or fc.schedule) is not None else None


def _swap_feedforward(block, ff: LeadLag) -> None:
    block._ff = ff
    d, _ = block.ff_sample
    if block._ff_running and d - d == 0.0:
        # the new filter at its steady state at the last sample; the law re-initialized with
        # the output minus the new term at its next automatic execution (no output step)
        block.ff_term = block._term_prev = ff.reset(d)
        block._needs_init = True
    else:
        block._ff_running = False        # starts at the next good sample (the law re-initialized)


def _swap_ratio(block, cfg: RatioConfig, now: float) -> list[str]:
    rs = block.ratio
    rs.config = cfg
    lo, hi = cfg.limits
    r = rs.ratio
    if lo <= r <= hi:
        return []
    rs.ratio = lo if r < lo else hi
    msg = (f"{block.name}: ratio {r:.6g} outside the new ratio limits [{lo:g}, {hi:g}]: clamped "
           f"to {rs.ratio:.6g}")
    block.alarms.events.append(AlarmEvent(now, block.name, "ratio", False, msg, "ratio"))
    return [msg]


def _swap_schedule(block, gs: GainSchedule, now: float) -> list[str]:
    was = block.schedule
    gs.switches, gs.value = was.switches, was.value
    block.schedule = gs
    i_old = was.active
    if i_old is None or not math.isfinite(was.value):
        return []                       # the first selection comes with the next good sample
    gs.active = min(i_old, len(gs.laws) - 1)
    gs.select(was.value)                # from the set that was active, with the hysteresis
    i = gs.active
    spec = gs.config.sets[i].law
    if i == i_old and spec == was.config.sets[i_old].law and block.law is was.laws[i_old]:
        gs.laws[i] = was.laws[i_old]    # the same law in service: carried with its state
        return []
    block.install_law(spec, gs.laws[i])
    m = spec.model
    msg = (f"{block.name}: schedule: set {i_old} -> {i} (reload, {gs.config.variable} "
           f"{was.value:.6g}): model K {m.gain:.6g}, tau {m.tau:.6g} s, theta "
           f"{m.dead_time:.6g} s, tuning {dict(spec.tuning)}")
    block.alarms.events.append(AlarmEvent(now, block.name, "schedule", False, msg, "schedule"))
    return [msg]
