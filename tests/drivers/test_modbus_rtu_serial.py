"""modbus_rtu end to end: the driver on one end of a pseudo-terminal pair, a pymodbus 3.16 RTU
serial server (``SimDevice`` per device id) on the other (:mod:`tests.drivers.serial_pair`)."""

from __future__ import annotations

import math
import sys
import time

import pytest

pytest.importorskip("serial", reason="modbus_rtu needs pyserial (extra 'serial')")

from drivers.base import DriverContext, DriverInitializationError, Quality, Reason  # noqa: E402
from drivers.modbus import ModbusRtuDriver, rtu_timing  # noqa: E402
from drivers.registry import create_driver  # noqa: E402
from tests.drivers.helpers import reference_regs as regs  # noqa: E402
from tests.drivers.helpers import wait_until  # noqa: E402
from tests.drivers.modbus_server import N_REGISTERS  # noqa: E402
from tests.drivers.serial_pair import PtyPair, RtuLine  # noqa: E402

FAST = dict(timeout=0.2, connect_timeout=0.5, backoff_min=0.02, backoff_max=0.2)
# A Linux pty refuses PARENB (tcsetattr: EINVAL, on this 6.x kernel), so every end-to-end test
# runs without parity; parity only changes the character time (test_rtu_timing_figures).
LINE = dict(baudrate=19200, parity="N", stopbits=1)


@pytest.fixture
def pair(tmp_path):
    with PtyPair(tmp_path) as p:
        yield p


@pytest.fixture
def line(pair):
    srv = RtuLine(pair.far, device_ids=(1, 2), **LINE).start()
    yield srv
    srv.stop()


def rtu(pair, **kw) -> ModbusRtuDriver:
    return ModbusRtuDriver(pair.near, **{**LINE, **FAST, **kw})


# --------------------------------------------------------------------------- reads and writes
#: (point config, table, registers stored, expected EU value); all read in two requests
READ_CASES = [
    ({"register": 100, "scaling": {"type": "4-20mA", "eu": [0, 100], "raw": [0, 27648]}},
     "holding", [13824], 50.0),  # 12 mA
    ({"register": 101, "encoding": "int16", "scaling": {"type": "linear", "raw": [-27648, 27648], "eu": [-100, 100]}},
     "holding", regs("h", -1000), -1000 / 276.48),
    ({"register": 102, "encoding": "int32"}, "holding", regs("i", -123456), -123456),
    ({"register": 104, "encoding": "uint32", "word_order": "little"}, "holding",
     regs("I", 4_000_000_000, "little"), 4_000_000_000),
    ({"register": 106, "encoding": "float32", "word_order": "little", "byte_order": "little"}, "holding",
     regs("f", 12.5, "little", "little"), 12.5),
    ({"register": 108, "encoding": "float32", "scaling": {"type": "linear", "raw": [0, 1], "eu": [0, 400]}},
     "holding", regs("f", 0.25), 100.0),
    ({"register": 110, "encoding": "float32"}, "holding", [0x7FC0, 0x0000], None),  # NaN: DECODE_ERROR
    ({"register": 200, "scaling": {"type": "s7", "eu": [0, 10]}}, "input", [27648], 10.0),
]  # fmt: skip


@pytest.mark.parametrize(
    "serial", [dict(baudrate=9600, stopbits=2), dict(baudrate=19200), dict(baudrate=115200)],
    ids=["9600-8N2", "19200-8N1", "115200-8N1"],
)
def test_reads_each_type_with_scaling(pair, serial):
    srv = RtuLine(pair.far, device_ids=(1,), **serial).start()
    try:
        inputs = []
        for i, (cfg, table, stored, _) in enumerate(READ_CASES):
            srv.set(cfg["register"], stored, fc=3 if table == "holding" else 4)
            inputs.append({"name": f"p{i}", "table": table, **cfg})
        with ModbusRtuDriver(pair.near, inputs=inputs, **serial, **FAST) as d:
            s = d.read_inputs(budget=1.0)
            for i, (cfg, _, _, expected) in enumerate(READ_CASES):
                got = s[f"p{i}"]
                if expected is None:
                    assert (got.quality, got.reason) == (Quality.BAD, Reason.DECODE_ERROR), cfg
                else:
                    assert got.good and got.value == pytest.approx(expected), (cfg, got)
            assert d.stats.requests == 2  # holding 100..111 in one request, input 200 in another
            # on the wire: two RTU requests of 8 bytes (address, function, start, count, CRC-16)
            # and their replies of 5 + 2n bytes (address, function, byte count, data, CRC-16)
            assert pair.bytes_to_far == 2 * 8
            assert pair.bytes_to_near == (5 + 2 * 12) + (5 + 2 * 1)
    finally:
        srv.stop()


