"""Every fault kind, through the device and (for the quality the runtime sees) the SimDriver."""

import math

import pytest

from drivers.base import AnalogInput
from drivers.quality import Quality, Reason
from sim_plant.driver import SimDriver
from sim_plant.actuators import Actuator
from sim_plant.device import Channel, PlantDevice
from sim_plant.faults import make_fault
from sim_plant.plants import lags
from sim_plant.sensors import Sensor, Transmitter

PLANT = lags(1.0, [2.0], 0.5)
TX = Transmitter(0.0, 10.0)


def _dev(sensor=None, actuator=None, dt=0.1):
    dev = PlantDevice([Channel(PLANT, "u", "y", y0=2.0, sensor=sensor, actuator=actuator)], dt)
    dev.advance_to(0.0)
    dev.write({"u": 1.0})
    return dev


def _at(dev, t):
    dev.advance_to(t)
    return dev.read(["y"])["y"]


def test_bias_drift_spike_shift_the_value_and_end():
    ref, dev = _dev(), _dev()
    dev.schedule_fault(1.0, make_fault("sensor", "bias", "y", {"value": 0.5}, duration=2.0))
    dev.schedule_fault(2.0, make_fault("sensor", "drift", "y", {"rate": 0.1}))
    dev.schedule_fault(5.0, make_fault("sensor", "spike", "y", {"value": 3.0}))
    for k in range(1, 80):
        t = k * 0.1
        y, r = _at(dev, t), _at(ref, t)
        expected = r + (0.5 if 1.0 - 1e-9 <= t < 3.0 - 1e-9 else 0.0) \
            + (0.1 * (t - 2.0) if t >= 2.0 - 1e-9 else 0.0) \
            + (3.0 if abs(t - 5.0) < 1e-9 else 0.0)     # spike: one step by default
        assert y == pytest.approx(expected, abs=1e-9), t


def test_freeze_stops_value_and_timestamp_then_goes_stale():
    dev = _dev()
    dev.schedule_fault(1.0, make_fault("sensor", "freeze", "y"))
    dev.schedule_fault(3.0, make_fault("sensor", "clear", "y"))
    frozen = None
    for k in range(1, 40):
        dev.advance_to(k * 0.1)
        v = dev.read(["y"])["y"]
        t = k * 0.1
        if 1.0 - 1e-9 <= t < 3.0 - 1e-9:
            if frozen is None:
                frozen = v
            assert v == frozen and v[1] == pytest.approx(1.0)
        else:
            assert isinstance(v, float)
    # through the driver: GOOD while young, STALE after max_age
    dev2 = _dev()
    dev2.schedule_fault(1.0, make_fault("sensor", "freeze", "y"))
    clock = [0.0]
    drv = SimDriver(dev2, [AnalogInput("y", max_age=0.5)], [], clock=lambda: clock[0])
    drv.open()
    seen = {}
    for k in range(1, 25):
        clock[0] = k * 0.1
        sig = drv.read_inputs()["y"]
        seen[round(clock[0], 1)] = sig.quality
    assert seen[1.2] is Quality.GOOD and seen[2.0] is Quality.STALE


def test_nan_no_value_and_transmitter_failure_reach_the_runtime_as_bad():
    dev = _dev(sensor=Sensor(transmitter=TX))
    drv = SimDriver(dev, [AnalogInput("y", TX.scaling())], [], clock=lambda: dev.clock + 0.1)
    drv.open()
    cases = [("nan", {}, Reason.DECODE_ERROR), ("no_value", {}, Reason.NO_DATA),
             ("transmitter_fail", {}, Reason.SENSOR_FAILURE),
             ("transmitter_fail", {"level": "high"}, Reason.SENSOR_FAILURE),
             ("transmitter_fail", {"ma": 2.0}, Reason.SENSOR_FAILURE)]
    for kind, params, reason in cases:
        dev.inject(make_fault("sensor", kind, "y", params))
        sig = drv.read_inputs()["y"]
        assert sig.quality is Quality.BAD and sig.reason is reason, kind
    raw = dev.read(["y"])["y"]
    assert raw == pytest.approx(2.0)
    dev.inject(make_fault("sensor", "clear", "y"))
    sig = drv.read_inputs()["y"]
    assert sig.quality is Quality.GOOD and 0.0 < sig.value < 10.0


