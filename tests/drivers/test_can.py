"""CAN driver on python-can's virtual bus, with a second bus object on the same channel as the
peer (the plant side)."""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path

import can
import pytest

from drivers.base import DriverContext, DriverInitializationError, Quality, Reason
from drivers.can import CAN_ERR_BUSOFF, CanDriver
from drivers.registry import create_driver
from tests.drivers.helpers import FakeClock, wait_until

DBC = Path(__file__).parent / "data" / "tank.dbc"
_channels = itertools.count()


@pytest.fixture
def channel():
    return f"smc-test-{next(_channels)}"


@pytest.fixture
def peer(channel):
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


def tank_status(level_raw: int, temp_raw: int, pressure_raw: int, dlc: int = 8) -> bytes:
    """TankStatus (0x100) built by hand: Level u16 Intel @0, Temp s12 Intel @16, Pressure u16
    Motorola with MSB at bit 39 (bytes 4-5, big-endian)."""
    b = bytearray(8)
    b[0:2] = level_raw.to_bytes(2, "little")
    t = temp_raw & 0xFFF
    b[2] = t & 0xFF
    b[3] = t >> 8
    b[4:6] = pressure_raw.to_bytes(2, "big")
    return bytes(b[:dlc])


def send(peer, fid, data, ext=False):
    peer.send(can.Message(arbitration_id=fid, data=data, is_extended_id=ext))


def rx_count(d):
    return d.stats.counters.get("frames_rx", 0)


def dbc_driver(channel, clock=None, **kw):
    inputs = kw.pop("inputs", [
        {"name": "level", "signal": "Level", "max_age": 0.5},
        {"name": "temp", "signal": "Temp"},
        {"name": "press", "signal": "Pressure", "message": "TankStatus"},
        {"name": "flow", "signal": "Flow"},
    ])  # fmt: skip
    outputs = kw.pop("outputs", [{"name": "valve", "signal": "Valve", "safe_value": 0.0},
                                 {"name": "pump", "signal": "Pump"}])  # fmt: skip
    return CanDriver(interface="virtual", channel=channel, dbc=DBC, inputs=inputs, outputs=outputs,
                     clock=clock or FakeClock(), **kw)  # fmt: skip


def test_dbc_signals_decoded(channel, peer):
    with dbc_driver(channel) as d:
        s = d.read_inputs()
        assert {x.reason for x in s.values()} == {Reason.NO_DATA}
        send(peer, 0x100, tank_status(4250, -123, 7500))
        send(peer, 0x19000000, (int((55.0 + 100) / 0.1)).to_bytes(2, "little"), ext=True)
        assert wait_until(lambda: rx_count(d) >= 2)
        s = d.read_inputs()
        assert all(x.good for x in s.values()), s
        assert s["level"].value == pytest.approx(42.5)
        assert s["temp"].value == pytest.approx(-12.3)
        assert s["press"].value == pytest.approx(7.5)
        assert s["flow"].value == pytest.approx(55.0)


def test_inline_signals(channel, peer):
    inputs = [
        # Motorola signed 16 bit, MSB at bit 7 (bytes 0-1 big-endian), 0.5 per bit, offset 10
        {"name": "a", "id": 0x300, "start": 7, "length": 16, "byte_order": "big_endian",
         "signed": True, "scale": 0.5, "offset": 10.0, "min": -1000, "max": 1000},
        # Intel unsigned 8 bit in byte 2
        {"name": "b", "id": 0x300, "start": 16, "length": 8, "scale": 2.0},
        # 29-bit id, 4 bits at bit 4 of byte 0, exact DLC 1
        {"name": "c", "id": 0x1ABCDE, "extended": True, "start": 4, "length": 4, "dlc": 1},
    ]  # fmt: skip
    with CanDriver(interface="virtual", channel=channel, inputs=inputs, clock=FakeClock()) as d:
        send(peer, 0x300, (-300).to_bytes(2, "big", signed=True) + bytes([21]))
        send(peer, 0x1ABCDE, bytes([0xA5]), ext=True)
        send(peer, 0x1ABCDE, bytes([0xA5]))  # same number as an 11-bit id: unknown
        assert wait_until(lambda: rx_count(d) >= 2 and d.stats.counters.get("unknown_id", 0) >= 1)
        s = d.read_inputs()
        assert s["a"].value == pytest.approx(-300 * 0.5 + 10.0) and s["a"].good
        assert s["b"].value == 42.0
        assert s["c"].value == 0xA


