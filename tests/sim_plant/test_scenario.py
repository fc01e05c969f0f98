"""Scenario parsing (strict, precise errors), application to a device, loop commands."""

import pytest

from sim_plant import catalog
from sim_plant.device import PlantDevice
from runtime.scenario_format import ScenarioError, load_scenario, parse_scenario

GOOD = """
description: everything once
duration: 100
seed: 4
events:
  - {at: 0, loop: tic1, mode: auto}
  - {at: 0, loop: tic1, sp: 55.0, name: set-point step}
  - {at: 5, loop: tic1, tuning: {lam: 0.02, reading: predictor}}
  - {at: 6, loop: tic1, ack: true}
  - {at: 6, loop: tic1, ack: HI}
  - {at: 7, loop: tic1, output: 40}
  - {at: 10, sensor: TT1, load: 5.0}
  - {at: 12, sensor: TT1, disturbance: {cold_flow: 1.2, cold_temp: 15}}
  - {at: 14, sensor: TT1, noise: false}
  - {at: 15, sensor: TT1, noise: 0.3}
  - {at: 20, sensor: TT1, fault: bias, value: 1.5, duration: 5}
  - {at: 26, sensor: TT1, fault: drift, rate: 0.01}
  - {at: 27, sensor: TT1, fault: spike, value: 4}
  - {at: 30, sensor: TT1, fault: freeze}
  - {at: 32, sensor: TT1, fault: clear}
  - {at: 33, sensor: TT1, fault: nan, duration: 1}
  - {at: 35, sensor: TT1, fault: no_value, duration: 1}
  - {at: 40, sensor: TT1, fault: transmitter_fail, level: high, duration: 2}
  - {at: 45, actuator: TV1, fault: stuck, position: 30, duration: 5}
  - {at: 50, transport: modbus, fault: server_down, duration: 5}
  - {at: 51, fault: frames_delay, delay: 0.02}
  - {at: 52, transport: can, fault: frames_stop}
  - {at: 60, transport: can, fault: clear}
  - {at: 1, loop: tic1, sp: 56.0}
"""


def _device(seed=0):
    ch = catalog.channel({
        "plant": {"name": "mixing_tank", "flow": 2.0}, "actuator": "TV1", "sensor": "TT1",
        "actuator_model": {"low": 0, "high": 100, "rate": 5.0},
        "sensor_model": {"tau": 1.0, "noise_std": 0.1, "transmitter": {"eu": [0, 100]}},
    })
    return PlantDevice([ch], 0.1, seed=seed)


def test_good_scenario_parses_in_time_order():
    sc = parse_scenario(GOOD)
    assert sc.description == "everything once" and sc.duration == 100.0 and sc.seed == 4
    assert [e.at for e in sc.events] == sorted(e.at for e in sc.events)
    cmds = sc.commands()
    assert [(c.at, c.action, c.value) for c in cmds] == [
        (0.0, "mode", "auto"), (0.0, "sp", 55.0), (1.0, "sp", 56.0),
        (5.0, "tuning", {"lam": 0.02, "reading": "predictor"}), (6.0, "ack", None),
        (6.0, "ack", "HI"), (7.0, "output", 40.0)]
    assert all(c.loop == "tic1" for c in cmds)
    assert cmds[1].name == "set-point step"
    faults = [e for e in sc.events if e.action == "fault"]
    assert {e.value for e in faults} >= {"bias", "drift", "spike", "freeze", "clear", "nan",
                                         "no_value", "transmitter_fail", "stuck", "server_down",
                                         "frames_delay", "frames_stop"}
    assert next(e for e in faults if e.value == "frames_delay").target is None


def _trace(sc, seed=0):
    dev = _device(seed)
    sc.apply(dev)
    out = []
    for k in range(0, 700):
        dev.advance_to(k * 0.1)
        dev.write({"TV1": 50.0 + 0.01 * k})
        out.append((dev.read(["TT1"])["TT1"], dev.position("TV1"),
                    tuple(f.kind for f in dev.transport_faults())))
    return out


def test_scenario_applies_deterministically_by_time():
    sc = parse_scenario(GOOD)
    a, b = _trace(sc), _trace(sc)
    assert a == b          # the same ScenarioFile applied twice: fresh fault objects each time
    assert _trace(sc, seed=1) != a
    by_t = dict(zip([k * 0.1 for k in range(700)], a))
    assert by_t[46.0][1] == 30.0                                   # stuck at 30
    assert by_t[50.0][2] == ("server_down",)
    assert by_t[53.0][2] == ("server_down", "frames_delay", "frames_stop")
    assert by_t[56.0][2] == ("frames_delay", "frames_stop")
    assert by_t[65.0][2] == ("frames_delay",)   # clear on can removes the faults aimed at can
    assert by_t[41.0][0] == 21.5                # transmitter upscale failure
    assert by_t[33.5][0] != by_t[33.5][0]       # NaN (33 to 34 s)
    assert by_t[35.5][0] is None                # no value (35 to 36 s)


