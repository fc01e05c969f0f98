"""The configuration schema (pydantic v2), one model per section, unknown keys rejected.

Every model forbids extra keys (a misspelt key is the most common commissioning error and
must not be ignored) and is *strict*: a number is a YAML number (``1``, ``0.5``, ``1e-3``),
never a string or ``true``; floats must be finite. Units: seconds for every time, engineering
units of the PV point for set points and PV alarms, of the OP point for outputs.

Sections whose content depends on a ``kind`` (drivers, operator interfaces) are typed ``Any``
here and validated by :mod:`runtime.config.validate` against the model of their kind, so an
error points at the key inside the driver instead of at a union of every driver type. A
driver's model lives beside the driver (``Driver.config_schema``: :mod:`drivers.modbus_config`,
:mod:`drivers.can_config`, :mod:`drivers.canopen_config`, :mod:`sim_plant.driver`); the blocks
they share with these sections (strict base model, numbers, names, points) are
:mod:`drivers.point_config`. An interface kind's model lives beside its code
(:mod:`runtime.interfaces`).

``docs/configuration.md`` documents every key; keep the two in step.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import AfterValidator, Field, ValidationInfo, field_validator

from drivers.point_config import NAME_RE, Name, Num, Pair, Seconds
from drivers.point_config import ConfigModel as _Model
from runtime.heartbeat import HeartbeatSchema

__all__ = [
    "AlarmsSchema", "ConfigSchema", "LoopSchema", "ModelSchema", "NAME_RE", "RealtimeSchema",
    "RetainSchema", "ScanSchema", "SimSchema", "TaskSchema", "TrackSchema", "TrendSchema",
]

NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]


def _nonzero(v: float) -> float:
    if v == 0:
        raise ValueError("must be != 0 (got 0): the gain's sign sets the direction of action")
    return v


NonZero = Annotated[float, Field(allow_inf_nan=False), AfterValidator(_nonzero)]


# ---------------------------------------------------------------------------------- scan
class RealtimeSchema(_Model):
    """Process-level real-time options (:class:`runtime.clock.RealtimeOptions`)."""

    priority: Annotated[int, Field(ge=1, le=99)] | None = None
    cpus: list[Annotated[int, Field(ge=0)]] | None = None
    lock_memory: bool = False
    freeze_gc: bool = True      # smcrt run: start-up objects out of the collector (issue 17)
    cpu_dma_latency: Annotated[int, Field(ge=0)] | None = None   # us
    required: bool = False


class TaskSchema(_Model):
    """A task runs every ``divisor`` base periods (or every ``period`` s, a multiple of the
    base period), at ``phase`` (0 <= phase < divisor)."""

    divisor: Annotated[int, Field(ge=1)] | None = None
    period: Seconds | None = None
    phase: Annotated[int, Field(ge=0)] = 0


class ScanSchema(_Model):
    period: Seconds
    realtime: RealtimeSchema = RealtimeSchema()
    watchdog_factor: Annotated[float, Field(gt=1, allow_inf_nan=False)] | None = None
    io_budget: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.4
    tasks: dict[Name, TaskSchema] = Field(default_factory=lambda: {"main": TaskSchema()})


# -------------------------------------------------------------------------------- loops
class ModelSchema(_Model):
    """Reduced process model, eq (1) FOPTD or eq (2) IFOPTD of the paper."""

    kind: Literal["foptd", "ifoptd"]
    gain: NonZero
    tau: Seconds
    dead_time: NonNeg


AlarmName = Literal["pv_high_high", "pv_high", "pv_low", "pv_low_low", "deviation", "bad_pv",
                    "fallback", "output_limited", "law_fault", "watchdog",
                    "cascade_source_bad", "schedule_bad"]


class AlarmsSchema(_Model):
    """A loop's alarms (runtime/alarms.py): limits (PV units), their deadband, and how each
    alarm is managed: ``priority`` per alarm (critical/high/medium/low), ``on_delay`` and
    ``off_delay`` (s) per alarm, the alarms ``suppress_in_manual``, the longest shelving."""

    pv_high_high: Num | None = None
    pv_high: Num | None = None
    pv_low: Num | None = None
    pv_low_low: Num | None = None
    deviation: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    deadband: NonNeg = 0.0
    output_limited: bool = True
    priority: dict[AlarmName, Literal["critical", "high", "medium", "low"]] = {}
    on_delay: dict[AlarmName, NonNeg] = {}
    off_delay: dict[AlarmName, NonNeg] = {}
    suppress_in_manual: list[AlarmName] = ["deviation", "output_limited"]
    max_shelve: Annotated[float, Field(gt=0, le=7 * 86400, allow_inf_nan=False)] = 8 * 3600.0


class TrackSchema(_Model):
    """A loop's track input (:mod:`runtime.track`): ``input`` carries the final element's
    actual output (OP units); ``active`` (optional) is non-zero while another controller (a
    PLC) drives the element, and the loop's output then tracks ``input``."""

    input: Name
    active: Name | None = None


class FeedforwardSchema(_Model):
    """Feedforward from a measured disturbance (:mod:`runtime.feedforward`): ``input`` the
    disturbance input, ``gain`` OP units per input unit, ``lead``/``lag``/``dead_time`` s."""

    input: Name
    gain: Num
    lead: NonNeg = 0.0
    lag: NonNeg = 0.0
    dead_time: NonNeg = 0.0


class RatioSchema(_Model):
    """A ratio station (:mod:`runtime.ratio`): the loop's cascade SP is ``ratio * input +
    bias``; ``input`` the wild flow, ``initial`` the ratio at a cold start, ``limits`` ``[low,
    high]`` of the operator's ratio, ``bias`` PV units."""

    input: Name
    initial: Num
    limits: Pair
    bias: Num = 0.0


