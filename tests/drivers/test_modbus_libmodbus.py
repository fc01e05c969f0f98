"""The runtime's Modbus TCP driver against an independent server: a C program on libmodbus
(``peers/libmodbus_server.c``, compiled here with ``cc``), not pymodbus against pymodbus.

The register images are IEEE 754 / two's complement words written out by hand (not computed by
``drivers.scaling`` nor by libmodbus's float helpers, whose byte orders changed between
libmodbus releases), so a wrong word or byte order on either side fails. Faults are the
server's own: exception responses, malformed and truncated replies, late replies, the process
killed and restarted on the same port, the process hung (SIGSTOP). Skipped with the reason
when cc/libmodbus are missing, failed under ``SMCRT_PEERS=require`` (tests/peers.py)."""

from __future__ import annotations

import math
import os
import queue
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from drivers.base import Quality, Reason
from drivers.modbus import ModbusTcpDriver
from tests.drivers.helpers import client_sockets, wait_until
from tests.drivers.modbus_server import free_port
from tests.peers import build_with_libmodbus

HERE = Path(__file__).resolve().parent
GOOD, OOR, BAD = Quality.GOOD, Quality.OUT_OF_RANGE, Quality.BAD
FAST = {"timeout": 0.2, "connect_timeout": 0.5, "backoff_min": 0.05, "backoff_max": 0.2}

# float32 3.14159274 = 0x40490FDB (bytes A=40 B=49 C=0F D=DB), as registers per order
PI_F32 = 3.1415927410125732
PI_WORDS = {"ABCD": [0x4049, 0x0FDB], "CDAB": [0x0FDB, 0x4049],
            "BADC": [0x4940, 0xDB0F], "DCBA": [0xDB0F, 0x4940]}
ORDERS = {"ABCD": ("big", "big"), "CDAB": ("little", "big"),       # (word_order, byte_order)
          "BADC": ("big", "little"), "DCBA": ("little", "little")}
# -123456789 = 0xF8A432EB; 3000000001 = 0xB2D05E01; 0.1 (float64) = 0x3FB999999999999A
IMAGE = [  # (name, register, point config, words, value)
    *[(f"f_{o.lower()}", 2 * i, {"encoding": "float32", "word_order": ORDERS[o][0],
                                 "byte_order": ORDERS[o][1]}, PI_WORDS[o], PI_F32)
      for i, o in enumerate(ORDERS)],
    ("i32_big", 8, {"encoding": "int32"}, [0xF8A4, 0x32EB], -123456789),
    ("i32_little", 10, {"encoding": "int32", "word_order": "little"}, [0x32EB, 0xF8A4], -123456789),
    ("i32_badc", 12, {"encoding": "int32", "byte_order": "little"}, [0xA4F8, 0xEB32], -123456789),
    ("u32_big", 14, {"encoding": "uint32"}, [0xB2D0, 0x5E01], 3000000001),
    ("u32_little", 16, {"encoding": "uint32", "word_order": "little"}, [0x5E01, 0xB2D0], 3000000001),
    ("i16", 18, {"encoding": "int16"}, [0xFFFE], -2),
    ("u16", 19, {"encoding": "uint16"}, [0xFFFE], 65534),
    ("f64", 20, {"encoding": "float64"}, [0x3FB9, 0x9999, 0x9999, 0x999A], 0.1),
]  # fmt: skip


@pytest.fixture(scope="module")
def exe(tmp_path_factory):
    return build_with_libmodbus(HERE / "peers" / "libmodbus_server.c",
                                tmp_path_factory.mktemp("peer") / "libmodbus_server")


