"""The local control socket, exercised through the real `smcrt` CLI in subprocesses."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import threading
import time

import pytest

from runtime.clock import RealTimeClock
from runtime.control import ControlServer, request
from tests.sil import rig


def smcrt(*args, user: int | None = None):
    kw = {}
    if user is not None:
        kw["user"] = user
    return subprocess.run([sys.executable, "-m", "runtime.cli.main", *args],
                          capture_output=True, text=True, timeout=60, cwd=os.getcwd(), **kw)


@pytest.fixture
def running(tmp_path):
    r = rig(clock=RealTimeClock(), period=0.01, watchdog_factor=50.0)
    sock = tmp_path / "ctl" / "control.sock"
    server = ControlServer(r.executive, sock)
    server.start()
    t = threading.Thread(target=lambda: r.executive.run(open_drivers=False), daemon=True)
    t.start()
    yield r, sock
    r.executive.stop()
    t.join(5)
    server.stop()


def test_socket_is_owner_only(running):
    _, sock = running
    mode = stat.S_IMODE(os.stat(sock).st_mode)
    assert mode == 0o600


def test_status_and_commands_through_the_cli(running):
    r, sock = running
    out = smcrt("status", "--socket", str(sock), "--json")
    assert out.returncode == 0, out.stderr
    st = json.loads(out.stdout)
    assert st["loops"]["tic1"]["mode"] == "auto" and st["scans"] > 0
    table = smcrt("status", "--socket", str(sock))
    assert table.returncode == 0 and "tic1" in table.stdout and "task main" in table.stdout

    out = smcrt("set", "tic1", "--sp", "1.25", "--socket", str(sock))
    assert out.returncode == 0, out.stderr
    assert r.block.sp_target == 1.25
    log = [e for e in r.executive.command_log if e["action"] == "sp"]
    assert log[-1]["source"].startswith("socket:uid=") and log[-1]["ok"]

    out = smcrt("output", "tic1", "0.5", "--socket", str(sock))
    assert out.returncode == 1 and "MANUAL" in out.stderr          # refused in AUTO
    assert smcrt("mode", "tic1", "manual", "--socket", str(sock)).returncode == 0
    assert smcrt("output", "tic1", "0.5", "--socket", str(sock)).returncode == 0
    assert r.block.manual_op == 0.5
    assert smcrt("ack", "--socket", str(sock)).returncode == 0


def test_bad_requests_get_clear_errors(running):
    _, sock = running
    assert "not JSON" in _raw(sock, b"{nope\n")["error"]
    assert "unknown op" in request(sock, {"op": "reboot"})["error"]
    assert request(sock, {"op": "command", "loop": "zz", "action": "sp", "value": 1})[
        "ok"] is False


def test_stats_reset_returns_the_window_and_starts_a_new_one(running):
    r, sock = running
    ex = r.executive
    while ex.stats["main"].executions < 50:
        time.sleep(0.05)
    scans0 = ex.scans
    ex.stats["main"].latency_ns.push(10 ** 9)          # a 1 s lateness only the old window has
    ex.scan_stats.overruns += 7                        # base counters: never reset
    window = request(sock, {"op": "stats_reset"})
    assert window["ok"]
    old = window["status"]["tasks"]["main"]
    assert old["executions"] >= 50 and old["start_latency"]["max_us"] == 1e6
    after = request(sock, {"op": "status"})["status"]["tasks"]["main"]
    assert 1 <= after["executions"] < ex.scans - scans0 + 1
    assert after["start_latency"]["max_us"] < 1e6
    assert ex.scans >= scans0 and ex.scan_stats.overruns >= 7


def _raw(sock, data: bytes) -> dict:
    import socket
    with socket.socket(socket.AF_UNIX) as s:
        s.connect(str(sock))
        s.sendall(data)
        return json.loads(s.makefile("rb").readline())


def test_no_runtime_listening_exits_3(tmp_path):
    out = smcrt("status", "--socket", str(tmp_path / "none.sock"))
    assert out.returncode == 3 and "no runtime is listening" in out.stderr


SYSTEM_PYTHON = "/usr/bin/python3"


@pytest.mark.skipif(os.getuid() != 0, reason="needs root to run a client as another user")
@pytest.mark.skipif(not os.path.exists(SYSTEM_PYTHON), reason="no /usr/bin/python3 for the client")
def test_another_user_is_refused_by_the_permission_bits():
    import tempfile
    r = rig(clock=RealTimeClock(), period=0.01, watchdog_factor=50.0)
    d = tempfile.mkdtemp(prefix="smcrt-ctl-")
    os.chmod(d, 0o755)                    # only the socket's own mode bits stand in the way
    sock = os.path.join(d, "control.sock")
    with ControlServer(r.executive, sock):
        client = ("import socket,sys\n"
                  "s=socket.socket(socket.AF_UNIX)\n"
                  "try:\n s.connect(sys.argv[1])\nexcept PermissionError:\n sys.exit(13)\n"
                  "sys.exit(0)\n")
        out = subprocess.run([SYSTEM_PYTHON, "-c", client, sock], user=65534, timeout=30,
                             capture_output=True, text=True)
        assert out.returncode == 13, out.stderr
        assert request(sock, {"op": "status"})["ok"]     # the owner still gets in
    os.rmdir(d)


def test_status_table_marks_fallback_and_start_up_grace(capsys):
    from runtime.block import LoopConfig
    from runtime.cli.control_cmds import _print_status

    r = rig(config=LoopConfig("tic1", op_low=-2.0, op_high=3.0, initial_mode="auto",
                              initial_sp=1.0, startup_grace=1.0))
    r.device.override["y"] = None
    r.executive.scan_once()
    _print_status(json.loads(json.dumps(r.executive.status(), default=str)))
    assert "auto (awaiting PV)" in capsys.readouterr().out
    for _ in range(25):                         # the grace runs out: the fallback latches
        r.executive.scan_once()
    _print_status(json.loads(json.dumps(r.executive.status(), default=str)))
    out = capsys.readouterr().out
    assert "auto (hold)" in out and "awaiting" not in out


def test_status_shows_a_pv_with_its_reason_and_age_and_the_link(capsys):
    """During an outage the table shows the last good PV with how old it is and why the PV is
    bad, and the driver's link state; never the stale value alone."""
    from runtime.cli.control_cmds import _print_status
    from tests.sil import rig

    r = rig()
    for _ in range(10):
        r.executive.scan_once()
    st = r.executive.status()
    assert st["loops"]["tic1"]["pv_reason"] == "none"
    assert st["loops"]["tic1"]["pv_age"] == pytest.approx(r.executive.period)
    r.device.override["y"] = None               # the sensor's value is gone: BAD
    for _ in range(30):
        r.executive.scan_once()
    st = json.loads(json.dumps(r.executive.status(), default=str))
    lp = st["loops"]["tic1"]
    assert lp["pv_age"] == pytest.approx(31 * r.executive.period)     # the last good, 30 ago
    _print_status(st)
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("tic1"))
    assert f"bad ({lp['pv_reason']})" in row and f"  {lp['pv_age']:.4g}  " in row
    assert st["links"], st


