"""The one interface every field I/O driver implements, and what the base class does for it.

A driver owns the points of one device (or one bus) and moves all of them in one call per scan::

    samples = driver.read_inputs(budget=0.02)     # {name: Sample}, never raises
    results = driver.write_outputs({"fcv": 42.0})  # {name: Sample}, never raises

The shape follows python-can's ``BusABC``: the base class owns everything that is the same for
every protocol (statistics, staleness, conversion of failures into quality, the engineering-unit
scaling of :mod:`drivers.scaling`) and an implementation fills three narrow hooks:

``_open()`` / ``_close()``
    acquire and release the link. ``_open`` may raise (an initialisation error is a
    configuration problem reported before the first scan); it must not block on a dead device.
``_read_raw(names, budget)``
    return ``{name: Raw}``: the raw value of each input (register value, signal value) with the
    time it was acquired, or a :class:`PointFault` with the reason it could not be. A plain
    float (or another real number) is a value acquired when the call began (the clock's
    reading just before it): a simulated device's own ``{name: float}`` serves as it is.
``_write_raw(raws, budget)``
    send ``{name: raw}`` and return ``{name: PointFault}`` for the points that could not be written.
``_read_back_raw(names, budget)`` (optional, with ``reads_back = True``)
    return ``{name: Raw | PointFault}``: the raw value the device holds for each output (a
    Modbus holding register read back), for :meth:`Driver.read_outputs` (a warm restart
    continues from it, :mod:`runtime.restart`).

Rules the base enforces:

* **A driver never raises into the scan.** Any exception escaping a hook becomes quality
  ``BAD`` for every point of the call, with the reason taken from the exception
  (:class:`DriverTimeoutError` -> ``TIMEOUT``, :class:`DriverError` -> its ``reason``,
  anything else -> ``DRIVER_ERROR``), and is counted.
* **Timestamps come from the injectable clock** (``clock=``, default :func:`time.monotonic`,
  seconds). The scan executive passes its own clock, so a virtual (lockstep) clock drives
  staleness deterministically. Latency statistics are real elapsed time
  (:func:`time.perf_counter`) because they describe the wire, not the process.
* **Budget.** ``budget`` (s) is the wall-clock time the scan grants the call. Implementations
  bound every blocking operation by the remaining budget (see :mod:`drivers.modbus`); ``None``
  means "use the driver's own timeout per request".

Quality of a returned :class:`Sample` (inputs):

* ``GOOD``: fresh value inside its valid range.
* ``OUT_OF_RANGE``: fresh value outside the nominal range but not a failure (e.g. 4-20 mA
  between 3.6 and 3.8 mA); ``value`` is the scaled value (clamped if the scaling clamps).
* ``STALE``: the newest value is older than the point's ``max_age`` (s); ``value`` is that last
  value, ``timestamp`` its acquisition time.
* ``BAD``: no usable value; ``value`` is NaN and ``reason`` says why.

For outputs the returned sample carries the engineering value actually sent (after clamping),
``GOOD`` if it was sent as requested, ``OUT_OF_RANGE`` if it was clamped, ``BAD`` if it was not
sent.
"""

from __future__ import annotations

import math
import pathlib
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

from drivers.lazy_registry import load_target
from drivers.quality import Quality, Reason
from drivers.scaling import IDENTITY, Scaling

__all__ = [
    "NAN",
    "ON_STOP",
    "AnalogInput",
    "AnalogOutput",
    "ConfigKeyError",
    "ConfigKeyErrors",
    "Driver",
    "DriverContext",
    "DriverError",
    "DriverInitializationError",
    "DriverOperationError",
    "DriverStats",
    "DriverTimeoutError",
    "PointFault",
    "Quality",
    "Raw",
    "Reason",
    "Sample",
    "SchemaRef",
    "StopReport",
    "points_without_nulls",
]

NAN = math.nan
_tuple_new = tuple.__new__      # builds a NamedTuple without its Python-level __new__
_GOOD, _BAD, _STALE = Quality.GOOD, Quality.BAD, Quality.STALE
_OOR = Quality.OUT_OF_RANGE
_NONE, _NO_DATA, _CLAMPED = Reason.NONE, Reason.NO_DATA, Reason.CLAMPED


