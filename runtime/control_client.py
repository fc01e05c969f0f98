"""The client half of the control socket (:mod:`runtime.control`): where the socket is and one
request/reply. Standard library only, so that ``smcrt status`` and the other socket commands
start without importing the scan, the laws or the configuration."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

__all__ = ["default_socket_path", "request"]


def default_socket_path() -> Path:
    """``$SMCRT_SOCKET``, else ``$XDG_RUNTIME_DIR/smcrt/control.sock``, else
    ``/run/smcrt/control.sock`` for root and ``/tmp/smcrt-<uid>/control.sock`` otherwise."""
    env = os.environ.get("SMCRT_SOCKET")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg:
        return Path(xdg) / "smcrt" / "control.sock"
    if os.getuid() == 0:
        return Path("/run/smcrt/control.sock")
    return Path(f"/tmp/smcrt-{os.getuid()}/control.sock")


def request(path: str | os.PathLike, obj: dict, timeout: float = 10.0) -> dict:
    """Send one request to a control socket and return the reply (client side)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        s.connect(str(path))
        f = s.makefile("rwb")
        f.write(json.dumps(obj).encode() + b"\n")
        f.flush()
        line = f.readline(16 * 1024 * 1024)
    if not line:
        raise ConnectionError(f"{path}: connection closed without a reply")
    return json.loads(line)
