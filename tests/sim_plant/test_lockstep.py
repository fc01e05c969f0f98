"""A lockstep SIL run: the mixing tank behind an actuator and a 4-20 mA transmitter, read and
written by sim_plant.driver.SimDriver, controlled by IM-SMC in the runtime's executive, driven by a
scenario (commands through the executive's command path, the rest applied to the device).
Deterministic: two runs give the same trend bit for bit."""

import pytest

from drivers.base import AnalogInput, AnalogOutput
from drivers.scaling import milliamp
from sim_plant.driver import SimDriver
from runtime.block import LawSpec, LoopBlock, LoopConfig
from runtime.clock import VirtualClock
from runtime.models import FOPTD
from runtime.scan import Command, Executive, LoopBinding
from runtime.tuning import tune
from sim_plant.actuators import Actuator
from sim_plant.device import Channel, PlantDevice
from sim_plant.nonlinear import mixing_tank
from runtime.scenario_format import parse_scenario
from sim_plant.sensors import Sensor, Transmitter

SCENARIO = """
description: SP step, load step, cold-flow change, noise off, bias, a frozen transmitter
duration: 900
events:
  - {at: 5,   loop: tic1, mode: auto}
  - {at: 10,  loop: tic1, sp: 52.0}
  - {at: 300, sensor: TT1, load: 3.0}
  - {at: 500, sensor: TT1, disturbance: {cold_flow: 0.9}}
  - {at: 650, sensor: TT1, noise: false}
  - {at: 700, sensor: TT1, fault: bias, value: 0.5, duration: 50}
  - {at: 800, sensor: TT1, fault: freeze, duration: 10}
"""
PERIOD = 0.5


def _run(seed=0):
    tank = mixing_tank(flow=2.0, temperature=50.0)
    tx = Transmitter(0.0, 100.0)
    out_scaling = milliamp(0.0, 100.0)
    channel = Channel(tank, "TV1", "TT1",
                      actuator=Actuator(0.0, 100.0, rate=2.0, scaling=out_scaling),
                      sensor=Sensor(tau=2.0, noise_std=0.02, quantum=0.01, transmitter=tx))
    device = PlantDevice([channel], PERIOD, seed=seed)
    scenario = parse_scenario(SCENARIO)
    scenario.apply(device)
    clock = VirtualClock()
    driver = SimDriver(device, [AnalogInput("TT1", tx.scaling(), max_age=2.0)],
                       [AnalogOutput("TV1", out_scaling, safe_value=50.0)],
                       clock=lambda: clock.now_ns() / 1e9)
    driver.open()
    lin = tank.linearize()
    model = FOPTD(lin.gain, lin.tau + 2.0, lin.dead_time)      # + the transmitter lag
    law = LawSpec("imsmc", model, dict(tune("imsmc", model).params))
    block = LoopBlock(LoopConfig("tic1", op_low=0.0, op_high=100.0, initial_sp=50.0,
                                 initial_output=tank.u0), law, PERIOD)
    trend = []

    def record(ex, t):
        trend.append((t, block.sp, block.pv, block.op, block.mode.value, block.pv_quality.value,
                      device.output("TT1"), device.position("TV1")))

    ex = Executive(PERIOD, {"sim": driver}, [LoopBinding(block, "TT1", "TV1")], clock=clock,
                   housekeeping=[record], watchdog_factor=None)
    for cmd in scenario.commands():
        ex.run(scans=int(round(cmd.at / PERIOD)) - ex.k, open_drivers=False)
        ex.submit(Command(cmd.loop, cmd.action, cmd.value, source="scenario"))
    ex.run(scans=int(round(scenario.duration / PERIOD)) - ex.k, open_drivers=False)
    return trend, ex.command_log


@pytest.fixture(scope="module")
def runs():
    return _run(), _run()


def test_two_lockstep_runs_are_identical(runs):
    (a, log_a), (b, _) = runs
    assert len(a) == int(900 / PERIOD)
    assert a == b
    assert all(entry["ok"] for entry in log_a) and len(log_a) == 2


def test_another_noise_seed_changes_the_trend_only_through_the_noise(runs):
    (a, _), = runs[:1]
    c, _ = _run(seed=9)
    assert c != a
    pv_a = {row[0]: row[2] for row in a}
    pv_c = {row[0]: row[2] for row in c}
    assert max(abs(pv_a[t] - pv_c[t]) for t in pv_a if 100 < t < 300) < 0.3


def test_the_loop_controls_the_tank_through_the_scenario(runs):
    (a, _), _ = runs
    rows = {round(r[0], 3): r for r in a}
    assert rows[4.5][4] == "manual" and rows[5.5][4] == "auto"
    # the set-point step is reached with no offset
    assert rows[295.0][1] == 52.0
    assert rows[295.0][6] == pytest.approx(52.0, abs=0.05)
    # the load step upsets the loop, which then works the error back down
    err = {t: abs(r[6] - 52.0) for t, r in rows.items() if 300.0 <= t < 520.0}
    peak = max(err.values())
    assert peak > 0.3 and err[519.5] < 0.5 * peak
    assert rows[519.5][7] < rows[300.0][7] - 2.0     # by closing the valve against the load
    # the cold-flow cut (hotter mix) reaches the element after the pipe and is fought too
    assert max(r[6] for t, r in rows.items() if 500.0 < t < 700.0) > 53.0
    assert rows[699.5][7] < rows[519.5][7]
    # noise off: the measured PV is the quantized, lagged plant output
    assert rows[690.0][2] == pytest.approx(rows[690.0][6], abs=0.03)
    # the bias fault shifts the measured PV away from the plant output while active
    assert rows[705.0][2] - rows[705.0][6] == pytest.approx(0.5, abs=0.03)
    # the frozen transmitter goes STALE after its 2 s max_age, and comes back GOOD
    q = [r[5] for t, r in rows.items() if 800.0 <= t < 810.0]
    assert q[0] == "good" and "stale" in q
    assert rows[850.0][5] == "good"
