"""A channel that ``adds_to`` another's sensor (sim_plant/device.py): a second input of one
process (heater and cooler on one temperature): the sum is exact, each channel's own sensor
reads its plant alone, and settings that cannot work are refused."""

from __future__ import annotations

import pytest

from drivers.base import ConfigKeyError
from sim_plant.catalog import device


def _spec(cool: dict | None = None) -> dict:
    return {"dt": 0.1, "channels": [
        {"plant": {"name": "foptd", "gain": 1.0, "tau": 5.0, "dead_time": 0.5},
         "actuator": "heat", "sensor": "t", "u0": 30.0, "y0": 50.0},
        {"plant": {"name": "foptd", "gain": -2.0, "tau": 3.0, "dead_time": 0.2},
         "actuator": "cool", "sensor": "c", "u0": 0.0, "adds_to": "t", **(cool or {})}]}


def test_the_second_plants_response_adds_to_the_first_sensor_exactly():
    """t is, bit for bit, the heater's plant alone (a device without the cooler) plus c."""
    dev, alone = device(_spec()), device({**_spec(), "channels": _spec()["channels"][:1]})
    for d in (dev, alone):
        d.advance_to(0.0)
        d.write({"heat": 35.0, "cool": 10.0})
    seen = []
    for k in range(1, 400):
        for d in (dev, alone):
            d.advance_to(k * 0.1)
        r = dev.read(["t", "c"])
        seen.append(r)
        assert r["t"] == alone.read(["t"])["t"] + r["c"]
    assert seen[-1]["c"] == pytest.approx(-20.0, abs=0.01)          # -2 * 10
    assert seen[-1]["t"] - seen[-1]["c"] == pytest.approx(55.0, abs=0.01)   # 50 + 1 * 5
    assert seen[1]["c"] == 0.0 and seen[4]["c"] < 0.0        # the cooler's 0.2 s dead time


@pytest.mark.parametrize("cool, message", [
    ({"adds_to": "x"}, "adds_to 'x' is not another channel's sensor"),
    ({"adds_to": "c"}, "must be another channel's sensor signal"),
])
def test_an_adds_to_that_names_no_other_sensor_is_refused(cool, message):
    with pytest.raises(ConfigKeyError, match=message):
        device(_spec(cool))


def test_a_chain_of_adds_to_is_refused():
    spec = _spec()
    spec["channels"].append({"plant": {"name": "foptd", "gain": 1.0, "tau": 1.0},
                             "actuator": "v3", "sensor": "d", "adds_to": "c"})
    with pytest.raises(ConfigKeyError, match="a channel that adds to another itself"):
        device(spec)
