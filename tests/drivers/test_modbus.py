"""Modbus driver against a real pymodbus 3.16 server on 127.0.0.1 (ephemeral ports)."""

from __future__ import annotations

import math
import time

import pytest
from pymodbus.framer import FramerType

from drivers.base import DriverContext, Quality, Reason
from drivers.modbus import ModbusPointAddress, ModbusRtuOverTcpDriver, ModbusTcpDriver, plan_reads
from drivers.registry import create_driver
from drivers.scaling import RegisterFormat
from tests.drivers.helpers import reference_regs as regs
from tests.drivers.helpers import wait_until
from tests.drivers.modbus_server import N_REGISTERS, RawServer, ServerThread, free_port

FAST = dict(timeout=0.5, connect_timeout=0.5, backoff_min=0.02, backoff_max=0.2)


@pytest.fixture(scope="module")
def server():
    s = ServerThread(device_ids=(1, 2)).start()
    yield s
    s.stop()


# --------------------------------------------------------------------------- reads
def test_reads_each_type_with_scaling(server):
    server.set(100, [13824])  # 4-20 mA card 0..27648 -> 12 mA -> 50 %
    server.set(101, regs("h", -1000))
    server.set(102, regs("i", -123456))
    server.set(104, regs("I", 4_000_000_000, "little"))
    server.set(106, regs("f", 12.5, "little", "little"))
    server.set(108, regs("f", 0.25))
    server.set(200, [27648], fc=4)
    inputs = [
        {"name": "level", "register": 100, "table": "holding",
         "scaling": {"type": "4-20mA", "eu": [0, 100], "raw": [0, 27648]}},
        {"name": "temp", "register": 101, "table": "holding", "encoding": "int16",
         "scaling": {"type": "linear", "raw": [-27648, 27648], "eu": [-100, 100]}},
        {"name": "i32", "register": 102, "table": "holding", "encoding": "int32"},
        {"name": "u32", "register": 104, "table": "holding", "encoding": "uint32", "word_order": "little"},
        {"name": "f_dcba", "register": 106, "table": "holding", "encoding": "float32",
         "word_order": "little", "byte_order": "little"},
        {"name": "f_abcd", "register": 108, "table": "holding", "encoding": "float32",
         "scaling": {"type": "linear", "raw": [0, 1], "eu": [0, 400]}},
        {"name": "press", "register": 200, "table": "input", "scaling": {"type": "s7", "eu": [0, 10]}},
    ]  # fmt: skip
    with ModbusTcpDriver("127.0.0.1", server.port, inputs=inputs, **FAST) as d:
        s = d.read_inputs(budget=1.0)
        assert all(x.quality is Quality.GOOD for x in s.values()), s
        assert s["level"].value == pytest.approx(50.0)
        assert s["temp"].value == pytest.approx(-1000 / 276.48)
        assert s["i32"].value == -123456
        assert s["u32"].value == 4_000_000_000
        assert s["f_dcba"].value == 12.5
        assert s["f_abcd"].value == pytest.approx(100.0)
        assert s["press"].value == pytest.approx(10.0)
        assert d.stats.requests == 2  # one holding range 100..109, one input register


def test_sensor_failure_and_out_of_range_from_registers(server):
    server.set(120, [int(-0.5 * 1728) & 0xFFFF, 0, 30000])  # 3.5 mA, 4 mA, S7 overrange
    inputs = [
        {"name": "ma_fail", "register": 120, "table": "holding", "encoding": "int16",
         "scaling": {"type": "4-20mA", "eu": [0, 1], "raw": [0, 27648]}},
        {"name": "ma_ok", "register": 121, "table": "holding", "encoding": "int16",
         "scaling": {"type": "4-20mA", "eu": [0, 1], "raw": [0, 27648]}},
        {"name": "over", "register": 122, "table": "holding", "encoding": "int16",
         "scaling": {"type": "s7", "eu": [0, 1]}},
    ]  # fmt: skip
    with ModbusTcpDriver("127.0.0.1", server.port, inputs=inputs, **FAST) as d:
        s = d.read_inputs()
        assert (s["ma_fail"].quality, s["ma_fail"].reason) == (Quality.BAD, Reason.SENSOR_FAILURE)
        assert s["ma_ok"].good and s["ma_ok"].value == 0.0
        assert (s["over"].quality, s["over"].reason) == (Quality.OUT_OF_RANGE, Reason.ABOVE_RANGE)


