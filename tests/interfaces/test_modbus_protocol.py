"""The Modbus view's protocol conformance with hand-built frames on raw sockets: exception
responses (Modbus Application Protocol V1.1b3, section 7), functions not served, unit ids,
malformed frames, the idle timeout and the connection limit. Every response is asserted byte
for byte."""

from __future__ import annotations

import logging
import socket
import struct
import time

import pytest

from runtime.modbus_view import LOOP_FIELDS, ModbusView, loop_base
from tests.interfaces.helpers import running_rig, scan_link

SIZE = loop_base(1)                     # one loop: registers 0..131
MODE = loop_base(0) + LOOP_FIELDS["mode"][0]


@pytest.fixture(scope="module")
def view():
    with running_rig() as r:
        with view_of(r.executive, writable={"tic1": ["mode"]}) as v:
            yield first_snapshot(v)


def view_of(executive, **kw) -> ModbusView:
    """A view of ``executive``'s loops on a free port, publishing every 0.05 s."""
    return ModbusView(scan_link(executive, 0.05), port=0, **kw)


def first_snapshot(v: ModbusView) -> ModbusView:
    """``v`` once it serves a snapshot (register 0, the map version, is 1)."""
    for _ in range(500):
        if v.registers[0] == 1:
            return v
        time.sleep(0.01)
    raise AssertionError("no snapshot served within 5 s")


def frame(pdu: bytes, unit: int = 1, tid: int = 0x1234, pid: int = 0) -> bytes:
    """An MBAP header (transaction id, protocol id, length, unit id) and ``pdu``."""
    return struct.pack(">HHHB", tid, pid, len(pdu) + 1, unit) + pdu


def connect(v, timeout: float = 3.0) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", v.port), timeout=timeout)
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return s


def recv_frame(s: socket.socket) -> bytes:
    """One whole response (header and PDU); b"" when the server closed the connection."""
    head = b""
    while len(head) < 7:
        chunk = s.recv(7 - len(head))
        if not chunk:
            return head
        head += chunk
    n = struct.unpack(">H", head[4:6])[0] - 1
    body = b""
    while len(body) < n:
        chunk = s.recv(n - len(body))
        if not chunk:
            break
        body += chunk
    return head + body


def ask(v, pdu: bytes, unit: int = 1) -> bytes:
    with connect(v) as s:
        s.sendall(frame(pdu, unit))
        return recv_frame(s)


def closed_by_server(s: socket.socket, within: float = 3.0) -> bool:
    s.settimeout(within)
    try:
        return s.recv(1) == b""
    except ConnectionResetError:
        return True
    except TimeoutError:
        return False


def served(resp: bytes, tid: int = 0x1234) -> bool:
    """A normal FC 3 response of one register (whatever its value: the snapshot may not be
    there yet)."""
    return len(resp) == 11 and resp[:9] == frame(b"\x03\x02\x00\x00", tid=tid)[:9]


def exc(fc: int, code: int, unit: int = 1) -> bytes:
    return frame(bytes((fc | 0x80, code)), unit)


def read(fc: int, address: int, quantity: int) -> bytes:
    return struct.pack(">BHH", fc, address, quantity)


# -- exception responses ---------------------------------------------------------------------
@pytest.mark.parametrize("fc", [3, 4])
def test_read_quantity_and_address(view, fc):
    assert ask(view, read(fc, 0, 0)) == exc(fc, 0x03)               # quantity 0
    assert ask(view, read(fc, 0, 126)) == exc(fc, 0x03)             # over 125
    assert ask(view, read(fc, 0, 0xFFFF)) == exc(fc, 0x03)
    assert ask(view, read(fc, SIZE - 1, 2)) == exc(fc, 0x02)        # runs past the map
    assert ask(view, read(fc, 0xFFFF, 1)) == exc(fc, 0x02)
    ok = ask(view, read(fc, 0, 125))                                # the largest read
    assert ok[:9] == frame(bytes((fc, 250)) + bytes(250))[:9] and len(ok) == 7 + 2 + 250
    assert ok[9:11] == b"\x00\x01"                                  # map version
    last = ask(view, read(fc, SIZE - 1, 1))
    assert last == frame(bytes((fc, 2, 0, 0)))                      # reserved register