def test_wrong_dlc_then_recovery(channel, peer):
    with dbc_driver(channel) as d:
        send(peer, 0x100, tank_status(1000, 0, 0, dlc=4))
        assert wait_until(lambda: d.stats.counters.get("wrong_dlc", 0) == 1)
        s = d.read_inputs()
        for n in ("level", "temp", "press"):
            assert (s[n].quality, s[n].reason) == (Quality.BAD, Reason.WRONG_DLC)
        assert s["flow"].reason is Reason.NO_DATA
        send(peer, 0x100, tank_status(1000, 0, 0))
        assert wait_until(lambda: rx_count(d) >= 2)
        assert d.read_inputs()["level"].value == pytest.approx(10.0)


def test_remote_frames_counted_and_ignored(channel, peer):
    """An RTR frame on a signal's id (a node asking for it) carries no data: the signals keep
    their value and quality; before, its DLC made them BAD/WRONG_DLC."""
    with dbc_driver(channel) as d:
        send(peer, 0x100, tank_status(1000, 0, 0))
        assert wait_until(lambda: rx_count(d) == 1)
        for dlc in (0, 4, 8):
            peer.send(can.Message(arbitration_id=0x100, is_remote_frame=True, dlc=dlc,
                                  is_extended_id=False))
        assert wait_until(lambda: d.stats.counters.get("remote_frames", 0) == 3)
        s = d.read_inputs()
        assert s["level"].good and s["level"].value == pytest.approx(10.0)
        assert rx_count(d) == 1 and d.stats.counters.get("wrong_dlc", 0) == 0


def test_unknown_ids_counted_and_ignored(channel, peer):
    with dbc_driver(channel) as d:
        send(peer, 0x100, tank_status(500, 0, 0))
        for fid in (0x101, 0x7FF, 0x0):
            send(peer, fid, b"\x01\x02")
        assert wait_until(lambda: d.stats.counters.get("unknown_id", 0) == 3)
        assert d.read_inputs()["level"].value == pytest.approx(5.0)
        assert rx_count(d) == 1


def test_out_of_range_raw_values(channel, peer):
    with dbc_driver(channel) as d:
        send(peer, 0x100, tank_status(12000, -600, 10001))  # 120 %, -60 degC, 10.001 bar
        assert wait_until(lambda: rx_count(d) == 1)
        s = d.read_inputs()
        assert (s["level"].quality, s["level"].reason) == (Quality.OUT_OF_RANGE, Reason.ABOVE_RANGE)
        assert s["level"].value == pytest.approx(120.0)  # identity scaling: not clamped
        assert (s["temp"].quality, s["temp"].reason) == (Quality.OUT_OF_RANGE, Reason.BELOW_RANGE)
        assert s["press"].quality is Quality.OUT_OF_RANGE
        assert d.stats.counters["out_of_range"] == 3


def test_sender_stops_goes_stale(channel, peer):
    clock = FakeClock(1000.0)
    with dbc_driver(channel, clock) as d:
        send(peer, 0x100, tank_status(2500, 0, 0))
        assert wait_until(lambda: rx_count(d) == 1)
        assert d.read_inputs()["level"].good
        clock.t = 1000.5  # exactly max_age
        assert d.read_inputs()["level"].good
        clock.t = 1000.51
        s = d.read_inputs()
        assert (s["level"].quality, s["level"].reason) == (Quality.STALE, Reason.STALE)
        assert s["level"].value == pytest.approx(25.0) and s["level"].timestamp == 1000.0
        assert s["temp"].good  # no max_age on temp
        send(peer, 0x100, tank_status(2600, 0, 0))  # the sender resumes
        assert wait_until(lambda: rx_count(d) == 2)
        s = d.read_inputs()["level"]
        assert s.good and s.value == pytest.approx(26.0) and s.timestamp == 1000.51


def test_outputs_encoded_cyclic(channel, peer):
    with dbc_driver(channel) as d:
        r = d.write_outputs({"valve": 55.5, "pump": 1200.0})
        assert r["valve"].good and r["pump"].good
        m = peer.recv(2.0)
        assert m.arbitration_id == 0x200 and not m.is_extended_id
        assert bytes(m.data) == (5550).to_bytes(2, "little") + (1200).to_bytes(2, "little")
        # only the valve written: the pump keeps its value; the frame goes out every call
        r = d.write_outputs({"valve": 120.0})
        assert (r["valve"].quality, r["valve"].reason, r["valve"].value) == (Quality.OUT_OF_RANGE, Reason.CLAMPED, 100.0)
        m = peer.recv(2.0)
        assert bytes(m.data) == (10000).to_bytes(2, "little") + (1200).to_bytes(2, "little")
        d.write_outputs({})
        d.write_safe_state()
        m = peer.recv(2.0)
        assert bytes(m.data)[:2] == b"\x00\x00"
        assert d.stats.counters["frames_tx"] == 3