# --------------------------------------------------------------------------------------------
# Errors, split by phase as in python-can's can/exceptions.py
# --------------------------------------------------------------------------------------------
class DriverError(Exception):
    """Base of every driver error. ``reason`` is the quality reason it maps to in a scan."""

    reason: Reason = Reason.DRIVER_ERROR

    def __init__(self, message: str = "", reason: Reason | None = None) -> None:
        super().__init__(message)
        if reason is not None:
            self.reason = reason


class DriverInitializationError(DriverError):
    """The driver could not be set up: bad configuration, missing interface or package.

    Raised by constructors and :meth:`Driver.open` only, never by a scan call.
    """


class ConfigKeyError(DriverInitializationError, ValueError):
    """A configuration value refused by the part that owns it, at ``path``: the keys and
    list indices of the offending value relative to the mapping that part was given (``()``
    for the mapping itself; ``("inputs", 2, "register")``). The configuration validator adds
    the section's own position, so errors are placed from this path, never from message text.
    Any package may raise its own ``ValueError`` with a ``path`` attribute of this meaning.
    """

    def __init__(self, path: tuple = (), message: str = "") -> None:
        super().__init__(message)
        self.path = tuple(path)
        self.message = message

    def within(self, *prefix) -> "ConfigKeyError":
        """The same error with ``prefix`` put before its path (a nested part's error)."""
        return ConfigKeyError(tuple(prefix) + self.path, self.message)

    @property
    def errors(self) -> tuple[ConfigKeyError, ...]:
        """Every error this one stands for (itself; several for :class:`ConfigKeyErrors`)."""
        return (self,)

    @staticmethod
    def raise_all(errors: Iterable[ConfigKeyError]) -> None:
        """Raise the errors found together: nothing for none, the error itself for one,
        :class:`ConfigKeyErrors` for several."""
        errors = [e for err in errors for e in err.errors]
        if len(errors) == 1:
            raise errors[0]
        if errors:
            raise ConfigKeyErrors(errors)


class ConfigKeyErrors(ConfigKeyError):
    """Several :class:`ConfigKeyError` found together (each at its own path), so a validator
    reports all of them at once; ``path`` and ``message`` are the first one's."""

    def __init__(self, errors: Iterable[ConfigKeyError]) -> None:
        self._errors = tuple(errors)
        first = self._errors[0]
        super().__init__(first.path, first.message)
        self.args = ("; ".join(e.message for e in self._errors),)

    @property
    def errors(self) -> tuple[ConfigKeyError, ...]:
        return self._errors

    def within(self, *prefix) -> ConfigKeyErrors:
        return ConfigKeyErrors(e.within(*prefix) for e in self._errors)


class DriverOperationError(DriverError):
    """A transfer failed during operation (exception response, malformed reply, bus error)."""


class DriverTimeoutError(DriverOperationError, TimeoutError):
    """A transfer did not complete within its timeout or the scan budget."""

    reason = Reason.TIMEOUT


def _relative_to_cwd(path: tuple, value: str) -> Path:
    return Path(value)


@dataclass(frozen=True)
class DriverContext:
    """What a driver's :meth:`Driver.from_config` may know beyond its own section.

    scan_period: s, the base scan period of the configuration (a lockstep driver's
        ``lockstep.period`` must equal it).
    resolver: ``(path_within_section, value) -> Path``; the configuration passes one that
        resolves a file name relative to the file holding it (an included device map); the
        default resolves relative to the working directory.
    """

    scan_period: float
    resolver: Callable[[tuple, str], Path] = _relative_to_cwd

    def resolve(self, path: tuple, value: str) -> Path:
        """The file named ``value`` at ``path`` (keys within the section, ``("dbc",)``)."""
        p = Path(value)
        return p if p.is_absolute() else self.resolver(tuple(path), value)

    def existing_file(self, key: str, value: str, what: str) -> str:
        """The file named ``value`` at the section's ``key``, resolved; :class:`ConfigKeyError`
        there when it does not exist (``what``: ``"DBC"``, how the message names it)."""
        f = self.resolve((key,), value)
        if not f.is_file():
            raise ConfigKeyError((key,), f"{what} file {str(f)!r} does not exist")
        return str(f)