def test_write_single_register(view):
    assert ask(view, struct.pack(">BHH", 6, SIZE, 1)) == exc(6, 0x02)     # past the map
    assert ask(view, struct.pack(">BHH", 6, 0, 1)) == exc(6, 0x02)        # read-only
    assert ask(view, struct.pack(">BHH", 6, MODE, 9)) == exc(6, 0x03)     # no such mode
    echo = struct.pack(">BHH", 6, MODE, 1)                                # AUTO, as it is
    assert ask(view, echo) == frame(echo)


def test_write_multiple_registers(view):
    def fc16(address, quantity, byte_count, data=b""):
        return struct.pack(">BHHB", 16, address, quantity, byte_count) + data
    assert ask(view, fc16(MODE, 0, 0)) == exc(16, 0x03)                   # quantity 0
    assert ask(view, fc16(MODE, 124, 0)) == exc(16, 0x03)                 # over 123
    assert ask(view, fc16(MODE, 2, 2, b"\x00\x01")) == exc(16, 0x03)      # byte count != 2q
    assert ask(view, fc16(SIZE - 1, 2, 4, bytes(4))) == exc(16, 0x02)     # past the map
    assert ask(view, fc16(0, 1, 2, b"\x00\x01")) == exc(16, 0x02)         # read-only
    assert ask(view, fc16(MODE, 1, 2, b"\x00\x01")) == frame(struct.pack(">BHH", 16, MODE, 1))


@pytest.mark.parametrize("pdu", [
    read(1, 0, 1),                                  # read coils
    read(2, 0, 1),                                  # read discrete inputs
    struct.pack(">BHH", 5, 0, 0xFF00),              # write single coil
    struct.pack(">BHHBB", 15, 0, 1, 1, 1),          # write multiple coils
    b"\x07", b"\x08\x00\x00\x12\x34", b"\x0b", b"\x0c", b"\x11",   # serial-line functions
    read(23, 0, 1), b"\x2b\x0e\x01\x00", b"\x00", b"\x41", b"\x7f", b"\x80\x00",
], ids=lambda p: f"fc{p[0]}")
def test_functions_not_served(view, pdu):
    assert ask(view, pdu) == exc(pdu[0], 0x01)


# -- unit ids ---------------------------------------------------------------------------------
def test_unit_ids(view):
    good = ask(view, read(3, 0, 1))
    assert good == frame(b"\x03\x02\x00\x01")
    assert ask(view, read(3, 0, 1), unit=0xFF) == frame(b"\x03\x02\x00\x01", 0xFF)
    for unit in (0, 2, 247, 0xFE):
        assert ask(view, read(3, 0, 1), unit=unit) == exc(3, 0x0B, unit)
    assert ask(view, read(1, 0, 1), unit=7) == exc(1, 0x0B, 7)


def test_unit_ff_can_be_refused():
    with running_rig() as r:
        with view_of(r.executive, device_id=9, accept_unit_ff=False) as v:
            first_snapshot(v)
            assert ask(v, read(3, 0, 1), unit=9) == frame(b"\x03\x02\x00\x01", 9)
            assert ask(v, read(3, 0, 1), unit=0xFF) == exc(3, 0x0B, 0xFF)
            assert ask(v, read(3, 0, 1), unit=1) == exc(3, 0x0B, 1)


# -- framing ----------------------------------------------------------------------------------
def test_pipelined_requests_keep_their_transaction_ids(view):
    with connect(view) as s:
        s.sendall(b"".join(frame(read(3, 0, 1), tid=t) for t in (1, 2, 3)))
        assert [recv_frame(s) for _ in range(3)] == [
            frame(b"\x03\x02\x00\x01", tid=t) for t in (1, 2, 3)]


def test_other_protocol_id_is_dropped_and_the_stream_stays_in_step(view):
    with connect(view) as s:
        s.sendall(frame(read(3, 0, 1), tid=7, pid=1) + frame(read(3, 0, 1), tid=8))
        assert recv_frame(s) == frame(b"\x03\x02\x00\x01", tid=8)


