"""The loop block: one control law wrapped with everything a plant loop needs around it.

Per execution (every ``period`` seconds, called by the scan executive)::

    PV in (value, quality) -> quality screen -> PV filter
    set point: operator / cascade source / PV tracking -> limits -> ramp
    mode: MANUAL (operator output) | AUTO (law) | CASCADE (law, SP from another signal)
    output: rate limit -> high/low limits -> law.track(applied)  (anti-windup, every mode;
            a sample whose applied share equals the law's request stays open: the next
            update closes it, one law call per unlimited sample)
    alarms: PV high/low, deviation, bad PV, output limited, watchdog

Conventions: all values in engineering units; time in seconds; the output ``op`` is in the
output point's engineering units. A positive process gain means PV rises when OP rises; the
law handles the sign.

Bumpless transfers: MANUAL->AUTO/CASCADE and a tuning change call the law's ``initialize`` with
the current SP, PV and output, so the first automatic output equals the last one; AUTO->MANUAL
holds the last output as the manual output. Optional SP tracking of PV in MANUAL.

Bad PV (quality not GOOD, or a non-finite value) in AUTO/CASCADE takes the configured
``bad_pv_action`` within the same execution:

* ``hold``: the output is frozen at its last value;
* ``safe``: the output goes to ``safe_output``;
* ``manual``: the block switches to MANUAL holding the last output.

For ``hold`` and ``safe`` the block stays in its mode with a *fallback* latched; it resumes
automatic control only on an operator command (re-issuing AUTO/CASCADE) or, when
``auto_return`` is configured, after PV has been GOOD for ``auto_return`` seconds; either way
bumplessly. While a fallback is latched (or the block was switched to MANUAL by
``bad_pv_action: manual``, until an operator sets a mode) the alarm ``fallback`` is active: a
loop out of normal control is never silent.

Bad-PV delay (``bad_pv_delay`` s, default 0): a PV that turns bad holds the output for up to
that long before the action is taken; ``bad_pv`` is raised at once (the warning), the
fallback only if the PV is still bad when the delay has run out. A blip shorter than the
delay (a timeout under load) costs one held output, not a latched fallback.

Start-up grace (``startup_grace`` s, default 0): a fieldbus input often has no value at the
first scans (a CAN or CANopen node sends its first frame one cycle after the runtime starts,
a Modbus server answers after the connection is made). Until its PV has been GOOD once, and
for at most ``startup_grace`` s of executions from the block's first, a block in AUTO/CASCADE
with a bad PV holds its output (the initial or retained one) without latching the fallback
and without raising ``bad_pv``; the first GOOD PV starts the law bumplessly. A PV still bad
when the grace runs out gets the configured ``bad_pv_action`` and the alarm, as without a
grace. A PV that was GOOD once and turns bad gets them at once: the grace is for start-up
only. ``status()["awaiting_pv"]`` is true while the grace holds the output.

The law is never given a bad PV; it is tracked with the applied output so its
models stay consistent. A NaN or infinity never reaches the output: a non-finite law output
holds the last output and raises ``law_fault``.

Cascade: a block in CASCADE takes its SP from ``sp_source`` (another loop's output or an
input). While a secondary is not in CASCADE, its primary is put in *output tracking* (its
output follows the secondary's SP), so closing the cascade is bumpless too. A bad cascade
source sheds the secondary to AUTO at its last SP. A ratio station (``ratio``,
:mod:`runtime.ratio`) is a loop's cascade source too: in CASCADE its SP is ``ratio * wild +
bias``; outside CASCADE the ratio tracks the SP (bumpless close); a bad wild flow sheds the
loop to AUTO as a bad cascade source does.

Gain scheduling (``schedule``, :mod:`runtime.gain_schedule`): each execution, before the
output, the scheduling variable picks a parameter set (hysteresis on the boundaries); a new
set's law, built with the block, goes in service through :meth:`LoopBlock.install_law`
(bumpless); a bad scheduling signal holds the set and raises ``schedule_bad``.

External output tracking (``track_output``, set per scan by the executive from a loop's
``track`` input, :mod:`runtime.track`): while another controller drives the final element (a
PLC that took over while the runtime was down), the output follows that element's actual
output in every mode (MANUAL too: the manual output follows it), clamped to the output limits,
and the law is initialized from it each execution; a watchdog trip still wins. When tracking
ends the law starts from the tracked value, so the hand-back is bumpless. The start from a
track input is :mod:`runtime.restart`'s first source (:meth:`start_from`).

Commands (``set_mode``, ``set_sp``, ``set_output``, ``set_tuning``, ``acknowledge``) are
validated and return ``(ok, message)``; the executive applies them at the start of a scan, so
nothing races the execution.
"""

from __future__ import annotations

import enum
import logging
import math
import numbers
from dataclasses import dataclass, field, replace
from collections.abc import Mapping

from drivers.quality import Quality
from runtime.alarms import SUPPRESS_IN_MANUAL, AlarmEvent, AlarmSet, AlarmSpec, default_priority
from runtime.feedforward import FeedforwardConfig, LeadLag
from runtime.gain_schedule import BLOCK_VARIABLES, GainSchedule, ScheduleConfig
from runtime.laws import create_law
from runtime.laws.base import ControlLaw
from runtime.models import ProcessModel
from runtime.ratio import RatioConfig, RatioStation

log = logging.getLogger("runtime.block")


class Mode(str, enum.Enum):
    MANUAL = "manual"
    AUTO = "auto"
    CASCADE = "cascade"


class BadPVAction(str, enum.Enum):
    HOLD = "hold"
    SAFE = "safe"
    MANUAL = "manual"


_INF = math.inf
_GOOD = Quality.GOOD
_MANUAL = Mode.MANUAL
_CASCADE = Mode.CASCADE


def _finite(x) -> bool:
    return x - x == 0.0 if isinstance(x, float) else math.isfinite(x)


