"""CANopen (CiA 401) driver on python-can's virtual bus against a simulated analog I/O module:
a ``canopen.LocalNode`` (the package's SDO server, NMT slave and PDO encoder) on a second bus
object of the same virtual channel.

Kept lean (drivers, python-can, canopen only): tests/vcan/test_canopen_vcan.py imports
:class:`Cia401Slave` from here and runs in a slow QEMU guest.
"""

from __future__ import annotations

import itertools
import math
import struct
import time

import can
import canopen
import pytest

from drivers.base import DriverContext, DriverInitializationError, Quality, Reason
from drivers.canopen import AI_INDEX, AO_INDEX, CanopenDriver, cia401_object_dictionary
from drivers.registry import create_driver
from tests.drivers.helpers import FakeClock, wait_until

NODE = 5
_channels = itertools.count()


class Cia401Slave:
    """A CiA 401 analog module simulated with ``canopen.LocalNode``.

    It answers SDO from its object dictionary (the driver's mapping writes land in
    ``node.data_store``), follows NMT, and on NMT start (re)reads its PDO configuration the
    way a device activates it: TPDOs then carry ``0x6401`` as mapped, RPDOs are decoded into
    ``received`` ({0x6411 sub-index: raw}). Heartbeats are sent by hand (:meth:`heartbeat`)
    unless the master wrote 0x1017, which starts ``canopen``'s periodic producer.
    """

    def __init__(self, interface: str, channel: str, node_id: int = NODE, inputs: int = 8,
                 outputs: int = 4, od=None) -> None:  # fmt: skip
        self.bus = can.Bus(interface=interface, channel=channel)
        self.net = canopen.Network(self.bus)
        self.net.NOTIFIER_CYCLE = 0.1
        self.node = canopen.LocalNode(node_id, od or cia401_object_dictionary(node_id, inputs, outputs))
        self.net.add_node(self.node)
        self.net.subscribe(0, self._after_nmt)  # after the NmtSlave's own handler
        self.net.connect()
        self.received: dict[int, int] = {}
        self.rpdo_frames = 0
        self.starts = 0

    # -- NMT --------------------------------------------------------------------------------
    @property
    def state(self) -> str:
        return self.node.nmt.state

    def _after_nmt(self, can_id, data, timestamp) -> None:
        if self.node.nmt.state == "OPERATIONAL":
            self.node.tpdo.read()  # through the local SDO server: what the master configured
            self.node.rpdo.read()
            for m in self.node.rpdo.map.values():
                m.callbacks = [self._on_rpdo]
            self.starts += 1

    def wait_started(self, n: int = 1) -> None:
        """Until the node has processed ``n`` NMT starts (the driver's open returns as soon as
        it has sent its start command; the node handles it on its own thread)."""
        assert wait_until(lambda: self.starts >= n), "node not started"

    def _on_rpdo(self, m) -> None:
        self.rpdo_frames += 1
        for var in m.map:
            if var.index == AO_INDEX:
                self.received[var.subindex] = var.raw

    def heartbeat(self, state: int = 5) -> None:
        self.net.send_message(0x700 + self.node.id, [state])

    def reboot(self) -> None:
        """A power cycle: volatile configuration lost, boot-up message, PRE-OPERATIONAL."""
        self.node.nmt.stop_heartbeat()
        self.node.data_store.clear()
        self.node.nmt.send_command(0x81)  # -> INITIALISING, sends the boot-up message
        self.node.nmt._state = 127  # boot-up done: PRE-OPERATIONAL

    # -- process data -----------------------------------------------------------------------
    def set_inputs(self, values: dict[int, int]) -> None:
        for ch, v in values.items():
            self.node.set_data(AI_INDEX, ch, struct.pack("<h", v))

    def send_inputs(self) -> int:
        """Transmit every enabled TPDO with the current 0x6401 values; returns how many."""
        sent = 0
        for m in self.node.tpdo.map.values():
            if m.enabled and m.map:
                for var in m.map:
                    var.raw = self.node.sdo[var.index][var.subindex].raw
                m.transmit()
                sent += 1
        return sent

    def send_raw(self, cob_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def stored(self, index: int, sub: int) -> int:
        """A value of the node's dictionary as the SDO server would upload it."""
        entry = self.node.sdo[index]
        return (entry if sub == 0 and not hasattr(entry, "od") or not hasattr(entry, "__getitem__")
                else entry[sub]).raw  # fmt: skip

    def close(self) -> None:
        self.node.nmt.stop_heartbeat()
        self.net.disconnect()


@pytest.fixture
def channel():
    return f"smc-canopen-{next(_channels)}"


@pytest.fixture
def slave(channel):
    s = Cia401Slave("virtual", channel)
    yield s
    s.close()


INPUTS = [
    {"name": "level", "channel": 1, "scaling": {"type": "s7", "eu": [0, 100]}, "max_age": 0.5},
    {"name": "temp", "channel": 2, "scaling": {"type": "linear", "raw": [-32768, 32767], "eu": [-50, 150]}},
    {"name": "flow", "channel": 6, "scaling": {"type": "4-20mA", "eu": [0, 10], "raw": [0, 27648]}},
]  # fmt: skip
OUTPUTS = [
    {"name": "valve", "channel": 1, "scaling": {"type": "s7", "eu": [0, 100]}, "safe_value": 0.0},
    {"name": "pump", "channel": 3},
]


def driver(channel, clock=None, **kw):
    kw.setdefault("inputs", INPUTS)
    kw.setdefault("outputs", OUTPUTS)
    kw.setdefault("heartbeat_time", None)  # the tests send heartbeats by hand unless they ask
    kw.setdefault("sdo_timeout", 0.5)
    return CanopenDriver(interface="virtual", channel=channel, node_id=NODE, clock=clock or FakeClock(), **kw)


def rx(d):
    return d.stats.counters.get("pdos_rx", 0)


def test_open_configures_mapping_by_sdo_and_starts_node(channel, slave):
    with driver(channel, heartbeat_time=0.05, event_timer=0.2, clock=None) as d:
        slave.wait_started()
        # TPDO2 carries channels 1, 2 (block 1..4); TPDO3 channel 6 (block 5..8), packed
        assert slave.stored(0x1A01, 0) == 2
        assert [slave.stored(0x1A01, s) for s in (1, 2)] == [0x64010110, 0x64010210]
        assert (slave.stored(0x1A02, 0), slave.stored(0x1A02, 1)) == (1, 0x64010610)
        assert slave.stored(0x1801, 1) == 0x280 + NODE  # valid (bit 31 clear)
        assert slave.stored(0x1802, 1) == 0x380 + NODE
        assert slave.stored(0x1801, 2) == 255 and slave.stored(0x1801, 5) == 200  # ms
        # RPDO2 carries outputs 1 and 3
        assert [slave.stored(0x1601, s) for s in (0, 1, 2)] == [2, 0x64110110, 0x64110310]
        assert slave.stored(0x1401, 1) == 0x300 + NODE
        assert slave.stored(0x6423, 0) is True
        assert slave.stored(0x1017, 0) == 50
        assert slave.state == "OPERATIONAL"
        # the node's own heartbeat producer (started by the 0x1017 write) reaches the consumer
        assert wait_until(lambda: d.nmt_state == "OPERATIONAL")
        slave.set_inputs({1: 13824})
        slave.send_inputs()
        assert wait_until(lambda: rx(d) >= 2)
        s = d.read_inputs()["level"]
        assert s.good and s.value == pytest.approx(50.0)


def test_inputs_read_with_scaling(channel, slave):
    clock = FakeClock(100.0)
    with driver(channel, clock) as d:
        slave.wait_started()
        slave.heartbeat()
        s = d.read_inputs()
        assert {x.reason for x in s.values()} == {Reason.NO_DATA}
        # level 27648 = 100 %; temp -32768 = -50 degC; flow 13824 = 12 mA = 5 m3/h
        slave.set_inputs({1: 27648, 2: -32768, 6: 13824})
        assert slave.send_inputs() == 2
        assert wait_until(lambda: rx(d) == 2)
        s = d.read_inputs()
        assert all(x.good for x in s.values()), s
        assert s["level"].value == pytest.approx(100.0)
        assert s["temp"].value == pytest.approx(-50.0)
        assert s["flow"].value == pytest.approx(5.0)
        assert s["level"].timestamp == 100.0
        # -1000 counts = 3.42 mA < 3.6 mA: NE 43 failure; S7 overrange 30000: OUT_OF_RANGE
        slave.set_inputs({1: 30000, 6: -1000})
        slave.send_inputs()
        assert wait_until(lambda: rx(d) == 4)
        s = d.read_inputs()
        assert (s["level"].quality, s["level"].reason) == (Quality.OUT_OF_RANGE, Reason.ABOVE_RANGE)
        assert (s["flow"].quality, s["flow"].reason) == (Quality.BAD, Reason.SENSOR_FAILURE)


def test_outputs_sent_as_rpdo(channel, slave):
    with driver(channel) as d:
        slave.wait_started()
        slave.heartbeat()
        wire = can.Bus(interface="virtual", channel=channel)  # a third bus: see the raw frame
        try:
            r = d.write_outputs({"valve": 25.0, "pump": -1234})
            assert r["valve"].good and r["pump"].good, r
            assert wait_until(lambda: slave.received == {1: 6912, 3: -1234})
            m = wire.recv(2.0)
            assert m.arbitration_id == 0x300 + NODE
            assert bytes(m.data) == struct.pack("<hh", 6912, -1234)
            # only the valve written: the pump keeps its value; clamped values are reported
            r = d.write_outputs({"valve": 150.0})
            assert (r["valve"].quality, r["valve"].reason, r["valve"].value) == (
                Quality.OUT_OF_RANGE, Reason.CLAMPED, 100.0)  # fmt: skip
            assert wait_until(lambda: slave.received == {1: 27648, 3: -1234})
            r = d.write_outputs({"pump": 40000.0})  # beyond INTEGER16
            assert r["pump"].reason is Reason.CLAMPED and r["pump"].value == 32767
            assert wait_until(lambda: slave.received.get(3) == 32767)
            d.write_safe_state()
            assert wait_until(lambda: slave.received.get(1) == 0)
            assert d.stats.counters["pdos_tx"] == 4
        finally:
            wire.shutdown()


def test_outputs_on_change_with_period(channel, slave):
    clock = FakeClock(0.0)
    with driver(channel, clock, tx_mode="on_change", tx_period=1.0) as d:
        slave.wait_started()
        slave.heartbeat()
        d.write_outputs({"valve": 10.0, "pump": 1})
        d.write_outputs({"valve": 10.0, "pump": 1})  # unchanged, period not elapsed
        assert d.send_due() == {}
        clock.t = 0.5
        d.write_outputs({"valve": 20.0})
        clock.t = 1.49
        assert d.send_due() == {}
        clock.t = 1.5
        d.send_due()
        assert wait_until(lambda: slave.rpdo_frames == 3)
        assert slave.received == {1: round(0.2 * 27648), 3: 1}
        assert d.stats.counters["pdos_tx"] == 3


def test_runtime_heartbeat_producer_sends_from_service_at_its_period(channel, slave):
    """``producer_heartbeat``: 0x700 + the runtime's node id, state OPERATIONAL, sent by
    ``service()`` (the scan) once per ``period`` of the driver clock; none once closed."""
    seen = []
    listener = can.Bus(interface="virtual", channel=channel)
    clock = FakeClock(0.0)
    try:
        with driver(channel, clock=clock, producer_heartbeat={"node_id": 100, "period": 0.5}) as d:
            slave.wait_started()
            for _ in range(3):              # t = 0, 0.2, 0.4: one heartbeat
                d.service()
                clock.t += 0.2
            d.service()                     # t = 0.6: the second
            assert d.stats.counters["heartbeats_tx"] == 2
        d.service()                         # closed: nothing
        while (m := listener.recv(timeout=0.2)) is not None:
            if m.arbitration_id == 0x700 + 100:
                seen.append(bytes(m.data))
    finally:
        listener.shutdown()
    assert seen == [b"\x05", b"\x05"]


def test_heartbeat_loss_is_bad_then_good_on_resume(channel, slave):
    clock = FakeClock(0.0)
    with driver(channel, clock, heartbeat_timeout=0.5) as d:
        slave.wait_started()
        slave.heartbeat()
        assert wait_until(lambda: d.stats.counters.get("heartbeats", 0) == 1)
        slave.set_inputs({1: 2765})
        slave.send_inputs()
        assert wait_until(lambda: rx(d) == 2)
        clock.t = 0.5  # exactly the consumer time: still alive
        assert d.read_inputs()["level"].good
        clock.t = 0.51
        s = d.read_inputs()
        assert {(x.quality, x.reason) for x in s.values()} == {(Quality.BAD, Reason.COMMS_LOST)}
        assert all(math.isnan(x.value) for x in s.values())
        w = d.write_outputs({"valve": 1.0})
        assert (w["valve"].quality, w["valve"].reason) == (Quality.BAD, Reason.COMMS_LOST)
        assert "no heartbeat" in d.stats.last_error
        slave.heartbeat()  # the node is back
        assert wait_until(lambda: d.stats.counters["heartbeats"] == 2)
        s = d.read_inputs()
        assert s["temp"].good  # no max_age: the held value is usable again
        assert s["level"].quality is Quality.STALE  # 0.51 s old, max_age 0.5
        slave.send_inputs()
        assert wait_until(lambda: rx(d) == 4)
        s = d.read_inputs()["level"]
        assert s.good and s.value == pytest.approx(10.0, abs=0.01) and s.timestamp == 0.51
        assert d.write_outputs({"valve": 1.0})["valve"].good


def test_heartbeat_with_other_nmt_state_is_comms_lost_and_node_restarted(channel, slave):
    with driver(channel, clock=None, heartbeat_timeout=5.0, restart_backoff=0.05) as d:
        slave.wait_started()
        starts = slave.starts
        slave.node.nmt.state = "PRE-OPERATIONAL"  # e.g. another master, or a local fault
        slave.heartbeat(127)
        assert wait_until(lambda: d.nmt_state == "PRE-OPERATIONAL")
        assert d.read_inputs()["level"].reason is Reason.COMMS_LOST
        assert wait_until(lambda: slave.starts > starts)  # the supervisor sent NMT start
        slave.heartbeat(5)
        assert wait_until(lambda: d.nmt_state == "OPERATIONAL")
        assert d.read_inputs()["level"].reason is Reason.NO_DATA  # link fine, nothing sent yet


def test_node_reboot_is_reconfigured_in_the_background(channel, slave):
    with driver(channel, clock=None, heartbeat_timeout=None, restart_backoff=0.05) as d:
        slave.wait_started()
        slave.reboot()
        assert slave.stored(0x1A01, 0) == 4  # back to the OD default (CiA 401 block 1..4)
        assert slave.stored(0x1801, 5) == 0 and slave.state == "PRE-OPERATIONAL"
        slave.wait_started(2)
        assert slave.stored(0x1801, 5) == 100  # event timer written again
        assert d.stats.counters["boot_ups"] == 1 and d.stats.reconnects == 1
        slave.set_inputs({1: 0, 2: 0, 6: 27648})
        slave.send_inputs()
        assert wait_until(lambda: rx(d) == 2)
        assert d.read_inputs()["flow"].value == pytest.approx(10.0)


def test_stale_pdos(channel, slave):
    clock = FakeClock(10.0)
    with driver(channel, clock, heartbeat_timeout=None) as d:
        slave.wait_started()
        slave.set_inputs({1: 27648})
        slave.send_inputs()
        assert wait_until(lambda: rx(d) == 2)
        clock.t = 10.5
        assert d.read_inputs()["level"].good
        clock.t = 10.51
        s = d.read_inputs()
        assert (s["level"].quality, s["level"].reason) == (Quality.STALE, Reason.STALE)
        assert s["level"].value == pytest.approx(100.0) and s["level"].timestamp == 10.0
        assert s["temp"].good  # no max_age
        slave.send_inputs()
        assert wait_until(lambda: rx(d) == 4)
        s = d.read_inputs()["level"]
        assert s.good and s.timestamp == 10.51


def test_wrong_length_pdo(channel, slave):
    with driver(channel, heartbeat_timeout=None) as d:
        slave.wait_started()
        slave.send_raw(0x280 + NODE, struct.pack("<h", 27648))  # 2 bytes, mapping needs 4
        assert wait_until(lambda: d.stats.counters.get("wrong_length", 0) == 1)
        s = d.read_inputs()
        assert (s["level"].quality, s["level"].reason) == (Quality.BAD, Reason.WRONG_DLC)
        assert s["temp"].reason is Reason.WRONG_DLC
        assert s["flow"].reason is Reason.NO_DATA  # other PDO
        slave.send_raw(0x280 + NODE, struct.pack("<hhh", 27648, 0, 99))  # longer: first bytes used
        assert wait_until(lambda: rx(d) == 1)
        s = d.read_inputs()
        assert s["level"].value == pytest.approx(100.0) and s["temp"].good
        assert d.stats.counters["pdo_too_long"] == 1
        slave.send_raw(0x180 + NODE, b"\x01")  # TPDO1 (digital inputs), not ours: ignored
        slave.send_raw(0x380 + NODE, b"")  # empty TPDO3
        assert wait_until(lambda: d.stats.counters.get("wrong_length", 0) == 2)
        assert d.read_inputs()["flow"].reason is Reason.WRONG_DLC


def test_bus_off_is_bad_until_the_node_is_heard(channel, slave):
    with driver(channel, heartbeat_timeout=None) as d:
        slave.wait_started()
        slave.send_inputs()
        assert wait_until(lambda: rx(d) == 2)
        slave.bus.send(can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8)))
        assert wait_until(lambda: d.stats.counters.get("bus_off", 0) == 1)
        assert {x.reason for x in d.read_inputs().values()} == {Reason.BUS_OFF}
        slave.heartbeat()
        assert wait_until(lambda: d.stats.counters.get("heartbeats", 0) == 1)
        assert d.read_inputs()["level"].good