# --------------------------------------------------------------------------- writes
def test_writes_each_type_with_scaling(server):
    outputs = [
        {"name": "valve", "register": 300, "scaling": {"type": "4-20mA", "eu": [0, 100], "raw": [0, 27648]}},
        {"name": "s16", "register": 301, "encoding": "int16"},
        {"name": "s32", "register": 302, "encoding": "int32", "word_order": "little"},
        {"name": "u32", "register": 304, "encoding": "uint32", "byte_order": "little"},
        {"name": "f32", "register": 306, "encoding": "float32", "word_order": "little", "byte_order": "little"},
    ]
    with ModbusTcpDriver("127.0.0.1", server.port, outputs=outputs, **FAST) as d:
        r = d.write_outputs({"valve": 25.0, "s16": -7, "s32": -70000, "u32": 3_000_000_001, "f32": -2.75})
        assert all(x.good for x in r.values()), r
        assert d.stats.requests == 1  # one contiguous block 300..307, function 16
        got = server.get(300, 8)
        assert got[0] == 6912
        assert got[1] == regs("h", -7)[0]
        assert got[2:4] == regs("i", -70000, "little")
        assert got[4:6] == regs("I", 3_000_000_001, "big", "little")
        assert got[6:8] == regs("f", -2.75, "little", "little")
        # clamped on write: 130 % -> 100 % (27648), reported OUT_OF_RANGE with the value sent
        r = d.write_outputs({"valve": 130.0})
        assert (r["valve"].quality, r["valve"].reason, r["valve"].value) == (Quality.OUT_OF_RANGE, Reason.CLAMPED, 100.0)
        assert server.get(300, 1) == [27648]


def test_partial_write_sends_contiguous_runs(server):
    outputs = [{"name": f"o{i}", "register": 320 + i} for i in range(6)]
    with ModbusTcpDriver("127.0.0.1", server.port, outputs=outputs, **FAST) as d:
        d.write_outputs({f"o{i}": i + 1 for i in range(6)})
        assert d.stats.requests == 1
        d.write_outputs({"o0": 10, "o1": 11, "o4": 14})  # runs 320-321 and 324
        assert d.stats.requests == 3
        assert server.get(320, 6) == [10, 11, 3, 4, 14, 6]


# --------------------------------------------------------------------------- grouping
def test_request_grouping_counts(server):
    inputs = [{"name": f"ai{i}", "register": i, "table": "holding"} for i in range(16)]
    inputs += [{"name": f"ir{i}", "register": 50 + i, "table": "input"} for i in range(4)]
    inputs += [{"name": "far", "register": 80, "table": "input"}]
    outputs = [{"name": f"ao{i}", "register": 30 + i} for i in range(16)]
    with ModbusTcpDriver("127.0.0.1", server.port, inputs=inputs, outputs=outputs, **FAST) as d:
        assert d.read_requests_per_scan == 3
        for _ in range(5):
            assert all(s.good for s in d.read_inputs().values())
            assert all(s.good for s in d.write_outputs({f"ao{i}": float(i) for i in range(16)}).values())
        assert d.stats.requests == 5 * (3 + 1)
    with ModbusTcpDriver("127.0.0.1", server.port, inputs=inputs, max_gap=30, **FAST) as d:
        assert d.read_requests_per_scan == 2  # input 50..53 and 80 merged across the gap
        assert all(s.good for s in d.read_inputs().values())


def test_plan_reads_limits():
    u16, f32 = RegisterFormat("uint16"), RegisterFormat("float32")
    pts = {f"p{i}": ModbusPointAddress(1, "holding", i, u16) for i in range(300)}
    groups = plan_reads(pts)
    assert [(g.start, g.count) for g in groups] == [(0, 125), (125, 125), (250, 50)]
    # a float32 never straddles two requests
    pts = {f"f{i}": ModbusPointAddress(1, "holding", 2 * i, f32) for i in range(100)}
    groups = plan_reads(pts)
    assert all(g.count % 2 == 0 and g.count <= 125 for g in groups) and sum(g.count for g in groups) == 200
    # devices and tables never mix
    pts = {
        "a": ModbusPointAddress(1, "holding", 0, u16),
        "b": ModbusPointAddress(2, "holding", 1, u16),
        "c": ModbusPointAddress(1, "input", 1, u16),
        "d": ModbusPointAddress(1, "holding", 1, u16),
    }
    assert sorted((g.device_id, g.table, g.start, g.count) for g in plan_reads(pts)) == [
        (1, "holding", 0, 2), (1, "input", 1, 1), (2, "holding", 1, 1)]  # fmt: skip


