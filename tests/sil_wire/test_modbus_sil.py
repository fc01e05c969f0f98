"""Lockstep SIL over Modbus TCP between two processes: the simulator (``python -m sim_plant
serve``) as a subprocess on 127.0.0.1 with an ephemeral port, the runtime executive here with
the real Modbus driver. The trend must equal the in-process SIL (``tests/sil.py``, through
``sim_plant/driver.py``) of the same case: the protocol layer is transparent.
"""

from __future__ import annotations

import time

import pytest

from drivers.quality import Quality, Reason
from runtime.block import BadPVAction, Mode
from sim_plant.device import StepLoads
from tests.sil import rig
from tests.sil_wire.rig import (
    PERIOD,
    SimProcess,
    assert_same_trend,
    loop_config,
    modbus_io,
    modbus_runtime,
)

LOADS = [[100.0, 0.1]]  # case 4.1: +0.1 at the plant input at t = 100


def _spec(**io_kw):
    from tests.sil_wire.rig import device_spec

    return {"device": device_spec("eq36", PERIOD, LOADS), "modbus": {**modbus_io(**io_kw), "host": "127.0.0.1"}}


@pytest.fixture
def simulator(tmp_path):
    procs: list[SimProcess] = []

    def start(port: int = 0, serve_word: bool = False, **io_kw) -> SimProcess:
        p = SimProcess(_spec(**io_kw), tmp_path / f"spec{len(procs)}.json", ["--modbus", f"127.0.0.1:{port}"],
                       serve_word=serve_word)
        procs.append(p)
        return p.start()

    yield start
    for p in procs:
        p.stop()


def test_case_41_imsmc_over_modbus_equals_in_process(simulator):
    sim = simulator()
    run = modbus_runtime(sim.modbus_port)
    try:
        run.run(150.0)
    finally:
        run.driver.close()
    ref = rig(period=PERIOD, load=StepLoads(LOADS))
    ref.run(150.0)

    assert_same_trend(run.trend, ref.trend, 1500)
    stats = run.driver.stats.snapshot()
    assert stats["errors"] == 0 and "lockstep_resyncs" not in stats["counters"]
    # the loop did its job: set point reached before the load, load rejected by t = 150
    pv = {round(row[0], 6): row[2] for row in run.trend}
    assert abs(pv[99.9] - 1.0) < 0.01 and abs(pv[149.9] - 1.0) < 0.02


def test_the_serve_word_is_optional(simulator):
    """``python -m sim_plant SPEC`` (the fixture's default) and ``python -m sim_plant serve
    SPEC`` are the same program: both serve the plant, and the same run gives the same trend."""
    trends = []
    for serve_word in (False, True):
        sim = simulator(serve_word=serve_word)
        assert sim.ready.startswith("READY modbus=127.0.0.1:")
        run = modbus_runtime(sim.modbus_port)
        try:
            run.run(20.0)
        finally:
            run.driver.close()
        trends.append(run.trend)
    assert len(trends[0]) == 200 and trends[0] == trends[1]


def test_sensor_value_is_the_plant_output_at_the_scan_time(simulator):
    """Scan k reads y(t_k): with u = 0 until t = 0 and a unit step from scan 0, the PV stays
    exactly 0 for the 5 s dead time and the first non-zero value appears at t = 5.1."""
    sim = simulator()
    run = modbus_runtime(sim.modbus_port, config=loop_config(initial_mode="manual", initial_output=1.0))
    try:
        run.run(6.0)
    finally:
        run.driver.close()
    pv = [(round(t, 6), y) for t, _, y, *_ in run.trend]
    assert all(y == 0.0 for t, y in pv if t <= 5.0)
    assert all(y > 0.0 for t, y in pv if t >= 5.1)


def test_simulator_killed_mid_run_is_bad_then_good_after_restart(simulator):
    sim = simulator(timeout=0.5)
    port = sim.modbus_port
    run = modbus_runtime(port, io=modbus_io(timeout=0.5), config=loop_config(auto_return=1.0))
    ex, block = run.executive, run.block
    try:
        run.run(20.0)
        assert block.pv_quality is Quality.GOOD and block.mode is Mode.AUTO
        op_before = block.op

        sim.kill()
        for _ in range(50):  # a killed peer is seen at the first request (connection reset)
            ex.run(scans=1, open_drivers=False)
            if block.pv_quality is Quality.BAD:
                break
        assert block.pv_quality is Quality.BAD
        assert ex.image["y"].reason in (Reason.COMMS_LOST, Reason.TIMEOUT, Reason.MALFORMED_REPLY)
        assert block.fallback is BadPVAction.HOLD  # the configured bad-PV action
        held = block.op
        ex.run(scans=5, open_drivers=False)
        assert block.op == held == op_before  # hold: the last good output, frozen

        simulator(port=port, timeout=0.5)  # a new simulator process on the same port
        deadline = time.monotonic() + 15.0
        while block.pv_quality is not Quality.GOOD and time.monotonic() < deadline:
            ex.run(scans=1, open_drivers=False)
            time.sleep(0.02)  # let the driver's background reconnection run
        assert block.pv_quality is Quality.GOOD
        assert run.driver.stats.reconnects >= 1
        assert run.driver.stats.counters["lockstep_resyncs"] == 1  # a fresh plant at ack 0
        ex.run(scans=20, open_drivers=False)  # auto_return = 1 s of GOOD PV
        assert block.fallback is None and block.mode is Mode.AUTO
        assert {row[5] for row in run.trend[-20:]} == {"good"}
    finally:
        run.driver.close()
