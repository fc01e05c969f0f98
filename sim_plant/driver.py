"""The ``sim`` driver kind: an in-process driver bound directly to a simulated device.

The quickest SIL runs. The driver honours the same rules as a field driver: raw values from the
device go through the point's scaling (so a simulated 4-20 mA transmitter below 3.6 mA is
``BAD`` sensor failure exactly as it would be over Modbus), staleness uses the driver's clock,
and nothing raises into the scan.

The device is any object with this duck-typed interface (:class:`~sim_plant.device.PlantDevice`
is one):

``advance_to(t: float) -> None``
    bring the simulated plant to time ``t`` (s, the driver's clock) with the last outputs held.
``read(names) -> dict[str, float | tuple[float, float] | None]``
    raw sensor values; ``None`` for a sensor that gives no value (a fault); a tuple
    ``(value, t)`` for a value acquired at time ``t`` (a frozen transmitter: its value ages
    and turns ``STALE`` after the point's ``max_age``).
``write(values: dict[str, float]) -> None``
    raw actuator values.

The device is advanced at each read, to the driver's clock: with the scan's virtual clock the
plant moves exactly one period per scan (lockstep); with the monotonic clock it follows real
time.

From a configuration section (:meth:`SimDriver.from_config`, the driver-kind protocol of
:mod:`drivers.registry`): ``{dt, seed, channels, inputs, outputs}``; the device keys are the
plant grammar's (:func:`sim_plant.catalog.device`), ``dt`` defaults to the scan period and
must divide it, and the points default to the channels' sensors (inputs) and actuators
(outputs). The driver then exposes its :class:`SimulatedPlant` as ``simulated_plant``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any, ClassVar

from drivers.base import (AnalogInput, AnalogOutput, ConfigKeyError, Driver, DriverContext,
                          PointFault)
from drivers.point_config import ConfigModel, InputMixin, OutputMixin, PointSchema, suggest
from drivers.scaling import scaling_from_config
from runtime.scenario_format import ScenarioEvent, schedule
from sim_plant import catalog
from sim_plant.device import PlantDevice

__all__ = ["SimDriver", "SimDriverSchema", "SimInputSchema", "SimOutputSchema", "SimulatedPlant"]


# ------------------------------------------------------------------------------ schema
class SimInputSchema(PointSchema, InputMixin):
    """An input: the sensor signal ``name`` of one of the driver's channels."""


class SimOutputSchema(PointSchema, OutputMixin):
    """An output: the actuator signal ``name`` of one of the driver's channels."""


class SimDriverSchema(ConfigModel):
    """The ``sim`` section without ``kind``. ``dt``, ``seed`` and ``channels`` are the plant
    grammar's (:func:`sim_plant.catalog.device` checks them, at their keys)."""

    dt: Any = None
    seed: Any = 0
    channels: Any
    inputs: list[SimInputSchema] | None = None
    outputs: list[SimOutputSchema] | None = None


# ----------------------------------------------------------------------- plant handle
class SimulatedPlant:
    """The :class:`~sim_plant.device.PlantDevice` of one sim driver (``device``) and the calls
    that schedule changes on it at a simulated time ``t`` (s since the run's start), applied at
    the start of the device's first internal step at or after ``t``. ``sensors``/
    ``actuators``: its signal names. ``fresh()``: the same plant on a new device (never run),
    to try scenario events on; ``schedule(events)``: a scenario's device events on it."""

    def __init__(self, name: str, device: PlantDevice,
                 rebuild: Callable[[], PlantDevice] | None = None) -> None:
        self.name = name
        self.device = device
        self._rebuild = rebuild
        self.sensors = [c.y for c in device.channels]
        self.actuators = list(dict.fromkeys(c.u for c in device.channels))

    def fresh(self) -> SimulatedPlant:
        if self._rebuild is None:
            raise ValueError(f"sim driver {self.name!r}: its device cannot be rebuilt")
        return SimulatedPlant(self.name, self._rebuild(), self._rebuild)

    def schedule(self, events: Iterable[ScenarioEvent], source: str = "<scenario>") -> None:
        """Schedule the device events ``events`` of a scenario at their times (s), all checked
        first (:func:`runtime.scenario_format.schedule`: a
        :class:`~runtime.scenario_format.ScenarioError` with the index of the event that does
        not fit; nothing is scheduled then)."""
        schedule(events, self.device, source)

    def load(self, t: float, sensor: str, value: float) -> None:
        """Load level ``value`` (actuator units, absolute) at the input of the plant behind
        ``sensor``, from ``t`` on."""
        dev = self.device
        dev._row(sensor)           # ValueError for an unknown sensor, now
        dev.at(t, lambda: dev.set_load(sensor, value))