def test_device_id_per_point(server):
    server.set(5, [111], device_id=1)
    server.set(5, [222], device_id=2)
    inputs = [
        {"name": "one", "register": 5, "table": "holding"},
        {"name": "two", "register": 5, "table": "holding", "device_id": 2},
    ]
    with ModbusTcpDriver("127.0.0.1", server.port, device_id=1, inputs=inputs, **FAST) as d:
        s = d.read_inputs()
        assert (s["one"].value, s["two"].value) == (111.0, 222.0)


# --------------------------------------------------------------------------- failures
def test_exception_response_illegal_address(server):
    inputs = [
        {"name": "ok", "register": 0, "table": "holding"},
        {"name": "nowhere", "register": N_REGISTERS + 100, "table": "holding"},
    ]
    with ModbusTcpDriver("127.0.0.1", server.port, inputs=inputs, **FAST) as d:
        for _ in range(3):
            s = d.read_inputs()
            assert s["ok"].good
            assert (s["nowhere"].quality, s["nowhere"].reason) == (Quality.BAD, Reason.EXCEPTION_RESPONSE)
            assert math.isnan(s["nowhere"].value)
        assert "code 2" in d.stats.last_error
        assert d.stats.reconnects == 0  # an exception response keeps the link
        w = d.write_outputs({}) if not d.outputs else None
        assert w is None or w == {}


def test_nan_float_registers(server):
    server.set(140, [0x7FC0, 0x0000, 0x7F80, 0x0000, 0x4049, 0x0FDB])
    inputs = [
        {"name": "nan", "register": 140, "table": "holding", "encoding": "float32"},
        {"name": "inf", "register": 142, "table": "holding", "encoding": "float32"},
        {"name": "pi", "register": 144, "table": "holding", "encoding": "float32"},
    ]
    with ModbusTcpDriver("127.0.0.1", server.port, inputs=inputs, **FAST) as d:
        s = d.read_inputs()
        assert s["nan"].reason is Reason.DECODE_ERROR and s["nan"].quality is Quality.BAD
        assert s["inf"].reason is Reason.DECODE_ERROR
        assert s["pi"].good and s["pi"].value == pytest.approx(math.pi, rel=1e-7)
        assert d.stats.requests == 1


def test_server_down_at_start():
    port = free_port()
    inputs = [{"name": "a", "register": 0}]
    outputs = [{"name": "b", "register": 1}]
    d = ModbusTcpDriver("127.0.0.1", port, inputs=inputs, outputs=outputs, **FAST)
    d.open()  # no exception
    try:
        for _ in range(3):
            s = d.read_inputs(budget=0.05)
            assert (s["a"].quality, s["a"].reason) == (Quality.BAD, Reason.COMMS_LOST)
            w = d.write_outputs({"b": 1.0}, budget=0.05)
            assert (w["b"].quality, w["b"].reason) == (Quality.BAD, Reason.COMMS_LOST)
        assert d.stats.requests == 0  # nothing was sent: the scan never connects
        assert wait_until(lambda: d.stats.counters.get("connect_failures", 0) >= 2)
        # the server appears later: the same driver recovers
        late = ServerThread().start(port)
        try:
            late.set(0, [42])
            assert wait_until(lambda: d.read_inputs()["a"].good)
            assert d.read_inputs()["a"].value == 42.0
        finally:
            late.stop()
    finally:
        d.close()


def test_server_killed_and_restarted():
    srv = ServerThread().start()
    port = srv.port
    inputs = [{"name": "a", "register": 7, "table": "holding"}]
    d = ModbusTcpDriver("127.0.0.1", port, inputs=inputs, **FAST).open()
    try:
        srv.set(7, [5])
        assert d.read_inputs()["a"].value == 5.0
        srv.stop()
        s = d.read_inputs(budget=0.2)["a"]
        assert s.quality is Quality.BAD and s.reason in (Reason.COMMS_LOST, Reason.TIMEOUT)
        assert d.read_inputs(budget=0.2)["a"].quality is Quality.BAD
        srv = ServerThread().start(port)
        srv.set(7, [6])
        assert wait_until(lambda: d.read_inputs(budget=0.2)["a"].good)
        assert d.read_inputs()["a"].value == 6.0
        assert d.stats.reconnects >= 1
    finally:
        d.close()
        srv.stop()


