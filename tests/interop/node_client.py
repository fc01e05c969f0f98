"""Run the node-opcua client (``tests/interop/node_opcua/client.js``) from Python tests.

``run_node_client(program)`` sends one JSON program to a new ``node`` process and returns its
parsed JSON result; the program format (endpoint, security, user, operations: browse, read,
write, call, events, monitor, session, login, open_sessions, sleep) is documented at the top
of ``client.js``. node-opcua takes seconds to load: put many operations in one program rather
than calling this once per check.

node-opcua-client comes from the lock file beside ``client.js``, installed by
``.ci/opcua-interop.sh`` into ``$SMCRT_NODE_OPCUA`` (default
``${XDG_CACHE_HOME:-~/.cache}/smc-runtime/node-opcua``); :func:`unavailable_reason` says
why it cannot run here (``tests/conftest.py`` skips, or under ``SMCRT_OPCUA_INTEROP=require``
fails, the ``opcua_interop`` tests with it).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import subprocess
from pathlib import Path

HARNESS = Path(__file__).resolve().parent / "node_opcua"
CLIENT = HARNESS / "client.js"
LOCK = HARNESS / "package-lock.json"
STAMP = ".installed-lock.sha256"     # written by .ci/opcua-interop.sh after a complete install


class NodeClientError(RuntimeError):
    """The node process failed (bad program, crash, timeout, no JSON result); the message
    carries its exit status and stderr."""


def install_dir() -> Path:
    """Where ``.ci/opcua-interop.sh`` installs node-opcua-client (``npm ci --prefix``)."""
    env = os.environ.get("SMCRT_NODE_OPCUA")
    if env:
        return Path(env)
    cache = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(cache) / "smc-runtime" / "node-opcua"


def unavailable_reason() -> str | None:
    """None when the client can run here, else why not (no ``node``, no install of the
    committed lock file)."""
    if shutil.which("node") is None:
        return "no `node` on PATH (Debian package nodejs; .ci/opcua-interop.sh installs it)"
    stamp = install_dir() / STAMP
    want = hashlib.sha256(LOCK.read_bytes()).hexdigest()
    try:
        have = stamp.read_text().strip()
    except OSError:
        return f"node-opcua-client is not installed in {install_dir()} (run .ci/opcua-interop.sh)"
    if have != want:
        return (f"{install_dir()} holds an install of another package-lock.json than "
                f"{LOCK.relative_to(HARNESS.parent.parent.parent)} (run .ci/opcua-interop.sh)")
    return None


def _encode(v):
    """The program as strict JSON: NaN and infinities as the strings client.js reads."""
    if isinstance(v, float) and not math.isfinite(v):
        return "NaN" if v != v else ("Infinity" if v > 0 else "-Infinity")
    if isinstance(v, dict):
        return {k: _encode(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_encode(x) for x in v]
    return v


def run_node_client(program: dict, timeout: float = 120.0) -> dict:
    """Run ``program`` in a new node-opcua client process; its JSON result (NaN and
    infinities as floats).

    Raises:
        NodeClientError: the client is unavailable, the process exited non-zero (a malformed
            program: status 2), printed no JSON, or ran longer than ``timeout`` seconds.
    """
    why = unavailable_reason()
    if why:
        raise NodeClientError(why)
    text = json.dumps(_encode(program), allow_nan=False)
    env = {**os.environ, "NODE_PATH": str(install_dir() / "node_modules")}
    try:
        proc = subprocess.run(["node", str(CLIENT)], input=text, capture_output=True, text=True,
                              timeout=timeout, env=env, errors="replace")
    except subprocess.TimeoutExpired as exc:
        err = exc.stderr.decode(errors="replace") if isinstance(exc.stderr, bytes) else exc.stderr
        raise NodeClientError(f"node client still running after {timeout:g} s\n"
                              f"--- node stderr ---\n{(err or '')[-8000:]}") from None
    if proc.returncode != 0:
        raise NodeClientError(f"node client exited with status {proc.returncode}\n"
                              f"--- node stderr ---\n{proc.stderr[-8000:]}")
    try:
        return json.loads(proc.stdout)
    except json.JSONDecodeError as exc:
        raise NodeClientError(f"node client printed no JSON result ({exc})\n--- stdout ---\n"
                              f"{proc.stdout[-4000:]}\n--- node stderr ---\n"
                              f"{proc.stderr[-8000:]}") from None