class Server:
    """The C server in a subprocess: its stdout read by a thread; :meth:`ask` sends one stdin
    command and returns its one-line answer; ``writes`` collects its ``write ...`` reports."""

    def __init__(self, exe: Path, *args: str, port: int | None = None):
        self.port = free_port() if port is None else port
        self.proc = subprocess.Popen([str(exe), "--port", str(self.port), *args], text=True,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE)
        self.lines: queue.Queue[str] = queue.Queue()
        self.writes: list[list[int]] = []
        threading.Thread(target=self._read, daemon=True).start()
        first = self._line(5.0)
        assert first == f"listening {self.port}", (first, self.proc.stderr.read())

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))
        self.lines.put("")                                   # EOF

    def _line(self, limit: float) -> str:
        while True:
            line = self.lines.get(timeout=limit)
            if not line.startswith("write "):
                return line
            self.writes.append([int(w) for w in line.split()[1:]])

    def ask(self, command: str) -> str:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return self._line(5.0)

    def words(self, table: str, addr: int, n: int) -> list[int]:
        got = self.ask(f"get {table} {addr} {n}").split()
        assert got[:2] == [table, str(addr)], got
        return [int(w) for w in got[2:]]

    def stats(self) -> dict[str, int]:
        f = self.ask("stats").split()                  # stats accepted N requests M
        return {f[1]: int(f[2]), f[3]: int(f[4])}

    def drain_writes(self) -> list[list[int]]:
        self.ask("stats")                                  # every earlier line has been read
        out, self.writes = self.writes, []
        return out

    def close(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGCONT)
            self.proc.kill()
        self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            f.close()


@pytest.fixture
def serve(exe):
    started: list[Server] = []

    def start(*args: str, port: int | None = None) -> Server:
        started.append(Server(exe, *args, port=port))
        return started[-1]

    yield start
    for s in started:
        s.close()


def hr_image(*runs: tuple[int, list[int]], table: str = "--hr") -> list[str]:
    return [a for addr, words in runs for a in (table, f"{addr}=" + ",".join(map(str, words)))]


def qr(s) -> tuple:
    return (s.quality, s.reason)


# --------------------------------------------------------------------------- encodings
def test_every_encoding_read_from_the_peer(serve):
    srv = serve(*hr_image(*[(reg, words) for _, reg, _, words, _ in IMAGE]))
    inputs = [{"name": n, "register": reg, "table": "holding", **cfg} for n, reg, cfg, _, _ in IMAGE]
    with ModbusTcpDriver("127.0.0.1", srv.port, inputs=inputs, **FAST) as d:
        s = d.read_inputs(budget=1.0)
        assert {n: (x.quality, x.value) for n, x in s.items()} == {
            n: (GOOD, value) for n, _, _, _, value in IMAGE}
        assert d.stats.requests == 1                  # 0..23: one FC 3 request
    assert srv.stats()["requests"] == 1


def test_every_encoding_written_to_the_peer(serve):
    srv = serve()
    outputs = [{"name": n, "register": 100 + reg, **cfg} for n, reg, cfg, _, _ in IMAGE]
    with ModbusTcpDriver("127.0.0.1", srv.port, outputs=outputs, **FAST) as d:
        r = d.write_outputs({n: value for n, _, _, _, value in IMAGE}, budget=1.0)
        assert all(x.good for x in r.values()), r
        assert r["f_abcd"].value == PI_F32                   # the value the registers hold
    expected = [w for _, _, _, words, _ in IMAGE for w in words]
    assert srv.words("hr", 100, len(expected)) == expected
    assert srv.drain_writes() == [[100, *expected]]          # one FC 16 request, all of it