#: (point config, EU value written, registers expected); one contiguous function-16 block
WRITE_CASES = [
    ({"register": 300, "scaling": {"type": "4-20mA", "eu": [0, 100], "raw": [0, 27648]}}, 25.0, [6912]),
    ({"register": 301, "encoding": "int16"}, -7.0, regs("h", -7)),
    ({"register": 302, "encoding": "int32", "word_order": "little"}, -70000.0, regs("i", -70000, "little")),
    ({"register": 304, "encoding": "uint32", "byte_order": "little"}, 3_000_000_001.0,
     regs("I", 3_000_000_001, "big", "little")),
    ({"register": 306, "encoding": "float32", "word_order": "little", "byte_order": "little"}, -2.75,
     regs("f", -2.75, "little", "little")),
]  # fmt: skip


def test_writes_each_type_with_scaling(pair, line):
    outputs = [{"name": f"o{i}", **cfg} for i, (cfg, _, _) in enumerate(WRITE_CASES)]
    with rtu(pair, outputs=outputs) as d:
        r = d.write_outputs({f"o{i}": v for i, (_, v, _) in enumerate(WRITE_CASES)})
        assert all(x.good for x in r.values()), r
        assert d.stats.requests == 1  # one function-16 request for 300..307
        assert line.get(300, 8) == [reg for _, _, stored in WRITE_CASES for reg in stored]
        r = d.write_outputs({"o0": 130.0})["o0"]  # clamped to 100 % = 27648, reported as such
        assert (r.quality, r.reason, r.value) == (Quality.OUT_OF_RANGE, Reason.CLAMPED, 100.0)
        assert line.get(300, 1) == [27648]
        assert line.get(300, 1, device_id=2) == [0]  # the other slave on the line untouched


# --------------------------------------------------------------------------- several devices
def test_two_devices_on_one_line_grouped_per_device(pair, line):
    for dev in (1, 2):
        line.set(10, [100 * dev + i for i in range(4)], device_id=dev)
        line.set(20, [10 * dev], fc=4, device_id=dev)
    inputs = [{"name": f"d1_{i}", "register": 10 + i, "table": "holding"} for i in range(4)]
    inputs += [{"name": f"d2_{i}", "register": 10 + i, "table": "holding", "device_id": 2} for i in range(4)]
    inputs += [{"name": "d1_in", "register": 20}, {"name": "d2_in", "register": 20, "device_id": 2}]
    outputs = [{"name": "o1", "register": 30}, {"name": "o1b", "register": 31},
               {"name": "o2", "register": 30, "device_id": 2}]  # fmt: skip
    with rtu(pair, inputs=inputs, outputs=outputs) as d:
        assert d.read_requests_per_scan == 4  # (device, table) pairs: 1/holding, 1/input, 2/holding, 2/input
        s = d.read_inputs(budget=1.0)
        assert [s[f"d1_{i}"].value for i in range(4)] == [100, 101, 102, 103]
        assert [s[f"d2_{i}"].value for i in range(4)] == [200, 201, 202, 203]
        assert (s["d1_in"].value, s["d2_in"].value) == (10, 20)
        assert d.stats.requests == 4 and line.replies == 4
        r = d.write_outputs({"o1": 1, "o1b": 2, "o2": 3})
        assert all(x.good for x in r.values())
        assert d.stats.requests == 4 + 2  # one function-16 block per device
        assert line.get(30, 2, device_id=1) == [1, 2] and line.get(30, 1, device_id=2) == [3]