def test_a_second_runtime_does_not_take_over_a_live_socket(tmp_path):
    import socket as _socket

    a, b = rig(), rig()
    sock = tmp_path / "ctl" / "control.sock"
    with ControlServer(a.executive, sock):
        with pytest.raises(FileExistsError, match="another runtime is listening"):
            ControlServer(b.executive, sock).start()
        assert request(sock, {"op": "status"})["ok"]          # the first one still answers
    # a socket file left by a process that died (nobody accepts on it) is replaced
    stale = _socket.socket(_socket.AF_UNIX, _socket.SOCK_STREAM)
    stale.bind(str(sock))
    stale.close()
    assert sock.exists()
    with ControlServer(b.executive, sock):
        assert request(sock, {"op": "status"})["ok"]


@pytest.mark.parametrize("value,word", [
    (10 ** 400, "must be finite"),        # JSON allows it; float() would overflow in the scan
    (True, "must be a number"),
    ("1.5", "must be a number"),
    (None, "must be a number"),
    ([1.0], "must be a number"),
])
def test_odd_command_values_are_refused_and_the_scan_goes_on(running, value, word):
    r, sock = running
    reply = request(sock, {"op": "command", "loop": "tic1", "action": "sp", "value": value})
    assert reply["ok"] is False and word in reply["message"]
    before = request(sock, {"op": "status"})["status"]["scans"]
    for _ in range(200):
        if request(sock, {"op": "status"})["status"]["scans"] > before:
            break
    else:
        raise AssertionError("the scan stopped")
    assert r.block.sp_target == 1.0