def test_load_scenario_from_file(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text(GOOD)
    assert load_scenario(p).source == str(p)
    p.write_text("events:\n  - {at: 1, sensor: TT1, fault: bais, value: 1}\n")
    with pytest.raises(ScenarioError, match=rf"{p}: events\[0\]\.fault \(line 2\)"):
        load_scenario(p)


BAD = [
    ("events:\n  - {at: 1, sensor: TT1, fault: frezze}",
     "events[0].fault (line 2): unknown fault 'frezze' (did you mean 'freeze'?)", 0, "fault"),
    ("events:\n  - {at: 1, sensor: TT1, fault: bias, valeu: 2}",
     "events[0].valeu (line 2): unknown key for a fault event (did you mean 'value'?)", 0, "valeu"),
    ("events:\n  - {at: 1, sensor: TT1, fault: bias}",
     "events[0].fault (line 2): sensor fault 'bias' needs 'value'", 0, "fault"),
    ("events:\n  - {at: 0, loop: a, sp: 1}\n  - {at: -2, loop: a, sp: 1}",
     "events[1].at (line 3): must be >= 0, got -2", 1, "at"),
    ("events:\n  - {at: 1, loop: a, sp: 1, mode: auto}",
     "events[0].mode (line 2): a second action (sp, mode); an event has exactly one", 0, "mode"),
    ("events:\n  - {at: 1, loop: a}",
     "events[0] (line 2): no action; an event needs exactly one of sp, mode", 0, None),
    ("events:\n  - {at: 1, loop: a, mode: automatic}",
     "events[0].mode (line 2): must be one of manual, auto, cascade, got 'automatic'", 0, "mode"),
    ("events:\n  - {at: 1, sp: 3}",
     "events[0] (line 2): a sp event needs 'loop'", 0, None),
    ("events:\n  - {at: 1, loop: a, sp: fast}",
     "events[0].sp (line 2): must be a finite number, got 'fast'", 0, "sp"),
    ("events:\n  - {at: 1, sensor: TT1, fault: stuck}",
     "events[0].sensor (line 2): a stuck fault is an actuator fault: it needs 'actuator', not "
     "'sensor'", 0, "sensor"),
    ("events:\n  - {at: 1, sensor: TT1, load: 1, loop: a}",
     "events[0].loop (line 2): unknown key for a load event; keys: at, name, sensor, load", 0,
     "loop"),
    ("duration: 10\nevents:\n  - {at: 11, loop: a, sp: 1}",
     "events[0].at (line 3): at 11 s is after the scenario's duration 10 s", 0, "at"),
    ("events:\n  - at: 1\n    loop: a\n    sp: 1\n    sp: 2",
     "events[0].sp (line 5): duplicate key", 0, "sp"),
    ("evnets: []", "evnets (line 1): unknown key (did you mean 'events'?)", None, "evnets"),
    ("events:\n  - {at: 1, sensor: TT1, fault: transmitter_fail, ma: 4.0}",
     "events[0].ma (line 2): fault 'transmitter_fail' ma must be in [0, 3.6] or [21.0, 30) mA", 0, "ma"),
    ("events:\n  - {at: 1, loop: a, ack: false}",
     "events[0].ack (line 2): use ack: true or ack: ALARM_NAME, got False", 0, "ack"),
    ("events:\n  - {at: 1, fault: clear}",
     "events[0] (line 2): a clear fault needs 'sensor', 'actuator' or 'transport'", 0, None),
    ("events: {at: 1}", "events (line 1): must be a list of events", None, "events"),
    ("events:\n  - {at: 1, transport: can, fault: wrong_dlc, dlc: 8}",
     "fault 'wrong_dlc' dlc must be a whole number of bytes in 0..7", 0, "dlc"),
    ("events:\n  - {at: 1, transport: can, fault: wrong_dlc, dlc: 2.5}",
     "fault 'wrong_dlc' dlc must be a whole number of bytes in 0..7", 0, "dlc"),
    ("events:\n  - {at: 1, transport: can, fault: malformed}",
     "fault 'malformed' is a modbus fault: its target must be 'modbus' (or none), got 'can'",
     0, "fault"),
    ("events:\n  - {at: 1, transport: modbus, fault: bus_off}",
     "fault 'bus_off' is a can fault: its target must be 'can' (or none), got 'modbus'", 0, "fault"),
]


@pytest.mark.parametrize("text, message, index, key", BAD)
def test_bad_scenarios_give_precise_errors(text, message, index, key):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(text, "s.yaml")
    assert str(exc.value).startswith("s.yaml: ")
    assert message in str(exc.value)
    assert exc.value.index == index and exc.value.key == key


@pytest.mark.parametrize("event, message", [
    ("{at: 1, sensor: TT2, load: 1}", "events[0] (load): no sensor named 'TT2'; sensors: TT1"),
    ("{at: 1, sensor: TT1, disturbance: {cold_flw: 1}}",
     "no load input 'cold_flw' (did you mean 'cold_flow'?)"),
    ("{at: 1, actuator: FV9, fault: stuck}", "no actuator named 'FV9'; actuators: TV1"),
])
def test_scenario_that_does_not_fit_the_device(event, message):
    sc = parse_scenario(f"events:\n  - {event}")
    with pytest.raises(ScenarioError) as exc:
        sc.apply(_device())
    assert message in str(exc.value) and exc.value.index == 0
