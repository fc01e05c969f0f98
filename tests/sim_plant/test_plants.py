"""Linear plants through the catalog and the device: exact against analytic responses and
against LTIPlant; the catalog's strict parameter checks."""

import math

import pytest

from drivers.base import ConfigKeyError
from sim_plant import catalog
from sim_plant.device import Channel, PlantDevice
from sim_plant.plants import PAPER_PLANTS, LTIPlant


def _step_response(plant, dt, n, du=1.0, u0=0.0, y0=0.0):
    dev = PlantDevice([Channel(plant, "u", "y", u0=u0, y0=y0)], dt)
    dev.advance_to(0.0)
    dev.write({"u": u0 + du})
    out = []
    for k in range(1, n + 1):
        dev.advance_to(k * dt)
        out.append(dev.read(["y"])["y"])
    return out


@pytest.mark.parametrize("theta", [5.0, 5.68, 0.0])
def test_foptd_matches_analytic_step_response(theta):
    # K e^{-theta s}/(tau s + 1), unit step at 0: y = K (1 - exp(-(t - theta)/tau)), t >= theta
    k, tau, dt = 2.5, 1.3, 0.1
    plant = catalog.plant({"name": "foptd", "gain": k, "tau": tau, "dead_time": theta})
    ys = _step_response(plant, dt, 150, u0=10.0, y0=3.0)
    for i, y in enumerate(ys, start=1):
        t = i * dt
        expected = 3.0 + (k * (1.0 - math.exp(-(t - theta) / tau)) if t > theta else 0.0)
        assert y == pytest.approx(expected, abs=1e-12)


def test_ifoptd_matches_analytic_ramp():
    # K e^{-theta s}/(s (tau s + 1)): y = K [ (t-theta) - tau (1 - exp(-(t-theta)/tau)) ]
    k, tau, theta, dt = 0.4, 1.28, 20.64, 0.05
    plant = catalog.plant({"name": "ifoptd", "gain": k, "tau": tau, "dead_time": theta})
    ys = _step_response(plant, dt, 800)
    for i, y in enumerate(ys, start=1):
        s = i * dt - theta
        expected = k * (s - tau * (1.0 - math.exp(-s / tau))) if s > 0 else 0.0
        assert y == pytest.approx(expected, abs=1e-10)


@pytest.mark.parametrize("name", ["eq36", "eq38", "eq40"])
def test_paper_plants_by_name_are_exactly_ltiplant(name):
    dt = 0.1
    plant = catalog.plant(name)
    assert plant == PAPER_PLANTS[name]
    ref = LTIPlant(PAPER_PLANTS[name], dt)
    ys = _step_response(plant, dt, 300, du=0.7)
    assert ys == [ref.step(0.7) for _ in range(300)]


def test_paper_plant_with_dead_time_error_and_tf():
    p = catalog.plant({"name": "eq40", "dead_time": 24.0})
    assert p.dead_time == 24.0 and p.den == PAPER_PLANTS["eq40"].den
    tf = catalog.plant({"name": "tf", "num": [2.0], "den": [3.0, 1.0], "dead_time": 1.5})
    fo = catalog.plant({"name": "foptd", "gain": 2.0, "tau": 3.0, "dead_time": 1.5})
    assert _step_response(tf, 0.1, 100) == _step_response(fo, 0.1, 100)


@pytest.mark.parametrize("spec, path, message", [
    ({"name": "mixing-tank"}, ("name",),
     "unknown plant 'mixing-tank' (did you mean 'mixing_tank'?)"),
    ({"name": "foptd", "gain": 1.0}, ("tau",), "required key of plant foptd is missing"),
    ({"name": "foptd", "gain": 1.0, "tau": 2.0, "deadtime": 1.0}, ("deadtime",),
     "unknown key (did you mean 'dead_time'?)"),
    ({"name": "foptd", "gain": 0.0, "tau": 2.0}, ("gain",), "must be != 0"),
    ({"name": "foptd", "gain": 1.0, "tau": -2.0}, ("tau",), "must be > 0 (s) (got -2)"),
    ({"name": "tf", "num": [1.0, 0.0], "den": [1.0, 1.0]}, ("num",), "strictly proper"),
    ({"num": [1.0], "den": [1.0, "x"]}, ("den", 1), "must be a number (got 'x')"),
    ({"name": "mixing_tank", "flow": 2.0, "cold_flow": 1.0}, ("cold_flow",),
     "unknown key (did you mean 'flow'?)"),
    ({"name": "mixing_tank", "flow": 2.0, "temperature": 90.0}, ("temperature",),
     "must lie between cold_temp 20.0 and hot_temp 80.0"),
    ({"name": "mixing_tank", "flow": "fast"}, ("flow",), "must be a number (got 'fast')"),
    ({"gain": 1.0}, (), "give time_constants or integrator: true"),
    ({"tau": 1.0}, (), "a plant mapping needs 'name'"),
    # the example: a nameless lags form has no tau
    ({"gain": 2.5, "tau": 30, "dead_time": 45}, ("tau",),
     "unknown key (lags take time_constants: [TAU, ...]; a first-order lag by name is "
     "{name: foptd, gain, tau, dead_time})"),
    ({"gain": 2.5, "time_constants": [30, -1]}, ("time_constants", 1), "must be > 0 (s)"),
])
def test_catalog_rejects_bad_specs(spec, path, message):
    with pytest.raises(ConfigKeyError) as exc:
        catalog.plant(spec)
    assert exc.value.path == path
    assert message in exc.value.message


def test_channel_from_config_builds_models():
    ch = catalog.channel({
        "plant": {"name": "mixing_tank", "flow": 1.5},
        "actuator": "TV1", "sensor": "TT1",
        "actuator_model": {"low": 0, "high": 100, "rate": 2.0, "stiction": 0.5, "slip_jump": 0.2,
                           "scaling": {"type": "4-20mA", "eu": [0, 100]}},
        "sensor_model": {"tau": 3.0, "noise_std": 0.1, "quantum": 0.05,
                         "transmitter": {"eu": [0, 100], "raw": [0, 27648], "raw_integer": True}},
    })
    assert ch.plant.total_flow() == pytest.approx(1.5)
    assert ch.actuator.rate == 2.0 and ch.actuator.stiction == 0.5
    assert ch.sensor.transmitter.raw_at_20ma == 27648.0
    with pytest.raises(ConfigKeyError, match="required key of transmitter is missing") as exc:
        catalog.sensor({"transmitter": {"raw": [4, 20]}})
    assert exc.value.path == ("transmitter", "eu")
    with pytest.raises(ConfigKeyError, match="unknown key; keys of actuator_model: low,") as exc:
        catalog.actuator({"rate_limit": 1.0})
    assert exc.value.path == ("rate_limit",)
    with pytest.raises(ConfigKeyError, match="must be a number") as exc:
        catalog.channel({"plant": "eq36", "actuator": "u", "sensor": "y",
                         "sensor_model": {"transmitter": {"eu": [0, "100"]}}})
    assert exc.value.path == ("sensor_model", "transmitter", "eu", 1)
