"""Shared set-up for the interface tests: a real-time SIL rig running in a thread."""

from __future__ import annotations

import socket
import threading
from contextlib import contextmanager
from pathlib import Path

from runtime.block import AlarmLimits, LoopConfig
from runtime.clock import RealTimeClock
from tests.sil import rig

LIMITS = dict(op_low=-2.0, op_high=3.0, sp_low=-5.0, sp_high=5.0)


def loop_config(name: str = "tic1", **kw) -> LoopConfig:
    return LoopConfig(name, **{**LIMITS, "initial_mode": "auto", "initial_sp": 1.0,
                               "alarms": AlarmLimits(pv_high=4.5), **kw})


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def running_rig(period: float = 0.01, **kw):
    """A real-time rig (IM-SMC on the paper's eq 36 plant) scanning in a thread."""
    r = rig(config=loop_config(), clock=RealTimeClock(), period=period,
            watchdog_factor=kw.pop("watchdog_factor", 50.0), **kw)
    t = threading.Thread(target=lambda: r.executive.run(open_drivers=False), daemon=True)
    t.start()
    try:
        yield r
    finally:
        r.executive.stop()
        t.join(10)


@contextmanager
def running_opcua(directory, **server_kw):
    """:func:`running_rig` with an OPC UA server on 127.0.0.1 (an ephemeral port) whose users
    file, written in ``directory``, holds ``alice`` with password ``correct horse``; yields
    (rig, server)."""
    from runtime.opcua_server import OpcUaServer, PasswordFile
    users = Path(directory) / "users"
    PasswordFile.set_entry(users, "alice", "correct horse")
    with running_rig() as r:
        srv = OpcUaServer(r.executive, host="127.0.0.1", port=free_port(), users=users,
                          **{"publish_interval": 0.05, **server_kw})
        srv.start()
        try:
            yield r, srv
        finally:
            srv.stop()
