"""The client half of the control socket (:mod:`runtime.control`): where the socket is and one
request/reply. Standard library only, so that ``smcrt status`` and the other socket commands
start without importing the scan, the laws or the configuration."""

from __future__ import annotations

import asyncio
import json
import os
import socket
from pathlib import Path

__all__ = ["default_socket_path", "request", "request_async"]

MAX_REPLY = 16 * 1024 * 1024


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
        line = f.readline(MAX_REPLY)
    if not line:
        raise ConnectionError(f"{path}: connection closed without a reply")
    return json.loads(line)


async def request_async(path: str | os.PathLike, obj: dict, timeout: float = 10.0) -> dict:
    """:func:`request` on an asyncio event loop (the web faceplate's): nothing blocks the
    loop; ``TimeoutError`` after ``timeout`` s, ``OSError`` when nobody listens."""
    async def call() -> bytes:
        reader, writer = await asyncio.open_unix_connection(str(path), limit=MAX_REPLY + 1)
        try:
            writer.write(json.dumps(obj).encode() + b"\n")
            await writer.drain()
            return await reader.readline()
        finally:
            writer.close()
    line = await asyncio.wait_for(call(), timeout)
    if not line:
        raise ConnectionError(f"{path}: connection closed without a reply")
    return json.loads(line)
