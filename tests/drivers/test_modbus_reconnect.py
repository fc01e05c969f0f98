"""No reconnect storm: a Modbus TCP server that accepts connections but does not answer (its
process under SIGSTOP: the kernel still completes every handshake) gets new connections at
the driver's backoff, not one per scan, and never more than one at a time from the driver.

The server is a pymodbus server in a subprocess (so it can be stopped); the connections are
counted from the kernel's socket table (/proc/net/tcp), not from the driver's own counters."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drivers.base import Quality
from drivers.modbus import ModbusTcpDriver
from tests.drivers.helpers import client_sockets

REPO = Path(__file__).resolve().parents[2]
SERVER = ("import time; from tests.drivers.modbus_server import ServerThread; "
          "s = ServerThread().start(); print(s.port, flush=True); time.sleep(3600)")
@pytest.fixture
def server():
    p = subprocess.Popen([sys.executable, "-c", SERVER], cwd=REPO, stdout=subprocess.PIPE,
                         text=True)
    try:
        port = int(p.stdout.readline())
        yield p, port
    finally:
        if p.poll() is None:
            os.kill(p.pid, signal.SIGCONT)
            p.kill()
        p.wait()


def test_a_hung_server_gets_connections_at_the_backoff_never_two_at_once(server):
    proc, port = server
    inputs = [{"name": "x", "register": 0, "table": "holding"}]
    period, hang = 0.01, 4.0
    seen: set[int] = set()
    most_at_once = 0
    with ModbusTcpDriver("127.0.0.1", port, inputs=inputs, timeout=0.05, connect_timeout=0.5,
                         backoff_min=0.1, backoff_max=1.0) as d:
        assert d.read_inputs(budget=1.0)["x"].quality is Quality.GOOD
        os.kill(proc.pid, signal.SIGSTOP)
        t_end = time.monotonic() + hang
        scans = 0
        while time.monotonic() < t_end:
            d.read_inputs(budget=0.06)
            scans += 1
            now = client_sockets(port)
            seen |= set(now)
            most_at_once = max(most_at_once, len(now))
            time.sleep(period)
        os.kill(proc.pid, signal.SIGCONT)
        t_back = time.monotonic()
        while d.read_inputs(budget=0.5)["x"].quality is not Quality.GOOD:
            assert time.monotonic() - t_back < 5.0, "the link did not come back"
            time.sleep(period)
        after = d.backoff()
    # backoff 0.1, 0.2, 0.4, 0.8, 1, 1, ... s between connections (+ a 50 ms timeout each):
    # at most 1 + log2(1.0/0.1) + 4 s / 1 s connections in the 4 s, against one per scan
    # (~ 60 scans) before
    bound = 1 + math.ceil(math.log2(1.0 / 0.1)) + math.ceil(hang / 1.0)
    assert scans > 40
    assert len(seen) <= bound, (len(seen), bound)
    assert most_at_once <= 1
    assert after == 0.0                      # answered again: the count starts afresh


def test_the_backoff_doubles_per_failure_and_resets_on_an_answer():
    d = ModbusTcpDriver("127.0.0.1", 1, inputs=[{"name": "x", "register": 0}],
                        backoff_min=0.1, backoff_max=1.0)
    assert d.backoff() == 0.0
    seen = []
    for _ in range(6):
        d._link_failed()
        seen.append(d.backoff())
    assert seen == [0.1, 0.2, 0.4, 0.8, 1.0, 1.0]