def test_s7_ranges(serve):
    counts = [0, 13824, 27648, 27649, 32511, 32512, 32767, -1, -4864, -4865, -32768]
    srv = serve(*hr_image((0, [c & 0xFFFF for c in counts]), table="--ir"))
    inputs = [{"name": f"c{c}", "register": i, "table": "input", "encoding": "int16",
               "scaling": {"type": "s7", "eu": [0, 100]}} for i, c in enumerate(counts)]
    with ModbusTcpDriver("127.0.0.1", srv.port, inputs=inputs, **FAST) as d:
        s = d.read_inputs(budget=1.0)
    assert [qr(s[f"c{c}"]) for c in counts] == [
        (GOOD, Reason.NONE), (GOOD, Reason.NONE), (GOOD, Reason.NONE),                # nominal
        (OOR, Reason.ABOVE_RANGE), (OOR, Reason.ABOVE_RANGE),                     # overshoot
        (BAD, Reason.SENSOR_FAILURE), (BAD, Reason.SENSOR_FAILURE),                # overflow
        (OOR, Reason.BELOW_RANGE), (OOR, Reason.BELOW_RANGE),                    # undershoot
        (BAD, Reason.SENSOR_FAILURE), (BAD, Reason.SENSOR_FAILURE)]               # underflow
    assert [s[f"c{c}"].value for c in counts[:3]] == [0.0, 50.0, 100.0]
    assert all(math.isnan(s[f"c{c}"].value) for c in (32512, 32767, -4865, -32768))


def test_4_20ma_with_ne43_failure_currents(serve):
    # a card in uA (uint16) and an S7 card (int16, 0..27648 = 4..20 mA: mA = 4 + 16 n / 27648)
    ua = {3000: BAD, 3600: BAD, 3601: OOR, 3799: OOR, 3800: GOOD, 4000: GOOD, 12000: GOOD,
          20000: GOOD, 20500: GOOD, 20501: OOR, 20999: OOR, 21000: BAD, 0: BAD}
    s7 = {-692: BAD, -691: OOR, -346: OOR, -345: GOOD, 13824: GOOD, 28512: GOOD, 28513: OOR,
          29375: OOR, 29376: BAD, 32767: BAD}
    srv = serve(*hr_image((0, list(ua)), (50, [n & 0xFFFF for n in s7])))
    inputs = [{"name": f"ua{n}", "register": i, "table": "holding",
               "scaling": {"type": "4-20mA", "eu": [0, 100], "raw": [4000, 20000]}}
              for i, n in enumerate(ua)]
    inputs += [{"name": f"s7_{n}", "register": 50 + i, "table": "holding", "encoding": "int16",
                "scaling": {"type": "4-20mA", "eu": [0, 100], "raw": [0, 27648]}}
               for i, n in enumerate(s7)]
    with ModbusTcpDriver("127.0.0.1", srv.port, inputs=inputs, **FAST) as d:
        s = d.read_inputs(budget=1.0)
    reason = {BAD: {Reason.SENSOR_FAILURE}, GOOD: {Reason.NONE},
              OOR: {Reason.BELOW_RANGE, Reason.ABOVE_RANGE}}
    for name, q in [*((f"ua{n}", q) for n, q in ua.items()), *((f"s7_{n}", q) for n, q in s7.items())]:
        assert s[name].quality is q and s[name].reason in reason[q], (name, s[name])
    assert (s["ua3601"].reason, s["ua20501"].reason) == (Reason.BELOW_RANGE, Reason.ABOVE_RANGE)
    assert [s[n].value for n in ("ua3800", "ua4000", "ua12000", "ua20500")] == [0.0, 0.0, 50.0, 100.0]
    assert s["s7_13824"].value == 50.0