def test_timeout_silent_server():
    silent = RawServer("silent")
    inputs = [{"name": "a", "register": 0}, {"name": "b", "register": 200}]
    d = ModbusTcpDriver("127.0.0.1", silent.port, inputs=inputs, timeout=0.05,
                        connect_timeout=0.5, backoff_min=0.02, backoff_max=0.1).open()  # fmt: skip
    try:
        s = d.read_inputs(budget=1.0)
        assert {x.reason for x in s.values()} == {Reason.TIMEOUT}
        assert all(x.quality is Quality.BAD for x in s.values())
        assert silent.requests == 1  # the dead link is closed after the first timeout
        assert d.stats.timeouts >= 1
        # the connector reconnects (the listener accepts) and the next scan times out again
        assert wait_until(lambda: d.connected)
        assert d.read_inputs(budget=1.0)["a"].reason is Reason.TIMEOUT
        assert wait_until(lambda: d.stats.reconnects >= 1)
    finally:
        d.close()
        silent.close()


def test_zero_budget_sends_nothing(server):
    inputs = [{"name": "a", "register": 0}, {"name": "b", "register": 200}]
    with ModbusTcpDriver("127.0.0.1", server.port, inputs=inputs, **FAST) as d:
        s = d.read_inputs(budget=0.0)
        assert {x.reason for x in s.values()} == {Reason.TIMEOUT}
        assert d.stats.requests == 0
        assert all(x.good for x in d.read_inputs(budget=1.0).values())  # link intact


def test_malformed_reply():
    short = RawServer("short")
    d = ModbusTcpDriver("127.0.0.1", short.port, inputs=[{"name": "a", "register": 0},
                        {"name": "b", "register": 1}], **FAST).open()  # fmt: skip
    try:
        s = d.read_inputs(budget=1.0)
        assert {x.reason for x in s.values()} == {Reason.MALFORMED_REPLY}
        assert d.stats.errors_by_reason["MALFORMED_REPLY"] >= 1
    finally:
        d.close()
        short.close()


# --------------------------------------------------------------------------- RTU over TCP
def test_rtu_framing_over_tcp():
    srv = ServerThread(framer=FramerType.RTU).start()
    try:
        srv.set(3, regs("f", 1.5))
        d = ModbusRtuOverTcpDriver(
            "127.0.0.1", srv.port,
            inputs=[{"name": "x", "register": 3, "table": "holding", "encoding": "float32"}],
            outputs=[{"name": "y", "register": 10, "encoding": "int16"}], **FAST,
        )  # fmt: skip
        with d:
            assert d.read_inputs()["x"].value == 1.5
            assert d.write_outputs({"y": -3.0})["y"].good
            assert srv.get(10, 1) == regs("h", -3)
    finally:
        srv.stop()


# --------------------------------------------------------------------------- config
def test_registry_and_config_errors(server):
    d = create_driver("modbus_tcp", {"host": "127.0.0.1", "port": server.port, "inputs": [{"name": "a", "register": 0}]},
                      name="plc", clock=time.monotonic, context=DriverContext(0.1))  # fmt: skip
    assert isinstance(d, ModbusTcpDriver) and not d.is_open
    bad = [
        (dict(inputs=[{"name": "a"}]), "register"),
        (dict(inputs=[{"name": "a", "register": 0, "colour": 1}]), "unknown keys"),
        (dict(inputs=[{"name": "a", "register": 70000}]), "register"),
        (dict(inputs=[{"name": "a", "register": 65535, "encoding": "int32"}]), "exceeds"),
        (dict(inputs=[{"name": "a", "register": 0, "table": "coils"}]), "table"),
        (dict(outputs=[{"name": "a", "register": 0, "table": "input"}]), "table"),
        (dict(outputs=[{"name": "a", "register": 0, "encoding": "int32"}, {"name": "b", "register": 1}]), "already used"),
        (dict(outputs=[{"name": "a", "register": 0, "scaling": {"type": "linear", "raw": [0, 70000], "eu": [0, 1]}}]), "do not fit"),
        (dict(timeout=0), "timeout"),
        (dict(device_id=300), "device_id"),
        (dict(inputs=[{"name": "a", "register": 0, "encoding": "int8"}]), "encoding"),
    ]  # fmt: skip
    for kw, match in bad:
        with pytest.raises(ValueError, match=match):
            ModbusTcpDriver("127.0.0.1", 502, **kw)
    with pytest.raises(ValueError, match="unknown driver kind"):
        create_driver("profibus", {}, name="x", clock=time.monotonic, context=DriverContext(0.1))