def _real(value) -> float | None:
    """``value`` as a float if it is a real number (an int beyond the float range becomes an
    infinity), else ``None`` (strings, ``None``, booleans, containers)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return None
    try:
        return float(value)
    except OverflowError:
        return _INF if value > 0 else -_INF


def _command_number(what: str, value) -> tuple[float | None, str]:
    """A command's value as a finite float, or ``(None, why)``."""
    v = _real(value)
    if v is None:
        return None, f"{what} must be a number, got {value!r}"
    if not _finite(v):
        return None, f"{what} must be finite, got {value!r}"
    return v, ""


@dataclass(frozen=True)
class AlarmLimits:
    """Alarm limits of a loop (``None`` disables one; PV units) and how its alarms are managed
    (:mod:`runtime.alarms`): ``priority`` alarm -> critical/high/medium/low, ``on_delay`` and
    ``off_delay`` alarm -> s, ``suppress_in_manual`` alarm names, ``max_shelve`` s."""

    pv_high_high: float | None = None
    pv_high: float | None = None
    pv_low: float | None = None
    pv_low_low: float | None = None
    deviation: float | None = None      # |SP - PV| above this
    deadband: float = 0.0
    output_limited: bool = True         # alarm while the output is held at a limit
    priority: Mapping[str, str] = field(default_factory=dict)
    on_delay: Mapping[str, float] = field(default_factory=dict)
    off_delay: Mapping[str, float] = field(default_factory=dict)
    suppress_in_manual: tuple[str, ...] = SUPPRESS_IN_MANUAL
    max_shelve: float = 8 * 3600.0

    def alarm_set(self, source: str, period: float) -> AlarmSet:
        """The :class:`AlarmSet` these settings describe, for a block of ``period`` s."""
        names = set(self.priority) | set(self.on_delay) | set(self.off_delay)
        specs = {n: AlarmSpec(self.priority.get(n, default_priority(n)),
                              self.on_delay.get(n, 0.0), self.off_delay.get(n, 0.0))
                 for n in names}
        return AlarmSet(source, period=period, specs=specs,
                        suppress_in_manual=tuple(self.suppress_in_manual),
                        max_shelve=self.max_shelve)


@dataclass(frozen=True)
class LoopConfig:
    """Static configuration of a loop block.

    Attributes:
        name: loop tag.
        op_low, op_high: output limits (OP units); also the range of the manual output.
        op_rate: maximum output rate in AUTO/CASCADE, OP units per second (``None``: none).
        sp_low, sp_high: set-point limits (PV units); operator values outside are refused,
            cascade values are clamped.
        sp_ramp: maximum rate of the working set point, PV units per second (``None``: steps).
        pv_filter: time constant (s) of a first-order PV filter (0: none).
        bad_pv_action: ``hold``, ``safe`` or ``manual`` (see the module docstring).
        safe_output: output for ``bad_pv_action = safe`` and for the watchdog (OP units).
        auto_return: seconds of GOOD PV after which a latched fallback returns to automatic by
            itself (``None``: only by operator command).
        bad_pv_delay: seconds a PV may be bad (output held, ``bad_pv`` raised) before
            ``bad_pv_action`` is taken (0: at once).
        startup_grace: seconds from the first execution during which a PV that has never
            been GOOD holds the output instead of taking ``bad_pv_action`` (0: none; see the
            module docstring).
        sp_track_pv_in_manual: in MANUAL, the set point follows the PV.
        initial_mode, initial_sp, initial_output: the cold-start state.
        alarms: alarm limits.
        pv_unit, op_unit: engineering units of the PV and OP points (display only; ``""``:
            none given).
        pv_range: ``(low, high)`` engineering span of the PV point (its scaling's finite
            ``eu`` range), or ``None`` when the point has none (display only).
        ff: feedforward from a measured disturbance (:mod:`runtime.feedforward`; ``None``:
            none); its input's sample is set per scan in :attr:`LoopBlock.ff_sample`.
        description: what the loop does, for operators (display only).
        gap: control gap (PV units, 0: none): in AUTO/CASCADE, while ``|SP - PV| <= gap`` the
            law's share of the output is held (the law is told the held output, so nothing
            integrates inside the gap); a feedforward term still acts.
        ratio: ratio station (:mod:`runtime.ratio`; ``None``: none), the loop's cascade SP
            source; its wild-flow sample is set per scan in :attr:`LoopBlock.ratio_sample`.
        schedule: gain schedule (:mod:`runtime.gain_schedule`; ``None``: none); a signal
            variable's sample is set per scan in :attr:`LoopBlock.schedule_sample`.
        split: split-range outputs (:class:`runtime.split_range.SplitOutput`; ``()``: the
            loop writes one output point); the OP limits are then the split's combined range.
    """

    name: str
    op_low: float = -_INF
    op_high: float = _INF
    op_rate: float | None = None
    sp_low: float = -_INF
    sp_high: float = _INF
    sp_ramp: float | None = None
    pv_filter: float = 0.0
    bad_pv_action: BadPVAction = BadPVAction.HOLD
    safe_output: float | None = None
    auto_return: float | None = None
    bad_pv_delay: float = 0.0
    startup_grace: float = 0.0
    sp_track_pv_in_manual: bool = False
    initial_mode: Mode = Mode.MANUAL
    initial_sp: float = 0.0
    initial_output: float = 0.0
    alarms: AlarmLimits = field(default_factory=AlarmLimits)
    pv_unit: str = ""
    op_unit: str = ""
    pv_range: tuple[float, float] | None = None
    ff: FeedforwardConfig | None = None
    gap: float = 0.0
    split: tuple = ()
    description: str = ""
    ratio: RatioConfig | None = None
    schedule: ScheduleConfig | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "bad_pv_action", BadPVAction(self.bad_pv_action))
        object.__setattr__(self, "initial_mode", Mode(self.initial_mode))
        if not self.op_low < self.op_high:
            raise ValueError(f"loop {self.name}: op_low must be < op_high, "
                             f"got {self.op_low} and {self.op_high}")
        if not self.sp_low <= self.sp_high:
            raise ValueError(f"loop {self.name}: sp_low must be <= sp_high, "
                             f"got {self.sp_low} and {self.sp_high}")
        for key in ("op_rate", "sp_ramp"):
            v = getattr(self, key)
            if v is not None and not (v > 0 and math.isfinite(v)):
                raise ValueError(f"loop {self.name}: {key} must be > 0, got {v!r}")
        if not (self.gap >= 0 and math.isfinite(self.gap)):
            raise ValueError(f"loop {self.name}: gap must be >= 0, got {self.gap!r}")
        if not (self.pv_filter >= 0 and math.isfinite(self.pv_filter)):
            raise ValueError(f"loop {self.name}: pv_filter must be >= 0, got {self.pv_filter!r}")
        if self.auto_return is not None and not self.auto_return >= 0:
            raise ValueError(f"loop {self.name}: auto_return must be >= 0, got {self.auto_return!r}")
        if not (self.bad_pv_delay >= 0 and math.isfinite(self.bad_pv_delay)):
            raise ValueError(f"loop {self.name}: bad_pv_delay must be >= 0 s, got {self.bad_pv_delay!r}")
        if not (self.startup_grace >= 0 and math.isfinite(self.startup_grace)):
            raise ValueError(f"loop {self.name}: startup_grace must be >= 0 s, got {self.startup_grace!r}")
        if self.bad_pv_action is BadPVAction.SAFE and self.safe_output is None:
            raise ValueError(f"loop {self.name}: bad_pv_action 'safe' needs safe_output")
        if self.safe_output is not None and not self.op_low <= self.safe_output <= self.op_high:
            raise ValueError(f"loop {self.name}: safe_output {self.safe_output} is outside "
                             f"[op_low, op_high] = [{self.op_low}, {self.op_high}]")
        if not self.op_low <= self.initial_output <= self.op_high:
            raise ValueError(f"loop {self.name}: initial_output {self.initial_output} is "
                             f"outside [op_low, op_high]")


