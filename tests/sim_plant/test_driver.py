"""The ``sim`` kind through the driver registry: ``SimDriver.from_config`` checks what only the
driver can (``dt`` against the scan period, points against the channels, one sensor per
channel), and the validator places its errors at the key they name."""

from __future__ import annotations

import pytest

from drivers.base import ConfigKeyError, DriverContext
from drivers.registry import driver_class
from runtime.config import ConfigError, build, load_config
from runtime.config.loader import format_path
from sim_plant.driver import SimDriver, SimulatedPlant


def _issues(tmp_path, driver: str) -> list[str]:
    path = tmp_path / "c.yaml"
    path.write_text("scan: {period: 0.1}\ndrivers:\n  sim1:\n    kind: sim\n" + driver)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    return [f"{i.mark.line}:{i.mark.column}: {format_path(i.path)}: {i.message}"
            for i in exc.value.issues]


def test_the_registry_gives_the_sim_driver_of_sim_plant():
    assert driver_class("sim") is SimDriver


def test_from_config_builds_the_device_and_its_plant_handle():
    drv = SimDriver.from_config({"channels": [{"plant": "eq36", "actuator": "u", "sensor": "y"}],
                                 "outputs": [{"name": "u", "safe_value": 0.5}]},
                                name="p", clock=lambda: 0.0, context=DriverContext(0.2))
    assert drv.device.dt == 0.2                       # dt: the scan period
    assert list(drv.inputs) == ["y"] and drv.outputs["u"].safe_value == 0.5
    plant = drv.simulated_plant
    assert isinstance(plant, SimulatedPlant) and plant.device is drv.device
    assert (plant.sensors, plant.actuators) == (["y"], ["u"])
    fresh = plant.fresh()
    assert fresh.device is not drv.device and fresh.sensors == ["y"]


@pytest.mark.parametrize("driver, expected", [
    ("    dt: 0.03\n    channels: [{plant: eq36, actuator: u, sensor: y}]\n",
     "5:9: drivers.sim1.dt: must divide the scan period 0.1 s (got 0.03 s)"),
    ("    channels:\n      - {plant: eq36, actuator: u, sensor: y}\n"
     "      - {plant: eq38, actuator: u2, sensor: y}\n",
     "7:45: drivers.sim1.channels[1].sensor: sensor 'y' is already the sensor of channels[0]"),
    ("    channels: [{plant: eq36, actuator: u, sensor: y}]\n    inputs: [{name: yy}]\n",
     "6:21: drivers.sim1.inputs[0].name: 'yy' is not the sensor of any channel of this driver "
     "(did you mean 'y'?) (sensors: y)"),
    ("    channels: [{plant: eq36, actuator: u, sensor: y}]\n"
     "    outputs: [{name: u}, {name: u}]\n",
     "6:33: drivers.sim1.outputs[1].name: point 'u' is listed twice"),
    ("    channels: [{plant: eq36, actuator: u, sensor: u}]\n",
     "5:51: drivers.sim1.channels[0].sensor: sensor and actuator must be different signals"),
    ("    seed: -1\n    channels: [{plant: eq36, actuator: u, sensor: y}]\n",
     "5:11: drivers.sim1.seed: must be an integer >= 0 (got -1)"),
    ("    chanels: []\n",
     "5:5: drivers.sim1.chanels: unknown key (did you mean 'channels'?)"),
])
def test_sim_driver_errors_are_placed_at_their_key(tmp_path, driver, expected):
    found = _issues(tmp_path, driver)
    assert expected in found, found


def test_loop_safe_output_becomes_the_default_outputs_safe_value(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("scan: {period: 0.1}\n"
                    "drivers:\n  sim1: {kind: sim, channels: [{plant: eq36, actuator: u, sensor: y}]}\n"
                    "loops:\n  tic1:\n    law: pid\n    model: {kind: foptd, gain: 1, tau: 1.3, "
                    "dead_time: 5.68}\n    pv: y\n    op: u\n    safe_output: 0.25\n")
    rt = build(load_config(path))
    assert rt.drivers["sim1"].outputs["u"].safe_value == 0.25
    assert rt.sensors == {"y": "sim1", "u": "sim1"} and list(rt.loads) == ["y"]


def test_a_refusal_is_a_config_key_error_relative_to_the_section():
    with pytest.raises(ConfigKeyError) as exc:
        SimDriver.from_config({"channels": [{"plant": {"name": "foptd", "gain": 1, "tau": 0},
                                             "actuator": "u", "sensor": "y"}]},
                              name="p", clock=lambda: 0.0, context=DriverContext(0.1))
    assert exc.value.path == ("channels", 0, "plant", "tau")


def test_a_load_sensor_reads_the_load_at_the_plant_input():
    """A channel's ``load_sensor`` is a sensor of the sim driver: it reads the channel's load
    steps plus the scenario's load level (actuator units), what the plant gets."""
    from sim_plant import catalog

    dev = catalog.device({"dt": 0.1, "channels": [
        {"plant": {"name": "foptd", "gain": 2.0, "tau": 1.0}, "actuator": "u", "sensor": "y",
         "loads": [[1.0, 3.0]], "load_sensor": "d"}]})
    dev.advance_to(0.0)
    assert dev.read(["d"]) == {"d": 0.0} and dev.units()["d"] == "eu"
    dev.advance_to(1.5)
    assert dev.read(["d"])["d"] == 3.0
    dev.set_load("y", 1.5)
    assert dev.read(["d"])["d"] == 4.5
    dev.advance_to(30.0)
    assert dev.read(["y"])["y"] == pytest.approx(2.0 * 4.5, abs=1e-6)   # gain 2 on the load


@pytest.mark.parametrize("value, message", [
    ("y", "load_sensor: must differ from the channel's sensor and actuator"),
    (3, "load_sensor: must be a signal name")])
def test_a_bad_load_sensor_is_refused(value, message):
    from drivers.base import ConfigKeyError
    from sim_plant import catalog

    with pytest.raises(ConfigKeyError) as exc:
        catalog.channel({"plant": "eq36", "actuator": "u", "sensor": "y", "load_sensor": value})
    assert f"{exc.value.path[0]}: {exc.value.message}".startswith(message)