class SchemaRef:
    """A :attr:`Driver.config_schema` named ``"module:Class"``, imported when first read: a
    driver module stays importable without pydantic's import time (a simulator serving the
    driver's encodings never validates a configuration)."""

    def __init__(self, target: str) -> None:
        self.target = target
        self._schema: type | None = None

    def __get__(self, obj: object, owner: type) -> type:
        if self._schema is None:
            self._schema = load_target(self.target)
        return self._schema


def points_without_nulls(section: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of ``section`` whose ``inputs``/``outputs`` mappings lack their ``null`` keys (in
    a point ``null`` means "the default", which the constructors express by the key's
    absence)."""
    out = dict(section)
    for key in ("inputs", "outputs"):
        if isinstance(out.get(key), list):
            out[key] = [{k: v for k, v in p.items() if v is not None} if isinstance(p, Mapping)
                        else p for p in out[key]]
    return out


# --------------------------------------------------------------------------------------------
# Values
# --------------------------------------------------------------------------------------------
class Sample(NamedTuple):
    """One point's value in engineering units with its quality.

    ``timestamp`` is on the driver's clock (s): acquisition time for inputs, time of the write
    for outputs, time of the failed attempt for ``BAD``.
    """

    value: float
    quality: Quality
    reason: Reason
    timestamp: float

    @property
    def good(self) -> bool:
        return self.quality is Quality.GOOD


class Raw(NamedTuple):
    """What ``_read_raw`` returns for a point that was read: raw value and its clock time (s)."""

    value: float
    timestamp: float


class PointFault(NamedTuple):
    """A point's failed read or write, what a hook returns for it: the quality ``reason`` and
    a ``detail`` for the operator."""

    reason: Reason
    detail: str = ""


def _as_raw(raw: Any, t: float) -> tuple[float, float]:
    """``(value, time)`` as floats of a hook's value that is neither a float nor a
    :class:`Raw`: another real number (acquired at ``t``) or a ``(value, time)`` pair;
    ``TypeError``/``ValueError`` for anything else (the whole read is then ``BAD``)."""
    if isinstance(raw, tuple):
        return float(raw[0]), float(raw[1])
    return float(raw), t


def _check_name(name: object) -> str:
    if not isinstance(name, str) or not name:
        raise ValueError(f"point name must be a non-empty string, got {name!r}")
    return name


def _shared_identity(point) -> None:
    """An unbounded identity scaling equal to :data:`drivers.scaling.IDENTITY` becomes that
    very object: :meth:`Driver.read_inputs`/:meth:`Driver.write_outputs` test ``is IDENTITY``
    for their fast path (the same values, without a call per point)."""
    sc = point.scaling
    if sc is not IDENTITY and type(sc) is type(IDENTITY) and sc == IDENTITY:
        object.__setattr__(point, "scaling", IDENTITY)


@dataclass(frozen=True, slots=True)   # read per point per scan: one block, no dict
class AnalogInput:
    """An analog input point.

    name: unique within the driver (the process-image signal name).
    scaling: raw -> engineering units (:mod:`drivers.scaling`); identity by default.
    unit: engineering unit, for display only.
    max_age: s; a value older than this is ``STALE``. ``None``: never stale (polled drivers
        such as Modbus deliver a fresh value or BAD every scan).
    """

    name: str
    scaling: Scaling = IDENTITY
    unit: str = ""
    max_age: float | None = None

    def __post_init__(self) -> None:
        _check_name(self.name)
        _shared_identity(self)
        if self.max_age is not None and not (self.max_age > 0 and math.isfinite(self.max_age)):
            raise ValueError(f"max_age of {self.name!r} must be a finite number > 0 (s)")


ON_STOP = ("safe", "hold")
"""The values of :attr:`AnalogOutput.on_stop`."""


@dataclass(frozen=True, slots=True)   # read per point per scan: one block, no dict
class AnalogOutput:
    """An analog output point.

    name: unique within the driver.
    scaling: engineering units -> raw; its ``clamp`` flag decides whether values are limited
        to the engineering span (default) or only to the device's hard raw limits.
    unit: engineering unit, for display only.
    safe_value: engineering value written by :meth:`Driver.write_safe_state` (watchdog, and
        a planned stop when ``on_stop`` is ``"safe"``); ``None``: the output is left as it is.
    on_stop: what a *planned* stop does (:meth:`Driver.write_stop_state`): ``"safe"`` writes
        ``safe_value``, ``"hold"`` leaves the device at its last value (a warm restart then
        continues from it). A watchdog trip writes ``safe_value`` whatever ``on_stop`` says.
    """

    name: str
    scaling: Scaling = IDENTITY
    unit: str = ""
    safe_value: float | None = None
    on_stop: str = "safe"

    def __post_init__(self) -> None:
        _check_name(self.name)
        _shared_identity(self)
        if self.safe_value is not None and not math.isfinite(self.safe_value):
            raise ValueError(f"safe_value of {self.name!r} must be finite")
        if self.on_stop not in ON_STOP:
            raise ValueError(f"on_stop of {self.name!r} must be one of {', '.join(ON_STOP)}, "
                             f"got {self.on_stop!r}")


@dataclass(frozen=True)
class StopReport:
    """What :meth:`Driver.write_stop_state` did, per output (engineering units).

    safe: outputs with ``on_stop: safe`` written their ``safe_value`` (the write's sample:
        ``BAD`` if it failed).
    held: outputs with ``on_stop: hold`` -> the last value written in this run (``None``: not
        written since the driver was built: the device keeps what it had).
    untouched: ``on_stop: safe`` outputs without a ``safe_value`` (left as they are).
    """

    safe: dict[str, Sample] = field(default_factory=dict)
    held: dict[str, float | None] = field(default_factory=dict)
    untouched: list[str] = field(default_factory=list)

    @property
    def failed(self) -> list[str]:
        """The safe outputs whose write failed."""
        return [n for n, s in self.safe.items() if s.quality is Quality.BAD]


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------
@dataclass
class DriverStats:
    """Counters of one driver. Latencies are real seconds of single requests (a ring of the
    last ``ring`` values; percentiles are computed on demand, not per scan)."""

    ring: int = 1024
    requests: int = 0
    errors: int = 0
    timeouts: int = 0
    reconnects: int = 0
    errors_by_reason: dict[str, int] = field(default_factory=dict)
    counters: dict[str, int] = field(default_factory=dict)
    last_error: str = ""
    _latencies: deque = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if int(self.ring) < 1:
            raise ValueError("ring must be >= 1")
        self._latencies = deque(maxlen=int(self.ring))

    def record_request(self, latency: float) -> None:
        """A request completed (successfully or with a protocol error) after ``latency`` s."""
        self.requests += 1
        self._latencies.append(latency)

    def record_error(self, reason: Reason, detail: str = "") -> None:
        self.errors += 1
        if reason is Reason.TIMEOUT:
            self.timeouts += 1
        key = reason.name
        self.errors_by_reason[key] = self.errors_by_reason.get(key, 0) + 1
        if detail:
            self.last_error = detail

    def count(self, key: str, n: int = 1) -> None:
        """Protocol-specific counters (``unknown_id``, ``wrong_dlc``, ...)."""
        self.counters[key] = self.counters.get(key, 0) + n

    def latency_percentile(self, q: float) -> float:
        """The ``q`` quantile (0..1) of the recorded latencies (s), nearest rank; NaN if none."""
        data = sorted(self._latencies)
        if not data:
            return NAN
        k = min(len(data) - 1, max(0, math.ceil(q * len(data)) - 1))
        return data[k]

    def snapshot(self) -> dict[str, Any]:
        """A plain dict for status displays and benchmarks."""
        return {
            "requests": self.requests,
            "errors": self.errors,
            "timeouts": self.timeouts,
            "reconnects": self.reconnects,
            "latency_p50": self.latency_percentile(0.50),
            "latency_p99": self.latency_percentile(0.99),
            "errors_by_reason": dict(self.errors_by_reason),
            "counters": dict(self.counters),
            "last_error": self.last_error,
        }


# --------------------------------------------------------------------------------------------
# The driver
# --------------------------------------------------------------------------------------------
class Driver(ABC):
    """Base of all drivers; see the module docstring for the contract."""

    #: the registry kind, set by subclasses
    kind: str = ""

    #: the pydantic model of this kind's config section (without ``kind``, extra keys
    #: forbidden), defined beside the driver (directly or as a :class:`SchemaRef`);
    #: ``None``: the section is passed to :meth:`from_config` unchecked (a plug-in's
    #: constructor is then its only check)
    config_schema: ClassVar[type | None] = None

    #: True when the driver implements :meth:`_read_back_raw` (:meth:`read_outputs`)
    reads_back: ClassVar[bool] = False

    #: a driver that simulates a plant exposes its handle here (``sensors``, ``actuators``,
    #: ``load(t, sensor, value)``, ``fault(t, target, kind, params, duration)``), which
    #: ``build()`` collects for scenarios; ``None`` for field drivers
    simulated_plant: Any = None

    @classmethod
    def from_config(cls, section: Mapping[str, Any], *, name: str, clock: Callable[[], float],
                    context: DriverContext) -> Driver:
        """Build (never open) a driver from its config ``section`` (plain data as validated
        by :attr:`config_schema`, without ``kind``). A refused value raises
        :class:`ConfigKeyError` with its path within ``section``. The default passes the
        section's keys to the constructor."""
        return cls(**section, name=name, clock=clock)

    def __init__(
        self,
        inputs: Iterable[AnalogInput] = (),
        outputs: Iterable[AnalogOutput] = (),
        *,
        name: str = "",
        clock: Callable[[], float] = time.monotonic,
        latency_ring: int = 1024,
    ) -> None:
        if not callable(clock):
            raise ValueError("clock must be a callable returning seconds")
        self.name = name or self.kind or type(self).__name__
        self.clock = clock
        self.inputs: dict[str, AnalogInput] = {}
        self.outputs: dict[str, AnalogOutput] = {}
        for p in inputs:
            self._add(self.inputs, p, AnalogInput)
        for p in outputs:
            self._add(self.outputs, p, AnalogOutput)
        dup = set(self.inputs) & set(self.outputs)
        if dup:
            raise ValueError(f"point names used as both input and output: {sorted(dup)}")
        self.stats = DriverStats(ring=latency_ring)
        self._last: dict[str, Sample] = {}
        self._written: dict[str, Sample] = {}  # output -> its last write that went out, this run
        self._is_open = False
        self._open_lock = threading.Lock()

    @staticmethod
    def _add(table: dict, point: Any, cls: type) -> None:
        if not isinstance(point, cls):
            raise ValueError(f"expected {cls.__name__}, got {type(point).__name__}")
        if point.name in table:
            raise ValueError(f"duplicate point name {point.name!r}")
        table[point.name] = point

    # ---- lifecycle --------------------------------------------------------------------------
    def open(self) -> Driver:
        """Acquire the link (idempotent). May raise :class:`DriverInitializationError`."""
        with self._open_lock:
            if not self._is_open:
                try:
                    self._open()
                except DriverInitializationError:
                    raise
                except Exception as exc:
                    raise DriverInitializationError(f"{self.name}: cannot open: {exc}") from exc
                self._is_open = True
        return self

    def close(self) -> None:
        """Release the link (idempotent, never raises)."""
        with self._open_lock:
            if self._is_open:
                self._is_open = False
                try:
                    self._close()
                except Exception as exc:  # closing must not fail a shutdown path
                    self.stats.record_error(Reason.DRIVER_ERROR, f"close: {exc}")

    @property
    def is_open(self) -> bool:
        return self._is_open

    def __enter__(self) -> Driver:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- scan interface ---------------------------------------------------------------------
    def read_inputs(self, budget: float | None = None) -> dict[str, Sample]:
        """Read every input once; ``{name: Sample}``. Never raises.

        budget: wall-clock seconds the scan grants this call (``None``: driver timeouts only).
        """
        names = self.inputs.keys()
        if not self._is_open:
            return self._all_bad(names, Reason.NOT_OPEN, "driver not open")
        last = self._last
        new = _tuple_new
        t_read = self.clock()           # the time of a plain value (see _read_raw)
        try:
            raws = self._read_raw(names, budget)
            now = self.clock()
            for name, point in self.inputs.items():     # one pass: into the latest samples
                raw = raws.get(name)
                if type(raw) is float:
                    v, ts = raw, t_read
                elif type(raw) is Raw:
                    v, ts = raw
                elif raw is None or type(raw) is PointFault:
                    last[name] = new(Sample, (NAN, _BAD, _NO_DATA if raw is None else raw.reason,
                                              now))
                    continue
                else:
                    v, ts = _as_raw(raw, t_read)
                scaling = point.scaling
                if scaling is IDENTITY and v - v == 0.0:        # fast path: finite, raw == EU
                    value, quality, reason = v, _GOOD, _NONE
                else:
                    value, quality, reason = scaling.to_eu(v)
                if quality is _BAD:
                    value = NAN
                elif point.max_age is not None and now - ts > point.max_age:
                    quality, reason = _STALE, Reason.STALE
                last[name] = new(Sample, (value, quality, reason, ts))
        except Exception as exc:
            return self._all_bad(names, *self._classify(exc))
        return last.copy()      # its keys are the inputs' in order: a copy is one memcpy

    def write_outputs(self, values: Mapping[str, float], budget: float | None = None) -> dict[str, Sample]:
        """Write the given outputs (engineering units); ``{name: Sample}`` of what was sent.

        Names not configured as outputs come back ``BAD``/``UNKNOWN_POINT``; NaN or infinite
        values ``BAD``/``INVALID_VALUE`` (nothing is sent for them). Never raises.
        """
        now = self.clock()
        out: dict[str, Sample] = {}
        raws = values           # sent as they are while each value is its own raw value
        all_sent = True         # every sample in out is a value sent (none BAD)
        outputs = self.outputs
        new = _tuple_new
        for name, v in values.items():      # one pass: the samples, as if every write succeeds
            point = outputs.get(name)
            if point is not None and point.scaling is IDENTITY and type(v) is float \
                    and v - v == 0.0:                           # fast path: finite, EU == raw
                out[name] = new(Sample, (v, _GOOD, _NONE, now))
                continue
            if raws is values:
                raws = dict(values)
            if point is None:
                del raws[name]
                out[name], all_sent = new(Sample, (NAN, _BAD, Reason.UNKNOWN_POINT, now)), False
                self.stats.record_error(Reason.UNKNOWN_POINT, f"write to unknown output {name!r}")
                continue
            try:
                raws[name], eu, clamped = point.scaling.to_raw(v)
            except (TypeError, ValueError):
                del raws[name]
                out[name], all_sent = new(Sample, (NAN, _BAD, Reason.INVALID_VALUE, now)), False
                continue
            out[name] = new(Sample, (eu, _OOR, _CLAMPED, now) if clamped else
                            (eu, _GOOD, _NONE, now))
        if not raws:
            return out
        if not self._is_open:
            out.update(self._all_bad(raws, Reason.NOT_OPEN, "driver not open"))
            return out
        try:
            faults = self._write_raw(raws, budget)
        except Exception as exc:
            out.update(self._all_bad(raws, *self._classify(exc)))
            return out
        if faults:
            for name, fault in faults.items():
                if name in raws:
                    out[name], all_sent = new(Sample, (NAN, _BAD, fault.reason, now)), False
        self._written.update(out if all_sent else
                             {n: s for n, s in out.items() if s.quality is not _BAD})
        return out

    def write_safe_state(self, budget: float | None = None) -> dict[str, Sample]:
        """Write every output's ``safe_value`` (those that have one). Never raises."""
        safe = {n: p.safe_value for n, p in self.outputs.items() if p.safe_value is not None}
        return self.write_outputs(safe, budget) if safe else {}

    def write_stop_state(self, budget: float | None = None) -> StopReport:
        """A planned stop: ``safe_value`` to the outputs with ``on_stop: safe``; those with
        ``on_stop: hold`` are not written (the device keeps its last value). Never raises."""
        rep = StopReport()
        safe = {}
        for n, p in self.outputs.items():
            if p.on_stop == "hold":
                s = self._written.get(n)
                rep.held[n] = None if s is None else s.value
            elif p.safe_value is None:
                rep.untouched.append(n)
            else:
                safe[n] = p.safe_value
        if safe:
            rep.safe.update(self.write_outputs(safe, budget))
        return rep

    def read_outputs(self, budget: float | None = None) -> dict[str, Sample]:
        """The value the device has for each output, read back (engineering units: the
        point's scaling inverted; quality as for an input, without staleness); ``{}`` when
        the driver cannot read back (:attr:`reads_back` false). Never raises."""
        if not self.reads_back or not self.outputs:
            return {}
        names = self.outputs.keys()
        if not self._is_open:
            return dict.fromkeys(names, Sample(NAN, _BAD, Reason.NOT_OPEN, self.clock()))
        try:
            raws = self._read_back_raw(names, budget)
        except Exception as exc:
            reason, detail = self._classify(exc)
            self.stats.record_error(reason, f"{self.name}: read-back: {detail}")
            return dict.fromkeys(names, Sample(NAN, _BAD, reason, self.clock()))
        now = self.clock()
        out: dict[str, Sample] = {}
        for name, point in self.outputs.items():
            raw = raws.get(name)
            if raw is None:
                out[name] = Sample(NAN, _BAD, Reason.NO_DATA, now)
            elif type(raw) is PointFault:
                out[name] = Sample(NAN, _BAD, raw.reason, now)
            else:
                value, quality, reason = point.scaling.to_eu(raw.value)
                out[name] = Sample(NAN if quality is _BAD else value, quality, reason,
                                   raw.timestamp)
        return out

    def service(self) -> None:
        """Periodic work the scan grants the driver once per scan, after the write: heartbeat
        frames, on-change refreshes. The base does nothing; implementations override it and
        must never raise."""

    def last_samples(self) -> dict[str, Sample]:
        """The samples returned by the latest :meth:`read_inputs` (a copy)."""
        return dict(self._last)

    # ---- helpers for implementations --------------------------------------------------------
    def _classify(self, exc: BaseException) -> tuple[Reason, str]:
        reason = exc.reason if isinstance(exc, DriverError) else Reason.DRIVER_ERROR
        detail = f"{type(exc).__name__}: {exc}"
        return reason, detail

    def _all_bad(self, names: Iterable[str], reason: Reason, detail: str = "") -> dict[str, Sample]:
        self.stats.record_error(reason, f"{self.name}: {detail}" if detail else "")
        now = self.clock()
        bad = Sample(NAN, Quality.BAD, reason, now)
        out = dict.fromkeys(names, bad)
        for n in out:
            if n in self.inputs:
                self._last[n] = bad
        return out

    # ---- hooks ------------------------------------------------------------------------------
    def _open(self) -> None:  # noqa: B027 - optional hook
        """Acquire the link; must not block on a dead device."""

    def _close(self) -> None:  # noqa: B027 - optional hook
        """Release the link."""

    @abstractmethod
    def _read_raw(self, names: Iterable[str], budget: float | None) -> Mapping[str, Raw | float | PointFault | None]:
        """``{name: Raw | float | PointFault}`` for the inputs ``names`` (a float: acquired
        when the call began); a missing name (or ``None``) means ``NO_DATA``. The mapping is
        only read, and may hold other names."""

    def _read_back_raw(self, names: Iterable[str], budget: float | None) -> Mapping[str, Raw | PointFault]:
        """``{name: Raw | PointFault}``: the raw value the device holds for the outputs
        ``names`` (only with :attr:`reads_back`)."""
        raise NotImplementedError(f"{type(self).__name__} cannot read its outputs back")

    @abstractmethod
    def _write_raw(self, raws: Mapping[str, float], budget: float | None) -> Mapping[str, PointFault] | None:
        """Send ``{name: raw}`` (a mapping only read: the caller's own values when each is
        its raw value); return the faults of the points not written (or None)."""
