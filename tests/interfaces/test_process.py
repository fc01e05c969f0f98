"""The interface process under ``smcrt run`` (a subprocess of the real CLI against the built-in
sim plant, the Modbus view on an ephemeral port): SIGKILL and SIGSTOP of the child never
disturb the scan; the supervisor raises the ``interface_process`` alarm, restarts the child,
and the alarm clears once it serves again. Plus the scan's side of the channel when nobody
reads it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymodbus.client import ModbusTcpClient

from runtime.cli.control_cmds import _print_status
from runtime.interface_channel import ScanEnd, channel
from runtime.modbus_view import loop_base
from tests.interfaces.helpers import children as _children
from tests.interfaces.helpers import free_port, loop_config
from tests.sil import rig

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "config" / "examples" / "paper-4.1-imsmc.yaml"
F32 = ModbusTcpClient.DATATYPE.FLOAT32
HEARTBEAT_TIMEOUT = 3.0


def _status(sock: Path) -> dict:
    st = subprocess.run([sys.executable, "-m", "runtime.cli.main", "status", "--json",
                         "--socket", str(sock)], capture_output=True, text=True, timeout=60)
    assert st.returncode == 0, st.stderr
    return json.loads(st.stdout)


def _until(what, timeout: float, every: float = 0.2):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = what()
        if got:
            return got
        time.sleep(every)
    raise AssertionError(f"not within {timeout} s: {what.__doc__ or what}")


def _alarm(st: dict) -> bool:
    a = st.get("alarms", {}).get("interface_process")
    return bool(a and a["active"])


def _read_sp(port: int) -> float | None:
    c = ModbusTcpClient("127.0.0.1", port=port, timeout=1, retries=0)
    try:
        if not c.connect():
            return None
        res = c.read_holding_registers(loop_base(0) + 2, count=2, device_id=1)
        return None if res.isError() else c.convert_from_registers(res.registers, F32)
    except Exception:
        return None
    finally:
        c.close()


def _write_sp(port: int, value: float) -> bool:
    c = ModbusTcpClient("127.0.0.1", port=port, timeout=5, retries=0)
    try:
        assert c.connect()
        res = c.write_registers(loop_base(0) + 2, c.convert_to_registers(value, F32),
                                device_id=1)
        return not res.isError()
    finally:
        c.close()


@pytest.fixture
def runtime_run(request, tmp_path):
    """``smcrt run`` of the paper's loop (50 ms) with the control socket and the Modbus view
    (SP writable, snapshots every 50 ms), heartbeat timeout 3 s; yields (process, socket,
    Modbus port, stderr lines). An indirect parameter adds command-line arguments."""
    sock = tmp_path / "control.sock"
    port = free_port()
    p = tmp_path / "cfg.yaml"
    p.write_text(PAPER.read_text().split("\nsim:")[0] + "\ninterfaces:\n"
                 f"  control_socket: {{path: {sock}}}\n"
                 f"  modbus_view: {{port: {port}, writable: {{tic1: [sp]}}, "
                 "publish_interval: 0.05}\n"
                 f"  interface_process: {{heartbeat_timeout: {HEARTBEAT_TIMEOUT}}}\n")
    env = {k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"}
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli.main", "run", str(p),
                             "--duration", "120", "--status-every", "0",
                             *getattr(request, "param", ())], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(proc.stderr), daemon=True)
    reader.start()
    try:
        _until(lambda: _read_sp(port) is not None, 60)
        yield proc, sock, port, err
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        reader.join(10)


def _scan_kept_running(before: dict, after: dict, elapsed: float) -> None:
    period = before["period"]
    scans = after["scans"] - before["scans"]
    # a scan that stalled while the child died or hung would fall far behind real time
    assert scans >= 0.7 * elapsed / period, (scans, elapsed)


def test_a_killed_interface_process_is_restarted_and_the_scan_goes_on(runtime_run, capsys):
    proc, sock, port, err = runtime_run
    [child] = _children(proc.pid)
    st0, t0 = _status(sock), time.monotonic()
    assert not _alarm(st0)
    os.kill(child, signal.SIGKILL)
    st = _until(lambda: (lambda s: s if _alarm(s) else None)(_status(sock)), 10)
    assert "exited (killed by SIGKILL)" in st["alarms"]["interface_process"]["message"]
    assert st["scans"] > st0["scans"]
    _print_status(st)                             # what `smcrt status` prints of it
    assert "ALARM interface_process: interface process" in capsys.readouterr().out
    new = _until(lambda: [c for c in _children(proc.pid) if c != child], 15)
    assert len(new) == 1
    assert _until(lambda: _read_sp(port) is not None, 30) == 1.0   # serves the newest state
    assert _write_sp(port, 2.0)
    st1 = _status(sock)
    assert st1["loops"]["tic1"]["sp_target"] == 2.0
    _until(lambda: not _alarm(_status(sock)), 10)
    _scan_kept_running(st0, _status(sock), time.monotonic() - t0)
    assert proc.poll() is None
    text = "".join(err)
    assert "interface process %d exited (killed by SIGKILL)" % child in text
    assert "serves again" in text


def _sched(pid: int) -> tuple[int, set[int]]:
    return os.sched_getscheduler(pid), os.sched_getaffinity(pid)


def _can_use_fifo() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (AttributeError, OSError):
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return len(os.sched_getaffinity(0)) > 1


@pytest.mark.skipif(not _can_use_fifo(), reason="needs SCHED_FIFO and two CPUs")
@pytest.mark.parametrize("runtime_run", [("--set", "scan.realtime.priority=10",
                                          "--set", "scan.realtime.cpus=[0]")], indirect=True)
def test_the_interface_process_runs_with_normal_scheduling_off_the_scans_cpu(runtime_run):
    """The scan thread runs SCHED_FIFO on CPU 0; the interface process, the first one and one
    started after the real-time options, runs SCHED_OTHER on every other CPU."""
    proc, sock, port, err = runtime_run
    others = os.sched_getaffinity(0) - {0}
    scan = [int(t.name) for t in Path(f"/proc/{proc.pid}/task").iterdir()
            if os.sched_getscheduler(int(t.name)) == os.SCHED_FIFO]
    assert scan and all(os.sched_getaffinity(t) == {0} for t in scan)
    [child] = _children(proc.pid)
    assert _sched(child) == (os.SCHED_OTHER, others)
    os.kill(child, signal.SIGKILL)
    [new] = _until(lambda: [c for c in _children(proc.pid) if c != child], 15)
    _until(lambda: _read_sp(port) is not None, 30)
    assert _sched(new) == (os.SCHED_OTHER, others)


@pytest.mark.skipif(not os.access("/dev/cpu_dma_latency", os.W_OK),
                    reason="/dev/cpu_dma_latency not writable here (needs root)")
@pytest.mark.parametrize("runtime_run", [("--set", "scan.realtime.cpu_dma_latency=4",)],
                         indirect=True)
def test_smcrt_run_holds_the_cpu_dma_latency_request(runtime_run):
    """``scan.realtime.cpu_dma_latency``: the scan's process keeps /dev/cpu_dma_latency open
    (the kernel's request lasts while the file is open) and says so in its log."""
    proc, sock, port, err = runtime_run
    fds = Path(f"/proc/{proc.pid}/fd")
    assert "/dev/cpu_dma_latency" in {os.readlink(f) for f in fds.iterdir()}
    line = "real-time option cpu_dma_latency: /dev/cpu_dma_latency held at 4 us"
    _until(lambda: line in "".join(err), 10)       # stderr is read by a thread of the fixture


def test_the_interface_process_cpus():
    from runtime.interface_process import child_cpus

    assert child_cpus([1], range(2)) == {0}
    assert child_cpus([0, 1], range(2)) == {0, 1}        # the scan has them all: share
    assert child_cpus([], range(4)) == {0, 1, 2, 3}
    assert child_cpus([5], range(2)) == {0, 1}           # a CPU the machine lacks


def test_a_stopped_interface_process_is_killed_and_restarted(runtime_run):
    proc, sock, port, err = runtime_run
    [child] = _children(proc.pid)
    st0, t0 = _status(sock), time.monotonic()
    os.kill(child, signal.SIGSTOP)
    time.sleep(HEARTBEAT_TIMEOUT * 0.6)
    assert not _alarm(_status(sock))           # not before heartbeat_timeout
    st = _until(lambda: (lambda s: s if _alarm(s) else None)(_status(sock)), 10)
    assert "no heartbeat" in st["alarms"]["interface_process"]["message"]
    _until(lambda: child not in _children(proc.pid), 10)
    assert _until(lambda: _read_sp(port) is not None, 30) == 1.0
    assert _write_sp(port, -1.5)
    assert _status(sock)["loops"]["tic1"]["sp_target"] == -1.5
    _until(lambda: not _alarm(_status(sock)), 10)
    _scan_kept_running(st0, _status(sock), time.monotonic() - t0)
    assert "sent no heartbeat for %g s (hung): killed" % HEARTBEAT_TIMEOUT in "".join(err)


def test_an_interface_process_that_cannot_start_stops_smcrt_run(tmp_path):
    """The first start's failure (here the Modbus view's port is taken) is `smcrt run`'s
    one-line error and exit 1, as when the interfaces ran in the scan's process."""
    import socket

    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    p = tmp_path / "cfg.yaml"
    p.write_text(PAPER.read_text().split("\nsim:")[0] + "\ninterfaces:\n"
                 f"  modbus_view: {{port: {port}}}\n")
    try:
        out = subprocess.run([sys.executable, "-m", "runtime.cli.main", "run", str(p),
                              "--duration", "30"], capture_output=True, text=True, timeout=120)
    finally:
        taken.close()
    assert out.returncode == 1
    [line] = [x for x in out.stderr.splitlines() if "cannot start the operator interfaces" in x]
    assert "ERROR runtime.config: cannot start the operator interfaces: " in line
    # the bind error of the view's own server, with the address
    assert "Address already in use (while attempting to bind on address ('127.0.0.1'," in line


def test_the_supervision_section_is_checked_like_every_other(tmp_path):
    p = tmp_path / "cfg.yaml"
    head = PAPER.read_text().split("\nsim:")[0] + "\ninterfaces:\n"
    line = head.count("\n") + 1
    p.write_text(head + "  interface_process: {heartbeat_timout: 2, restart_max: -1}\n")
    out = subprocess.run([sys.executable, "-m", "runtime.cli.main", "validate", str(p)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert f"{p}:{line}:23: interfaces.interface_process.heartbeat_timout: unknown key (did " \
           "you mean 'heartbeat_timeout'?)" in out.stderr
    assert f"{p}:{line}:57: interfaces.interface_process.restart_max:" in out.stderr


def test_the_scan_never_blocks_on_a_channel_nobody_reads():
    """Snapshots every scan into a socket whose other end is never read: once its buffer is
    full they are dropped and counted; each scan still ends, and the newest is kept."""
    r = rig(config=loop_config())
    scan_end, _unread = channel()
    end = ScanEnd(r.executive, interval=1e-6)
    end.attach(scan_end)
    done = threading.Event()

    def scans():
        for _ in range(3000):
            r.executive.scan_once()
        done.set()
    threading.Thread(target=scans, daemon=True).start()
    assert done.wait(120), "a scan blocked on the channel"
    assert end.drops > 0
    assert end.latest["scan"]["scans"] == r.executive.scans - 1      # taken in the last scan