@dataclass(frozen=True)
class LawSpec:
    """What the block needs to (re)build its law: registry kind, model and tuning."""

    kind: str
    model: ProcessModel
    tuning: dict

    def build(self, ts: float) -> ControlLaw:
        return create_law(self.kind, self.model, ts, **self.tuning)


class LoopBlock:
    """A control loop: law + modes + limits + anti-windup + bad-PV policy + alarms.

    Args:
        config: :class:`LoopConfig`.
        law: :class:`LawSpec` (kind, model, tuning).
        period: execution period in seconds (the law's sample period ``Ts``).
    """

    # One block per loop, read and written on every execution: its state in slots, a fixed
    # record of references (past 30 attributes CPython 3.11 gives each instance a dict of its
    # own; docs/benchmarks.md, issue 17). ``__dict__`` stays, for any attribute not listed.
    # In the order an execution reads them: the slots every execution reads lie in the first
    # cache lines of the object, the ones read at commands, status and retained state after.
    __slots__ = (
        "config", "executions", "pv_raw", "pv_quality", "mode", "alarms", "pv", "pv_time",
        "_pv_filter_a", "_grace_left", "_bad_left", "_bad_delay_n", "ratio", "sp_target", "sp",
        "_sp_step", "fallback", "watchdog_tripped", "_shed_manual", "schedule", "_ff", "op",
        "track_output", "tracking", "_gap", "law", "_needs_init", "_op_step", "_op_high",
        "_op_low", "external_reset", "_term_prev", "in_gap", "limited", "awaiting_pv",
        "_pv_limits", "_deviation", "_deadband", "_output_limited_alarm", "manual_op",
        "_good_time", "ff_sample", "ff_term", "_ff_running", "ratio_sample", "schedule_sample",
        "name", "period", "law_spec", "_configured_law", "_configured_fp",
        "__dict__", "__weakref__")

    def __init__(self, config: LoopConfig, law: LawSpec, period: float):
        if not (period > 0 and math.isfinite(period)):
            raise ValueError(f"loop {config.name}: period must be > 0, got {period!r}")
        self.config = config
        self.name = config.name
        self.period = float(period)
        self.law_spec = law
        self.configured_law = law       # as the configuration gave it (for warm starts)
        self.law = law.build(self.period)
        self.alarms = config.alarms.alarm_set(config.name, self.period)
        c = config
        self.mode: Mode = c.initial_mode
        self.sp_target = self._clamp_sp(c.initial_sp)
        self.sp = self.sp_target
        self.op = c.initial_output
        self.manual_op = c.initial_output
        self.pv = math.nan            # filtered PV (NaN until the first good sample)
        self.pv_raw = math.nan
        self.pv_time = math.nan       # scan time (s) of the last good PV sample
        self.pv_quality: Quality = Quality.BAD
        self.limited = False
        self.fallback: BadPVAction | None = None
        self.tracking: float | None = None    # output tracking (cascade primary), set per scan
        self.track_output: float | None = None  # external tracking (runtime.track), set per scan
        #: a selector's member (runtime.selector): the law's sample is closed by reset_from
        self.external_reset = False
        # feedforward (runtime.feedforward): the disturbance sample, set per scan by the
        # executive; the term in the output (OP units); whether the filter runs on good input
        self.ff_sample: tuple[float, Quality] = (math.nan, Quality.BAD)
        self.ff_term = 0.0
        self._ff = LeadLag(c.ff, self.period) if c.ff is not None else None
        self._ff_running = False
        # ratio station (runtime.ratio): the wild-flow sample, set per scan by the executive
        self.ratio_sample: tuple[float, Quality] = (math.nan, Quality.BAD)
        self.ratio = RatioStation(c.ratio) if c.ratio is not None else None
        # gain schedule (runtime.gain_schedule): every set's law built here, once
        self.schedule_sample: tuple[float, Quality] = (math.nan, Quality.BAD)
        self.schedule = GainSchedule(c.schedule, self.period) if c.schedule is not None else None
        self._term_prev = 0.0         # the feedforward term of the last execution
        self.in_gap = False           # the last execution held the law's share (control gap)
        self.watchdog_tripped = False
        self._good_time = 0.0
        # start-up grace left, in executions, while the PV has never been GOOD; 0 once it has
        self._grace_left = math.ceil(c.startup_grace / self.period - 1e-9) if c.startup_grace > 0 else 0
        self.awaiting_pv = False      # this execution's output held by the start-up grace
        # executions a bad PV may last before bad_pv_action (reloaded by each good PV)
        self._bad_left = 0
        self._shed_manual = False     # MANUAL by bad_pv_action 'manual', until a mode is set
        self._needs_init = True       # initialize the law at the first automatic execution
        self._derive(c)
        self.executions = 0

    @property
    def configured_law(self) -> LawSpec:
        """The law as the configuration gave it (for warm starts); setting it recomputes the
        ``configured`` fingerprint of :meth:`retained`, which is otherwise computed once."""
        return self._configured_law

    @configured_law.setter
    def configured_law(self, spec: LawSpec) -> None:
        self._configured_law = spec
        self._configured_fp = _fingerprint(spec)

    def _derive(self, c: LoopConfig) -> None:
        """What an execution reads of the configuration ``c``, computed once per configuration
        (at construction and at each online change, :meth:`reconfigure`) and kept in the
        block's slots: steps per execution, the PV filter's coefficient, executions of bad-PV
        delay, the OP limits, the control gap and the PV alarms' limits as ``(name, limit,
        high)`` for the configured ones, in the order they are checked."""
        p = self.period
        self._bad_delay_n = math.ceil(c.bad_pv_delay / p - 1e-9) if c.bad_pv_delay > 0 else 0
        self._pv_filter_a = math.exp(-p / c.pv_filter) if c.pv_filter > 0 else 0.0
        self._op_step = c.op_rate * p if c.op_rate is not None else _INF
        self._sp_step = c.sp_ramp * p if c.sp_ramp is not None else _INF
        self._op_low, self._op_high, self._gap = c.op_low, c.op_high, c.gap
        al = c.alarms
        self._pv_limits = tuple((name, limit, high) for name, limit, high in (
            ("pv_high_high", al.pv_high_high, True), ("pv_high", al.pv_high, True),
            ("pv_low", al.pv_low, False), ("pv_low_low", al.pv_low_low, False))
            if limit is not None)
        self._deviation, self._deadband = al.deviation, al.deadband
        self._output_limited_alarm = al.output_limited

    # -- helpers ---------------------------------------------------------------------------
    def _clamp_sp(self, v: float) -> float:
        c = self.config
        return min(c.sp_high, max(c.sp_low, v))

    def _clamp_op(self, v: float) -> float:
        return min(self._op_high, max(self._op_low, v))

    @property
    def automatic(self) -> bool:
        """The law drives the output now (AUTO/CASCADE, no fallback, no tracking, no trip, not
        held by the start-up grace)."""
        return (self.mode is not Mode.MANUAL and self.fallback is None and self.tracking is None
                and self.track_output is None and not self.watchdog_tripped
                and not self.awaiting_pv)

    # -- commands (applied by the executive at scan start) ---------------------------------
    def set_mode(self, mode: Mode | str, cascade_available: bool = True) -> tuple[bool, str]:
        try:
            mode = Mode(mode)
        except ValueError:
            return False, f"unknown mode {mode!r} (manual, auto, cascade)"
        if mode is Mode.CASCADE and not cascade_available:
            return False, f"loop {self.name} has no cascade set-point source"
        if mode is not Mode.MANUAL:
            if self.watchdog_tripped:
                return False, "watchdog tripped: acknowledge it first"
            if self.pv_quality is not Quality.GOOD or not _finite(self.pv):
                return False, f"PV is {self.pv_quality.value}: cannot switch to {mode.value}"
        was_auto = self.automatic
        if mode is Mode.MANUAL:
            self.manual_op = self.op
        elif not was_auto or self.fallback is not None:
            self._needs_init = True
        self.fallback = None
        self._shed_manual = False
        self._good_time = 0.0
        self.mode = mode
        return True, f"mode {mode.value}"

    def set_sp(self, value: float) -> tuple[bool, str]:
        c = self.config
        v, why = _command_number("set point", value)
        if v is None:
            return False, why
        if not c.sp_low <= v <= c.sp_high:
            return False, f"set point {value} outside [{c.sp_low}, {c.sp_high}]"
        if self.mode is Mode.CASCADE:
            return False, "set point comes from the cascade source in CASCADE mode"
        self.sp_target = v
        return True, f"set point {value}"

    def set_ratio(self, value: float) -> tuple[bool, str]:
        """The ratio of the loop's ratio station (:mod:`runtime.ratio`), in CASCADE only
        (outside it the ratio follows the SP), within the configured limits."""
        rs = self.ratio
        if rs is None:
            return False, f"loop {self.name} has no ratio station"
        v, why = _command_number("ratio", value)
        if v is None:
            return False, why
        lo, hi = rs.config.limits
        if not lo <= v <= hi:
            return False, f"ratio {value} outside [{lo:g}, {hi:g}]"
        if self.mode is not Mode.CASCADE:
            return False, ("the ratio follows the set point outside CASCADE mode: set the SP, "
                           "or switch to CASCADE first")
        rs.ratio = v
        return True, f"ratio {value}"

    def set_output(self, value: float) -> tuple[bool, str]:
        c = self.config
        v, why = _command_number("output", value)
        if v is None:
            return False, why
        if self.mode is not Mode.MANUAL:
            return False, "output can be set in MANUAL mode only"
        if not c.op_low <= v <= c.op_high:
            return False, f"output {value} outside [{c.op_low}, {c.op_high}]"
        self.manual_op = v
        return True, f"output {value}"

    def set_model(self, model, tuning: dict) -> tuple[bool, str]:
        """Replace the law's model and its whole tuning together (a commissioning result:
        the tuning belongs to the model); bumpless, as :meth:`set_tuning`. ``model``: a
        :class:`~runtime.models.ProcessModel` or its ``to_dict()``."""
        from runtime.models import ProcessModel

        def spec() -> LawSpec:
            m = model
            if isinstance(m, dict):
                unknown = set(m) - {"kind", "gain", "tau", "dead_time"}
                if unknown:
                    raise ValueError(f"unknown model keys {sorted(unknown)}")
                m = ProcessModel(**m)
            if not isinstance(m, ProcessModel):
                raise TypeError(f"expected a model mapping, got {type(m).__name__}")
            if not isinstance(tuning, dict):
                raise TypeError(f"tuning must be a mapping, got {type(tuning).__name__}")
            return LawSpec(self.law_spec.kind, m, dict(tuning))

        ok, msg = self._use(spec, "model")
        if not ok:
            return ok, msg
        m = self.law_spec.model
        return True, (f"model {m.kind} K {m.gain:.6g}, tau {m.tau:.6g} s, theta {m.dead_time:.6g} s "
                      f"and tuning {dict(tuning)} in service")

    def set_tuning(self, tuning: dict) -> tuple[bool, str]:
        """Replace the law's tuning; bumpless (the new law starts from the current output)."""
        return self._use(lambda: replace(self.law_spec, tuning={**self.law_spec.tuning, **tuning}),
                         "tuning")

    def _use(self, make_spec, what: str) -> tuple[bool, str]:
        """Build the law of ``make_spec()`` and put it in service (bumpless: initialized from
        the current output at the next automatic execution); refused, nothing changes."""
        try:
            spec = make_spec()
            law = spec.build(self.period)
        except (TypeError, ValueError, ArithmeticError) as exc:   # 10**400: OverflowError
            return False, f"{what} refused: {exc}"
        self.install_law(spec, law)
        return True, f"{what} changed"

    def install_law(self, spec: LawSpec, law: ControlLaw) -> None:
        """Put ``law`` (built from ``spec`` at this block's period, e.g. outside the scan)
        in service, bumpless: initialized from the current output at the next automatic
        execution. The outgoing law's open sample is closed first (a gain schedule puts it
        back in service later)."""
        self.law.close()
        self.law_spec = spec
        self.law = law
        self._needs_init = True

    def reconfigure(self, config: LoopConfig) -> list[str]:
        """Swap in new static settings (an online change), keeping the loop's state (mode,
        SP, output, law and its state, alarms) and recomputing what derives from them (output
        and SP steps per execution, the PV filter coefficient). Bumpless: the output stays
        where it is unless it is outside the new OP limits, where it is clamped (and the law
        re-initialized from there); an SP target outside the new SP limits is clamped (the
        working SP ramps to it if ``sp_ramp`` is set). Returns a note per value clamped."""
        if config.name != self.name:
            raise ValueError(f"loop {self.name}: a configuration of {config.name!r}")
        notes = []
        old, self.config = self.config, config
        c = config
        if c.alarms != old.alarms:      # the same alarms (states kept), managed anew
            fresh, a = c.alarms.alarm_set(self.name, self.period), self.alarms
            a.specs, a.max_shelve = fresh.specs, fresh.max_shelve
            a.suppress_in_manual = fresh.suppress_in_manual
            for name, alarm in a.alarms.items():     # (the reload's log says what changed)
                spec = a.specs.get(name)
                alarm.priority = spec.priority if spec else default_priority(name)
                alarm.suppressed = a.manual and name in a.suppress_in_manual
        self._derive(c)
        for key in ("op", "manual_op"):
            v = getattr(self, key)
            if _finite(v) and not c.op_low <= v <= c.op_high:
                setattr(self, key, self._clamp_op(v))
                notes.append(f"{self.name}: {key} {v:.6g} outside the new OP limits "
                             f"[{c.op_low:g}, {c.op_high:g}]: clamped to {getattr(self, key):.6g}")
                self._needs_init = True
        v = self.sp_target
        if _finite(v) and not c.sp_low <= v <= c.sp_high:
            self.sp_target = self._clamp_sp(v)
            notes.append(f"{self.name}: SP target {v:.6g} outside the new SP limits "
                         f"[{c.sp_low:g}, {c.sp_high:g}]: clamped to {self.sp_target:.6g}")
            if c.sp_ramp is None:
                self.sp = self.sp_target
        return notes

    def start_from(self, op: float, mode: Mode) -> None:
        """A (re)start continues from output ``op`` (OP units, within the limits) in ``mode``:
        the law is initialised from it at the first automatic execution, so the first output
        equals ``op`` (bumpless; :mod:`runtime.restart` decides ``op``)."""
        self.mode = Mode(mode)
        self.op = self.manual_op = float(op)
        self._needs_init = True

    def acknowledge(self, alarm: str | None = None, now: float | None = None,
                    by: str = "") -> tuple[bool, str]:
        n = self.alarms.acknowledge(alarm, now, by)
        if self.watchdog_tripped and (alarm in (None, "watchdog")):
            self.watchdog_tripped = False
        return True, f"{n} alarm(s) acknowledged"

    def trip_watchdog(self, now: float) -> None:
        """Called by the executive after a watchdog trip: safe output, MANUAL, alarm."""
        self.watchdog_tripped = True
        if self.config.safe_output is not None:
            self.op = self.manual_op = self.config.safe_output
        else:
            self.manual_op = self.op
        self.mode = Mode.MANUAL
        self.fallback = None        # MANUAL now: a bad-PV fallback no longer holds anything
        self.alarms.set("watchdog", True, now, "scan watchdog tripped: output to safe value")

    # -- execution ---------------------------------------------------------------------------
    def execute(self, now: float, pv: float, quality: Quality,
                cascade_sp: float | None = None, cascade_quality: Quality = Quality.GOOD) -> float:
        """One execution at scan time ``now`` (s); returns the output to write (OP units)."""
        c = self.config
        self.executions += 1
        self.pv_raw = pv
        finite_pv = pv - pv == 0.0
        good = quality is _GOOD and finite_pv
        self.pv_quality = quality if (good or quality is not _GOOD) else Quality.BAD
        mode = self.mode
        alarms = self.alarms
        delayed = False
        if good:
            a = self._pv_filter_a
            if a and self.pv - self.pv == 0.0:
                self.pv = a * self.pv + (1.0 - a) * pv
            else:
                self.pv = pv
            if self.fallback is not None:   # the only reader: auto_return of a latched fallback
                self._good_time += self.period
            self.pv_time = now
            self._grace_left = 0
            self._bad_left = self._bad_delay_n
            grace = False
        else:
            self._good_time = 0.0
            grace = self._grace_left > 0
            if grace:
                self._grace_left -= 1
            elif self._bad_left > 0 and mode is not _MANUAL and self.fallback is None:
                self._bad_left -= 1
                grace = delayed = True      # held, bad_pv raised: not yet the fallback

        # set point: cascade source (a ratio station's SP), or PV tracking in MANUAL; the ramp
        rs = self.ratio
        if rs is not None:
            w, wq = self.ratio_sample
            rs.observe(w, wq is _GOOD)
            cascade_sp, cascade_quality = rs.sp, (_GOOD if rs.good else Quality.BAD)
        if mode is _CASCADE:
            if cascade_sp is not None and cascade_quality is _GOOD and cascade_sp - cascade_sp == 0.0:
                self.sp_target = self._clamp_sp(cascade_sp)
                if "cascade_source_bad" in alarms.active:
                    alarms.set("cascade_source_bad", False, now)
            else:
                self.mode = mode = Mode.AUTO
                alarms.set("cascade_source_bad", True, now,
                           "cascade set-point source is bad: shed to AUTO" if rs is None else
                           f"wild flow {rs.config.input} is {self.ratio_sample[1].value} (value "
                           f"{self.ratio_sample[0]!r}): shed to AUTO at SP {self.sp_target:.6g}")
        elif mode is _MANUAL and c.sp_track_pv_in_manual and good:
            self.sp_target = self._clamp_sp(self.pv)
            self.sp = self.sp_target
        if rs is not None and mode is not _CASCADE:
            rs.track(self.sp_target)
        d = self.sp_target - self.sp
        step = self._sp_step
        if d > step:
            self.sp += step
        elif d < -step:
            self.sp -= step
        else:
            self.sp = self.sp_target

        # bad PV policy (a latched fallback ends by command or by auto-return)
        if not good and mode is not _MANUAL and self.fallback is None and not self.watchdog_tripped \
                and not grace:
            if c.bad_pv_action is BadPVAction.MANUAL:
                self.mode = mode = _MANUAL
                self.manual_op = self.op
                self._shed_manual = True
            else:
                self.fallback = c.bad_pv_action
        if self.fallback is not None and good and c.auto_return is not None \
                and self._good_time >= c.auto_return:
            self.fallback = None
            self._needs_init = True
        if (not good and (delayed or not grace)) != ("bad_pv" in alarms.active):
            alarms.set("bad_pv", not good, now, f"PV quality {quality.value}, value {pv!r}"
                       + (f": output held up to bad_pv_delay {c.bad_pv_delay:g} s" if delayed else ""))
        out_of_control = self.fallback is not None or self._shed_manual
        if out_of_control != ("fallback" in alarms.active):
            alarms.set("fallback", out_of_control, now,
                       f"bad PV: {self.fallback.value if self.fallback else 'manual'} latched"
                       + (f", auto_return after {c.auto_return:g} s of good PV"
                          if self.fallback and c.auto_return is not None else
                          ": an operator must return the loop to automatic"))

        if self.schedule is not None:
            self._select_set(self.schedule, now, good)

        # feedforward: its term, computed in every mode (AUTO then starts bumplessly)
        ff = self._ff
        term = self._feedforward(ff, now) if ff is not None else 0.0

        # output: tracking, manual, fallback or the law; then rate limit and limits
        op_prev = self.op
        in_gap = False
        limited = False
        u_law = None        # the law's request this execution (None: no update ran)
        fallback = self.fallback
        if self.track_output is not None and not self.watchdog_tripped:
            t = self.track_output       # another controller drives the element: follow it
            op = self._clamp_op(t) if t - t == 0.0 else op_prev
            self._needs_init = True
        elif self.tracking is not None and mode is not _MANUAL and fallback is None \
                and not self.watchdog_tripped:
            t = self.tracking
            op = self._clamp_op(t) if t - t == 0.0 else op_prev
            self._needs_init = True
        elif mode is _MANUAL or self.watchdog_tripped:
            op = self._clamp_op(self.manual_op)
        elif fallback is BadPVAction.HOLD or grace:
            op = op_prev
        elif fallback is BadPVAction.SAFE:
            op = c.safe_output
        elif self._gap > 0 and abs(self.sp - self.pv) <= self._gap:
            # control gap: the law's share held (its sample closed by track below), the
            # feedforward's change still applied; the law resumes from here bumplessly
            op = self._clamp_op(op_prev + (term - self._term_prev)) if ff is not None else op_prev
            self._needs_init = True
            in_gap = True
        else:
            law = self.law
            if self._needs_init:
                law.initialize(self.sp, self.pv, op_prev if ff is None else op_prev - term)
                self._needs_init = False
            u = u_law = law.update(self.sp, self.pv)
            if ff is not None:
                u += term
            if u - u != 0.0:
                alarms.set("law_fault", True, now, f"law returned {u!r}: output held")
                op = op_prev
                self._needs_init = True
            else:
                if "law_fault" in alarms.active:
                    alarms.set("law_fault", False, now)
                step = self._op_step
                op = u
                if op > op_prev + step:
                    op = op_prev + step
                elif op < op_prev - step:
                    op = op_prev - step
                hi, lo = self._op_high, self._op_low
                if op > hi:
                    op = hi
                elif op < lo:
                    op = lo
                limited = op != u
        if op - op != 0.0:       # defensive: never a non-finite output
            op = op_prev if op_prev - op_prev == 0.0 else (c.safe_output or 0.0)
        if not self.external_reset:
            share = op if ff is None else op - term     # the law's share of what was applied
            if share != u_law:      # limited, a law fault, or no update ran: track closes it
                if u_law is None:
                    self.law.close()    # the last execution's sample, left open as requested
                self.law.track(share)
        self._term_prev = term
        self.in_gap = in_gap
        self.op = op
        self.limited = limited
        self.awaiting_pv = (grace and not delayed and mode is not _MANUAL and fallback is None and self.tracking is None
                            and not self.watchdog_tripped)
        if mode is _MANUAL:
            self.manual_op = op

        # alarms (messages are built only when an alarm changes state)
        if good:
            dead = self._deadband
            pv_f = self.pv
            for name, limit, high in self._pv_limits:
                if high:
                    alarms.limit_high(name, pv_f, limit, dead, now)
                else:
                    alarms.limit_low(name, pv_f, limit, dead, now)
            lim = self._deviation
            if lim is not None:
                dev = abs(self.sp - pv_f)
                was = "deviation" in alarms.active
                cond = self.automatic and dev > (lim - dead if was else lim)
                if cond != was:
                    alarms.set("deviation", cond, now, f"|SP-PV| = {dev:.6g} > {lim:.6g}")
        if self._output_limited_alarm and limited != ("output_limited" in alarms.active):
            alarms.set("output_limited", limited, now, f"output held at {op:.6g}")
        manual = self.mode is _MANUAL
        if alarms.shelved or manual != alarms.manual:    # tick's work, only when it has some
            alarms.tick(now, manual)
        return op

    def _select_set(self, gs: GainSchedule, now: float, pv_good: bool) -> None:
        """The gain schedule's set for this execution: a new one's law installed (bumpless);
        a bad scheduling signal holds the set (alarm ``schedule_bad``), a bad PV holds it
        silently (``bad_pv`` says so)."""
        var = gs.config.variable
        alarms = self.alarms
        if var == "pv":
            v, ok = self.pv, pv_good
        elif var == "sp":
            v, ok = self.sp, True
        elif var == "op":
            v, ok = self.op, True
        else:
            v, q = self.schedule_sample
            ok = q is _GOOD
        ok = ok and v - v == 0.0
        if var not in BLOCK_VARIABLES and ok == ("schedule_bad" in alarms.active) \
                and (ok or self._grace_left == 0):      # not while the start-up grace holds
            alarms.set("schedule_bad", not ok, now,
                       f"scheduling signal {var} is {self.schedule_sample[1].value} (value "
                       f"{self.schedule_sample[0]!r}): " + (f"set {gs.active} held" if
                       gs.active is not None else "the loop's configured model and tuning "
                       "kept until it is good"))
        if not ok:
            return
        was = gs.active
        i = gs.select(v)
        if i is None:
            return
        spec = gs.config.sets[i].law
        self.install_law(spec, gs.laws[i])
        if was is not None:
            m = spec.model
            msg = (f"schedule: set {was} -> {i} ({var} {v:.6g}): model K {m.gain:.6g}, tau "
                   f"{m.tau:.6g} s, theta {m.dead_time:.6g} s, tuning {dict(spec.tuning)}")
            log.info("t=%.3f %s: %s", now, self.name, msg)
            alarms.events.append(AlarmEvent(now, self.name, "schedule", False, msg, "schedule"))
    def reset_from(self, applied: float) -> None:
        """External reset feedback (:mod:`runtime.selector`, after this execution): close the
        law's sample with ``applied``, the output the final element got (OP units), instead
        of this block's own; the law's share of it without a feedforward term."""
        self.law.track(applied if self._ff is None else applied - self._term_prev)

    def _feedforward(self, ff: LeadLag, now: float) -> float:
        """This execution's feedforward term: the filter's output for a GOOD finite
        disturbance sample; the last term while it is not (alarm ``ff_bad``); on the first
        good sample, and the first after a bad spell, the filter starts at its steady state
        and the law is re-initialized with the output minus the new term (no bump)."""
        d, q = self.ff_sample
        alarms = self.alarms
        if q is _GOOD and d - d == 0.0:
            if self._ff_running:
                self.ff_term = ff.update(d)
            else:
                self.ff_term = ff.reset(d)
                self._ff_running = True
                self._needs_init = True
            if "ff_bad" in alarms.active:
                alarms.set("ff_bad", False, now)
        elif self._ff_running or ("ff_bad" not in alarms.active and self._grace_left == 0):
            self._ff_running = False
            alarms.set("ff_bad", True, now, f"feedforward input {self.config.ff.input} is "  # type: ignore[union-attr]
                       f"{q.value} (value {d!r}): term held at {self.ff_term:.6g}")
        return self.ff_term

    # -- state for status, trends and retained state ----------------------------------------
    @property
    def fallback_state(self) -> str:
        """The bad-PV fallback latched (``hold``/``safe``), ``manual`` when ``bad_pv_action:
        manual`` shed the loop to MANUAL (until an operator sets a mode), else ``""``."""
        if self.fallback is not None:
            return self.fallback.value
        return "manual" if self._shed_manual else ""

    def status(self) -> dict:
        """Plain data: the loop's state; ``alarms`` the active alarm names, ``alarm_states``
        every alarm raised since start (name -> active, acknowledged, since (scan s),
        message of its last activation); ``ff`` (a loop with feedforward only): its input,
        the term in the output (OP units) and whether the input is good; ``ratio`` (a loop
        with a ratio station only): :meth:`runtime.ratio.RatioStation.status`; ``schedule``
        (a gain-scheduled loop only): :meth:`runtime.gain_schedule.GainSchedule.status`;
        ``split`` (a split loop only): each output point and its value for the loop output
        ``op``."""
        st = self._status()
        if self.config.split:
            st["split"] = [{"output": s.output, "value": s.value(self.op)}
                           for s in self.config.split]
        if self._ff is not None:
            st["ff"] = {"input": self.config.ff.input, "term": self.ff_term,  # type: ignore[union-attr]
                        "good": self._ff_running}
        if self.ratio is not None:
            st["ratio"] = self.ratio.status()
        if self.schedule is not None:
            st["schedule"] = self.schedule.status()
        return st

    def _status(self) -> dict:
        return {
            "name": self.name, "description": self.config.description,
            "mode": self.mode.value, "sp": self.sp,
            "sp_target": self.sp_target, "pv": self.pv, "op": self.op,
            "quality": self.pv_quality.value, "pv_time": self.pv_time, "limited": self.limited,
            "fallback": self.fallback.value if self.fallback else None,
            "tracking": self.tracking is not None, "watchdog_tripped": self.watchdog_tripped,
            "track_active": self.track_output is not None,
            "awaiting_pv": self.awaiting_pv, "in_gap": self.in_gap,
            "alarms": self.alarms.active_names(),
            "alarm_states": self.alarms.to_dict(),
            "law": self.law_spec.kind, "tuning": dict(self.law_spec.tuning),
            "model": self.law_spec.model.to_dict(),
            "op_limits": [self.config.op_low, self.config.op_high],
            "sp_limits": [self.config.sp_low, self.config.sp_high],
        }

    def retained(self) -> dict:
        """What survives a restart: mode, set point, manual output, the last output ``op``,
        the law's model and tuning in service, and (``configured``) the model and tuning the
        configuration gave, so that a warm start can tell an online change from an edited
        configuration. ``configured`` is computed once and shared between calls: read only.
        A loop with a ratio station also retains its ``ratio``."""
        st = {"mode": self.mode.value, "sp": self.sp_target, "manual_op": self.manual_op,
              "op": self.op, "tuning": dict(self.law_spec.tuning),
              "model": self.law_spec.model.to_dict(),
              "configured": self._configured_fp}
        if self.ratio is not None:
            st["ratio"] = self.ratio.ratio
        return st

    def retained_key(self) -> tuple:
        """The settings of :meth:`retained` an operator or the runtime changes (mode, SP
        target, manual output, law in service, configured law), cheap to compare every scan:
        two equal keys mean equal :meth:`retained` apart from the automatic values, ``op`` and,
        while it follows a signal (CASCADE, or MANUAL with ``sp_track_pv_in_manual``), ``sp``.
        The laws are the :class:`LawSpec` objects (equal when identical, else by value). A
        ratio station's ratio is the operator's in CASCADE (in the key), else it follows."""
        mode = self.mode
        follows = mode is _CASCADE or (mode is _MANUAL and self.config.sp_track_pv_in_manual)
        key = (mode, None if follows else self.sp_target, self.manual_op, self.law_spec,
               self._configured_law)
        if self.ratio is not None and mode is _CASCADE:
            key += (self.ratio.ratio,)
        return key

    def restore(self, state: dict) -> list[str]:
        """Warm start from :meth:`retained`; returns warnings for values that were refused."""
        warnings = []
        c = self.config
        tuning = state.get("tuning")
        model = state.get("model")
        saved_cfg = state.get("configured")
        if saved_cfg is not None and saved_cfg != self._configured_fp:
            # the configuration's model or tuning was edited since the state was saved: the
            # configuration wins (an online change of the old configuration is dropped)
            if tuning != self.law_spec.tuning or (model is not None
                                                  and model != self.law_spec.model.to_dict()):
                warnings.append(f"{self.name}: the configured model/tuning changed since the "
                                f"state was saved; the configuration's apply (retained model "
                                f"{model}, tuning {tuning} dropped)")
        elif isinstance(model, dict) and model != self.law_spec.model.to_dict():
            ok, msg = self.set_model(model, tuning if isinstance(tuning, dict) else {})
            if not ok:
                warnings.append(f"{self.name}: retained {msg}; keeping the configured model "
                                f"and tuning")
        elif isinstance(tuning, dict) and tuning != self.law_spec.tuning:
            ok, msg = self.set_tuning(tuning)
            if not ok:
                warnings.append(f"{self.name}: retained {msg}; keeping the configured tuning")
        for key in ("sp", "manual_op", "op"):
            v = state.get(key)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                warnings.append(f"{self.name}: retained {key} {v!r} is not a number; ignored")
                continue
            if key == "sp":
                if c.sp_low <= v <= c.sp_high:
                    self.sp = self.sp_target = float(v)
                else:
                    warnings.append(f"{self.name}: retained sp {v} outside limits; ignored")
            elif c.op_low <= v <= c.op_high:
                setattr(self, key, float(v))
            else:
                warnings.append(f"{self.name}: retained {key} {v} outside limits; ignored")
        if self.ratio is not None and "ratio" in state:
            v, lo_hi = state["ratio"], self.ratio.config.limits
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) \
                    and lo_hi[0] <= v <= lo_hi[1]:
                self.ratio.ratio = float(v)
            else:
                warnings.append(f"{self.name}: retained ratio {v!r} is not a number within "
                                f"[{lo_hi[0]:g}, {lo_hi[1]:g}]; ignored")
        try:
            mode = Mode(state.get("mode", self.mode.value))
        except ValueError:
            warnings.append(f"{self.name}: retained mode {state.get('mode')!r} unknown; ignored")
        else:
            # Automatic modes resume bumplessly from the retained output once PV is good.
            self.mode = mode
            self._needs_init = True
        return warnings


def _fingerprint(spec: LawSpec) -> dict:
    """A law as JSON stores it (model and tuning), to compare with a retained one."""
    import json
    return json.loads(json.dumps({"law": spec.kind, "model": spec.model.to_dict(),
                                  "tuning": spec.tuning}, sort_keys=True))