# --------------------------------------------------------------------------- faults
def test_exception_responses_keep_the_link(serve):
    srv = serve("--hr", "0=7", "--hr", "5=8", "--exception", "5:2")
    inputs = [{"name": "a", "register": 0}, {"name": "b", "register": 5},
              {"name": "beyond", "register": 1500}]
    inputs = [{**p, "table": "holding"} for p in inputs]         # past libmodbus's mapping: code 2
    with ModbusTcpDriver("127.0.0.1", srv.port, inputs=inputs, **FAST) as d:
        s = d.read_inputs(budget=1.0)
        assert (s["a"].quality, s["a"].value) == (GOOD, 7.0)
        assert qr(s["b"]) == qr(s["beyond"]) == (BAD, Reason.EXCEPTION_RESPONSE)
        assert srv.ask("exception 5 4") == "ok"              # SERVER DEVICE FAILURE
        s = d.read_inputs(budget=1.0)
        assert qr(s["b"]) == (BAD, Reason.EXCEPTION_RESPONSE) and s["a"].good
        w = ModbusTcpDriver("127.0.0.1", srv.port, outputs=[{"name": "o", "register": 4,
                            "encoding": "int32"}], **FAST)  # fmt: skip
        with w:                                             # a write covering register 5
            assert qr(w.write_outputs({"o": 1.0}, budget=1.0)["o"]) == (BAD, Reason.EXCEPTION_RESPONSE)
        assert srv.ask("exception off") == "ok"
        s = d.read_inputs(budget=1.0)
        assert (s["b"].quality, s["b"].value) == (GOOD, 8.0)
        assert d.stats.errors_by_reason["EXCEPTION_RESPONSE"] == 5   # b twice, beyond three times
    assert srv.stats() == {"accepted": 2, "requests": 10}   # one link each, never reopened


@pytest.mark.parametrize("mode, reason", [
    ("count", Reason.MALFORMED_REPLY),          # a well-formed reply one register short
    ("bytecount", Reason.MALFORMED_REPLY),      # byte count says more than the frame carries
    ("truncated", Reason.COMMS_LOST),           # half a reply, then the server closes
])  # fmt: skip
def test_malformed_replies_close_the_link(serve, mode, reason):
    srv = serve("--hr", "0=11,12", "--fault", mode)
    inputs = [{"name": "a", "register": 0, "table": "holding"},
              {"name": "b", "register": 1, "table": "holding"}]
    with ModbusTcpDriver("127.0.0.1", srv.port, inputs=inputs, **FAST) as d:
        s = d.read_inputs(budget=1.0)
        assert {qr(x) for x in s.values()} == {(BAD, reason)}
        assert d.stats.errors_by_reason[reason.name] >= 1
        assert srv.ask("fault normal") == "ok"
        assert wait_until(lambda: d.read_inputs(budget=1.0)["a"].good, 5.0)
        assert [x.value for x in d.read_inputs(budget=1.0).values()] == [11.0, 12.0]
    assert srv.stats()["accepted"] == 2                      # closed once, reconnected once


def test_a_partial_reply_times_out_within_the_budget(serve):
    srv = serve("--hr", "0=1,2,3,4", "--fault", "partial")  # half a frame, the rest never comes
    inputs = [{"name": f"r{i}", "register": i, "table": "holding"} for i in range(4)]
    with ModbusTcpDriver("127.0.0.1", srv.port, inputs=inputs, **{**FAST, "timeout": 1.0}) as d:
        t0 = time.monotonic()
        s = d.read_inputs(budget=0.15)
        took = time.monotonic() - t0
        assert {qr(x) for x in s.values()} == {(BAD, Reason.TIMEOUT)}
        assert took < 0.15 + 0.2, took


def test_slow_replies(serve):
    srv = serve("--hr", "0=5", "--delay-ms", "500")
    inputs = [{"name": "a", "register": 0, "table": "holding"}]
    with ModbusTcpDriver("127.0.0.1", srv.port, inputs=inputs, **{**FAST, "timeout": 0.1}) as d:
        t0 = time.monotonic()
        assert qr(d.read_inputs(budget=1.0)["a"]) == (BAD, Reason.TIMEOUT)
        took = time.monotonic() - t0
        assert 0.1 <= took < 0.1 + 0.2, took                 # the request timeout, not 500 ms
    assert srv.ask("delay 30") == "ok"
    with ModbusTcpDriver("127.0.0.1", srv.port, inputs=inputs, **{**FAST, "timeout": 1.0}) as d:
        t0 = time.monotonic()
        assert qr(d.read_inputs(budget=0.1)["a"]) == (GOOD, Reason.NONE)   # late, in time
        assert time.monotonic() - t0 >= 0.03
        assert srv.ask("delay 500") == "ok"
        t0 = time.monotonic()
        assert qr(d.read_inputs(budget=0.1)["a"]) == (BAD, Reason.TIMEOUT)  # the scan's budget
        assert time.monotonic() - t0 < 0.1 + 0.2