def test_outputs_on_change_with_heartbeat(channel, peer):
    clock = FakeClock(0.0)
    with dbc_driver(channel, clock, tx_mode="on_change", heartbeat=1.0) as d:
        d.write_outputs({"valve": 10.0, "pump": 1.0})
        d.write_outputs({"valve": 10.0, "pump": 1.0})  # unchanged, heartbeat not due
        assert d.send_heartbeats() == {}
        clock.t = 0.5
        d.write_outputs({"valve": 11.0})  # changed
        clock.t = 1.49
        assert d.send_heartbeats() == {}
        clock.t = 1.5
        d.send_heartbeats()  # due: resent with the held values
        frames = []
        while (m := peer.recv(0.5)) is not None:
            frames.append(bytes(m.data))
        assert frames == [
            (1000).to_bytes(2, "little") + (1).to_bytes(2, "little"),
            (1100).to_bytes(2, "little") + (1).to_bytes(2, "little"),
            (1100).to_bytes(2, "little") + (1).to_bytes(2, "little"),
        ]


def test_bus_off_is_bad_until_traffic_resumes(channel, peer):
    with dbc_driver(channel) as d:
        send(peer, 0x100, tank_status(100, 0, 0))
        assert wait_until(lambda: rx_count(d) == 1)
        peer.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, data=bytes(8)))
        assert wait_until(lambda: d.stats.counters.get("bus_off", 0) == 1)
        s = d.read_inputs()
        assert {(x.quality, x.reason) for x in s.values()} == {(Quality.BAD, Reason.BUS_OFF)}
        assert math.isnan(s["level"].value)
        send(peer, 0x100, tank_status(200, 0, 0))
        assert wait_until(lambda: rx_count(d) == 2)
        assert d.read_inputs()["level"].value == pytest.approx(2.0)


def test_dbc_and_inline_in_one_driver_and_registry(channel, peer):
    d = create_driver(
        "can", {"interface": "virtual", "channel": channel, "dbc": str(DBC),
                "inputs": [{"name": "level", "signal": "Level"}, {"name": "x", "id": 0x10, "start": 0, "length": 8}]},
        name="can", clock=FakeClock(), context=DriverContext(0.1),
    )  # fmt: skip
    with d:
        send(peer, 0x10, b"\x07")
        send(peer, 0x100, tank_status(300, 0, 0))
        assert wait_until(lambda: rx_count(d) == 2)
        s = d.read_inputs()
        assert (s["x"].value, s["level"].value) == (7.0, pytest.approx(3.0))


def test_open_errors_are_initialisation_errors(channel):
    with pytest.raises(DriverInitializationError):
        CanDriver(interface="no-such-interface", channel="x", inputs=[]).open()
    with pytest.raises(DriverInitializationError, match="DBC"):
        CanDriver(interface="virtual", channel=channel, dbc="/nonexistent.dbc")


@pytest.mark.parametrize(
    "cfg, match",
    [
        ({"name": "a", "signal": "Nope"}, "no signal"),
        ({"name": "a", "signal": "Level", "start": 3}, "unknown keys"),
        ({"name": "a", "id": 0x800, "start": 0, "length": 8}, "out of range"),
        ({"name": "a", "id": 0x10, "length": 8}, "start"),
        ({"name": "a", "id": 0x10, "start": 60, "length": 8}, "8 bytes"),
        ({"name": "a", "id": 0x10, "start": 0, "length": 8, "byte_order": "pdp"}, "byte_order"),
        ({"name": "a", "id": 0x10, "start": 0, "length": 8, "scale": 0}, "scale"),
        ({"name": "a", "id": 0x10, "start": 0, "length": 16, "dlc": 1}, "dlc"),
    ],
)
def test_config_errors(channel, cfg, match):
    with pytest.raises(ValueError, match=match):
        CanDriver(interface="virtual", channel=channel, dbc=DBC, inputs=[cfg])


def test_dbc_and_inline_signals_cannot_share_a_frame(channel):
    inputs = [{"name": "level", "signal": "Level"}, {"name": "a", "id": 0x100, "start": 0, "length": 8}]
    with pytest.raises(ValueError, match="mixes"):
        CanDriver(interface="virtual", channel=channel, dbc=DBC, inputs=inputs)