def test_dead_device_does_not_blank_the_line(pair, line):
    """Device 1 stops answering: its points are TIMEOUT after one request (its second group is
    not sent), device 2 on the same line is still read in the same call, the port stays open."""
    line.set(0, [11], device_id=1)
    line.set(0, [22], device_id=2)
    inputs = [
        {"name": "a_hold", "register": 0, "table": "holding"},
        {"name": "a_in", "register": 5, "table": "input"},
        {"name": "b", "register": 0, "table": "holding", "device_id": 2},
    ]
    with rtu(pair, inputs=inputs) as d:
        assert all(x.good for x in d.read_inputs(budget=2.0).values())
        line.answering.discard(1)
        before = pair.bytes_to_far
        for scan in range(3):
            s = d.read_inputs(budget=2.0)
            assert (s["a_hold"].quality, s["a_hold"].reason) == (Quality.BAD, Reason.TIMEOUT)
            assert (s["a_in"].quality, s["a_in"].reason) == (Quality.BAD, Reason.TIMEOUT)
            assert s["b"].good and s["b"].value == 22.0, (scan, s["b"])
        assert pair.bytes_to_far - before == 3 * 2 * 8  # per scan: one request to 1, one to 2
        assert d.stats.last_error.endswith("device 1 did not answer earlier in this call")
        assert d.stats.timeouts == 3 * 2  # per scan: the request that timed out, the one not sent
        assert d.stats.reconnects == 0 and d.stats.counters.get("connect_failures", 0) == 0
        line.answering.add(1)
        assert all(x.good for x in d.read_inputs(budget=2.0).values())


def test_wrong_device_id_times_out(pair, line):
    line.set(3, [33])
    inputs = [{"name": "ok", "register": 3, "table": "holding"},
              {"name": "nobody", "register": 3, "table": "holding", "device_id": 7}]  # fmt: skip
    with rtu(pair, inputs=inputs) as d:
        s = d.read_inputs(budget=2.0)
        assert s["ok"].good and s["ok"].value == 33.0
        assert (s["nobody"].quality, s["nobody"].reason) == (Quality.BAD, Reason.TIMEOUT)
        assert math.isnan(s["nobody"].value)
        assert d.stats.timeouts == 1 and line.replies == 1
        assert d.read_inputs(budget=2.0)["ok"].good  # the line is still usable
        assert d.stats.reconnects == 0


def test_exception_response_illegal_address(pair, line):
    inputs = [{"name": "ok", "register": 0, "table": "holding"},
              {"name": "nowhere", "register": N_REGISTERS + 100, "table": "holding"}]  # fmt: skip
    outputs = [{"name": "w_nowhere", "register": N_REGISTERS + 10}]
    with rtu(pair, inputs=inputs, outputs=outputs) as d:
        for _ in range(3):
            s = d.read_inputs(budget=1.0)
            assert s["ok"].good
            assert (s["nowhere"].quality, s["nowhere"].reason) == (Quality.BAD, Reason.EXCEPTION_RESPONSE)
        assert "code 2" in d.stats.last_error
        w = d.write_outputs({"w_nowhere": 1.0}, budget=1.0)["w_nowhere"]
        assert (w.quality, w.reason) == (Quality.BAD, Reason.EXCEPTION_RESPONSE)
        assert d.stats.reconnects == 0  # an exception response keeps the link


# --------------------------------------------------------------------------- budget
def test_no_device_answering_is_bounded_by_the_budget(pair, line):
    """Nothing answers: every point TIMEOUT; the per-request wait is clamped to what is left of
    the budget, and requests the budget cannot cover are not sent."""
    line.answering.clear()
    inputs = [{"name": f"d{dev}", "register": 0, "table": "holding", "device_id": dev} for dev in (1, 2, 3, 4)]
    # timeout 3 s per request: unbounded, this call would take 12 s
    with rtu(pair, inputs=inputs, timeout=3.0) as d:
        t0 = time.monotonic()
        s = d.read_inputs(budget=0.3)
        elapsed = time.monotonic() - t0
        assert {x.reason for x in s.values()} == {Reason.TIMEOUT}
        assert all(x.quality is Quality.BAD for x in s.values())
        # the first request waited out the whole budget; the others were never put on the line
        assert pair.bytes_to_far == 8
        assert d.stats.errors_by_reason["TIMEOUT"] == 4
        assert "scan budget exhausted" in d.stats.last_error
        assert elapsed < 2.0, elapsed  # liveness bound: 3 s would mean the clamp is gone
        assert d.stats.reconnects == 0