def test_fixed_mapping_without_sdo(channel, slave):
    """configure/check_device off: no SDO at all, the node's default CiA 401 mapping is
    assumed (whole 4-channel blocks: TPDO2 = inputs 1..4, TPDO3 = 5..8)."""
    with driver(channel, configure=False, check_device=False, heartbeat_timeout=None) as d:
        slave.wait_started()
        assert wait_until(lambda: slave.state == "OPERATIONAL")
        assert slave.stored(0x1801, 5) == 0  # nothing written
        slave.set_inputs({1: 27648, 2: 0, 3: 7, 6: 27648})
        assert slave.send_inputs() == 2
        assert wait_until(lambda: rx(d) == 2)
        s = d.read_inputs()
        assert s["level"].value == pytest.approx(100.0) and s["flow"].value == pytest.approx(10.0)
        d.write_outputs({"valve": 50.0, "pump": 3})
        assert wait_until(lambda: slave.received == {1: 13824, 2: 0, 3: 3, 4: 0})


def test_explicit_pdo_layout(channel, slave):
    tpdos = [{"number": 1, "cob_id": 0x190, "channels": [6, 2]}]
    with driver(channel, tpdos=tpdos, outputs=[], heartbeat_timeout=None, inputs=INPUTS[1:]) as d:
        slave.wait_started()
        assert [slave.stored(0x1A00, s) for s in (0, 1, 2)] == [2, 0x64010610, 0x64010210]
        slave.set_inputs({2: 32767, 6: 27648})
        slave.send_inputs()
        assert wait_until(lambda: rx(d) == 1)
        s = d.read_inputs()
        assert s["temp"].value == pytest.approx(150.0) and s["flow"].value == pytest.approx(10.0)