@pytest.mark.parametrize("raw", [
    struct.pack(">HHHB", 1, 0, 0, 1),                       # length 0: no unit id
    struct.pack(">HHHB", 1, 0, 1, 1),                       # length 1: no function code
    struct.pack(">HHHB", 1, 0, 300, 1) + bytes(299),        # over the 260-byte ADU
    frame(b"\x03\x00\x00\x00"),                             # FC 3 one byte short
    frame(read(3, 0, 1) + b"\x00"),                         # FC 3 one byte long
    frame(b"\x06\x00\x00"),                                 # FC 6 short
    frame(struct.pack(">BHHB", 16, MODE, 1, 2) + b"\x00"),  # FC 16: fewer bytes than counted
    frame(struct.pack(">BHHB", 16, MODE, 1, 2) + bytes(3)),  # FC 16: more
    frame(b"\x10\x00\x00"),                                 # FC 16: no byte count
], ids=["len0", "len1", "len300", "fc3short", "fc3long", "fc6short", "fc16short", "fc16long",
        "fc16nocount"])
def test_malformed_frame_closes_the_connection(view, raw):
    before = view.server.malformed
    with connect(view) as s:
        s.sendall(raw)
        assert closed_by_server(s)
    assert view.server.malformed == before + 1
    assert ask(view, read(3, 0, 1)) == frame(b"\x03\x02\x00\x01")      # the server lives on


def test_a_failure_inside_the_server_answers_04(caplog):
    from tests.sil import rig

    async def broken(address, values, client):
        raise RuntimeError("a bug in the view")
    with view_of(rig().executive, writable={"tic1": ["mode"]}) as v:
        v.server.write = broken
        assert ask(v, struct.pack(">BHH", 6, MODE, 1)) == exc(6, 0x04)
        assert ask(v, struct.pack(">BHH", 6, MODE, 1)) == exc(6, 0x04)      # serves on
    failed = [r for r in caplog.records if "failed" in r.getMessage()]
    assert len(failed) == 1 and "a bug in the view" in str(failed[0].exc_info[1])


def test_a_flood_of_bad_frames_is_logged_rate_limited(caplog):
    from tests.sil import rig
    caplog.set_level(logging.WARNING, logger="runtime.modbus_view")
    with view_of(rig().executive) as v:
        for _ in range(50):
            with connect(v) as s:
                s.sendall(struct.pack(">HHHB", 1, 0, 0, 1))
                assert closed_by_server(s)
        assert v.server.malformed == 50
    warned = [r.getMessage() for r in caplog.records if "MBAP length" in r.getMessage()]
    assert len(warned) == 1, warned          # at most one per 10 s


# -- idle timeout and connection limit --------------------------------------------------------
def test_idle_connections_are_closed():
    with running_rig() as r:
        with view_of(r.executive, idle_timeout=0.5) as v:
            with connect(v) as idle, connect(v) as busy:
                t0 = time.monotonic()
                while time.monotonic() - t0 < 1.5:                # polled every 0.1 s
                    busy.sendall(frame(read(3, 0, 1)))
                    assert served(recv_frame(busy))
                    time.sleep(0.1)
                assert closed_by_server(idle, within=0.1)
                assert v.server.timed_out == 1
                busy.sendall(frame(read(3, 0, 1)))
                assert served(recv_frame(busy))


def test_half_open_connections_do_not_lock_a_client_out():
    """200 connections that send nothing, with max_connections 8: a client that connects
    after them is served at once, and stays served while 200 more arrive."""
    with running_rig() as r:
        with view_of(r.executive, max_connections=8) as v:
            flood = [connect(v) for _ in range(200)]
            try:
                with connect(v) as client:
                    client.sendall(frame(read(3, 0, 1)))
                    assert served(recv_frame(client))
                    flood += [connect(v) for _ in range(200)]
                    for tid in range(20):
                        client.sendall(frame(read(3, 0, 1), tid=tid))
                        assert served(recv_frame(client), tid=tid)
                    assert len(v.server.connections) <= 8
                    # the server accepts one connection per event-loop turn, between the
                    # client's requests: the flood's tail may still be in the listen queue
                    t_end = time.monotonic() + 10.0
                    while v.server.evicted < 400 - 8 and time.monotonic() < t_end:
                        time.sleep(0.05)
                    assert v.server.evicted >= 400 - 8
                    assert len(v.server.connections) <= 8
                # the oldest half-open ones were closed by the server
                assert closed_by_server(flood[0], within=1.0)
            finally:
                for s in flood:
                    s.close()


