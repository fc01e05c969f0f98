"""Local control socket: status queries and operator commands for a running executive.

A Unix domain stream socket, created owner-only (mode 0600, in a directory the owner
controls), speaking one JSON object per line in each direction::

    -> {"op": "status"}
    <- {"ok": true, "status": {...}}          # Executive.status() as of the end of a scan
    -> {"op": "stats_reset"}
    <- {"ok": true, "status": {...}}          # as "status", then every task's statistics
                                              # start afresh (Executive.reset_statistics)
    -> {"op": "command", "loop": "tic1", "action": "sp", "value": 42.0}
    <- {"ok": true, "message": "set point 42.0"}
    -> {"op": "bumptest", "action": "start", "options": {...}}    # runtime.commission.live
    <- {"ok": true, "id": 1}
    -> {"op": "reload", "config": null, "partial": false, "dry_run": false}
    <- {"ok": true, "applied": true, "changes": [...], "restart": [...], "issues": [...]}
    -> {"op": "diff", "config": "edited.yaml"}              # = reload with dry_run
    -> {"op": "apply", "proposal": "tic1.proposal.yaml"}     # runtime.online_change
    -> {"op": "proposals", "loop": "tic1"}                  # runtime.proposal_files
    <- {"ok": true, "config": "/etc/smcrt/plant.yaml", "proposals": [{"name": ...}, ...]}
    -> {"op": "apply", "name": "plant.tic1.proposal.yaml", "loop": "tic1",
        "dry_run": true, "source": "web:erin"}              # a listed proposal, by name

A proposal given by ``name`` must be one that ``proposals`` lists (beside the running config;
``loop``: for that loop): the web faceplate sends names its browser gave. ``source`` (for
``apply``, ``diff`` and ``reload``): the interface process acting for one of its users,
``web:<user>``; the change is logged with it (and the peer's uid, here).

Nothing here touches a loop directly: commands go through :meth:`Executive.submit` and are
applied at the start of the next scan (the one command path), and status snapshots are taken
by the scan thread itself at the end of a scan, so no reader races the scan. The scan thread
takes only :meth:`Executive.status_capture` (copies of the statistics rings, no sort); the
percentiles are computed here, in the socket's thread (:func:`runtime.scan.summarize_status`).
Every command is logged by the executive with its source (``socket:uid=<uid>``).

Access: the socket file's permission bits stop other users from connecting; the server also
checks the peer's uid (``SO_PEERCRED``) and refuses anyone but its own user and root.
"""

from __future__ import annotations

import json
import logging
import os
import re
import socket
import stat
import struct
import threading
from pathlib import Path

from runtime.interfaces import Interface, InterfaceSchema
from runtime.scan import Command, Executive, summarize_status
from runtime.control_client import default_socket_path, request  # noqa: F401  (the client half)

log = logging.getLogger("runtime.control")

MAX_REQUEST = 64 * 1024
_ACTING_FOR = re.compile(r"web:[^\s:]{1,64}")


class ControlSocketSchema(InterfaceSchema):
    """``interfaces.control_socket``: ``path`` defaults to :func:`default_socket_path`
    (``/run/smcrt/control.sock`` for root)."""

    path: str | None = None