def test_sdo_failures_at_open_are_initialisation_errors(channel, slave):
    d = CanopenDriver(interface="virtual", channel=channel, node_id=NODE + 1, inputs=INPUTS,
                      sdo_timeout=0.05, clock=FakeClock())  # fmt: skip
    with pytest.raises(DriverInitializationError, match=r"node 6: reading 0x1000 device type: no SDO response"):
        d.open()
    assert not d.is_open and d.bus is None
    # the node answers but has only one RPDO: the mapping write is aborted
    other = f"{channel}-b"
    s2 = Cia401Slave("virtual", other, od=cia401_object_dictionary(NODE, 8, 4, rpdos=1))
    try:
        with pytest.raises(DriverInitializationError, match=r"mapping RPDO2: SDO abort Code 0x06020000"):
            driver(other).open()
    finally:
        s2.close()
    slave.node.data_store.setdefault(0x1000, {})[0] = struct.pack("<L", 0x00020192)  # profile 402
    with pytest.raises(DriverInitializationError, match="profile 402, not 401"):
        driver(channel).open()
    with driver(channel, expect_profile=None, heartbeat_timeout=None) as d:
        slave.wait_started()
        assert d.is_open


def test_registry_and_closed_driver(channel, slave):
    d = create_driver("canopen", {"interface": "virtual", "channel": channel, "node_id": NODE,
                                  "inputs": [{"name": "x", "channel": 1}], "heartbeat_time": None},
                      name="io", clock=time.monotonic, context=DriverContext(0.1))  # fmt: skip
    assert isinstance(d, CanopenDriver)
    assert d.read_inputs()["x"].reason is Reason.NOT_OPEN
    with d:
        slave.wait_started()
        slave.heartbeat()
        slave.set_inputs({1: -7})
        slave.send_inputs()
        assert wait_until(lambda: rx(d) == 1)
        assert d.read_inputs()["x"].value == -7.0
    assert d.read_inputs()["x"].reason is Reason.NOT_OPEN


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"node_id": 0}, "node_id"),
        ({"node_id": 128}, "node_id"),
        ({"inputs": [{"name": "a"}]}, "channel"),
        ({"inputs": [{"name": "a", "channel": 1, "register": 3}]}, "unknown keys"),
        ({"inputs": [{"name": "a", "channel": 1}, {"name": "b", "channel": 1}]}, "already used"),
        ({"inputs": [{"name": "a", "channel": 13}]}, "beyond the CiA 401 default"),
        ({"outputs": [{"name": "a", "channel": 1, "scaling": {"raw": "0-65535", "eu": [0, 1]}}]}, "INTEGER16"),
        ({"tpdos": [{"number": 5, "channels": [1]}], "inputs": [{"name": "a", "channel": 1}]}, "cob_id"),
        ({"tpdos": [{"number": 1, "channels": [1, 2, 3, 4, 5]}]}, "1 to 4"),
        ({"tpdos": [{"number": 1, "channels": [2]}], "inputs": [{"name": "a", "channel": 1}]}, "no PDO"),
        ({"heartbeat_time": 0.5, "heartbeat_timeout": 0.5}, "heartbeat_timeout"),
        ({"tx_mode": "sometimes"}, "tx_mode"),
        ({"sdo_timeout": 0}, "sdo_timeout"),
        ({"producer_heartbeat": {"node_id": NODE, "period": 0.1}}, "must differ from the node"),
        ({"producer_heartbeat": {"node_id": 1, "period": 0}}, "producer_heartbeat.period"),
    ],
)
def test_config_errors(kw, match):
    kw = {"node_id": NODE, **kw}
    with pytest.raises(ValueError, match=match):
        CanopenDriver(interface="virtual", channel="unused", **kw)


def test_eds_missing_or_incomplete(tmp_path):
    with pytest.raises(DriverInitializationError, match="EDS"):
        CanopenDriver(interface="virtual", channel="x", node_id=NODE, eds=tmp_path / "none.eds")
    eds = tmp_path / "ai_only.eds"
    canopen.export_od(cia401_object_dictionary(NODE, 4, 0, rpdos=0), str(eds))
    with pytest.raises(DriverInitializationError, match="lacks objects 0x6411"):
        CanopenDriver(interface="virtual", channel="x", node_id=NODE, eds=eds,
                      outputs=[{"name": "a", "channel": 1}])  # fmt: skip
    d = CanopenDriver(interface="virtual", channel="x", node_id=NODE, eds=eds, inputs=[{"name": "a", "channel": 1}])
    assert AI_INDEX in d.od