# ------------------------------------------------------------------------------ driver
class SimDriver(Driver):
    """Driver for a simulated device (see the module docstring).

    Args:
        device: the simulated device.
        inputs, outputs: points, as for every driver; point names are the device's signal
            names.
        name, clock: as for every driver.
    """

    kind = "sim"
    config_schema: ClassVar[type[ConfigModel] | None] = SimDriverSchema

    def __init__(self, device: Any, inputs: Iterable[AnalogInput] = (),
                 outputs: Iterable[AnalogOutput] = (), **kw: Any) -> None:
        for attr in ("advance_to", "read", "write"):
            if not callable(getattr(device, attr, None)):
                raise ValueError(f"simulated device {device!r} has no {attr}() method")
        super().__init__(inputs, outputs, **kw)
        self.device = device
        self.simulated_plant: SimulatedPlant | None = None

    @classmethod
    def from_config(cls, section: Mapping[str, Any], *, name: str, clock: Callable[[], float],
                    context: DriverContext) -> SimDriver:
        """Build (not open) from the section as :class:`SimDriverSchema` validated it;
        :class:`~drivers.base.ConfigKeyError` at the failing key otherwise."""
        dev_spec = {k: section[k] for k in catalog.DEVICE_KEYS if k in section}

        def rebuild() -> PlantDevice:
            return catalog.device(dev_spec, context.scan_period)

        device = rebuild()
        ratio = context.scan_period / device.dt
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
            raise ConfigKeyError(("dt",), f"must divide the scan period {context.scan_period:g} s "
                                          f"(got {device.dt:g} s)")
        sensors = {c.y: i for i, c in enumerate(device.channels)}
        sensors.update({c.load_sensor: i for i, c in enumerate(device.channels)
                        if c.load_sensor is not None})
        actuators: dict[str, int] = {}
        for i, c in enumerate(device.channels):
            actuators.setdefault(c.u, i)
        ins = [_point(AnalogInput, "inputs", i, p, sensors, "sensor")
               for i, p in enumerate(section.get("inputs") or ())] \
            if section.get("inputs") is not None else \
            [_default(AnalogInput, n, i, "sensor") for n, i in sensors.items()]
        outs = [_point(AnalogOutput, "outputs", i, p, actuators, "actuator")
                for i, p in enumerate(section.get("outputs") or ())] \
            if section.get("outputs") is not None else \
            [_default(AnalogOutput, n, i, "actuator") for n, i in actuators.items()]
        for direction, points in (("inputs", ins), ("outputs", outs)):
            seen: set[str] = set()
            for i, p in enumerate(points):
                if p.name in seen:
                    raise ConfigKeyError((direction, i, "name"), f"point {p.name!r} is listed "
                                                                 "twice")
                seen.add(p.name)
        drv = cls(device, ins, outs, name=name, clock=clock)
        drv.simulated_plant = SimulatedPlant(name, device, rebuild)
        return drv

    def _read_raw(self, names: Iterable[str], budget: float | None) -> Mapping[str, Any]:
        # the device's own {name: float | (value, t) | None}: the base reads a float as acquired
        # at the clock's reading before this call, the time the device is advanced to here
        self.device.advance_to(self.clock())
        self.stats.requests += 1
        return self.device.read(names)

    def _write_raw(self, raws: Mapping[str, float], budget: float | None) -> Mapping[str, PointFault]:
        self.device.write(raws)             # read only: it may be the scan's output image
        self.stats.requests += 1
        return {}


def _default(cls: type, signal: str, channel: int, key: str) -> Any:
    """The point of a channel's signal when the section lists none."""
    try:
        return cls(signal)
    except ValueError as exc:
        raise ConfigKeyError(("channels", channel, key), str(exc)) from None


def _point(cls: type, direction: str, i: int, p: Mapping[str, Any],
           signals: Mapping[str, int], what: str) -> Any:
    """A listed point: a signal of the channels, its scaling checked."""
    path = (direction, i)
    if p["name"] not in signals:
        raise ConfigKeyError(path + ("name",), f"{p['name']!r} is not the {what} of any channel "
                             f"of this driver{suggest(p['name'], signals)} ({what}s: "
                             f"{', '.join(signals)})")
    try:
        scaling = scaling_from_config(p.get("scaling"))
    except ValueError as exc:
        raise ConfigKeyError(path + ("scaling",), str(exc)) from None
    extra = ((p.get("max_age"),) if cls is AnalogInput
             else (p.get("safe_value"), p.get("on_stop", "safe")))
    try:
        return cls(p["name"], scaling, p.get("unit", ""), *extra)
    except ValueError as exc:
        raise ConfigKeyError(path + ("name",), str(exc)) from None