def test_zero_budget_sends_nothing(pair, line):
    with rtu(pair, inputs=[{"name": "a", "register": 0, "table": "holding"}]) as d:
        assert d.read_inputs(budget=0.0)["a"].reason is Reason.TIMEOUT
        assert pair.bytes_to_far == 0
        assert d.read_inputs(budget=1.0)["a"].good


# --------------------------------------------------------------------------- the port itself
def test_port_disappears_and_returns(pair, line):
    """The adapter is unplugged (the pty closed, its path removed): BAD/COMMS_LOST, the port is
    closed and the background connector retries; plugged back, the same driver reads again."""
    line.set(7, [5])
    inputs = [{"name": "a", "register": 7, "table": "holding"}]
    outputs = [{"name": "b", "register": 8}]
    d = rtu(pair, inputs=inputs, outputs=outputs).open()
    try:
        assert d.read_inputs(budget=1.0)["a"].value == 5.0
        pair.unplug("near")
        s = d.read_inputs(budget=1.0)["a"]
        assert (s.quality, s.reason) == (Quality.BAD, Reason.COMMS_LOST)
        w = d.write_outputs({"b": 1.0}, budget=1.0)["b"]
        assert (w.quality, w.reason) == (Quality.BAD, Reason.COMMS_LOST)
        fails = d.stats.counters.get("connect_failures", 0)
        assert wait_until(lambda: d.stats.counters.get("connect_failures", 0) >= fails + 2)
        assert not d.connected  # the path is gone: nothing to open
        line.set(7, [6])
        pair.plug("near")
        assert wait_until(lambda: d.read_inputs(budget=1.0)["a"].good)
        assert d.read_inputs(budget=1.0)["a"].value == 6.0
        assert d.write_outputs({"b": 9.0}, budget=1.0)["b"].good and line.get(8, 1) == [9]
        assert d.stats.reconnects >= 1
    finally:
        d.close()


def test_port_absent_at_open(tmp_path):
    pair = PtyPair(tmp_path)  # paths not created yet
    d = rtu(pair, inputs=[{"name": "a", "register": 1, "table": "holding"}]).open()
    srv = None
    try:
        assert d.read_inputs(budget=0.1)["a"].reason is Reason.COMMS_LOST
        pair.open()
        srv = RtuLine(pair.far, **LINE).start()
        srv.set(1, [77])
        assert wait_until(lambda: d.read_inputs(budget=1.0)["a"].good)
        assert d.read_inputs(budget=1.0)["a"].value == 77.0
    finally:
        d.close()
        if srv is not None:
            srv.stop()
        pair.close()


def test_cable_cut_on_the_device_side_is_a_timeout(pair, line):
    """The far end goes away (cable cut, device unpowered): the port is fine, nothing answers."""
    line.set(0, [1])
    with rtu(pair, inputs=[{"name": "a", "register": 0, "table": "holding"}]) as d:
        assert d.read_inputs(budget=1.0)["a"].good
        pair.unplug("far")
        assert d.read_inputs(budget=1.0)["a"].reason is Reason.TIMEOUT
        assert d.connected and d.stats.reconnects == 0


# --------------------------------------------------------------------------- timing
def test_rtu_timing_figures():
    char, t15, t35 = rtu_timing(9600, 8, "E", 1)  # 11-bit character
    assert char == pytest.approx(11 / 9600) and t35 == pytest.approx(3.5 * 11 / 9600)
    assert t15 == pytest.approx(1.5 * 11 / 9600)
    assert rtu_timing(19200, 8, "N", 1)[2] == pytest.approx(3.5 * 10 / 19200)  # 8N1: 10 bits
    assert rtu_timing(115200, 8, "E", 1)[1:] == (750e-6, 1.75e-3)  # fixed above 19200


@pytest.mark.parametrize("baudrate", [9600, 115200])
def test_silent_interval_between_frames(pair, baudrate):
    """Between a reply and the next request the line stays silent for at least t3.5 (measured
    where the relay sees the bytes: a lower bound that load can only make longer)."""
    srv = RtuLine(pair.far, device_ids=(1, 2), baudrate=baudrate).start()
    try:
        inputs = [{"name": f"p{dev}{t}", "register": 0, "table": t, "device_id": dev}
                  for dev in (1, 2) for t in ("holding", "input")]  # fmt: skip
        events: list[tuple[str, float]] = []
        pair.on_bytes = lambda direction, data: events.append((direction, time.monotonic()))
        with ModbusRtuDriver(pair.near, inputs=inputs, baudrate=baudrate, **FAST) as d:
            for _ in range(3):
                assert all(x.good for x in d.read_inputs(budget=2.0).values())
        gaps = [t1 - t0 for (a, t0), (b, t1) in zip(events, events[1:]) if a == "to_near" and b == "to_far"]
        assert len(gaps) >= 11
        _, _, t35 = rtu_timing(baudrate)
        assert min(gaps) >= t35, (min(gaps), t35)
    finally:
        srv.stop()


