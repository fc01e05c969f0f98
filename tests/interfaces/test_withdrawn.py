"""A write no scan takes in time is withdrawn, never applied later (runtime.scan.Command.cancel):
the claim between the requester and the scan, and each interface's answer when the runtime is
not scanning (control socket, Modbus TCP view)."""

from __future__ import annotations

import asyncio
import random
import threading
import time

from pymodbus.client import AsyncModbusTcpClient

from runtime.clock import RealTimeClock
from runtime.control import ControlServer, request
from runtime.modbus_view import ModbusView, loop_base
from runtime.scan import Command
from tests.interfaces.helpers import loop_config, scan_link
from tests.sil import rig

F32 = AsyncModbusTcpClient.DATATYPE.FLOAT32


def test_a_withdrawn_command_is_never_applied_and_is_logged():
    r = rig()
    r.executive.scan_once()
    cmd = r.executive.submit(Command("tic1", "sp", 2.0, source="test"))
    assert cmd.cancel("operator gave up")
    assert cmd.done.is_set() and cmd.ok is False and cmd.message == "not applied: operator gave up"
    assert cmd.cancel()                          # idempotent: still withdrawn
    r.executive.scan_once()
    assert r.block.sp_target == 1.0
    entry = r.executive.command_log[-1]
    assert (entry["action"], entry["value"], entry["ok"], entry["source"]) == ("sp", 2.0, False, "test")
    assert "operator gave up" in entry["message"]


def test_a_command_a_scan_took_cannot_be_withdrawn():
    r = rig()
    cmd = r.executive.submit(Command("tic1", "sp", 2.0))
    r.executive.scan_once()
    assert cmd.ok is True and not cmd.cancel()
    assert cmd.ok is True and r.block.sp_target == 2.0


def test_withdraw_races_the_scan_and_never_lies():
    """Requesters withdraw after random waits while a real-time scan applies commands: every
    command withdrawn is absent from the loop's applied set points, every other one applied."""
    r = rig(clock=RealTimeClock(), period=0.002, watchdog_factor=500.0)
    t = threading.Thread(target=lambda: r.executive.run(open_drivers=False), daemon=True)
    t.start()
    rnd = random.Random(7)
    withdrawn, kept = [], []
    try:
        for i in range(300):
            value = 1.0 + i / 1000.0           # distinct, inside the loop's SP limits
            cmd = r.executive.submit(Command("tic1", "sp", value, source=f"race{i}"))
            time.sleep(rnd.uniform(0.0, 0.004))
            if cmd.cancel():
                withdrawn.append(value)
            else:
                assert cmd.done.wait(2.0)
                kept.append((value, cmd.ok))
    finally:
        r.executive.stop()
        t.join(5)
    applied = {e["value"] for e in r.executive.command_log if e["ok"]}
    refused = {e["value"] for e in r.executive.command_log if not e["ok"]}
    assert withdrawn and kept                  # both outcomes happened
    assert not applied & set(withdrawn)
    assert set(withdrawn) <= refused
    assert all(ok for _, ok in kept) and {v for v, _ in kept} <= applied


def test_control_socket_withdraws_a_command_no_scan_took(tmp_path):
    r = rig(config=loop_config())               # built, never scanning
    sock = tmp_path / "control.sock"
    with ControlServer(r.executive, sock, command_timeout=0.3):
        reply = request(sock, {"op": "command", "loop": "tic1", "action": "sp", "value": 2.0})
    assert reply["ok"] is False and "withdrawn, never applied" in reply["error"]
    r.executive.scan_once()                     # the runtime comes back: nothing arrives late
    assert r.block.sp_target == 1.0
    assert r.executive.command_log[-1]["ok"] is False


def test_modbus_view_answers_busy_and_withdraws(tmp_path):
    r = rig(config=loop_config())
    view = ModbusView(scan_link(r.executive), port=0, allow=["127.0.0.1"],
                      writable={"tic1": ["sp"]}, write_timeout=0.3)

    async def write():
        c = AsyncModbusTcpClient("127.0.0.1", port=view.port, timeout=3, retries=0)
        await c.connect()
        try:
            return await c.write_registers(loop_base(0) + 2, c.convert_to_registers(2.5, F32),
                                           device_id=1)
        finally:
            c.close()

    with view:
        res = asyncio.run(write())
    assert res.isError() and res.exception_code == 6      # SERVER DEVICE BUSY
    r.executive.scan_once()         # its end reads the command from the channel ...
    r.executive.scan_once()         # ... and this scan finds its deadline passed
    assert r.block.sp_target == 1.0
    entry = r.executive.command_log[-1]
    assert entry["source"] == "modbus:127.0.0.1" and entry["ok"] is False
    assert "deadline passed" in entry["message"]


def test_a_command_read_in_time_but_held_past_its_deadline_is_withdrawn():
    """The scan reads the command before its deadline, then is held (the scan after it
    starts late): that scan withdraws it, and the requester gets the refusal, not a
    success."""
    r = rig(config=loop_config())
    link = scan_link(r.executive)
    out = {}
    th = threading.Thread(target=lambda: out.setdefault(
        "done", asyncio.run(link.command("tic1", "sp", 2.0, "test:held", 0.2))))
    th.start()
    time.sleep(0.05)                # the command is in the channel
    r.executive.scan_once()         # read and submitted before its deadline
    assert not any(e["source"] == "test:held" for e in r.executive.command_log)
    time.sleep(0.3)                 # the scan is held past the deadline
    r.executive.scan_once()
    th.join(5)
    assert r.block.sp_target == 1.0
    assert out["done"].ok is False and "deadline passed" in out["done"].message
    entry = r.executive.command_log[-1]
    assert (entry["source"], entry["ok"]) == ("test:held", False)
