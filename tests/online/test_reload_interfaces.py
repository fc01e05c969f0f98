"""Interface settings that change without a new process (issue 13): a reload of a running
``smcrt run`` makes a loop writable over the Modbus view (served by the interface process)
without restarting anything; a port change needs a restart and is refused whole."""

from __future__ import annotations

import json
import socket
import struct

from runtime.modbus_view import LOOP_FIELDS, loop_base
from tests.interfaces.helpers import free_port
from tests.online.plant import PLANT, write
from tests.online.test_reload import Running

SP = loop_base(0) + LOOP_FIELDS["sp"][0]


def _config(port: int, writable: str, idle: float = 60.0) -> str:
    return PLANT.replace("  control_socket: {path: ctl/control.sock}\n",
                         "  control_socket: {path: ctl/control.sock}\n"
                         f"  modbus_view: {{port: {port}, writable: {writable}, "
                         f"idle_timeout: {idle}}}\n")


def _write_sp(port: int, value: float) -> bytes:
    """FC 16 of the SP (float32 ABCD) on a new connection; the response PDU."""
    pdu = struct.pack(">BHHB", 16, SP, 2, 4) + struct.pack(">f", value)
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(struct.pack(">HHHB", 7, 0, len(pdu) + 1, 1) + pdu)
        head = s.recv(7)
        return s.recv(struct.unpack(">H", head[4:6])[0] - 1)


def test_a_reload_makes_a_loop_writable_over_the_running_modbus_view(tmp_path):
    port = free_port()
    cfg = write(tmp_path, _config(port, "{}"))
    r = Running(cfg)
    try:
        pid = r.status().get("alarms") is not None and r.proc.pid
        assert _write_sp(port, 60.0) == bytes((16 | 0x80, 0x02))      # read-only: 02
        write(tmp_path, _config(port, "{tic1: [sp]}", idle=30.0))
        out = r.cli("reload", "--json")
        assert out.returncode == 0, out.stdout + out.stderr
        ans = json.loads(out.stdout)
        assert ans["applied"] and ans["restart"] == []
        assert {c["path"] for c in ans["changes"]} == {"interfaces.modbus_view.writable.tic1",
                                                       "interfaces.modbus_view.idle_timeout"}
        assert "interface modbus_view: " in ans["message"]
        assert "writable {} -> {'tic1': ['sp']}" in ans["message"]
        assert "idle_timeout 60 -> 30" in ans["message"]
        assert _write_sp(port, 60.0) == struct.pack(">BHH", 16, SP, 2)   # now served
        assert r.loop()["sp_target"] == 60.0 and r.proc.pid == pid
        # a new port would need a new process: refused, nothing of it applied
        write(tmp_path, _config(free_port(), "{}"))
        out = r.cli("reload", "--json")
        assert out.returncode == 1
        ans = json.loads(out.stdout)
        assert [c["path"] for c in ans["restart"]] == ["interfaces.modbus_view.port"]
        assert _write_sp(port, 61.0) == struct.pack(">BHH", 16, SP, 2)   # still writable
    finally:
        log = r.stop()
    assert "interface modbus_view: writable" in log
