"""The lockstep layer (``drivers.lockstep``) around any field driver that offers its hooks: the
same tests against the Modbus TCP driver (``RegisterLockstep``, served by the in-process
``ModbusPlantServer``) and the CAN driver (``FrameLockstep``, protocol versions 1 and 2, served
by ``CanPlantNode`` on the python-can virtual bus)."""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pytest

from drivers.base import Driver
from drivers.can import CanDriver
from drivers.lockstep import FrameLockstep, LockstepLayer, RegisterLockstep, lockstep_class
from drivers.modbus import ModbusRtuDriver, ModbusRtuOverTcpDriver, ModbusTcpDriver
from drivers.quality import Quality
from sim_plant.device import Channel, PlantDevice
from sim_plant.driver import SimDriver
from sim_plant.plants import PAPER_PLANTS
from sim_plant.serve_can import CanPlantNode
from sim_plant.serve_modbus import ModbusPlantServer
from tests.sil_wire.rig import PERIOD, can_io, field_driver, modbus_driver, modbus_io

_channels = itertools.count()


def _device() -> PlantDevice:
    return PlantDevice([Channel(PAPER_PLANTS["eq36"], "u", "y")], PERIOD)


def _reference(scans: int, u: float = 1.0) -> list[float]:
    """y(t_k), k < scans, of the plant with ``u`` applied from t = 0 (the device's own
    stepping, as the simulator does it)."""
    dev = _device()
    dev.advance_to(0.0)
    ys = []
    for k in range(scans):
        ys.append(dev.read(["y"])["y"])
        dev.write({"u": u})
        dev.advance_to((k + 1) * PERIOD)
    return ys


@dataclass
class Wire:
    """One transport: ``driver(**kw)`` builds a runtime driver in lockstep from ``io`` (the
    driver section without ``kind``); ``plant()`` is the simulator's :class:`LockstepPlant`;
    ``restart()`` replaces the simulator by a fresh one (state 0) on the same port or bus."""

    io: dict[str, Any]
    driver: Callable[..., Driver]
    plant: Callable[[], Any]
    restart: Callable[[], None]


@pytest.fixture(params=["modbus", "can_v1", "can_v2"])
def wire(request):
    drivers: list[Driver] = []
    if request.param == "modbus":
        servers = [ModbusPlantServer(_device(), modbus_io()).start_in_thread()]
        port = servers[0].port

        def make(io=None, **kw) -> Driver:
            d = modbus_driver(port, io, clock=lambda: 0.0, backoff_min=0.02, backoff_max=0.05, **kw)
            drivers.append(d)
            return d

        def restart() -> None:
            servers[-1].stop_thread()
            servers.append(ModbusPlantServer(_device(), modbus_io(), port=port).start_in_thread())

        yield Wire(modbus_io(), make, lambda: servers[-1].plant, restart)
        stop = [s.stop_thread for s in servers]
    else:
        io = can_io("virtual", f"layer-{next(_channels)}", embed=request.param == "can_v2")
        nodes = [CanPlantNode(_device(), io).start()]

        def make(io=io, **kw) -> Driver:
            d = field_driver(CanDriver, io, clock=lambda: 0.0, **kw)
            drivers.append(d)
            return d

        def restart() -> None:
            nodes[-1].stop()
            nodes.append(CanPlantNode(_device(), io).start())

        yield Wire(io, make, lambda: nodes[-1].plant, restart)
        stop = [n.stop for n in nodes]
    for d in drivers:
        d.close()
    for s in stop:
        s()


def test_the_layer_is_chosen_by_the_hooks_the_field_driver_offers():
    for cls, layer in ((ModbusTcpDriver, RegisterLockstep), (ModbusRtuOverTcpDriver, RegisterLockstep),
                       (ModbusRtuDriver, RegisterLockstep), (CanDriver, FrameLockstep)):
        ls = lockstep_class(cls)
        assert ls.__mro__[1:3] == (layer, LockstepLayer) and issubclass(ls, cls)
        assert lockstep_class(cls) is ls and lockstep_class(ls) is ls  # made once
        assert not issubclass(cls, LockstepLayer)  # the field driver itself knows no lockstep
    with pytest.raises(ValueError, match="SimDriver offers no lockstep hooks"):
        lockstep_class(SimDriver)
    with pytest.raises(TypeError, match="lockstep"):
        CanDriver(interface="virtual", channel="layer-x", lockstep={"tick_id": 1, "ack_id": 2, "period": 0.1})


def test_each_scan_advances_the_plant_once_and_reads_its_state(wire):
    d = wire.driver().open()
    ys = []
    for _ in range(60):
        s = d.read_inputs()["y"]
        assert s.quality is Quality.GOOD
        ys.append(s.value)
        assert d.write_outputs({"u": 1.0})["u"].good
    assert d.read_inputs()["y"].good  # the ack of state 60
    assert ys == _reference(60) and ys[-1] > 0.0  # 5 s dead time: the step shows from scan 51
    assert wire.plant().state == 60 and wire.plant().ignored == 0
    assert "lockstep_resyncs" not in d.stats.counters and d.stats.errors == 0


def test_an_input_only_driver_ticks_from_its_read(wire):
    d = wire.driver({k: v for k, v in wire.io.items() if k != "outputs"}).open()
    for _ in range(5):
        assert d.read_inputs()["y"].good
    assert wire.plant().state == 4  # reads 2..5 each sent the tick owed by the one before


def test_a_second_runtime_takes_the_plant_as_it_is(wire):
    """The plant does not reset when the controller restarts: a new runtime takes the
    simulator's current state, then drives it on, without a resync."""
    first = wire.driver().open()
    for _ in range(10):
        first.read_inputs()
        first.write_outputs({"u": 1.0})
    first.read_inputs()  # waits for ack 10
    first.close()
    assert wire.plant().state == 10
    second = wire.driver().open()
    s = second.read_inputs()["y"]
    assert s.good and s.value == _reference(11)[10]
    second.write_outputs({"u": 1.0})
    assert second.read_inputs()["y"].good and wire.plant().state == 11
    assert "lockstep_resyncs" not in second.stats.counters


def test_a_restarted_simulator_is_a_resync(wire):
    d = wire.driver().open()
    for _ in range(5):
        assert d.read_inputs()["y"].good
        d.write_outputs({"u": 1.0})
    wire.restart()  # a fresh plant at state 0
    # the first reads may still take the old simulator's last state (CAN: frames queued;
    # Modbus: COMMS_LOST until the connector reconnects)
    deadline = time.monotonic() + 10.0
    while "lockstep_resyncs" not in d.stats.counters and time.monotonic() < deadline:
        d.read_inputs()
        d.write_outputs({"u": 1.0})
        time.sleep(0.01)
    assert d.stats.counters["lockstep_resyncs"] == 1
    assert d.last_samples()["y"].good  # the resync read: the new plant at state 0
    for _ in range(3):
        assert d.read_inputs()["y"].good
        d.write_outputs({"u": 1.0})
    assert d.read_inputs()["y"].good  # the ack of state 4: the new plant driven on
    assert wire.plant().state == 4 and d.stats.counters["lockstep_resyncs"] == 1
