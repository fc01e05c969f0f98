"""New connections admitted at a bounded rate (runtime/connection_pacer.py), and the OPC UA
server pacing its handshakes with it: raw TCP clients sending OPC UA Hello messages (OPC 10000-6
7.1.2.3) to a real server, the Acknowledge times measured."""

from __future__ import annotations

import asyncio
import socket
import struct
import time

import pytest

from runtime.connection_pacer import ConnectionPacer


def test_burst_then_rate_in_arrival_order_and_refusal_beyond_the_waiting_room():
    async def main():
        p = ConnectionPacer(rate=20, burst=2, max_waiting=3)
        t0 = time.monotonic()
        done: list[tuple[int, float]] = []

        async def one(i):
            ok = await p.admit()
            done.append((i, time.monotonic() - t0, ok))
        await asyncio.gather(*(one(i) for i in range(6)))
        return p, done
    p, done = asyncio.run(main())
    admitted = [(i, t) for i, t, ok in done if ok]
    assert [i for i, t, ok in done if not ok] == [5]          # the 6th: 3 were waiting
    assert [i for i, _ in admitted] == [0, 1, 2, 3, 4]        # arrival order
    assert all(t < 0.03 for i, t in admitted if i < 2)        # the burst at once
    for k, (i, t) in enumerate(a for a in admitted if a[0] >= 2):
        assert t >= (k + 1) / 20 - 0.01, (i, t)               # then one per 1/rate
    assert (p.admitted, p.delayed, p.refused) == (5, 3, 1)


def test_a_connection_gone_while_waiting_gives_up_its_place():
    async def main():
        p = ConnectionPacer(rate=10, burst=1, max_waiting=1)
        assert await p.admit()
        waiting = asyncio.ensure_future(p.admit())
        await asyncio.sleep(0.01)
        assert p.waiting == 1
        waiting.cancel()                                      # the client went away
        await asyncio.sleep(0)
        assert p.waiting == 0
        t0 = time.monotonic()
        assert await p.admit()                                # not refused: the place is free
        return time.monotonic() - t0
    assert asyncio.run(main()) < 0.2


def test_nonsense_settings_are_refused():
    for kw in ({"rate": 0, "burst": 1, "max_waiting": 1}, {"rate": 1, "burst": 0, "max_waiting": 1},
               {"rate": 1, "burst": 1, "max_waiting": -1}):
        with pytest.raises(ValueError):
            ConnectionPacer(**kw)


# ------------------------------------------------------------------------- the OPC UA server
def _hello(url: str) -> bytes:
    u = url.encode()
    body = struct.pack("<IIIII", 0, 65536, 65536, 0, 0) + struct.pack("<i", len(u)) + u
    return b"HELF" + struct.pack("<I", 8 + len(body)) + body


def _answer(s: socket.socket, timeout: float) -> bytes:
    """The first 4 bytes the server sends (b"ACKF"), or b"" if it closes the connection
    (closed unread, with the Hello still in its buffer: a reset)."""
    s.settimeout(timeout)
    data = b""
    while len(data) < 4:
        try:
            chunk = s.recv(4 - len(data))
        except ConnectionResetError:
            return data
        if not chunk:
            return data
        data += chunk
    return data


def test_opcua_handshakes_are_paced_and_a_flood_does_not_lock_a_client_out(tmp_path):
    pytest.importorskip("asyncua")
    from asyncua import Client

    from runtime.opcua_limits import OpcUaLimits
    from tests.interfaces.helpers import running_opcua
    limits = OpcUaLimits(new_connections_per_s=5, new_connections_burst=2,
                         max_waiting_connections=3)
    with running_opcua(tmp_path, limits=limits) as (_, srv):
        time.sleep(0.5)                                       # a full bucket
        host, port = "127.0.0.1", srv.port
        socks = []
        try:
            t0 = time.monotonic()
            for _ in range(6):
                s = socket.create_connection((host, port), timeout=5)
                s.sendall(_hello(srv.endpoint))
                socks.append(s)
                time.sleep(0.01)                              # arrive in this order
            answers = []
            for s in socks:
                a = _answer(s, timeout=5.0)
                answers.append((a, time.monotonic() - t0))
            assert [a for a, _ in answers] == [b"ACKF"] * 5 + [b""]   # the 6th closed unread
            times = [t for _, t in answers[:5]]
            assert times[1] < 0.15                            # the burst: at once
            assert times[2] >= 0.15 and times[4] >= 0.5       # then 5 per second
            assert times == sorted(times)                     # in arrival order
        finally:
            for s in socks:
                s.close()

        async def read():
            async with Client(srv.endpoint, timeout=10) as c:
                return await c.nodes.server_state.read_value()
        t = time.monotonic()
        assert asyncio.run(read()) == 0                       # ServerState Running
        assert time.monotonic() - t < 5
