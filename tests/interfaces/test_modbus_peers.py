"""The Modbus view against independent Modbus masters: ``mbpoll`` (Debian package, on
libmodbus) and a C client on libmodbus built here with ``cc``
(``peers/libmodbus_client.c``). Skipped with the reason when they are missing, failed under
``SMCRT_PEERS=require`` (tests/peers.py)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from tests.interfaces.helpers import running_rig
from tests.interfaces.test_modbus_protocol import first_snapshot, view_of
from tests.peers import build_with_libmodbus, peer_program

HERE = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def view():
    with running_rig() as r:
        with view_of(r.executive, writable={"tic1": ["sp", "mode"]}) as v:
            first_snapshot(v)
            yield r, v


def mbpoll(v, *args: str, values: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    """One poll (``-1``), zero-based references (``-0``); ``values`` to write."""
    exe = peer_program("mbpoll", "mbpoll")
    return subprocess.run([exe, "-1", "-0", "-o", "3", "-p", str(v.port), *args, "127.0.0.1",
                           *values], capture_output=True, text=True, timeout=30)


def test_mbpoll_reads_the_map(view):
    r, v = view
    head = mbpoll(v, "-r", "0", "-c", "2")
    assert head.returncode == 0, head.stderr
    assert "[0]: \t1\n[1]: \t1\n" in head.stdout                  # map version, loops
    limits = mbpoll(v, "-B", "-t", "3:float", "-r", "114", "-c", "4")   # FC 4, ABCD
    assert limits.returncode == 0, limits.stderr
    assert "[114]: \t-5\n[116]: \t5\n[118]: \t-2\n[120]: \t3\n" in limits.stdout
    ff = mbpoll(v, "-a", "255", "-r", "0")
    assert ff.returncode == 0 and "[0]: \t1\n" in ff.stdout, ff.stderr


def test_mbpoll_writes_and_exceptions(view):
    r, v = view
    n0 = len(r.executive.command_log)
    sp = mbpoll(v, "-B", "-t", "4:float", "-r", "102", values=("2.5",))
    assert sp.returncode == 0 and "Written 1 references" in sp.stdout, sp.stderr
    assert r.block.sp_target == 2.5
    back = mbpoll(v, "-B", "-t", "4:float", "-r", "102", values=("1",))
    assert back.returncode == 0, back.stderr
    refusals = {
        "Illegal data value": mbpoll(v, "-B", "-t", "4:float", "-r", "102", values=("25",)),
        "Illegal data address": mbpoll(v, "-r", "0", values=("5",)),      # read-only
        "Illegal function": mbpoll(v, "-t", "0", "-r", "0"),             # coils
        "Target device failed to respond": mbpoll(v, "-a", "7", "-r", "0"),
    }
    for message, out in refusals.items():
        assert out.returncode != 0 and message in out.stderr, (message, out.stderr)
    assert mbpoll(v, "-r", "131", "-c", "2").stderr.count("Illegal data address") == 1
    assert "Illegal function" in mbpoll(v, "-t", "1", "-r", "0").stderr      # discrete inputs
    log = list(r.executive.command_log)[n0:]
    assert [(e["action"], e["value"], e["ok"], e["source"]) for e in log] == [
        ("sp", 2.5, True, "modbus:127.0.0.1"), ("sp", 1.0, True, "modbus:127.0.0.1"),
        ("sp", 25.0, False, "modbus:127.0.0.1")]
    assert r.block.sp_target == 1.0


def test_libmodbus_client(view, tmp_path):
    r, v = view
    exe = build_with_libmodbus(HERE / "peers" / "libmodbus_client.c", tmp_path / "client")
    out = subprocess.run([str(exe), str(v.port)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    got = dict(line.split(" ", 1) for line in out.stdout.splitlines())
    assert got == {
        "header": "OK 1 1", "input": "OK 1 1", "largest": "OK 1",
        "past_map": "EXC 2",                        # ILLEGAL DATA ADDRESS
        "write_mode": "OK", "write_bad_mode": "EXC 3", "write_read_only": "EXC 2",
        "write_two": "EXC 2",                       # two values at once
        "coils": "EXC 1", "discrete": "EXC 1", "write_coil": "EXC 1",   # ILLEGAL FUNCTION
        "read_write": "EXC 1", "report_id": "EXC 1",                    # FC 23, FC 17
        "unit_ff": "OK 1", "unit_7": "EXC 11",      # GATEWAY TARGET DEVICE FAILED TO RESPOND
    }, out.stdout
