"""The start decision of :mod:`runtime.restart` (pure) and the driver side of a planned stop
and a read-back (:meth:`drivers.base.Driver.write_stop_state`, :meth:`read_outputs`) against a
real Modbus TCP server (:class:`sim_plant.serve_modbus.ModbusPlantServer`, in this process)."""

from __future__ import annotations

import math

import pytest

from drivers.base import AnalogOutput, Quality, Reason, Sample
from runtime.block import LawSpec, LoopBlock, LoopConfig, Mode
from runtime.models import FOPTD
from runtime.restart import SOURCES, StartFacts, plan_start

CFG = LoopConfig("tic1", op_low=0.0, op_high=100.0, initial_mode="auto", initial_output=10.0)
GOOD = Sample(42.5, Quality.GOOD, Reason.NONE, 0.0)


def facts(**kw) -> StartFacts:
    return StartFacts("tic1", "u", "plc", CFG, **kw)


def test_sources_in_their_order():
    assert [n for n, _ in SOURCES] == ["track", "read-back", "retained", "initial"]


def test_read_back_beats_retained_when_they_differ():
    """An operator moved the valve locally while the runtime was down: the device wins."""
    p = plan_start(facts(retained={"mode": "auto", "op": 30.0, "manual_op": 30.0},
                         read_back=GOOD))
    assert (p.source, p.value, p.mode) == ("read-back", 42.5, Mode.AUTO)
    assert p.skipped == ()


@pytest.mark.parametrize("sample, why", [
    (Sample(math.nan, Quality.BAD, Reason.COMMS_LOST, 0.0), "bad (comms_lost)"),
    (Sample(120.0, Quality.GOOD, Reason.NONE, 0.0), "120 outside [0, 100]"),
    (Sample(99.0, Quality.OUT_OF_RANGE, Reason.ABOVE_RANGE, 0.0), "out_of_range (above_range)"),
    (None, "not available"),
])
def test_unusable_read_back_falls_to_retained_and_says_why(sample, why):
    p = plan_start(facts(retained={"mode": "auto", "op": 30.0}, read_back=sample))
    assert (p.source, p.value) == ("retained", 30.0)
    assert p.skipped == (("read-back", why),)
    assert why in p.describe() and "from retained" in p.describe()


def test_manual_loop_continues_from_its_manual_output():
    p = plan_start(facts(retained={"mode": "manual", "op": 30.0, "manual_op": 25.0}))
    assert (p.source, p.value, p.mode) == ("retained", 25.0, Mode.MANUAL)


@pytest.mark.parametrize("entry", [None, {"mode": "auto", "op": float("nan")},
                                   {"mode": "auto", "op": 150.0}, {"mode": "auto", "op": "7"},
                                   {"mode": "auto"}])
def test_no_usable_retained_output_gives_the_initial_one(entry):
    p = plan_start(facts(retained=entry))
    assert (p.source, p.value) == ("initial", 10.0)
    assert [s for s, _ in p.skipped] == ["read-back", "retained"]


def test_mode_is_the_retained_one_else_the_initial_one():
    assert plan_start(facts(retained={"mode": "cascade", "op": 1.0})).mode is Mode.CASCADE
    assert plan_start(facts(retained={"mode": "bogus", "op": 1.0})).mode is Mode.AUTO
    assert plan_start(facts()).mode is Mode.AUTO


def test_start_from_is_bumpless_in_auto():
    """The law is initialised from the starting output: the first output equals it."""
    block = LoopBlock(CFG, LawSpec("imsmc", FOPTD(1.0, 1.3, 5.68),
                                   dict(lam=0.1, kd=0.9, delta=0.69)), 0.1)
    block.execute(0.0, 3.0, Quality.GOOD)          # some history, another output
    block.start_from(42.5, Mode.AUTO)
    assert block.execute(0.1, 7.0, Quality.GOOD) == pytest.approx(42.5, abs=1e-12)
    assert block.mode is Mode.AUTO


def test_on_stop_must_be_safe_or_hold():
    with pytest.raises(ValueError, match="on_stop of 'u' must be one of safe, hold"):
        AnalogOutput("u", on_stop="keep")


# ---------------------------------------------------------------- a real Modbus TCP server
@pytest.fixture
def modbus():
    """A Modbus TCP server laid out as the driver config below (u, v: uint16 0-10000 = 0-100
    %) and a driver on it, both in this process."""
    from drivers.modbus import ModbusTcpDriver
    from sim_plant.catalog import device
    from sim_plant.serve_modbus import ModbusPlantServer

    pct = {"raw": [0, 10000], "eu": [0, 100]}
    cfg = {"inputs": [{"name": "y", "register": 0, "encoding": "float32"}],
           "outputs": [{"name": "u", "register": 100, "scaling": pct, "on_stop": "hold",
                        "safe_value": 0.0},
                       {"name": "v", "register": 101, "scaling": pct, "safe_value": 5.0},
                       {"name": "w", "register": 102, "scaling": pct}]}
    dev = device({"dt": 0.01, "channels": [
        {"plant": {"name": "foptd", "gain": 1.0, "tau": 1.0}, "actuator": a, "sensor": s}
        for a, s in (("u", "y"), ("v", "y2"), ("w", "y3"))]})
    server = ModbusPlantServer(dev, cfg, port=0).start_in_thread()
    drv = ModbusTcpDriver(host="127.0.0.1", port=server.port, **cfg).open()
    try:
        yield server, drv
    finally:
        drv.close()
        server.stop_thread()