def test_inter_character_gap_inside_a_reply_is_tolerated(pair, line):
    """A reply with silences of 20 ms between its bytes (> t1.5 = 0.78 ms at 19200 8N1, which
    the serial line spec says makes the frame incomplete): pymodbus delimits frames by length
    and CRC, not by timing, so the reply is reassembled within the request timeout."""
    line.set(0, regs("f", 3.25))
    inputs = [{"name": "x", "register": 0, "table": "holding", "encoding": "float32"}]
    with rtu(pair, inputs=inputs, timeout=1.0) as d:
        pair.gap, pair.gap_every = 0.02, 3  # 9-byte reply in 3 pieces
        s = d.read_inputs(budget=2.0)["x"]
        assert s.good and s.value == 3.25


def test_reply_cut_by_the_timeout_then_late_tail_is_discarded(pair, line):
    """The reply trickles slower than the timeout: TIMEOUT, the port is kept, and the late tail
    of that reply, still arriving, is discarded before the next request."""
    line.set(0, [1234])
    with rtu(pair, inputs=[{"name": "a", "register": 0, "table": "holding"}], timeout=0.1) as d:
        pair.gap, pair.gap_every = 0.06, 2  # 7-byte reply: 3 gaps, 0.18 s > 0.1 s
        assert d.read_inputs(budget=1.0)["a"].reason is Reason.TIMEOUT
        pair.gap = 0.0
        assert wait_until(lambda: pair.bytes_to_near == 7)  # the tail is in, unread: garbage now
        s = d.read_inputs(budget=1.0)["a"]
        assert s.good and s.value == 1234.0
        assert d.stats.reconnects == 0


# --------------------------------------------------------------------------- config
def test_config_errors_and_registry(pair):
    d = create_driver("modbus_rtu", {"port": pair.near, "baudrate": 9600, "parity": "E",
                                     "inputs": [{"name": "a", "register": 0}]},
                      name="rtu", clock=time.monotonic, context=DriverContext(0.1))  # fmt: skip
    assert isinstance(d, ModbusRtuDriver) and not d.is_open
    bad = [
        (dict(parity="X"), "parity"),
        (dict(stopbits=3), "stopbits"),
        (dict(bytesize=7), "bytesize"),  # RTU carries 8-bit bytes
        (dict(baudrate=0), "baudrate"),
        (dict(device_id=0), "device_id"),
        (dict(device_id=248), "device_id"),
        (dict(inputs=[{"name": "a", "register": 0, "device_id": 0}]), "device_id"),
        # 125 registers = 255-byte reply + 8-byte request: 0.301 s at 9600 8E1
        (dict(baudrate=9600, timeout=0.25, inputs=[{"name": f"a{i}", "register": i} for i in range(125)]),
         "on the wire"),
    ]  # fmt: skip
    for kw, match in bad:
        with pytest.raises(ValueError, match=match):
            ModbusRtuDriver(pair.near, **{"parity": "E", **kw})
    with pytest.raises(ValueError, match="port"):
        ModbusRtuDriver("")
    ok = ModbusRtuDriver(pair.near, baudrate=9600, parity="E", timeout=0.35,
                         inputs=[{"name": f"a{i}", "register": i} for i in range(125)])  # fmt: skip
    assert ok.max_wire_time == pytest.approx((8 + 5 + 250) * 11 / 9600)


def test_without_pyserial_config_validates_and_open_refuses(pair, monkeypatch):
    monkeypatch.setitem(sys.modules, "serial", None)  # what `import serial` sees without pyserial
    d = ModbusRtuDriver(pair.near, inputs=[{"name": "a", "register": 0}])  # config still checked
    with pytest.raises(DriverInitializationError, match="pyserial"):
        d.open()
    assert not d.is_open
