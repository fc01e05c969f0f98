"""Shared helpers of the driver tests."""

from __future__ import annotations

import struct
import time
from pathlib import Path


def reference_regs(code: str, value, word_order: str = "big", byte_order: str = "big") -> list[int]:
    """Independent reference encoding: the big-endian bytes of ``struct`` code ``code``, then
    the register order and the bytes inside each register permuted."""
    b = struct.pack(">" + code, value)
    words = [b[i : i + 2] for i in range(0, len(b), 2)]
    if word_order == "little":
        words.reverse()
    if byte_order == "little":
        words = [w[::-1] for w in words]
    return [int.from_bytes(w, "big") for w in words]


def wait_until(pred, limit: float = 10.0) -> bool:
    """Poll ``pred`` until true (a liveness bound only: nothing asserts on the time taken)."""
    end = time.monotonic() + limit
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return False


class FakeClock:
    """An injectable clock: seconds, advanced by hand."""

    def __init__(self, t: float = 1000.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


_STATES = {"01": "ESTABLISHED", "02": "SYN_SENT"}


def client_sockets(port: int) -> dict[int, str]:
    """The client ends of TCP connections to ``port`` (remote port ``port``) that are open or
    opening, from the kernel's table (/proc/net/tcp, every process): local port -> state."""
    out = {}
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        f = line.split()
        local, remote, state = f[1], f[2], f[3]
        if int(remote.split(":")[1], 16) == port and state in _STATES:
            out[int(local.split(":")[1], 16)] = _STATES[state]
    return out
