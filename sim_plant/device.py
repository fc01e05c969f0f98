"""A simulated device: plants wired to named actuator and sensor signals.

Each :class:`Channel` is one SISO plant between an actuator signal and a sensor signal:

* a linear plant (any :class:`~sim_plant.plants.TransferFunction`), in absolute engineering
  units around an operating point: ``y = y0 + G(s) (u - u0 + load)`` (``u0`` defaults to 0);
* or a nonlinear plant (:mod:`sim_plant.nonlinear`, anything with ``simulator(dt, u0)`` and a
  nominal ``u0``) in absolute units: ``y = y0 + plant(u + load)``, starting at the steady state
  of ``u0`` (default: the plant's own ``u0``); ``y0`` is an output offset, normally 0.

Optionally around the plant: an :class:`~sim_plant.actuators.Actuator` on the actuator signal
(limits, stiction/dead band, rate limit, lag, raw-command decoding) and a
:class:`~sim_plant.sensors.Sensor` on the sensor signal (lag, seeded noise, quantization,
4-20 mA transmitter). Without them the device behaves as a bare plant: the value written is the
plant input, the plant output is the value read.

The device advances in fixed internal steps ``dt`` (exact ZOH of the held actuator values),
counted as integers so that ``advance_to(k*T)`` lands on the same step for the same ``k`` in
every run. Per step, in order: scheduled events due at the step's start, actuators, plants (with
their loads at the step's start), sensors.

It implements the duck-typed device interface of :class:`sim_plant.driver.SimDriver`:
``advance_to(t)``, ``read(names)``, ``write(values)``; the serving side (Modbus, CAN) uses the
same three calls, plus :meth:`PlantDevice.transport_faults`.

Scheduling (used by the scenarios, :mod:`runtime.scenario_format`, through
:meth:`PlantDevice.plan`; times in s since the time origin, the first
``advance_to``): :meth:`PlantDevice.at` runs a callback at the start of the first internal step
at or after the time (step index ``ceil(t/dt)``), so events land on the same step in every run
whatever the read pattern. Loads, load inputs, noise switches and faults are all applied this
way, hence a device with a scenario is a deterministic function of its writes and the time.

Determinism: sensor ``i`` (the channel's index) draws its noise from
``numpy.random.default_rng([seed, i])``, one sample per internal step.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.point_config import suggest
from sim_plant.actuators import Actuator, ActuatorState
from sim_plant.faults import InjectedFault, SensorFaults, make_fault
from sim_plant.plants import LTIPlant, TransferFunction
from sim_plant.sensors import Sensor, SensorState

__all__ = ["Channel", "PlantDevice", "StepLoads"]


@dataclass
class Channel:
    """One plant between actuator ``u`` and sensor ``y`` (signal names).

    ``u0``/``y0``: operating point (engineering units); for a nonlinear plant ``u0`` is where it
    starts (default its own nominal ``u0``) and ``y0`` an output offset. ``load(t)``: load
    disturbance at the plant input (actuator units) as a function of simulated time (s).
    ``actuator``/``sensor``: optional models of the final element and the measuring chain.
    ``load_sensor``: a signal that measures the load at the plant input (the scenario's
    ``load`` level plus ``load(t)``, actuator units, ideal: no lag, no noise), for a
    feedforward. ``adds_to``: another channel's sensor signal to which this plant's response
    (its output less its operating point ``y0``) is added: a second input of that process
    (heating and cooling of one temperature, two valves on one flow); the channel's own
    sensor ``y`` still reads this plant alone.
    """

    plant: Any
    u: str
    y: str
    u0: float | None = None
    y0: float = 0.0
    load: Callable[[float], float] | None = None
    actuator: Actuator | None = None
    sensor: Sensor | None = None
    load_sensor: str | None = None
    adds_to: str | None = None


class StepLoads:
    """A load disturbance made of steps: ``load(t) = sum(value for at, value in steps if t >=
    at)`` (actuator units, at the plant input; t in s of simulated time)."""

    def __init__(self, steps: Iterable[tuple[float, float]]):
        self.steps = sorted((float(at), float(v)) for at, v in steps)

    def __call__(self, t: float) -> float:
        total = 0.0
        for at, v in self.steps:
            if t >= at:
                total += v
        return total


class _Row:
    """Per-channel simulation state (internal)."""

    __slots__ = ("channel", "u", "sim", "u_sub", "y_add", "sensor", "level", "load", "addends")

    def __init__(self, channel, sim, u_sub, y_add, sensor):
        self.channel = channel
        self.u = channel.u        # its actuator signal
        self.sim = sim
        self.u_sub = u_sub
        self.y_add = y_add
        self.sensor: SensorState | None = sensor
        self.level = 0.0          # scenario load level (actuator units)
        self.load = channel.load
        self.addends: list[_Row] = []       # channels whose response adds to this output

    def y(self) -> float:
        y = self.y_add + self.sim.y
        for a in self.addends:          # linear plants: sim.y is the response (deviation)
            y += a.sim.y
        return y


class PlantDevice:
    """Simulated plants behind named signals.

    Args:
        channels: the plants.
        dt: internal step (s); the scan period, or a divisor of it, for lockstep runs.
        seed: seed of the sensors' noise generators.
    """

    def __init__(self, channels: Iterable[Channel], dt: float, seed: int = 0):
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be > 0, got {dt!r}")
        self.dt = float(dt)
        self.seed = int(seed)
        self.channels = list(channels)
        names = [c.y for c in self.channels] + [c.load_sensor for c in self.channels
                                                if c.load_sensor is not None]
        if len(set(names)) != len(names):
            raise ValueError("sensor signal names (load sensors included) must be unique")
        self._u: dict[str, float] = {}       # last raw command per actuator signal
        self._pos: dict[str, float] = {}     # plant input per actuator signal (EU)
        self._acts: dict[str, ActuatorState] = {}
        self._act_models: dict[str, Actuator] = {}
        self._rows: list[_Row] = []
        self._plants: list[Any] = []
        for i, c in enumerate(self.channels):
            if isinstance(c.plant, TransferFunction):
                u0 = 0.0 if c.u0 is None else float(c.u0)
                sim: Any = LTIPlant(c.plant, self.dt)
                u_sub = u0
            elif callable(getattr(c.plant, "simulator", None)):
                u0 = float(c.plant.u0) if c.u0 is None else float(c.u0)
                sim = c.plant.simulator(self.dt, u0)
                u_sub = 0.0
            else:
                raise ValueError(f"channel {c.y!r}: plant must be a TransferFunction or have a "
                                 f"simulator(dt, u0) method, got {c.plant!r}")
            self._plants.append(sim)
            if c.u in self._pos and c.u0 is not None and self._pos[c.u] != u0:
                raise ValueError(f"actuator {c.u!r}: channels give different u0")
            self._pos.setdefault(c.u, u0)
            if c.actuator is not None:
                if c.u in self._act_models and self._act_models[c.u] is not c.actuator:
                    raise ValueError(f"actuator {c.u!r}: channels give different actuators")
                self._act_models[c.u] = c.actuator
            sens = None
            if c.sensor is not None:
                rng = np.random.default_rng([self.seed, i]) if c.sensor.noise_std > 0 else None
                sens = c.sensor.state(c.y0 + sim.y, self.dt, rng)
            self._rows.append(_Row(c, sim, u_sub, float(c.y0), sens))
        for name, model in self._act_models.items():
            st = model.state(self._pos[name], self.dt)
            self._acts[name] = st
            self._pos[name] = st.position
        for name, p in self._pos.items():
            act = self._act_models.get(name)
            self._u[name] = act.scaling.to_raw(p)[0] if act is not None and act.scaling else p
        self._by_y = {r.channel.y: r for r in self._rows}
        for r in self._rows:
            target = r.channel.adds_to
            if target is not None:
                if target not in self._by_y or target == r.channel.y:
                    raise ValueError(f"channel {r.channel.y!r}: adds_to {target!r} is not "
                                     "another channel's sensor")
                if not isinstance(r.channel.plant, TransferFunction):
                    raise ValueError(f"channel {r.channel.y!r}: adds_to needs a linear plant")
                if self._by_y[target].channel.adds_to is not None:
                    raise ValueError(f"channel {r.channel.y!r}: adds_to {target!r}, a channel "
                                     "that adds to another itself")
                self._by_y[target].addends.append(r)
        self._miso = any(r.addends for r in self._rows)
        self._by_load = {r.channel.load_sensor: r for r in self._rows
                         if r.channel.load_sensor is not None}
        self._faults: dict[str, SensorFaults] = {}
        self._transport: list[InjectedFault] = []
        self._stuck: dict[str, float] = {}     # stuck actuators without a model
        self._act_fault: dict[str, InjectedFault] = {}  # the stuck fault now active per actuator
        self._events: list[tuple[int, int, Callable[[], None]]] = []
        self._seq = 0
        self.steps = 0
        self.origin: float | None = None

    # -- time ------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulated time (s) since the first :meth:`advance_to`."""
        return self.steps * self.dt

    @property
    def clock(self) -> float:
        """The current time on the caller's clock (``origin + t``; ``t`` before the first
        :meth:`advance_to`)."""
        return (self.origin or 0.0) + self.steps * self.dt

    def advance_to(self, t: float) -> None:
        """Advance to clock time ``t`` (s); the first call sets the time origin (the plant
        starts at rest, at its operating point, when it is first read)."""
        if self.origin is None:
            self.origin = t
        target = math.floor((t - self.origin) / self.dt + 1e-9)
        events = self._events
        while self.steps < target:
            if events and events[0][0] <= self.steps:
                self._run_due()
            self._step()
            self.steps += 1
        if events and events[0][0] <= self.steps:
            self._run_due()

    def _step(self) -> None:
        pos = self._pos
        if self._acts:
            u = self._u
            for name, act in self._acts.items():
                pos[name] = act.step(u[name])
        t_step = self.steps * self.dt
        for r in self._rows:
            load = r.level
            if r.load is not None:
                load += r.load(t_step)
            sim = r.sim
            sim.step(pos[r.u] - r.u_sub, load)
            if r.sensor is not None and not self._miso:
                r.sensor.step(r.y_add + sim.y)
        if self._miso:                  # every plant stepped first: sums of this step
            for r in self._rows:
                if r.sensor is not None:
                    r.sensor.step(r.y())

    # -- I/O -------------------------------------------------------------------------------
    def units(self) -> dict[str, str]:
        """Per sensor and actuator signal, what :meth:`read` gives / :meth:`write` takes:
        ``"raw"`` (a sensor with a transmitter, an actuator whose model has a ``scaling``) or
        ``"eu"``."""
        out = {n: "raw" if r.sensor is not None and r.sensor.sensor.transmitter is not None else "eu"
               for n, r in self._by_y.items()}
        out.update(dict.fromkeys(self._by_load, "eu"))
        for n in self._u:
            model = self._act_models.get(n)
            out[n] = "raw" if model is not None and model.scaling is not None else "eu"
        return out

    def read(self, names: Iterable[str]) -> dict[str, float | tuple[float, float] | None]:
        """Raw sensor values: the transmitter's raw value (or EU without a transmitter);
        ``None`` for an unknown name or a sensor giving no value; ``(value, t)`` for a
        frozen one (``t`` on the caller's clock)."""
        out: dict[str, float | tuple[float, float] | None] = {}
        faults = self._faults
        by_y = self._by_y
        for n in names:
            r = by_y.get(n)
            if r is None:
                lr = self._by_load.get(n)
                out[n] = None if lr is None else self._load(lr)
                continue
            f = faults.get(n) if faults else None
            if f is None or not f.active:
                out[n] = r.sensor.raw() if r.sensor is not None else r.y()
            else:
                out[n] = self._faulted(r, f)
        return out

    def _raw(self, r: _Row, offset: float) -> float:
        if r.sensor is not None:
            return r.sensor.raw(offset)
        return r.y() + offset

    def _faulted(self, r: _Row, f: SensorFaults):
        o = f.output
        if o is None:
            return self._raw(r, f.offset(self.t))
        k = o.kind
        if k == "freeze":
            return f.frozen
        if k == "nan":
            return math.nan
        if k == "no_value":
            return None
        tx = r.sensor.sensor.transmitter  # type: ignore[union-attr]  (checked when applied)
        if k == "current":
            return tx.raw(o.params["ma"])
        return tx.failure_raw(o.params.get("level", "low"), o.params.get("ma"))

    def write(self, values: dict[str, float]) -> None:
        """Raw actuator commands (unknown names are ignored, as a card ignores an unused
        channel)."""
        u, acts, stuck = self._u, self._acts, self._stuck
        for name, v in values.items():
            if name in u:
                v = float(v)
                u[name] = v
                if name not in acts and name not in stuck:
                    self._pos[name] = v

    def actuator(self, name: str) -> float:
        """The last command written to actuator ``name`` (raw)."""
        return self._u[name]

    def position(self, name: str) -> float:
        """The plant input of actuator ``name`` (EU, after the actuator model)."""
        return self._pos[name]

    def output(self, sensor: str) -> float:
        """The plant output behind ``sensor`` (EU, before the measuring chain)."""
        return self._row(sensor).y()

    def simulator(self, sensor: str) -> Any:
        """The plant simulation behind ``sensor`` (e.g. for its state or transport delay)."""
        return self._row(sensor).sim

    def transport_faults(self, transport: str | None = None) -> list[InjectedFault]:
        """Active transport faults (see :mod:`sim_plant.faults`) for ``transport`` (a name
        such as ``modbus`` or ``can``; ``None``: all), at the device's current time. The
        serving side calls this after :meth:`advance_to` and implements them."""
        return [f for f in self._transport
                if transport is None or f.target is None or f.target == transport]

    # -- scheduled changes -----------------------------------------------------------------
    def at(self, t: float, fn: Callable[[], None]) -> None:
        """Run ``fn()`` at the start of the first internal step at or after ``t`` (s since
        the time origin); callbacks due at the same step run in scheduling order."""
        if not (t >= 0 and math.isfinite(t)):
            raise ValueError(f"event time must be a finite number >= 0 (s), got {t!r}")
        idx = max(0, math.ceil(t / self.dt - 1e-9))
        heapq.heappush(self._events, (idx, self._seq, fn))
        self._seq += 1

    def _run_due(self) -> None:
        ev = self._events
        while ev and ev[0][0] <= self.steps:
            heapq.heappop(ev)[2]()

    def _load(self, r: _Row) -> float:
        """The load at the input of ``r``'s plant now (actuator units): the level set by the
        scenario plus the channel's ``load(t)`` (what the next step applies)."""
        level = r.level
        if r.load is not None:
            level += r.load(self.steps * self.dt)
        return level

    def _row(self, sensor: str) -> _Row:
        r = self._by_y.get(sensor)
        if r is None:
            raise ValueError(f"no sensor named {sensor!r}; sensors: {', '.join(self._by_y)}")
        return r

    def set_load(self, sensor: str, value: float) -> None:
        """Load level (actuator units, absolute, not an increment) at the input of the plant
        behind ``sensor``, from now on; added to the channel's own ``load(t)``."""
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"load must be finite, got {value!r}")
        self._row(sensor).level = v

    def set_input(self, sensor: str, name: str, value: float) -> None:
        """Change a load input of the nonlinear plant behind ``sensor`` (e.g. the mixing
        tank's ``cold_flow``), from now on."""
        sim = self._row(sensor).sim
        if not callable(getattr(sim, "set_input", None)):
            raise ValueError(f"the plant behind {sensor!r} has no load inputs")
        sim.set_input(name, value)

    def set_noise(self, sensor: str, on: bool, std: float | None = None) -> None:
        """Switch the noise of ``sensor`` on or off (and optionally set its std, EU; only a
        sensor built with noise has a generator)."""
        st = self._row(sensor).sensor
        if st is None or st.sensor.noise_std == 0:
            raise ValueError(f"sensor {sensor!r} has no noise model (noise_std > 0)")
        st.noise_on = bool(on)
        if std is not None:
            s = float(std)
            if not (s >= 0 and math.isfinite(s)):
                raise ValueError(f"noise std must be a finite number >= 0, got {std!r}")
            st.noise_std = s

    def plan(self, e) -> Callable[[], Any]:
        """The change a device event ``e`` of a scenario (a
        :class:`runtime.scenario_format.ScenarioEvent`: ``load``, ``disturbance``, ``noise``
        or ``fault``) makes on this device, checked now (``ValueError`` when it does not fit);
        :func:`runtime.scenario_format.schedule` calls it at the event's time."""
        if e.action == "load":
            self._row(e.target)
            return lambda: self.set_load(e.target, e.value)
        if e.action == "disturbance":
            sim = self.simulator(e.target)
            inputs = getattr(sim, "INPUTS", ())
            for k in e.value:
                if k not in inputs:
                    raise ValueError(f"the plant behind {e.target!r} has no load input {k!r}"
                                     + suggest(k, inputs)
                                     + (f"; inputs: {', '.join(inputs)}" if inputs else
                                        " (a linear plant: use load)"))
            return lambda: [self.set_input(e.target, k, v) for k, v in e.value.items()]
        if e.action == "noise":
            on, std = (e.value, None) if isinstance(e.value, bool) else (True, e.value)
            st = self._row(e.target).sensor
            if st is None or st.sensor.noise_std == 0:
                raise ValueError(f"sensor {e.target!r} has no noise model (noise_std > 0)")
            return lambda: self.set_noise(e.target, on, std)
        # fault: a fresh InjectedFault object per device (faults carry their start/end times)
        fault = make_fault(e.domain, e.value, e.target, e.params, e.duration)  # type: ignore[arg-type]
        self.check_fault(fault)
        return lambda: self.inject(fault)

    def check_fault(self, fault: InjectedFault) -> None:
        """``ValueError`` if ``fault`` cannot apply to this device (unknown target, a
        transmitter failure on a sensor without a 4-20 mA transmitter)."""
        if fault.domain == "sensor":
            r = self._row(fault.target)  # type: ignore[arg-type]
            if fault.kind in ("transmitter_fail", "current") and (
                    r.sensor is None or r.sensor.sensor.transmitter is None):
                raise ValueError(f"sensor {fault.target!r} has no 4-20 mA transmitter: "
                                 f"{fault.kind} needs one")
        elif fault.domain == "actuator" and fault.target not in self._pos:
            raise ValueError(f"no actuator named {fault.target!r}; actuators: "
                             f"{', '.join(self._pos)}")

    def schedule_fault(self, t: float, fault: InjectedFault) -> None:
        """Apply ``fault`` at time ``t`` (s since the origin); checked now."""
        self.check_fault(fault)
        self.at(t, lambda: self.inject(fault))

    def inject(self, fault: InjectedFault) -> None:
        """Apply ``fault`` now (its ``duration``, if any, counts from now)."""
        self.check_fault(fault)
        fault.start = self.t
        if fault.duration is None and fault.kind == "spike":
            fault.duration = self.dt
        if fault.duration is not None:
            fault.end = fault.start + fault.duration
            self.at(fault.end, lambda: self._end(fault))
        if fault.domain == "sensor":
            f = self._faults.setdefault(fault.target, SensorFaults())  # type: ignore[arg-type]
            f.apply(fault)
            if fault.kind == "freeze":
                r = self._by_y[fault.target]  # type: ignore[index]
                f.frozen = (self._raw(r, f.offset(self.t)), self.clock)
        elif fault.domain == "actuator":
            self._actuator_fault(fault)
        else:
            if fault.kind == "clear":
                self._transport = [f for f in self._transport
                                   if fault.target is not None and f.target != fault.target]
            else:
                self._transport.append(fault)

    def _actuator_fault(self, fault: InjectedFault) -> None:
        name: str = fault.target  # type: ignore[assignment]
        act = self._acts.get(name)
        if fault.kind == "clear":
            self._act_fault.pop(name, None)
            self._stuck.pop(name, None)
            if act is not None:
                act.release()
            else:
                self._pos[name] = self._u[name]
            return
        self._act_fault[name] = fault
        if act is not None:
            act.stick(fault.params.get("position"))
            self._pos[name] = act.stuck_at  # type: ignore[assignment]
        else:
            p = float(fault.params.get("position", self._pos[name]))
            self._stuck[name] = p
            self._pos[name] = p

    def _end(self, fault: InjectedFault) -> None:
        if fault.domain == "sensor":
            f = self._faults.get(fault.target)  # type: ignore[arg-type]
            if f is not None:
                f.remove(fault)
        elif fault.domain == "actuator":
            if self._act_fault.get(fault.target) is fault:  # type: ignore[arg-type]
                self.inject(InjectedFault("actuator", "clear", fault.target))
        elif fault in self._transport:
            self._transport.remove(fault)