def test_a_full_server_of_pending_writes_closes_a_new_connection(tmp_path):
    """max_connections 1 taken by a write no scan applies (the executive is not scanning): a
    new connection is closed at once, not the one waiting for its answer (06 after
    write_timeout)."""
    from tests.sil import rig
    r = rig()
    with view_of(r.executive, max_connections=1, writable={"tic1": ["mode"]},
                 write_timeout=1.5) as v:
        with connect(v) as writer:
            writer.sendall(frame(struct.pack(">BHH", 6, MODE, 0)))
            time.sleep(0.3)
            with connect(v) as late:
                assert closed_by_server(late, within=1.0)
            assert v.server.rejected == 1
            assert recv_frame(writer) == exc(6, 0x06)
        with connect(v) as again:
            again.sendall(frame(read(3, 0, 1)))
            assert served(recv_frame(again))


# -- configuration ----------------------------------------------------------------------------
def test_protocol_keys_in_the_configuration(tmp_path):
    from pathlib import Path

    from runtime.config.build import build, build_interfaces, interfaces_schema
    from runtime.config.loader import ConfigError
    from runtime.config.validate import load_config
    from runtime.interface_process import build_served

    paper = Path(__file__).resolve().parents[2] / "config/examples/paper-4.1-imsmc.yaml"
    head = paper.read_text().split("\nsim:")[0] + "\ninterfaces:\n  modbus_view:\n"
    first = head.count("\n") + 1
    p = tmp_path / "cfg.yaml"
    p.write_text(head + "    idle_timeout: 0\n    max_connections: 0\n"
                        "    accept_unit_ff: 'yes'\n    max_conections: 4\n")
    with pytest.raises(ConfigError) as err:
        interfaces_schema(load_config(p))
    text = str(err.value)
    for line, key in ((first, "idle_timeout"), (first + 1, "max_connections"),
                      (first + 2, "accept_unit_ff"), (first + 3, "max_conections")):
        assert f"{p}:{line}:" in text and f"interfaces.modbus_view.{key}" in text, text
    assert "max_connections" in text.split("max_conections", 1)[1]          # the suggestion
    p.write_text(head + "    port: 0\n    idle_timeout: 7.5\n    max_connections: 3\n"
                        "    accept_unit_ff: false\n    device_id: 4\n")
    rt = build(load_config(p), use_retain=False, use_config_trend=False)
    kinds = build_interfaces(rt)["interface_process"].kinds
    view = build_served(kinds, scan_link(rt.executive))["modbus_view"]
    assert (view.server.idle_timeout, view.server.max_connections, view.unit_ids) == \
        (7.5, 3, (4,))


def test_a_client_that_never_reads_its_responses_is_closed():
    from tests.sil import rig
    with view_of(rig().executive, idle_timeout=0.5) as v:
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.connect(("127.0.0.1", v.port))
        s.settimeout(0.2)
        request, t0 = frame(read(3, 0, 125)), time.monotonic()
        try:                                 # until the server stops reading, or it closed
            while time.monotonic() - t0 < 10:
                s.sendall(request * 10)
        except (TimeoutError, ConnectionError):
            pass
        for _ in range(100):
            if v.server.timed_out:
                break
            time.sleep(0.05)
        assert v.server.timed_out == 1 and not v.server.connections
        s.close()


def test_rate_limited_log_counts_what_it_left_out(caplog):
    from runtime.rate_limited_log import RateLimitedLog
    now = [0.0]
    warn = RateLimitedLog(logging.getLogger("test.ratelimit"), interval=10.0, now=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="test.ratelimit"):
        for t in (0.0, 1.0, 2.0, 9.9, 10.0, 10.5, 25.0):
            now[0] = t
            warn.warning("a", "bad frame from %s", "x")
        warn.warning("b", "other kind")
    assert [r.getMessage() for r in caplog.records] == [
        "bad frame from x", "bad frame from x (3 more of these in the last 10 s)",
        "bad frame from x (1 more of these in the last 15 s)", "other kind"]