def test_server_killed_then_restarted_on_the_same_port(serve):
    srv = serve("--hr", "0=21")
    inputs = [{"name": "a", "register": 0, "table": "holding"}]
    with ModbusTcpDriver("127.0.0.1", srv.port, inputs=inputs, **FAST) as d:
        assert d.read_inputs(budget=1.0)["a"].value == 21.0
        srv.proc.kill()
        srv.proc.wait()
        assert qr(d.read_inputs(budget=0.5)["a"]) == (BAD, Reason.COMMS_LOST)
        assert qr(d.read_inputs(budget=0.5)["a"]) == (BAD, Reason.COMMS_LOST)   # refused
        again = serve("--hr", "0=22", port=srv.port)
        assert wait_until(lambda: d.read_inputs(budget=0.5)["a"].good, 5.0)
        assert d.read_inputs(budget=0.5)["a"].value == 22.0
    assert again.stats()["accepted"] == 1


def test_a_hung_server_gets_no_reconnect_storm(serve):
    srv = serve("--hr", "0=3")
    inputs = [{"name": "a", "register": 0, "table": "holding"}]
    hang = 3.0
    seen: set[int] = set()
    most_at_once, scans = 0, 0
    with ModbusTcpDriver("127.0.0.1", srv.port, inputs=inputs, timeout=0.05,
                         connect_timeout=0.5, backoff_min=0.1, backoff_max=1.0) as d:
        assert d.read_inputs(budget=1.0)["a"].good
        os.kill(srv.proc.pid, signal.SIGSTOP)
        t_end = time.monotonic() + hang
        while time.monotonic() < t_end:
            assert not d.read_inputs(budget=0.06)["a"].good
            scans += 1
            now = client_sockets(srv.port)
            seen |= set(now)
            most_at_once = max(most_at_once, len(now))
            time.sleep(0.01)
        os.kill(srv.proc.pid, signal.SIGCONT)
        assert wait_until(lambda: d.read_inputs(budget=0.5)["a"].good, 5.0)
    # backoff 0.1, 0.2, 0.4, 0.8, 1, 1 ... s: at most 1 + log2(1/0.1) + 3 s / 1 s connections
    bound = 1 + math.ceil(math.log2(1.0 / 0.1)) + math.ceil(hang / 1.0)
    assert scans > 30
    assert len(seen) <= bound and most_at_once <= 1, (len(seen), most_at_once)
    # the server's own count: its first link, those queued while stopped, the one now answered
    assert srv.stats()["accepted"] <= 1 + bound + 1


def test_a_server_that_reads_and_never_answers(serve):
    """``--fault hang``: the process runs and reads every request, answering none (a hung
    application, not a stopped process): TIMEOUT each call, new connections at the backoff."""
    srv = serve("--hr", "0=4", "--fault", "hang")
    inputs = [{"name": "a", "register": 0, "table": "holding"}]
    with ModbusTcpDriver("127.0.0.1", srv.port, inputs=inputs, timeout=0.05,
                         connect_timeout=0.5, backoff_min=0.1, backoff_max=1.0) as d:
        t_end, reasons = time.monotonic() + 2.0, set()
        while time.monotonic() < t_end:
            reasons.add(d.read_inputs(budget=0.06)["a"].reason)
            time.sleep(0.01)
        assert reasons <= {Reason.TIMEOUT, Reason.COMMS_LOST} and Reason.TIMEOUT in reasons
        got = srv.stats()
        # backoff 0.1, 0.2, 0.4, 0.8, 1 s after each timeout: at most 6 links in 2 s
        assert 2 <= got["accepted"] <= 6 and got["requests"] == got["accepted"], got
        assert srv.ask("fault normal") == "ok"
        assert wait_until(lambda: d.read_inputs(budget=0.5)["a"].good, 5.0)