def registers(port: int, address: int, count: int) -> list[int]:
    from pymodbus.client import ModbusTcpClient

    c = ModbusTcpClient("127.0.0.1", port=port)
    assert c.connect()
    try:
        return list(c.read_holding_registers(address, count=count, device_id=1).registers)
    finally:
        c.close()


def test_modbus_reads_its_outputs_back_in_engineering_units(modbus):
    server, drv = modbus
    res = drv.write_outputs({"u": 42.37, "v": 12.0, "w": 99.99})
    assert all(s.good for s in res.values())
    back = drv.read_outputs()
    assert registers(server.port, 100, 3) == [4237, 1200, 9999]
    assert {n: round(s.value, 6) for n, s in back.items()} == {"u": 42.37, "v": 12.0, "w": 99.99}
    assert {s.quality for s in back.values()} == {Quality.GOOD}


def _until_refused(port: int, timeout: float = 10.0) -> None:
    """Wait until nothing listens on ``port`` (a loaded machine closes the stopped server's
    socket late: a read once answered GOOD in the full suite)."""
    import socket
    import time

    end = time.monotonic() + timeout
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
        except ConnectionRefusedError:
            return
        except OSError:
            pass
        assert time.monotonic() < end, f"port {port} still accepts connections"
        time.sleep(0.05)


def test_read_back_of_a_lost_link_is_bad(modbus):
    server, drv = modbus
    drv.close()
    assert {s.reason for s in drv.read_outputs().values()} == {Reason.NOT_OPEN}
    server.stop_thread()
    _until_refused(server.port)
    drv.open()          # nothing listens any more
    back = drv.read_outputs(budget=0.5)
    assert {s.quality for s in back.values()} == {Quality.BAD}
    assert all(math.isnan(s.value) for s in back.values())


def test_planned_stop_holds_hold_outputs_and_writes_safe_ones(modbus):
    server, drv = modbus
    drv.write_outputs({"u": 42.37, "v": 12.0, "w": 33.0})
    rep = drv.write_stop_state()
    assert rep.held == {"u": pytest.approx(42.37)}
    assert set(rep.safe) == {"v"} and rep.safe["v"].good and rep.failed == []
    assert rep.untouched == ["w"]                 # safe, but no safe_value: left as it is
    assert registers(server.port, 100, 3) == [4237, 500, 3300]
    # the watchdog's path is unchanged: every safe_value, whatever on_stop says
    drv.write_safe_state()
    assert registers(server.port, 100, 3) == [0, 500, 3300]


def test_a_sim_driver_cannot_read_back():
    from drivers.base import AnalogInput
    from sim_plant.catalog import device
    from sim_plant.driver import SimDriver

    dev = device({"dt": 0.1, "channels": [{"plant": "eq36", "actuator": "u", "sensor": "y"}]})
    drv = SimDriver(dev, [AnalogInput("y")], [AnalogOutput("u", on_stop="hold")]).open()
    assert drv.reads_back is False and drv.read_outputs() == {}
    assert drv.write_stop_state().held == {"u": None}     # never written in this run


def test_runtime_unplanned_stop_drives_even_hold_outputs_safe(modbus, tmp_path):
    """``Runtime.shutdown(planned=False)`` (an exception out of the scan) is the fault path:
    every safe_value, whatever on_stop says; ``start_outputs`` continues from the read-back."""
    from runtime.clock import RealTimeClock
    from runtime.config.build import build
    from runtime.config.validate import load_config

    server, drv = modbus
    drv.write_outputs({"u": 42.37})
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"""\
scan: {{period: 0.1}}
drivers:
  plc:
    kind: modbus_tcp
    host: 127.0.0.1
    port: {server.port}
    inputs: [{{name: y, register: 0, encoding: float32}}]
    outputs:
      - {{name: u, register: 100, scaling: {{raw: [0, 10000], eu: [0, 100]}}, on_stop: hold,
         safe_value: 0.0}}
      - {{name: v, register: 101, scaling: {{raw: [0, 10000], eu: [0, 100]}}, safe_value: 5.0}}
loops:
  tic1: {{law: imsmc, model: {{kind: foptd, gain: 1, tau: 1, dead_time: 0.1}}, tuning: auto,
         pv: y, op: u, op_low: 0, op_high: 100, initial_mode: manual, initial_output: 3}}
""")
    rt = build(load_config(str(cfg)), clock=RealTimeClock())
    rt.open()
    (plan,) = rt.start_outputs()
    assert (plan.source, plan.value, plan.mode) == ("read-back", 42.37, Mode.MANUAL)
    rt.executive.run(scans=3, open_drivers=False)
    assert registers(server.port, 100, 1) == [4237]      # MANUAL at the read-back value
    rt.shutdown(planned=False)
    assert registers(server.port, 100, 2) == [0, 500]
    assert rt.stop_reports["plc"].held == {}
