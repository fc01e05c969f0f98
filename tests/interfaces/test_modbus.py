"""The Modbus TCP view with a pymodbus client: the register map, writes through the command
path, and the client address allow-list (two loopback addresses)."""

from __future__ import annotations

import asyncio
import math

import pytest
from pymodbus.client import AsyncModbusTcpClient
from pymodbus.exceptions import ModbusIOException

from runtime.modbus_view import (
    ALARM_BITS, LOOP_FIELDS, MODES, QUALITIES, ModbusView, loop_base)
from tests.interfaces.helpers import running_rig, scan_link

F32 = AsyncModbusTcpClient.DATATYPE.FLOAT32
U32 = AsyncModbusTcpClient.DATATYPE.UINT32


@pytest.fixture(scope="module")
def view():
    with running_rig() as r:
        v = ModbusView(scan_link(r.executive, 0.05), port=0, allow=["127.0.0.1"],
                       writable={"tic1": ["sp", "mode", "output"]})
        v.start()
        try:
            yield r, v
        finally:
            v.stop()


def run(coro):
    return asyncio.run(coro)


async def _client(v, source="127.0.0.1"):
    c = AsyncModbusTcpClient("127.0.0.1", port=v.port, source_address=(source, 0),
                             timeout=2, retries=0, reconnect_delay=0)
    await c.connect()
    return c


def f32(regs):
    return AsyncModbusTcpClient.convert_from_registers(regs, F32)


def test_register_map(view):
    r, v = view

    async def go():
        c = await _client(v)
        try:
            for _ in range(200):          # until a snapshot with scans was published
                head = (await c.read_holding_registers(0, count=14, device_id=1)).registers
                if AsyncModbusTcpClient.convert_from_registers(head[2:4], U32) > 0:
                    break
                await asyncio.sleep(0.02)
            loop = (await c.read_holding_registers(loop_base(0), count=22,
                                                   device_id=1)).registers
            same = (await c.read_input_registers(loop_base(0), count=22,
                                                 device_id=1)).registers
            return head, loop, same
        finally:
            c.close()
    head, regs, same = run(go())
    assert head[0] == 1 and head[1] == 1                          # map version, loops
    assert math.isclose(f32(head[8:10]), 0.01, rel_tol=1e-6)       # period
    assert f32(head[10:12]) > 0                                     # scan time

    def field(name):
        off, enc, _ = LOOP_FIELDS[name]
        return f32(regs[off:off + 2]) if enc == "float32" else regs[off]
    assert field("sp") == 1.0 and field("working_sp") == 1.0
    assert MODES[field("mode")] == "auto" and QUALITIES[field("quality")] == "good"
    assert (field("sp_low"), field("sp_high"), field("op_low"), field("op_high")) == \
        (-5.0, 5.0, -2.0, 3.0)
    assert -2.0 <= field("op") <= 3.0 and math.isfinite(field("pv"))
    assert field("status") & (1 << 4)                               # automatic
    assert field("alarms") & ~(1 << ALARM_BITS.index("output_limited")) == 0
    assert same[10] == regs[10] and same[14:22] == regs[14:22]      # FC4 = FC3


def test_writes_become_logged_commands(view):
    r, v = view

    async def go():
        c = await _client(v)
        try:
            res = {}
            base = loop_base(0)
            res["sp"] = await c.write_registers(
                base + 2, c.convert_to_registers(2.5, F32), device_id=1)
            res["entry"] = dict(r.executive.command_log[-1])
            res["oor"] = await c.write_registers(
                base + 2, c.convert_to_registers(25.0, F32), device_id=1)
            res["half"] = await c.write_register(base + 2, 0, device_id=1)
            res["pv"] = await c.write_registers(
                base, c.convert_to_registers(1.0, F32), device_id=1)
            res["op_auto"] = await c.write_registers(
                base + 8, c.convert_to_registers(0.5, F32), device_id=1)
            res["bad_mode"] = await c.write_register(base + 10, 7, device_id=1)
            res["back"] = await c.write_registers(
                base + 2, c.convert_to_registers(1.0, F32), device_id=1)
            return res
        finally:
            c.close()
    n0 = len(r.executive.command_log)
    res = run(go())
    assert not res["sp"].isError()
    e = res["entry"]
    assert (e["source"], e["action"], e["value"], e["ok"]) == ("modbus:127.0.0.1", "sp", 2.5,
                                                                True)
    assert res["oor"].isError() and res["oor"].exception_code == 3
    assert res["half"].isError() and res["half"].exception_code == 2
    assert res["pv"].isError() and res["pv"].exception_code == 2
    assert res["op_auto"].isError() and res["op_auto"].exception_code == 4
    assert res["bad_mode"].isError() and res["bad_mode"].exception_code == 3
    assert not res["back"].isError() and r.block.sp_target == 1.0
    log = list(r.executive.command_log)[n0:]
    # only decodable values reached the command path; each logged with its source
    assert [(x["action"], x["value"], x["ok"]) for x in log] == [
        ("sp", 2.5, True), ("sp", 25.0, False), ("output", 0.5, False), ("sp", 1.0, True)]
    assert {x["source"] for x in log} == {"modbus:127.0.0.1"}


def test_registers_are_read_only_unless_enabled():
    with running_rig() as r:
        v = ModbusView(scan_link(r.executive), port=0, writable={"tic1": ["mode"]})
        with v:
            async def go():
                c = await _client(v)
                try:
                    sp = await c.write_registers(loop_base(0) + 2,
                                                 c.convert_to_registers(2.0, F32), device_id=1)
                    return sp
                finally:
                    c.close()
            sp = run(go())
    assert sp.isError() and sp.exception_code == 2
    assert r.block.sp_target == 1.0 and not r.executive.command_log