@pytest.mark.parametrize("ma, quality, reason", [
    (20.8, Quality.OUT_OF_RANGE, Reason.ABOVE_RANGE), (3.7, Quality.OUT_OF_RANGE, Reason.BELOW_RANGE),
    (21.0, Quality.BAD, Reason.SENSOR_FAILURE), (12.0, Quality.GOOD, Reason.NONE)])
def test_current_fault_drives_the_loop_current(ma, quality, reason):
    """A forced loop current: between the NE 43 bands it is OUT_OF_RANGE, not BAD."""
    dev = _dev(sensor=Sensor(transmitter=TX))
    drv = SimDriver(dev, [AnalogInput("y", TX.scaling())], [], clock=lambda: dev.clock + 0.1)
    drv.open()
    dev.inject(make_fault("sensor", "current", "y", {"ma": ma}))
    sig = drv.read_inputs()["y"]
    assert (sig.quality, sig.reason) == (quality, reason)
    assert dev.read(["y"])["y"] == pytest.approx(TX.raw(ma))


@pytest.mark.parametrize("kind, params", [("transmitter_fail", {}), ("current", {"ma": 20.8})])
def test_transmitter_faults_need_a_transmitter(kind, params):
    with pytest.raises(ValueError, match=f"no 4-20 mA transmitter: {kind} needs one"):
        _dev().inject(make_fault("sensor", kind, "y", params))


@pytest.mark.parametrize("with_model", [False, True])
def test_actuator_stuck(with_model):
    dev = _dev(actuator=Actuator() if with_model else None)
    dev.schedule_fault(1.0, make_fault("actuator", "stuck", "u", duration=1.0))
    dev.advance_to(0.5)
    dev.write({"u": 3.0})
    dev.advance_to(1.0)
    assert dev.position("u") == 3.0
    dev.write({"u": 7.0})
    dev.advance_to(1.5)
    assert dev.position("u") == 3.0 and dev.actuator("u") == 7.0
    dev.advance_to(2.1)           # the fault ended at 2.0: the last command applies
    assert dev.position("u") == 7.0
    dev.inject(make_fault("actuator", "stuck", "u", {"position": 0.0}))
    dev.advance_to(3.0)
    assert dev.position("u") == 0.0


def test_transport_faults_are_reported_for_the_serving_side():
    dev = _dev()
    dev.schedule_fault(1.0, make_fault("transport", "server_down", "modbus", duration=2.0))
    dev.schedule_fault(1.5, make_fault("transport", "frames_delay", None, {"delay": 0.05}))
    dev.schedule_fault(4.0, make_fault("transport", "frames_stop", "can"))
    dev.schedule_fault(5.0, make_fault("transport", "clear", None))

    def kinds(t, transport):
        dev.advance_to(t)
        return sorted(f.kind for f in dev.transport_faults(transport))

    assert kinds(0.9, "modbus") == []
    assert kinds(1.0, "modbus") == ["server_down"]
    assert kinds(1.6, "modbus") == ["frames_delay", "server_down"]
    assert kinds(1.6, "can") == ["frames_delay"]
    assert dev.transport_faults("can")[0].params == {"delay": 0.05}
    assert kinds(3.0, "modbus") == ["frames_delay"]          # back after 2 s
    assert kinds(4.0, "can") == ["frames_delay", "frames_stop"]
    assert kinds(5.0, None) == []


@pytest.mark.parametrize("args, message", [
    (("sensor", "frezze", "y"), "unknown sensor fault 'frezze'"),
    (("sensor", "bias", "y"), "sensor fault 'bias' needs 'value'"),
    (("sensor", "bias", "y", {"value": 1, "rate": 2}), "takes no parameter 'rate'"),
    (("sensor", "transmitter_fail", "y", {"ma": 4.0}), r"ma must be in \[0, 3.6\] or \[21.0, 30\)"),
    (("transport", "frames_delay", None, {"delay": -1}), "delay must be > 0"),
    (("actuator", "stuck", None), "an actuator fault needs its target"),
    (("sensor", "nan", "y", None, -1.0), "duration must be > 0"),
])
def test_fault_parameter_checks(args, message):
    with pytest.raises(ValueError, match=message):
        make_fault(*args)


def test_nan_value_is_nan():
    dev = _dev()
    dev.inject(make_fault("sensor", "nan", "y"))
    assert math.isnan(_at(dev, 0.5))
