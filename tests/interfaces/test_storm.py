"""A storm of concurrent commands from the control socket, OPC UA and Modbus during a running
SIL: every command is applied or refused through the one command path and logged once with
its source, and no loop changes without a log entry.

The executive runs on the real-time clock in a thread, as in `smcrt run`. The scan's overruns
during the storm are counted, but not asserted: the interfaces still share the scan's
interpreter (and its GIL), so on a loaded machine a storm can delay a scan. Whether clients can
disturb the scan is the subject of the issue that moves the interfaces into their own process,
and its figure belongs to a benchmark (bench/, ratios against an idle run), not to a timed
assertion here.
"""

from __future__ import annotations

import asyncio
import random
import threading

import pytest

pytest.importorskip("asyncua")
from asyncua import Client, ua  # noqa: E402
from pymodbus.client import AsyncModbusTcpClient  # noqa: E402

from runtime.control import ControlServer, request  # noqa: E402
from runtime.modbus_view import LOOP_FIELDS, MODES, ModbusView, loop_base  # noqa: E402
from runtime.interfaces import Interfaces  # noqa: E402
from runtime.opcua_server import OpcUaServer, PasswordFile  # noqa: E402
from tests.interfaces.helpers import free_port, running_rig, scan_link  # noqa: E402

PERIOD = 0.02
PER_CLIENT = 40
CLIENTS = 3               # per interface: 3 x 3 x 40 = 360 commands (command_log keeps 1000)


def _commands(seed: int):
    """A client's sequence: set points (some out of range), mode changes, manual outputs."""
    rnd = random.Random(seed)
    out = []
    for _ in range(PER_CLIENT):
        x = rnd.random()
        if x < 0.5:
            out.append(("sp", 99.0 if rnd.random() < 0.1 else round(rnd.uniform(-4, 4), 3)))
        elif x < 0.7:
            out.append(("mode", rnd.choice(["manual", "auto"])))
        else:
            out.append(("output", round(rnd.uniform(-1, 1), 3)))
    return out


def _wait_scans(ex, n):
    done = threading.Event()
    target = ex.scans + n

    def hook(e, t):
        if e.scans + 1 >= target:
            done.set()
    ex.housekeeping.append(hook)
    assert done.wait(60)
    ex.housekeeping.remove(hook)


def test_command_storm_is_logged_once_per_command_and_changes_nothing_unlogged(tmp_path):
    users = tmp_path / "users"
    PasswordFile.set_entry(users, "op1", "pw", "pbkdf2_sha256")
    with running_rig(period=PERIOD) as r:
        ex = r.executive
        changes = []                                   # (t, field, value), scan thread
        last = {}

        def watch(e, t):
            b = r.block
            for k, v in (("sp", b.sp_target), ("mode", b.mode.value),
                         ("manual_op", b.manual_op)):
                if last.get(k) != v:
                    if k in last:
                        changes.append((t, k, v))
                    last[k] = v
        ex.housekeeping.append(watch)
        link = scan_link(ex, 0.05)
        sock = tmp_path / "ctl" / "control.sock"
        ifaces = Interfaces(ex, {
            "control_socket": ControlServer(ex, sock),
            "opcua": OpcUaServer(link, port=free_port(), users=users),
            "modbus_view": ModbusView(link, port=0,
                                      writable={"tic1": ["sp", "mode", "output"]})})
        ifaces.start()
        try:
            _wait_scans(ex, 5)
            base0 = (ex.scans, ex.scan_stats.overruns)
            _wait_scans(ex, 100)                       # baseline: interfaces up, idle
            base1 = (ex.scans, ex.scan_stats.overruns)
            n_log0 = len(ex.command_log)
            results = _storm(ifaces, sock)
            storm1 = (ex.scans, ex.scan_stats.overruns)
        finally:
            ifaces.stop()
    storm_scans, storm_overruns = storm1[0] - base1[0], storm1[1] - base1[1]
    print(f"overruns: idle {base1[1] - base0[1]} in {base1[0] - base0[0]} scans, storm "
          f"{storm_overruns} in {storm_scans} scans (reported, not asserted: see the docstring)")
    assert storm_scans > 0          # the scan kept running through the storm
    log = list(ex.command_log)[n_log0:]
    sent = sum(len(v) for v in results.values())
    assert len(log) == sent == 3 * CLIENTS * PER_CLIENT
    by_source = {}
    for e in log:
        by_source.setdefault(e["source"].split(":")[0], 0)
        by_source[e["source"].split(":")[0]] += 1
    assert by_source == {"socket": CLIENTS * PER_CLIENT, "opcua": CLIENTS * PER_CLIENT,
                         "modbus": CLIENTS * PER_CLIENT}
    assert all(e["source"] in ("opcua:op1", "modbus:127.0.0.1")
               or e["source"].startswith("socket:uid=") for e in log)
    # every interface got an answer from the scan in time (no timeouts) and the log agrees
    assert all(ok is not None for v in results.values() for ok in v)
    assert sorted(ok for v in results.values() for ok in v) == sorted(e["ok"] for e in log)
    assert any(e["ok"] for e in log) and any(not e["ok"] for e in log)
    # no unlogged change: each change seen at the end of a scan has an applied command at
    # the start of that scan that explains it
    applied = {}
    for e in ex.command_log:
        if e["ok"]:
            applied.setdefault(e["t"], []).append(e)
    explain = {"sp": ("sp",), "mode": ("mode",), "manual_op": ("output", "mode")}
    assert changes
    for t, k, v in changes:
        cmds = applied.get(t, [])
        assert any(c["action"] in explain[k] for c in cmds), (t, k, v, cmds)
        if k == "sp":
            assert [c["value"] for c in cmds if c["action"] == "sp"][-1] == v
        if k == "mode":
            assert [c["value"] for c in cmds if c["action"] == "mode"][-1] == v


