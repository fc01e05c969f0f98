"""Shared set-up for the interface tests: a real-time SIL rig running in a thread, and the
interface process's side of the channel hosted in the test process (:func:`scan_link`)."""

from __future__ import annotations

import socket
import threading
from contextlib import contextmanager
from pathlib import Path

from runtime.block import AlarmLimits, LoopConfig
from runtime.clock import RealTimeClock
from runtime.interface_channel import ScanEnd, ScanFacts, ScanLink, channel
from tests.sil import rig

LIMITS = dict(op_low=-2.0, op_high=3.0, sp_low=-5.0, sp_high=5.0)


def loop_config(name: str = "tic1", **kw) -> LoopConfig:
    return LoopConfig(name, **{**LIMITS, "initial_mode": "auto", "initial_sp": 1.0,
                               "alarms": AlarmLimits(pv_high=4.5), **kw})


def children(pid: int) -> list[int]:
    """The child processes of ``pid`` (of every thread: the supervisor thread forks)."""
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def running_rig(period: float = 0.01, **kw):
    """A real-time rig (IM-SMC on the paper's eq 36 plant) scanning in a thread
    (``config``: the loop's :class:`LoopConfig`, default :func:`loop_config`)."""
    # The interface under test is hosted in this process and shares its GIL with the scan (in
    # production it has a process of its own): a heavy request on a loaded machine can hold a
    # scan for a second. The watchdog (default 1000 periods, 10 s) is not what these tests
    # check; tripping it would put the loop in MANUAL under their feet.
    r = rig(config=kw.pop("config", None) or loop_config(), clock=RealTimeClock(), period=period,
            watchdog_factor=kw.pop("watchdog_factor", 1000.0), **kw)
    t = threading.Thread(target=lambda: r.executive.run(open_drivers=False), daemon=True)
    t.start()
    try:
        yield r
    finally:
        r.executive.stop()
        t.join(10)


@contextmanager
def running_opcua(directory, config: LoopConfig | None = None, **server_kw):
    """:func:`running_rig` (its loop ``config``) with an OPC UA server on 127.0.0.1 (an
    ephemeral port) whose users file, written in ``directory``, holds ``alice`` with password
    ``correct horse``; yields (rig, server)."""
    from runtime.opcua_server import OpcUaServer, PasswordFile
    users = Path(directory) / "users"
    PasswordFile.set_entry(users, "alice", "correct horse")
    with running_rig(config=config) as r:
        link = scan_link(r.executive, server_kw.pop("publish_interval", 0.05))
        srv = OpcUaServer(link, host="127.0.0.1", port=free_port(), users=users, **server_kw)
        srv.start()
        try:
            yield r, srv
        finally:
            srv.stop()


def scan_link(executive, interval: float = 0.5) -> ScanLink:
    """The scan as an interface sees it: a real channel (socket pair), its scan end a
    housekeeping hook of ``executive`` publishing every ``interval`` s, its interface end
    read by a thread of this process (the interface process's code, hosted here)."""
    scan_sock, iface_sock = channel()
    end = ScanEnd(executive, interval)
    end.attach(scan_sock)
    link = ScanLink(iface_sock, ScanFacts.of(executive))
    link.end = end                  # for tests that look at the scan side
    return link


async def opcua_session(srv, user=None):
    """An asyncua client connected to ``srv`` (as ``user`` = (name, password) if given) and
    the index of the ``urn:smc-runtime`` namespace."""
    from asyncua import Client
    c = Client(srv.endpoint, timeout=10)
    if user:
        c.set_user(user[0])
        c.set_password(user[1])
    await c.connect()
    return c, await c.get_namespace_index("urn:smc-runtime")


async def status_code(coro):
    """The status code an OPC UA service call ends with (0: Good)."""
    from asyncua import ua
    try:
        await coro
        return 0
    except ua.UaStatusCodeError as exc:
        return exc.code
