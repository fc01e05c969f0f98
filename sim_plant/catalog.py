"""The one plant grammar: plants, actuators, sensors, channels and devices from config mappings.

The in-process ``sim`` driver (:mod:`sim_plant.driver`) and the simulator's SPEC files
(:mod:`sim_plant.cli`) read their plants with these functions only.

``plant(spec)`` accepts a name (``"eq36"``), a mapping ``{name: ..., <parameters>}``, or one
of the two nameless linear forms: ``{num, den, dead_time}`` (``tf``) and ``{gain,
time_constants, dead_time, integrator}`` (``lags``):

==================  ==========================================================================
name                parameters (units)
==================  ==========================================================================
``eq36``            the paper's eq 36 (case 4.1); optional ``dead_time`` (s) to model an error
``eq38``            eq 38 (case 4.2); optional ``dead_time``
``eq40``            eq 40 (case 4.3, integrating); optional ``dead_time``
``foptd``           ``gain``, ``tau`` (s, > 0), ``dead_time`` (s, >= 0; default 0)
``ifoptd``          ``gain`` (per s), ``tau``, ``dead_time``: ``K e^{-theta s}/(s (tau s + 1))``
``lags``            ``gain``, ``time_constants`` (list, s), ``dead_time``, ``integrator``
``tf``              ``num``, ``den`` (highest power first), ``dead_time``
``mixing_tank``     ``flow`` (kg/s, total outlet flow at the operating point, default 2),
                    ``temperature`` (degC, outlet temperature there, default 50), and any of
                    ``tank_mass``, ``pipe_mass`` (kg), ``hot_temp``, ``cold_temp`` (degC),
                    ``hot_flow_max`` (kg/s at 100 %), ``max_step`` (s);
                    see :class:`sim_plant.nonlinear.MixingTank`
``cstr``            any field of :class:`sim_plant.nonlinear.CSTR`
==================  ==========================================================================

Every refusal is a :class:`drivers.base.ConfigKeyError` whose ``path`` is the failing key
relative to the mapping the function was given (``("time_constants", 1)``; ``()`` for the
mapping itself; a missing key's path names the key, the mapping holds it). An unknown key gets
a close-match suggestion, else the list of the keys there; its message starts with
``unknown key`` (the validator marks such errors at the key, others at the value).

``device(spec)`` checks what only the simulation can tell: a linear plant's dead time is at
most :data:`runtime.models.MAX_DEAD_TIME_SAMPLES` steps of ``dt``, and every plant is
simulated once at ``dt`` (a nonlinear one from ``u0``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import fields
from typing import Any

from drivers.base import ConfigKeyError
from drivers.point_config import suggest
from drivers.scaling import scaling_from_config
from runtime.models import MAX_DEAD_TIME_SAMPLES
from sim_plant.actuators import Actuator
from sim_plant.device import Channel, PlantDevice, StepLoads
from sim_plant.nonlinear import CSTR, MixingTank, mixing_tank
from sim_plant.plants import PAPER_PLANTS, LTIPlant, TransferFunction, lags
from sim_plant.sensors import Sensor, Transmitter

__all__ = ["CHANNEL_KEYS", "DEVICE_KEYS", "PLANTS", "actuator", "channel", "device",
           "plant", "sensor"]


# ------------------------------------------------------------------------------- checks
def _show(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if v is None:
        return "nothing (null)"
    if isinstance(v, Mapping):
        return "a mapping"
    if isinstance(v, (list, tuple)):
        return "a list"
    return repr(v) if isinstance(v, str) else f"{v:g}" if isinstance(v, float) else str(v)


def _mapping(v: Any, what: str, path: tuple = ()) -> Mapping[str, Any]:
    if not isinstance(v, Mapping):
        raise ConfigKeyError(path, f"{what} must be a mapping (got {_show(v)})")
    return v


def _keys(spec: Mapping[str, Any], what: str, allowed: Sequence[str],
          required: Sequence[str] = (), hints: Mapping[str, str] | None = None) -> None:
    """Unknown keys of ``spec`` first (at the key), then missing required ones."""
    for k in spec:
        if k not in allowed:
            hint = suggest(k, allowed) or (hints or {}).get(k, "")
            raise ConfigKeyError((k,), "unknown key"
                                 + (hint or f"; keys of {what}: {', '.join(allowed) or 'none'}"))
    for k in required:
        if k not in spec:
            raise ConfigKeyError((k,), f"required key of {what} is missing")


def _num(v: Any, key: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigKeyError(_path(key), f"must be a number (got {_show(v)})")
    if not math.isfinite(v):
        raise ConfigKeyError(_path(key), f"must be a finite number (got {v})")
    return float(v)


def _nums(v: Any, key: str) -> list[float]:
    if not isinstance(v, (list, tuple)):
        raise ConfigKeyError((key,), f"must be a list of numbers (got {_show(v)})")
    return [_num(x, (key, i)) for i, x in enumerate(v)]


def _bool(v: Any, key: str) -> bool:
    if not isinstance(v, bool):
        raise ConfigKeyError((key,), f"must be true or false (got {_show(v)})")
    return v


def _path(key: Any) -> tuple:
    return key if isinstance(key, tuple) else (key,)


def _positive(v: float, key: str, unit: str = " (s)") -> float:
    if not v > 0:
        raise ConfigKeyError((key,), f"must be > 0{unit} (got {v:g})")
    return v


def _nonneg(v: float, key: str) -> float:
    if not v >= 0:
        raise ConfigKeyError((key,), f"must be >= 0 (s) (got {v:g})")
    return v


def _nonzero(v: float, key: str) -> float:
    if v == 0:
        raise ConfigKeyError((key,), "must be != 0 (got 0): the gain's sign sets the direction "
                                     "of action")
    return v


def _refused(exc: Exception, spec: Mapping[str, Any], what: str) -> ConfigKeyError:
    """A model constructor's ``ValueError`` at the key its message starts with (or names as
    ``<key> must``), else at the mapping."""
    msg = str(exc)
    for k in spec:
        if re.match(rf"^{re.escape(str(k))}\b", msg) or re.search(rf"\b{re.escape(str(k))} must",
                                                                   msg):
            return ConfigKeyError((k,), re.sub(rf"^{re.escape(str(k))}\s+", "", msg))
    return ConfigKeyError((), f"{what}: {msg}")


# ------------------------------------------------------------------------------- plants
def _paper(name: str) -> Callable[..., TransferFunction]:
    def build(dead_time: Any = None) -> TransferFunction:
        tf = PAPER_PLANTS[name]
        if dead_time is None:
            return tf
        return TransferFunction(tf.num, tf.den, _nonneg(_num(dead_time, "dead_time"), "dead_time"))
    return build


def _lags_like(integrator: bool) -> Callable[..., TransferFunction]:
    def build(gain: Any, tau: Any, dead_time: Any = 0.0) -> TransferFunction:
        g = _nonzero(_num(gain, "gain"), "gain")
        t = _positive(_num(tau, "tau"), "tau")
        d = _nonneg(_num(dead_time, "dead_time"), "dead_time")
        return lags(g, [t], d, integrator=integrator)
    return build


def _lags(gain: Any, time_constants: Any = (), dead_time: Any = 0.0,
          integrator: Any = False) -> TransferFunction:
    g = _nonzero(_num(gain, "gain"), "gain")
    ts = _nums(time_constants, "time_constants")
    for i, t in enumerate(ts):
        if not t > 0:
            raise ConfigKeyError(("time_constants", i), f"must be > 0 (s) (got {t:g})")
    d = _nonneg(_num(dead_time, "dead_time"), "dead_time")
    if not ts and not _bool(integrator, "integrator"):
        raise ConfigKeyError((), "give time_constants or integrator: true (a pure gain has no "
                                 "dynamics)")
    return lags(g, ts, d, integrator=_bool(integrator, "integrator"))


def _tf(num: Any, den: Any, dead_time: Any = 0.0) -> TransferFunction:
    n, d = _nums(num, "num"), _nums(den, "den")
    if not n:
        raise ConfigKeyError(("num",), "needs at least 1 coefficient")
    if not d or d[0] == 0:
        raise ConfigKeyError(("den",), "needs a leading coefficient != 0 (highest power first)")
    while len(n) > 1 and n[0] == 0:
        n = n[1:]
    if len(n) >= len(d):
        raise ConfigKeyError(("num",), "the plant must be strictly proper: fewer num than den "
                                       f"coefficients (got {len(n)} and {len(d)})")
    return TransferFunction(tuple(n), tuple(d), _nonneg(_num(dead_time, "dead_time"), "dead_time"))


def _numbers_into(make: Callable[..., Any], what: str) -> Callable[..., Any]:
    def build(**kw: Any) -> Any:
        values = {k: _num(v, k) for k, v in kw.items()}
        try:
            return make(**values)
        except (ValueError, ArithmeticError) as exc:
            raise _refused(exc, values, what) from None
    return build


_MIXING_KEYS = ("flow", "temperature") + tuple(
    f.name for f in fields(MixingTank) if f.name not in ("cold_flow", "u0"))

#: name -> (builder, keys, required keys)
PLANTS: dict[str, tuple[Callable[..., Any], tuple[str, ...], tuple[str, ...]]] = {
    "eq36": (_paper("eq36"), ("dead_time",), ()),
    "eq38": (_paper("eq38"), ("dead_time",), ()),
    "eq40": (_paper("eq40"), ("dead_time",), ()),
    "foptd": (_lags_like(False), ("gain", "tau", "dead_time"), ("gain", "tau")),
    "ifoptd": (_lags_like(True), ("gain", "tau", "dead_time"), ("gain", "tau")),
    "lags": (_lags, ("gain", "time_constants", "dead_time", "integrator"), ("gain",)),
    "tf": (_tf, ("num", "den", "dead_time"), ("num", "den")),
    "mixing_tank": (_numbers_into(mixing_tank, "mixing_tank"), _MIXING_KEYS, ()),
    "cstr": (_numbers_into(CSTR, "cstr"), tuple(f.name for f in fields(CSTR)), ()),
}

_SHAPES = "or a mapping with num/den (tf) or gain/time_constants (lags)"
_LAGS_HINTS = {"tau": " (lags take time_constants: [TAU, ...]; a first-order lag by name is "
                      "{name: foptd, gain, tau, dead_time})"}


def plant(spec: Any) -> Any:
    """A plant from its name or mapping (see the module docstring)."""
    names = list(PLANTS)
    if isinstance(spec, str):
        if spec not in PLANTS:
            raise ConfigKeyError((), f"unknown plant {spec!r}{suggest(spec, names)}; plants: "
                                     f"{', '.join(names)}, {_SHAPES}")
        spec = {"name": spec}
    if not isinstance(spec, Mapping):
        raise ConfigKeyError((), f"must be a plant name or a mapping (got {_show(spec)})")
    params = dict(spec)
    name = params.pop("name", None)
    if "name" not in spec:
        if "num" in spec or "den" in spec:
            name = "tf"
        elif "gain" in spec:
            name = "lags"
        else:
            raise ConfigKeyError((), f"a plant mapping needs 'name' (one of {', '.join(names)}), "
                                     "'num' and 'den', or 'gain' and 'time_constants'")
    if not isinstance(name, str) or name not in PLANTS:
        raise ConfigKeyError(("name",), f"unknown plant {name!r}{suggest(name, names)}; plants: "
                                        f"{', '.join(names)}")
    build, allowed, required = PLANTS[name]
    _keys(params, f"plant {name}", allowed, required, _LAGS_HINTS if name == "lags" else None)
    return build(**params)


# ------------------------------------------------------------------ actuators, sensors
_ACTUATOR_KEYS = ("low", "high", "rate", "stiction", "slip_jump", "dead_band", "tau", "scaling")


def actuator(spec: Any) -> Actuator | None:
    """An :class:`Actuator` from ``{low, high, rate, stiction, slip_jump, dead_band, tau,
    scaling}`` (EU, EU/s, s; ``scaling`` as in :func:`drivers.scaling.scaling_from_config`);
    ``None`` -> ``None``."""
    if spec is None:
        return None
    _keys(_mapping(spec, "actuator_model"), "actuator_model", _ACTUATOR_KEYS)
    kw: dict[str, Any] = {}
    for k, v in spec.items():
        if k != "scaling":
            kw[k] = _num(v, k)
            continue
        try:
            kw[k] = scaling_from_config(v)
        except ValueError as exc:
            raise ConfigKeyError(("scaling",) + tuple(getattr(exc, "path", ())), str(exc)) from None
    try:
        return Actuator(**kw)
    except ValueError as exc:
        raise _refused(exc, spec, "actuator_model") from None


_SENSOR_KEYS = ("tau", "noise_std", "noise", "quantum", "transmitter")
_TX_KEYS = ("eu", "raw", "fail_low_ma", "fail_high_ma", "raw_integer")


def _transmitter(spec: Any) -> Transmitter:
    _keys(_mapping(spec, "transmitter"), "transmitter", _TX_KEYS, ("eu",))
    kw: dict[str, Any] = {}
    for k, v in spec.items():
        if k in ("eu", "raw"):
            pair = _nums(v, k)
            if len(pair) != 2:
                raise ConfigKeyError((k,), f"must be a pair [at 4 mA, at 20 mA] (got {len(pair)} "
                                           "numbers)")
            kw.update({"eu_min": pair[0], "eu_max": pair[1]} if k == "eu"
                      else {"raw_at_4ma": pair[0], "raw_at_20ma": pair[1]})
        elif k == "raw_integer":
            kw[k] = _bool(v, k)
        else:
            kw[k] = _num(v, k)
    try:
        return Transmitter(**kw)
    except ValueError as exc:
        raise _refused(exc, spec, "transmitter") from None


def sensor(spec: Any) -> Sensor | None:
    """A :class:`Sensor` from ``{tau, noise_std, noise, quantum, transmitter}`` with
    ``transmitter: {eu: [at 4 mA, at 20 mA], raw: [raw at 4 mA, raw at 20 mA], fail_low_ma,
    fail_high_ma, raw_integer}``; ``None`` -> ``None``."""
    if spec is None:
        return None
    _keys(_mapping(spec, "sensor_model"), "sensor_model", _SENSOR_KEYS)
    kw: dict[str, Any] = {}
    for k, v in spec.items():
        if k == "noise":
            kw[k] = _bool(v, k)
        elif k == "transmitter":
            try:
                kw[k] = _transmitter(v)
            except ConfigKeyError as exc:
                raise exc.within("transmitter") from None
        else:
            kw[k] = _num(v, k)
    try:
        return Sensor(**kw)
    except ValueError as exc:
        raise _refused(exc, spec, "sensor_model") from None


# ----------------------------------------------------------------- channels, devices
def _loads(spec: Any) -> StepLoads:
    if not isinstance(spec, (list, tuple)):
        raise ConfigKeyError((), f"must be a list of [t, value] pairs (got {_show(spec)})")
    steps = []
    for i, step in enumerate(spec):
        if not isinstance(step, (list, tuple)) or len(step) != 2:
            raise ConfigKeyError((i,), f"must be a pair [t, value] (got {_show(step)})")
        at, v = _num(step[0], (i, 0)), _num(step[1], (i, 1))
        if at < 0:
            raise ConfigKeyError((i, 0), f"must be >= 0 (s) (got {at:g})")
        steps.append((at, v))
    return StepLoads(steps)


CHANNEL_KEYS = ("plant", "actuator", "sensor", "u0", "y0", "actuator_model", "sensor_model",
                "loads", "load_sensor", "adds_to")


def channel(spec: Any) -> Channel:
    """A :class:`Channel` from ``{plant, actuator: <signal name>, sensor: <signal name>, u0,
    y0, actuator_model: {...}, sensor_model: {...}, loads: [[t, value], ...], load_sensor:
    <signal name>}`` (``u0``, ``y0``, loads: EU; ``loads``: load steps at the plant input,
    summed from their time on; ``load_sensor``: a signal that measures the load, for a
    feedforward; ``adds_to``: another channel's sensor to which this linear plant's response
    is added, a second input of that process)."""
    _keys(_mapping(spec, "a channel"), "a channel", CHANNEL_KEYS, ("plant", "actuator", "sensor"))
    for k in ("actuator", "sensor"):
        if not isinstance(spec[k], str) or not spec[k]:
            raise ConfigKeyError((k,), f"must be a signal name (got {_show(spec[k])})")
    if spec["actuator"] == spec["sensor"]:
        raise ConfigKeyError(("sensor",), "sensor and actuator must be different signals")
    load_sensor = spec.get("load_sensor")
    if load_sensor is not None:
        if not isinstance(load_sensor, str) or not load_sensor:
            raise ConfigKeyError(("load_sensor",), f"must be a signal name (got {_show(load_sensor)})")
        if load_sensor in (spec["actuator"], spec["sensor"]):
            raise ConfigKeyError(("load_sensor",), "must differ from the channel's sensor and "
                                                   "actuator")
    adds_to = spec.get("adds_to")
    if adds_to is not None and (not isinstance(adds_to, str) or not adds_to
                                or adds_to == spec["sensor"]):
        raise ConfigKeyError(("adds_to",), "must be another channel's sensor signal (got "
                                           f"{_show(adds_to)})")
    parts: dict[str, Any] = {}
    for key, make in (("plant", plant), ("actuator_model", actuator),
                      ("sensor_model", sensor), ("loads", _loads)):
        try:
            parts[key] = make(spec[key]) if key in spec else None
        except ConfigKeyError as exc:
            raise exc.within(key) from None
    u0 = spec.get("u0")
    return Channel(parts["plant"], spec["actuator"], spec["sensor"],
                   None if u0 is None else _num(u0, "u0"), _num(spec.get("y0", 0.0), "y0"),
                   parts["loads"], actuator=parts["actuator_model"], sensor=parts["sensor_model"],
                   load_sensor=load_sensor, adds_to=adds_to)


def _simulate_once(ch: Channel, dt: float) -> None:
    """Build the channel's simulation at ``dt`` (what the device will do), errors placed in
    the channel."""
    p = ch.plant
    if isinstance(p, TransferFunction):
        samples = p.dead_time / dt
        if not samples <= MAX_DEAD_TIME_SAMPLES:
            raise ConfigKeyError(("plant",), f"dead time {p.dead_time:g} s is {samples:.6g} "
                                             f"samples of dt {dt:g} s; the simulation holds it "
                                             f"sample by sample, at most {MAX_DEAD_TIME_SAMPLES}")
    try:
        if isinstance(p, TransferFunction):
            LTIPlant(p, dt)
        else:
            p.simulator(dt, ch.u0 if ch.u0 is not None else p.u0)
    except (ValueError, ArithmeticError) as exc:
        # a plant that fails at its starting point or its step
        raise ConfigKeyError(("u0",) if ch.u0 is not None else ("plant",),
                             f"cannot simulate this plant: {exc}") from None
    except Exception as exc:        # scipy on a degenerate denominator
        raise ConfigKeyError(("plant",), f"cannot simulate this plant: "
                                         f"{type(exc).__name__}: {exc}") from None


DEVICE_KEYS = ("dt", "seed", "channels")


def device(spec: Any, default_dt: float | None = None) -> PlantDevice:
    """A :class:`PlantDevice` from ``{dt (s, default ``default_dt``), seed (int >= 0, of the
    sensors' noise), channels: [<channel>, ...]}``; every channel simulated once at ``dt``."""
    _keys(_mapping(spec, "device"), "device", DEVICE_KEYS)
    dt = spec.get("dt", default_dt)
    if dt is None:
        raise ConfigKeyError(("dt",), "required key is missing (the internal step, s; it "
                                      "defaults to the lockstep or scan period)")
    dt = _positive(_num(dt, "dt"), "dt")
    seed = spec.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigKeyError(("seed",), f"must be an integer >= 0 (got {_show(seed)})")
    raw = spec.get("channels")
    if not isinstance(raw, list) or not raw:
        raise ConfigKeyError(("channels",), "must be a non-empty list of channels (got "
                                            f"{_show(raw)})")
    channels: list[Channel] = []
    sensors: dict[str, int] = {}
    for i, c in enumerate(raw):
        try:
            ch = channel(c)
            if ch.y in sensors:
                raise ConfigKeyError(("sensor",), f"sensor {ch.y!r} is already the sensor of "
                                                  f"channels[{sensors[ch.y]}]")
            _simulate_once(ch, dt)
        except ConfigKeyError as exc:
            raise exc.within("channels", i) from None
        sensors[ch.y] = i
        channels.append(ch)
    try:            # shared actuators must agree (u0, model)
        return PlantDevice(channels, dt, seed)
    except ValueError as exc:
        raise ConfigKeyError(("channels",), str(exc)) from None