def _storm(ifaces, sock) -> dict[str, list]:
    """Run every client at once; returns, per client, ok/refused (None: no answer) each."""
    results: dict[str, list] = {}

    def socket_client(i):
        out = results.setdefault(f"socket{i}", [])
        for action, value in _commands(100 + i):
            rep = request(sock, {"op": "command", "loop": "tic1", "action": action,
                                 "value": value})
            out.append(rep.get("ok") if "message" in rep else None)

    async def opcua_client(i):
        out = results.setdefault(f"opcua{i}", [])
        c = Client(ifaces["opcua"].endpoint, timeout=10)
        c.set_user("op1")
        c.set_password("pw")
        async with c:
            ns = await c.get_namespace_index("urn:smc-runtime")
            nodes = {"sp": "tic1.SP", "mode": "tic1.Mode", "output": "tic1.OP"}
            for action, value in _commands(200 + i):
                vt = ua.VariantType.String if action == "mode" else ua.VariantType.Double
                try:
                    await c.get_node(ua.NodeId(nodes[action], ns)).write_value(
                        ua.DataValue(ua.Variant(value, vt)))
                    out.append(True)
                except ua.UaStatusCodeError as exc:
                    out.append(None if exc.code == ua.StatusCodes.BadTimeout else False)

    async def modbus_client(i):
        out = results.setdefault(f"modbus{i}", [])
        v = ifaces["modbus_view"]
        c = AsyncModbusTcpClient("127.0.0.1", port=v.port, timeout=5, retries=0)
        await c.connect()
        f32 = AsyncModbusTcpClient.DATATYPE.FLOAT32
        try:
            for action, value in _commands(300 + i):
                field = {"sp": "sp", "mode": "mode", "output": "manual_op"}[action]
                addr = loop_base(0) + LOOP_FIELDS[field][0]
                if action == "mode":
                    rr = await c.write_register(addr, MODES.index(value), device_id=1)
                else:
                    rr = await c.write_registers(addr, c.convert_to_registers(value, f32),
                                                 device_id=1)
                out.append(True if not rr.isError() else
                           (None if rr.exception_code == 6 else False))
        finally:
            c.close()

    async def network_clients():
        await asyncio.gather(*(opcua_client(i) for i in range(CLIENTS)),
                             *(modbus_client(i) for i in range(CLIENTS)))

    threads = [threading.Thread(target=socket_client, args=(i,)) for i in range(CLIENTS)]
    for t in threads:
        t.start()
    asyncio.run(network_clients())
    for t in threads:
        t.join(120)
    return results