def test_address_outside_the_allow_list_is_refused(view):
    r, v = view
    refused0 = v.refused_connections

    async def go():
        c = await _client(v, source="127.0.0.2")
        try:
            with pytest.raises(ModbusIOException):
                await c.read_holding_registers(0, count=2, device_id=1)
        finally:
            c.close()
        ok = await _client(v, source="127.0.0.1")
        try:
            return await ok.read_holding_registers(0, count=2, device_id=1)
        finally:
            ok.close()
    allowed = run(go())
    assert v.refused_connections > refused0
    assert not allowed.isError() and allowed.registers[0] == 1


def test_networks_in_the_allow_list():
    with running_rig() as r:
        v = ModbusView(scan_link(r.executive), allow=["127.0.0.0/30", "::1"])
    assert v.allowed("127.0.0.2") and v.allowed("::ffff:127.0.0.1") and v.allowed("::1")
    assert not v.allowed("127.0.0.5") and not v.allowed("not-an-ip")
    with pytest.raises(ValueError, match="not an address or network") as exc:
        ModbusView(scan_link(r.executive), allow=["127.0.0.1", "300.1.1.1"])
    assert exc.value.path == ("allow", 1)
    with pytest.raises(ValueError, match="unknown loop"):
        ModbusView(scan_link(r.executive), writable={"nope": ["sp"]})


def test_word_order_little_swaps_the_words():
    with running_rig() as r:
        big = ModbusView(scan_link(r.executive))
        little = ModbusView(scan_link(r.executive), word_order="little")
        snap = r.executive.status()
    snap = {"t": 1.0, "scan": {"period": 0.01, "scans": 70000, "overruns": 0,
                               "skipped_periods": 0, "watchdog_trips": 0, "commands": 0},
            "loops": {n: {**lp, "manual_op": lp["op"]} for n, lp in snap["loops"].items()}}
    a, b = big.image(snap), little.image(snap)
    off = loop_base(0) + LOOP_FIELDS["sp_high"][0]
    assert a[off:off + 2] == b[off:off + 2][::-1] == [0x40A0, 0x0000]    # 5.0
    assert a[2:4] == [0x0001, 0x1170] and b[2:4] == [0x1170, 0x0001]     # 70000 scans


def test_status_word_shows_the_start_up_grace():
    """Bit 5 while the start-up grace holds the output (no PV yet), bit 4 (automatic) once the
    first good PV starts the law."""
    from tests.interfaces.helpers import loop_config
    from tests.sil import rig

    r = rig(config=loop_config(startup_grace=5.0))
    r.device.override["y"] = None
    v = ModbusView(scan_link(r.executive, 0.05), port=0, allow=["127.0.0.1"])

    async def status_word():
        c = await _client(v)
        try:
            for _ in range(100):
                regs = (await c.read_holding_registers(loop_base(0) + 12, count=1, device_id=1)).registers
                if regs[0]:
                    return regs[0]
                await asyncio.sleep(0.02)
            return 0
        finally:
            c.close()

    with v:
        for _ in range(3):
            r.executive.scan_once()
        waiting = run(status_word())
        r.device.override.clear()
        for _ in range(3):
            r.executive.scan_once()
        for _ in range(100):                  # until the new snapshot is served
            running = run(status_word())
            if running != waiting:
                break
    assert waiting & (1 << 5) and not waiting & (1 << 4)
    assert running & (1 << 4) and not running & (1 << 5)


def test_status_word_shows_a_shelved_and_a_suppressed_alarm():
    """Bits 6 and 7: an alarm shelved, an alarm suppressed in MANUAL; the alarm word then
    shows only the annunciated ones."""
    from runtime.block import AlarmLimits
    from runtime.modbus_view import ALARM_BITS, STATUS_BITS
    from runtime.scan import Command
    from tests.interfaces.helpers import loop_config
    from tests.sil import rig

    r = rig(config=loop_config(alarms=AlarmLimits(deviation=0.2)))
    v = ModbusView(scan_link(r.executive), port=0, allow=["127.0.0.1"])
    r.executive.scan_once()                        # SP step: deviation active

    def words():
        st = r.executive.status()
        snap = {"t": 1.0, "scan": {"period": 0.01, "scans": 1, "overruns": 0,
                                   "skipped_periods": 0, "watchdog_trips": 0, "commands": 0},
                "loops": {n: {**lp, "manual_op": lp["op"]} for n, lp in st["loops"].items()}}
        regs = v.image(snap)
        return regs[loop_base(0) + 12], regs[loop_base(0) + 13]

    def command(action, value):
        r.executive.submit(Command("tic1", action, value, source="test"))
        r.executive.scan_once()
    status, alarms = words()
    assert alarms & (1 << ALARM_BITS.index("deviation"))
    assert not status & (1 << STATUS_BITS.index("alarm_shelved"))
    command("shelve", {"alarm": "deviation", "duration": 60})
    status, alarms = words()
    assert status & (1 << STATUS_BITS.index("alarm_shelved"))
    assert not alarms & (1 << ALARM_BITS.index("deviation"))
    command("unshelve", "deviation")
    command("mode", "manual")
    status, alarms = words()
    assert status & (1 << STATUS_BITS.index("alarm_suppressed"))
    assert not status & (1 << STATUS_BITS.index("alarm_shelved"))