class ControlServer(Interface):
    """Serve status and commands for ``executive`` on the Unix socket ``path``.

    The ``control_socket`` interface kind: ``smcrt run --socket PATH`` adds it, or moves it
    to ``PATH``, whatever the configuration says."""

    config_schema = ControlSocketSchema

    def __init__(self, executive: Executive, path: str | os.PathLike, command_timeout: float = 5.0,
                 allowed_uids: set[int] | None = None, online=None):
        self.executive = executive
        self.online = online            # runtime.online_change.Reloader (reload, diff, apply)
        self.path = Path(path)
        self.command_timeout = command_timeout
        self.allowed_uids = allowed_uids if allowed_uids is not None else {os.getuid(), 0}
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._snapshot_wanted = threading.Event()
        self._reset_wanted = threading.Event()
        self._snapshot_ready = threading.Condition()
        self._snapshot: dict | None = None
        self._snapshot_seq = 0
        self._bumptests = None          # runtime.commission.live.LiveBumpTests, on first use
        self._bumptests_lock = threading.Lock()
        executive.housekeeping.append(self._housekeeping)

    @classmethod
    def implicit_section(cls, context) -> ControlSocketSchema | None:
        return ControlSocketSchema() if context.socket_path is not None else None

    @classmethod
    def from_config(cls, section: ControlSocketSchema, *, executive: Executive,
                    context) -> ControlServer:
        if context.socket_path is not None:
            path = context.socket_path
        elif section.path:
            path = context.resolve(("path",), section.path)
        else:
            path = default_socket_path()
        return cls(executive, path, online=context.online)

    def describe(self) -> str:
        return f"control socket {self.path}"

    # -- scan side ------------------------------------------------------------------------------
    def _housekeeping(self, executive: Executive, t: float) -> None:
        if self._snapshot_wanted.is_set():
            self._snapshot_wanted.clear()
            snap = executive.status_capture()
            if self._reset_wanted.is_set():
                self._reset_wanted.clear()
                executive.reset_statistics()
                log.info("t=%.3f task statistics reset (control socket)", t)
            with self._snapshot_ready:
                self._snapshot = snap
                self._snapshot_seq += 1
                self._snapshot_ready.notify_all()

    def snapshot(self, timeout: float = 2.0, reset: bool = False) -> dict:
        """A status captured by the scan thread, its percentiles computed in this thread; if
        the scan is not running, taken directly. ``reset``: the task statistics start afresh
        right after the capture (in the same scan)."""
        with self._snapshot_ready:
            seq = self._snapshot_seq
            if reset:
                self._reset_wanted.set()
            self._snapshot_wanted.set()
            if self._snapshot_ready.wait_for(lambda: self._snapshot_seq != seq, timeout):
                captured = self._snapshot
            else:
                captured = None
        if captured is not None:
            return summarize_status(captured)
        self._snapshot_wanted.clear()
        status = self.executive.status()
        if reset and self._reset_wanted.is_set():
            self._reset_wanted.clear()
            self.executive.reset_statistics()
        status["stale"] = "the scan is not running: status read outside a scan"
        return status

    # -- socket side ----------------------------------------------------------------------------
    def start(self) -> None:
        parent = self.path.parent
        parent.mkdir(parents=True, exist_ok=True)
        st = parent.stat()
        if st.st_uid != os.getuid() or st.st_mode & stat.S_IWOTH and not st.st_mode & stat.S_ISVTX:
            raise PermissionError(f"control socket directory {parent} must be owned by this "
                                  "user and not world-writable")
        if self.path.exists() or self.path.is_symlink():
            if not stat.S_ISSOCK(self.path.lstat().st_mode):
                raise FileExistsError(f"{self.path} exists and is not a socket")
            if _listening(self.path):
                raise FileExistsError(f"{self.path}: another runtime is listening on this control "
                                      f"socket; give this one its own (--socket or "
                                      f"interfaces.control_socket.path)")
            self.path.unlink()          # a stale socket of a runtime that is gone
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)
        try:
            sock.bind(str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, 0o600)
        sock.listen(16)
        sock.settimeout(0.2)
        self._sock = sock
        self._thread = threading.Thread(target=self._serve, name="control-socket", daemon=True)
        self._thread.start()
        log.info("control socket listening on %s (mode 0600)", self.path)

    def stop(self) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join(timeout=2.0)
        if self._sock:
            self._sock.close()
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass

    def __enter__(self) -> ControlServer:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                raise
            threading.Thread(target=self._handle, args=(conn,), daemon=True,
                             name="control-client").start()

    def _peer_uid(self, conn: socket.socket) -> int:
        creds = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
        _pid, uid, _gid = struct.unpack("3i", creds)
        return uid

    def _handle(self, conn: socket.socket) -> None:
        with conn:
            conn.settimeout(self.command_timeout + 5.0)
            try:
                uid = self._peer_uid(conn)
            except OSError:
                uid = -1
            f = conn.makefile("rwb")
            if uid not in self.allowed_uids:
                log.warning("control socket: refused a connection from uid %d", uid)
                self._reply(f, {"ok": False, "error": f"uid {uid} is not allowed"})
                return
            while True:
                try:
                    line = f.readline(MAX_REQUEST + 1)
                except (OSError, TimeoutError):
                    return
                if not line:
                    return
                if len(line) > MAX_REQUEST:
                    self._reply(f, {"ok": False, "error": "request too long"})
                    return
                self._reply(f, self._dispatch(line, uid))

    @staticmethod
    def _reply(f, obj: dict) -> None:
        try:
            f.write(json.dumps(sanitize(obj), default=_json_default,
                               allow_nan=False).encode() + b"\n")
            f.flush()
        except OSError:
            pass

    def _dispatch(self, line: bytes, uid: int) -> dict:
        try:
            req = json.loads(line)
        except (ValueError, UnicodeDecodeError) as exc:
            return {"ok": False, "error": f"request is not JSON: {exc}"}
        if not isinstance(req, dict):
            return {"ok": False, "error": "request must be a JSON object"}
        op = req.get("op")
        if op in ("status", "stats_reset"):
            return {"ok": True, "status": self.snapshot(reset=op == "stats_reset")}
        if op == "command":
            action = req.get("action")
            if not isinstance(action, str):
                return {"ok": False, "error": "command needs an 'action'"}
            cmd = self.executive.submit(Command(req.get("loop"), action, req.get("value"),
                                                source=f"socket:uid={uid}"))
            if not cmd.done.wait(self.command_timeout):
                if cmd.cancel(f"no scan took it within {self.command_timeout:g} s"):
                    return {"ok": False, "error": f"the scan did not take the command within "
                                                  f"{self.command_timeout:g} s (is the runtime "
                                                  f"running?); withdrawn, never applied"}
                cmd.done.wait(self.command_timeout)  # a scan took it just now: its outcome
            return {"ok": bool(cmd.ok), "message": cmd.message}
        if op == "bumptest":
            with self._bumptests_lock:
                if self._bumptests is None:
                    from runtime.commission.live import LiveBumpTests
                    self._bumptests = LiveBumpTests(self.executive)
            return self._bumptests.handle(req, f"socket:uid={uid}")
        if op in ("reload", "diff", "apply", "proposals"):
            source = req.get("source", f"socket:uid={uid}")
            if not (isinstance(source, str) and _ACTING_FOR.fullmatch(source)
                    or source == f"socket:uid={uid}"):
                return {"ok": False, "error": "source must be web:<user> (a user name without "
                                              "spaces or colons, 64 characters at most)"}
            if source.startswith("web:") and op != "proposals":
                log.info("control socket: uid %d asks %s for %s", uid, op, source)
            return self._online(op, req, source)
        return {"ok": False, "error": f"unknown op {op!r} (status, stats_reset, command, "
                                      f"bumptest, reload, diff, apply, proposals)"}

    def _online(self, op: str, req: dict, source: str) -> dict:
        """``reload``/``diff``/``apply`` (:mod:`runtime.online_change`), in this thread."""
        if self.online is None:
            return {"ok": False, "error": "this runtime was started without online change "
                                          "(smcrt run provides it)"}
        if op == "proposals" or op == "apply" and req.get("name") is not None:
            return self._proposal(op, req, source)
        key = "proposal" if op == "apply" else "config"
        path = req.get(key)
        if path is not None and not isinstance(path, str) or op == "apply" and not path:
            return {"ok": False, "error": f"{op} needs '{key}' as a file name"}
        flags = {k: req.get(k, False) for k in ("partial", "dry_run")}
        if not all(isinstance(v, bool) for v in flags.values()):
            return {"ok": False, "error": "partial and dry_run must be true or false"}
        if op == "apply":
            return self.online.apply(path, source=source, dry_run=flags["dry_run"])
        return self.online.reload(path, partial=flags["partial"],
                                  dry_run=flags["dry_run"] or op == "diff", source=source)

    def _proposal(self, op: str, req: dict, source: str) -> dict:
        """``proposals`` (the listing) and ``apply`` of a proposal by ``name``
        (:mod:`runtime.proposal_files`: listed names only)."""
        from runtime import proposal_files
        loop = req.get("loop")
        if loop is not None and (not isinstance(loop, str) or loop not in self.executive.blocks):
            return {"ok": False, "error": f"no loop {loop!r}"}
        config, loops = self.online.path, self.executive.blocks
        if op == "proposals":
            return {"ok": True, "config": config,
                    "proposals": proposal_files.listing(config, loops, loop)}
        try:
            path = proposal_files.resolve(config, loops, req["name"], loop)
        except ValueError as exc:
            return {"ok": False, "unlisted": True, "error": str(exc)}
        return self._online(op, {**req, "proposal": str(path), "name": None}, source)


def _json_default(o):
    if hasattr(o, "value"):
        return o.value
    return str(o)


def sanitize(obj):
    """JSON-safe copy: non-finite floats become ``None`` (JSON has no NaN)."""
    if isinstance(obj, float):
        return obj if obj - obj == 0.0 else None
    if isinstance(obj, dict):
        return {str(k): sanitize(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [sanitize(v) for v in obj]
    return obj


def _listening(path: Path) -> bool:
    """Whether a server accepts connections on the Unix socket ``path`` (a stale socket file,
    left by a process that died, refuses them)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(1.0)
        try:
            s.connect(str(path))
        except (ConnectionRefusedError, FileNotFoundError):
            return False
        except OSError:
            return True     # e.g. a full backlog or a timeout: someone is there
    return True
