"""The ``interfaces`` section: validation with positions, the deploy example, and
``smcrt run`` serving the interfaces and talking to systemd (a test NOTIFY_SOCKET)."""

from __future__ import annotations

import json
import os
import pickle
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from runtime.config.build import build, build_interfaces, interfaces_schema
from runtime.config.loader import ConfigError
from runtime.config.validate import load_config
from runtime.interface_process import build_served
from tests.interfaces.helpers import free_port, scan_link

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "config" / "examples" / "paper-4.1-imsmc.yaml"


def _config(tmp_path, interfaces: str) -> Path:
    p = tmp_path / "cfg.yaml"
    p.write_text(PAPER.read_text().split("\nsim:")[0] + "\ninterfaces:\n" + interfaces)
    return p


def test_bad_interfaces_section_is_reported_with_its_position(tmp_path):
    p = _config(tmp_path, "  modbus_view:\n    prot: 5020\n    writable: {nope: [sp]}\n"
                          "  opcua: {security: [rot13]}\n")
    with pytest.raises(ConfigError) as exc:
        interfaces_schema(load_config(p))
    text = str(exc.value)
    assert "interfaces.modbus_view.prot" in text and "interfaces.opcua.security" in text
    assert f"{p}:" in text
    p = _config(tmp_path, "  modbus_view:\n    writable: {nope: [sp]}\n")
    with pytest.raises(ConfigError, match=r"writable\.nope: unknown loop 'nope'"):
        interfaces_schema(load_config(p))
    out = subprocess.run([sys.executable, "-m", "runtime.cli.main", "validate", str(p)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "unknown loop 'nope'" in out.stderr


def test_deploy_example_builds_its_interfaces(tmp_path, monkeypatch):
    text = (ROOT / "deploy" / "etc" / "smc-runtime" / "runtime.yaml").read_text()
    text = (text.replace("/var/lib/smc-runtime", str(tmp_path))
                .replace("/var/log/smc-runtime", str(tmp_path))
                .replace("/run/smcrt", str(tmp_path / "run")))
    (tmp_path / "runtime.yaml").write_text(text)
    users = tmp_path / "opcua-users"
    users.write_text((ROOT / "deploy/etc/smc-runtime/opcua-users").read_text())
    os.chmod(users, 0o640)
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "notify"))
    cfg = load_config(tmp_path / "runtime.yaml")
    rt = build(cfg, use_retain=False, use_config_trend=False)
    ifaces = build_interfaces(rt)
    assert ifaces["control_socket"].path == tmp_path / "run" / "control.sock"
    assert "systemd" in ifaces and "opcua" not in ifaces          # served by the child
    kinds = pickle.loads(pickle.dumps(ifaces["interface_process"].kinds))   # as it gets them
    served = build_served(kinds, scan_link(rt.executive))       # the child's build, here
    assert list(served) == ["opcua", "modbus_view"]
    assert served["opcua"].host == "127.0.0.1" and served["opcua"].users.path == users
    assert served["modbus_view"].writable == {"tic101": {"sp"}}


def test_smcrt_run_serves_the_interfaces_and_notifies_systemd(tmp_path):
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify"))
    notify.settimeout(30)
    sock = tmp_path / "ctl" / "control.sock"
    port = free_port()
    p = _config(tmp_path, f"  control_socket: {{path: {sock}}}\n"
                          f"  modbus_view: {{port: {port}}}\n")
    env = {**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "200000"}
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli.main", "run", str(p),
                             "--duration", "30", "--status-every", "0"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready = notify.recv(4096).decode()
        msgs: list[str] = []          # read continuously: a datagram queue holds only ~10

        def reader():
            while True:
                try:
                    msgs.append(notify.recv(4096).decode())
                except OSError:
                    return
        notify.settimeout(2.0)        # the reader ends 2 s after the last datagram
        th = threading.Thread(target=reader, daemon=True)
        th.start()
        assert ready.startswith("READY=1\n") and f"Modbus 127.0.0.1:{port}" in ready
        assert f"control socket {sock}" in ready
        st = subprocess.run([sys.executable, "-m", "runtime.cli.main", "status", "--json",
                             "--socket", str(sock)], capture_output=True, text=True, timeout=60)
        assert st.returncode == 0 and json.loads(st.stdout)["loops"]["tic1"]["mode"] == "auto"
        proc.terminate()
        _out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        th.join(30)
        assert any("WATCHDOG=1" in m.splitlines() for m in msgs)
        assert any(m.startswith("STOPPING=1") for m in msgs), (msgs[-3:], err[-2000:])
        assert not sock.exists()                      # the socket is removed on exit
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        notify.close()


def test_loop_name_clashing_with_an_opcua_node_is_an_error_at_the_loop(tmp_path):
    p = _config(tmp_path, "  opcua: {port: 0}\n")
    p.write_text(p.read_text().replace("\n  tic1:\n", "\n  Scan:\n", 1))
    line = p.read_text().splitlines().index("  Scan:") + 1
    out = subprocess.run([sys.executable, "-m", "runtime.cli.main", "validate", str(p)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stdout + out.stderr
    assert f"{p}:{line}:3" in out.stderr and "loops.Scan" in out.stderr
    assert "clashes with the OPC UA server's node 'Scan'" in out.stderr
    # without an OPC UA server the name is free
    p.write_text(p.read_text().replace("interfaces:\n  opcua: {port: 0}\n", ""))
    out = subprocess.run([sys.executable, "-m", "runtime.cli.main", "validate", str(p)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr


def test_loop_config_carries_the_points_units_and_pv_span():
    """What the OPC UA server shows as EngineeringUnits and EURange comes from the points."""
    rt = build(load_config(ROOT / "config" / "examples" / "canopen-cia401.yaml"),
               use_retain=False, use_config_trend=False)
    (cfg,) = [b.config for b in rt.executive.blocks.values()]
    assert (cfg.pv_unit, cfg.op_unit, cfg.pv_range) == ("%", "%", (0.0, 100.0))
    rt = build(load_config(PAPER), use_retain=False, use_config_trend=False)
    cfg = rt.executive.blocks["tic1"].config
    assert (cfg.pv_unit, cfg.pv_range) == ("PV", None)        # identity scaling: no span