class ScheduleSetSchema(_Model):
    """One gain-schedule set: in service while the variable is ``below`` (none: the last
    set); its ``model`` and ``tuning`` (as a loop's, for the loop's law)."""

    below: Num | None = None
    model: ModelSchema
    tuning: Any = "auto"


class ScheduleSchema(_Model):
    """Gain scheduling (:mod:`runtime.gain_schedule`): ``variable`` ``pv``, ``sp``, ``op`` or
    an input signal; ``hysteresis`` in its units; ``sets`` in increasing ranges."""

    variable: Name
    hysteresis: NonNeg = 0.0
    sets: Annotated[list[ScheduleSetSchema], Field(min_length=2)]
class SplitSchema(_Model):
    """One split-range output (:mod:`runtime.split_range`): ``output`` point, ``op_range``
    ``[low, high]`` of the loop output, ``out_range`` the output's values at its two ends,
    ``out_limits`` ``[low, high]`` (default the span of ``out_range``)."""

    output: Name
    op_range: Pair
    out_range: Pair
    out_limits: Pair | None = None


class LoopSchema(_Model):
    description: str = ""
    law: str
    model: ModelSchema
    tuning: Any = "auto"
    tuner_options: dict[str, Num | str] = {}
    pv: Name
    op: Name | None = None
    split: Annotated[list[SplitSchema], Field(min_length=2)] | None = None
    sp_source: str | None = None
    task: Name = "main"
    op_low: Num | None = None
    op_high: Num | None = None
    op_rate: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    sp_low: Num | None = None
    sp_high: Num | None = None
    sp_ramp: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    pv_filter: NonNeg = 0.0
    bad_pv_action: Literal["hold", "safe", "manual"] = "hold"
    safe_output: Num | None = None
    auto_return: NonNeg | None = None
    bad_pv_delay: NonNeg = 0.0
    startup_grace: NonNeg = 0.0
    sp_track_pv_in_manual: bool = False
    initial_mode: Literal["manual", "auto", "cascade"] = "manual"
    initial_sp: Num = 0.0
    initial_output: Num = 0.0
    alarms: AlarmsSchema = AlarmsSchema()
    track: TrackSchema | None = None
    ff: FeedforwardSchema | None = None
    gap: NonNeg = 0.0
    ratio: RatioSchema | None = None
    schedule: ScheduleSchema | None = None


class SelectorSchema(_Model):
    """An override selector (:mod:`runtime.selector`): the ``low`` or ``high`` ``select`` of
    the outputs of ``loops`` (two or more, without ``op``) written to ``output``;
    ``safe_output`` (OP units) when no loop can be selected (none: hold)."""

    select: Literal["low", "high"]
    loops: Annotated[list[Name], Field(min_length=2)]
    output: Name
    safe_output: Num | None = None


# ------------------------------------------------------------------- retain and trend
class RetainSchema(_Model):
    """Retained state (:class:`runtime.housekeeping.RetainHook`): ``period`` (s) between
    synced saves without a change; ``min_interval`` (s, <= ``period``; default 1 s or
    ``period`` if shorter) at least between synced saves of changed settings; ``op_interval``
    (s) at least between output-only saves (no fsync)."""

    path: str
    period: Seconds = 10.0
    min_interval: NonNeg | None = None
    op_interval: Seconds = 1.0
    cold_start: bool = False
    backup: bool = True
    fsync: bool = True

    @field_validator("min_interval")
    @classmethod
    def _min_interval_within_period(cls, v: float | None, info: ValidationInfo) -> float | None:
        period = info.data.get("period")
        if v is not None and period is not None and v > period:
            raise ValueError(f"must be <= retain.period ({period:g} s): a synced save comes "
                             "every period anyway")
        return v

    @property
    def min_interval_s(self) -> float:
        """``min_interval`` with its default applied, s."""
        return min(1.0, self.period) if self.min_interval is None else self.min_interval


class TrendSchema(_Model):
    path: str
    max_bytes: Annotated[int, Field(ge=0)] = 10 * 1024 * 1024
    backups: Annotated[int, Field(ge=1)] = 5
    flush_every: Seconds | None = 1.0


class AlarmJournalSchema(_Model):
    """The alarm journal (:mod:`runtime.alarm_journal`): ``path`` (relative to the config's
    directory), rotated above ``max_bytes`` (0: never) keeping ``backups`` files."""

    path: str
    max_bytes: Annotated[int, Field(ge=0)] = 10 * 1024 * 1024
    backups: Annotated[int, Field(ge=0, le=1000)] = 5


class SimSchema(_Model):
    """Defaults of ``smcrt sim`` for this configuration."""

    scenario: str | None = None
    duration: Seconds | None = None


class ConfigSchema(_Model):
    description: str = ""
    scan: ScanSchema
    drivers: Annotated[dict[Name, Any], Field(min_length=1)]
    loops: dict[Name, LoopSchema] = {}
    selectors: dict[Name, SelectorSchema] | None = None
    """Override selectors (:mod:`runtime.selector`), executed after their loops."""
    retain: RetainSchema | None = None
    trend: TrendSchema | None = None
    alarm_journal: AlarmJournalSchema | None = None
    sim: SimSchema | None = None
    heartbeat: dict[Name, HeartbeatSchema] | None = None
    """Driver name -> its heartbeat point (:mod:`runtime.heartbeat`)."""
    interfaces: dict[str, Any] | None = None
    """Kind -> its section, each validated against its interface kind's own model
    (:mod:`runtime.interfaces`)."""


