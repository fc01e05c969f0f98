"""The web faceplate: the ``web`` interface kind, an aiohttp server in the interface process.

It runs on its own thread's event loop (:class:`runtime.interfaces.InterfaceThread`), fed by
the scan's snapshots over the channel; nothing here reads a block and a browser can never
delay the scan (the snapshot is made once whatever the number of clients; a write is a
command on the channel like the OPC UA server's and the Modbus view's).

Routes (``docs/operator-interfaces.md``, "Web faceplate"):

* ``GET /``: the page (overview, and a faceplate per loop at ``#loop=NAME``); ``GET /login``,
  ``POST /login`` (form: ``user``, ``password``, ``csrf``), ``POST /logout``;
  ``GET /static/...``: the page's JavaScript and CSS (package data, no CDN);
* ``GET /api/session``: who is logged in (user, role, CSRF token, actions allowed) and the
  loops' static facts (units, limits, whether CASCADE applies); ``GET /api/status``: the
  overview document (:func:`runtime.web.live.overview`); ``GET /events``: the same as
  server-sent events, at most one per ``update_interval`` s per client;
  ``GET /api/trend/NAME?since=T``: the trend rows of a loop (wall clock s, SP, PV, OP);
* ``POST /api/loops/NAME/ACTION`` (JSON ``{"value": ...}``; ACTION ``sp``, ``mode``,
  ``output``, ``ack``, ``shelve``, ``unshelve``, ``tuning``, ``model``): a command with source
  ``web:<user>``, answered after the scan that applied it: 200 applied, 409 refused (the
  block's words in ``message``), 504 not taken in ``write_timeout`` (withdrawn, never
  applied), 403 role or CSRF token missing, 400 not JSON, 404 unknown loop or action;
* ``GET /api/loops/NAME/proposals``, ``GET /api/loops/NAME/proposals/review?name=FILE``,
  ``POST /api/loops/NAME/proposals/apply`` (JSON ``{"name": FILE}``): an engineer's
  proposals (:mod:`runtime.web.proposals`: their answers); 403 for the other roles;
* ``GET /metrics`` (:mod:`runtime.web.metrics`), ``GET /healthz``: no login (a scraper and a
  load balancer carry no session).

Security: a session cookie (``smcrt_session``, HttpOnly, SameSite=Strict, Secure over HTTPS),
a CSRF token on every POST (:mod:`runtime.web.auth`), the password check of the OPC UA server
(:class:`runtime.opcua_logins.Logins`: worker thread, constant cost, per-address backoff),
``Content-Security-Policy: default-src 'self'``, requests bodies of 64 KiB at most; HTTPS
with ``certificate`` and ``private_key`` (PEM or DER).
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import ssl
import tempfile
import time
from importlib.resources import files
from typing import Annotated

from pydantic import Field

from drivers.base import ConfigKeyError
from runtime.interfaces import InterfaceSchema, InterfaceThread, Port, Seconds
from runtime.opcua_logins import LoginBackoff, LoginBackoffSchema, Logins, PasswordFile

log = logging.getLogger("runtime.web")

__all__ = ["ACTIONS", "WebFaceplate", "WebSchema"]

ACTIONS = ("sp", "mode", "output", "ack", "shelve", "unshelve", "tuning", "model")
SESSION_COOKIE = "smcrt_session"
LOGIN_COOKIE = "smcrt_login"
MAX_BODY = 64 * 1024


class WebSchema(InterfaceSchema):
    """``interfaces.web`` (:class:`WebFaceplate`); file names relative to the file holding
    them."""

    host: str = "127.0.0.1"
    port: Port = 8080
    users_file: str | None = None
    allow_anonymous: bool = False
    update_interval: Seconds = 1.0
    publish_interval: Seconds = 0.5
    write_timeout: Seconds = 2.0
    session_timeout: Seconds = 1800.0
    trend_minutes: Annotated[float, Field(gt=0, le=240, allow_inf_nan=False)] = 10.0
    max_streams: Annotated[int, Field(ge=1, le=4096)] = 64
    certificate: str | None = None
    private_key: str | None = None
    login_backoff: LoginBackoffSchema = LoginBackoffSchema()


def _static(name: str) -> bytes:
    return files("runtime.web").joinpath("static", name).read_bytes()


CONTENT_TYPES = {".js": "text/javascript", ".css": "text/css", ".html": "text/html",
                 ".svg": "image/svg+xml"}


class WebFaceplate(InterfaceThread):
    """Serve the faceplate over HTTP(S); the ``web`` interface kind (module docstring).

    Args:
        scan: the :class:`~runtime.interface_channel.ScanLink`.
        host, port: where to listen (default 127.0.0.1:8080; 0 picks a free port, then
            :attr:`port` holds it).
        users: a :class:`PasswordFile` (or its path): users and roles.
        allow_anonymous: a visitor without a login reads (a viewer); default False.
        update_interval: s between two live updates of one client (at most).
        write_timeout: s a write waits for the scan.
        session_timeout: s of inactivity that end a session.
        trend_minutes: length of the faceplate's trend.
        publish_interval: s between snapshots (for the trend's length in rows).
        max_streams: live-update streams served at once (503 beyond).
        certificate, private_key: PEM or DER files: serve HTTPS (the OPC UA server's may be
            used).
        login_backoff: the :class:`~runtime.opcua_logins.LoginBackoff` of failed logins.
        control_socket: the scan process's control socket, where an engineer's review and
            apply of a proposal go (:mod:`runtime.web.proposals`); ``None``: not offered.
    """

    thread_name = "web"
    config_schema = WebSchema

    def __init__(self, scan, *, host: str = "127.0.0.1", port: int = 8080, users=None,
                 allow_anonymous: bool = False, update_interval: float = 1.0,
                 write_timeout: float = 2.0, session_timeout: float = 1800.0,
                 trend_minutes: float = 10.0, publish_interval: float = 0.5,
                 max_streams: int = 64, certificate=None, private_key=None,
                 login_backoff: LoginBackoff | None = None, control_socket=None):
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be in 0..65535, got {port!r}")
        if bool(certificate) != bool(private_key):
            raise ValueError("HTTPS needs both certificate and private_key")
        if not update_interval > 0:
            raise ValueError(f"update_interval must be > 0 s, got {update_interval!r}")
        super().__init__(scan, write_timeout)
        try:
            import aiohttp  # noqa: F401

            from runtime.web.metrics import Metrics
        except ImportError as exc:
            raise ImportError(f"the web faceplate needs the 'web' extra (pip install "
                              f"'smc-runtime[web]'): {exc}") from None
        from runtime.web.auth import Sessions
        from runtime.web.live import Broadcast, Trends
        self.host, self.port = host, int(port)
        self.users = PasswordFile(users) if isinstance(users, (str, os.PathLike)) else users
        self.allow_anonymous = bool(allow_anonymous)
        self.update_interval = float(update_interval)
        self.max_streams = int(max_streams)
        self.trend_minutes = float(trend_minutes)
        self.certificate, self.private_key = certificate, private_key
        self.login_backoff = login_backoff if login_backoff is not None else LoginBackoff()
        self.control_socket = str(control_socket) if control_socket else None
        self.proposal_busy = asyncio.Lock()     # one review or apply at a time
        self.sessions = Sessions(session_timeout)
        self.loops = list(self._configs)
        self.trends = Trends(self.loops, trend_minutes * 60.0 / publish_interval + 1,
                             getattr(scan, "history", ()))
        self.broadcast = Broadcast()
        self.metrics = Metrics()
        self.streams: set[asyncio.Task] = set()
        self._runner = None
        self.logins: Logins | None = None

    # -- configuration -------------------------------------------------------------------------
    @classmethod
    def check_config(cls, section: WebSchema) -> None:
        if bool(section.certificate) != bool(section.private_key):
            key = "certificate" if section.private_key else "private_key"
            raise ConfigKeyError((key,), "HTTPS needs both certificate and private_key")

    @classmethod
    def from_config(cls, section: WebSchema, *, executive, context) -> WebFaceplate:
        def res(key, v):
            return str(context.resolve((key,), v)) if v else None
        return cls(context.scan, host=section.host, port=section.port,
                   users=res("users_file", section.users_file),
                   allow_anonymous=section.allow_anonymous,
                   update_interval=section.update_interval,
                   write_timeout=section.write_timeout, session_timeout=section.session_timeout,
                   trend_minutes=section.trend_minutes,
                   publish_interval=section.publish_interval, max_streams=section.max_streams,
                   certificate=res("certificate", section.certificate),
                   private_key=res("private_key", section.private_key),
                   login_backoff=LoginBackoff.from_schema(section.login_backoff),
                   control_socket=context.socket_path)

    @property
    def scheme(self) -> str:
        return "https" if self.certificate else "http"

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}/"

    def describe(self) -> str:
        return f"web {self.url}"

    def reconfigure(self, section: WebSchema) -> list[str]:
        """Online: ``write_timeout``, ``update_interval``, ``allow_anonymous``
        (:data:`runtime.online_change.ONLINE`); a new host, port or stream limit is refused
        (restart)."""
        fixed = {"host": self.host, "port": self.port, "max_streams": self.max_streams}
        moved = [k for k, v in fixed.items() if getattr(section, k) != v and
                 not (k == "port" and section.port == 0)]
        if moved:
            raise ValueError(f"{', '.join(moved)} change(s) need a restart")
        notes = super().reconfigure(section)
        for key in ("update_interval", "allow_anonymous"):
            new = getattr(section, key)
            if new != getattr(self, key):
                notes.append(f"{key} {getattr(self, key)} -> {new}")
                setattr(self, key, new)
        return notes

    # -- life cycle ----------------------------------------------------------------------------
    def _ssl_context(self) -> ssl.SSLContext | None:
        """The server's TLS context from ``certificate`` and ``private_key``, PEM or DER (the
        OPC UA server's certificate is often DER): DER is converted to PEM in a private
        temporary folder, removed once loaded."""
        if not self.certificate:
            return None
        ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
        try:
            with tempfile.TemporaryDirectory(prefix="smcrt-web-") as tmp:
                ctx.load_cert_chain(_pem(self.certificate, "cert", tmp),
                                    _pem(self.private_key, "key", tmp))
        except (OSError, ssl.SSLError, ValueError) as exc:
            raise ValueError(f"web: cannot load certificate {self.certificate} and key "
                             f"{self.private_key}: {exc}") from None
        return ctx

    async def _setup(self) -> None:
        from aiohttp import web

        from runtime.web.routes import build_app
        self.logins = Logins(self.users, self.login_backoff, server="web")
        app = build_app(self)
        runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await runner.setup()
        site = web.TCPSite(runner, self.host, self.port, ssl_context=self._ssl_context(),
                           shutdown_timeout=1.0)
        try:
            await site.start()
        except OSError as exc:
            await runner.cleanup()
            raise OSError(f"web: cannot listen on {self.host}:{self.port}: {exc}") from None
        self._runner = runner
        if runner.addresses:
            self.port = runner.addresses[0][1]
        log.info("web faceplate on %s (%d loop(s), anonymous %s)", self.url, len(self.loops),
                 "read-only" if self.allow_anonymous else "refused")

    async def _teardown(self) -> None:
        for task in list(self.streams):
            task.cancel()
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None
        if self.logins is not None:
            self.logins.close()

    async def _apply(self, snap: dict) -> None:
        from runtime.web.live import overview
        self.trends.add(snap)
        self.metrics.add(snap)
        self.broadcast.publish(overview(snap))

    # -- the command path ----------------------------------------------------------------------
    async def write(self, user: str, loop: str, action: str, value) -> tuple[int, dict]:
        """Send ``action`` = ``value`` on ``loop`` as ``web:<user>``: (HTTP status, body)."""
        done = await self.command(loop, action, value, f"web:{user}")
        if done is None:
            self.metrics.outcomes["timeout"] += 1
            return 504, {"ok": False, "message": f"not taken by a scan within "
                         f"{self.write_timeout:g} s: withdrawn, never applied"}
        self.metrics.outcomes["applied" if done.ok else "refused"] += 1
        return (200 if done.ok else 409), {"ok": bool(done.ok), "message": done.message,
                                           "scans": done.scans}

    def health(self) -> tuple[int, dict]:
        """``/healthz``: 200 while the snapshots are fresh, 503 with the reason otherwise."""
        snap = self.scan.latest
        if self.scan.closed.is_set():
            return 503, {"status": "down", "reason": "the scan's channel is closed"}
        if snap is None:
            return 503, {"status": "starting", "reason": "no snapshot yet"}
        age = time.time() - snap["wall_time"]
        stale = max(5.0, 10 * self.scan.period)
        body = {"status": "ok", "scans": snap["scan"]["scans"],
                "overruns": snap["scan"]["overruns"], "snapshot_age_s": round(age, 3),
                "runtime_alarms": sorted(n for n, a in (snap.get("alarms") or {}).items()
                                         if a.get("active"))}
        if age > stale:
            body.update(status="stale", reason=f"no snapshot for {age:.1f} s (the scan is "
                        f"stopped or hung)")
            return 503, body
        return 200, body

    def facts(self) -> dict:
        """The loops' static facts for the page."""
        out = {}
        for name, c in self._configs.items():
            out[name] = {"pv_unit": c.pv_unit, "op_unit": c.op_unit,
                         "sp_limits": [c.sp_low, c.sp_high], "op_limits": [c.op_low, c.op_high],
                         "cascade": name in self.scan.cascade}
        from runtime.web.live import plain
        return plain(out)

    @staticmethod
    def static(name: str) -> tuple[bytes, str] | None:
        ext = os.path.splitext(name)[1]
        if "/" in name or name.startswith(".") or ext not in CONTENT_TYPES:
            return None
        try:
            return _static(name), CONTENT_TYPES[ext]
        except (FileNotFoundError, IsADirectoryError):
            return None


def _pem(path: str, what: str, tmp: str) -> str:
    """``path`` if it holds PEM, else a PEM copy of its DER ``cert`` or ``key`` in ``tmp``."""
    data = open(path, "rb").read()
    if b"-----BEGIN" in data:
        return path
    if what == "cert":
        text = ssl.DER_cert_to_PEM_cert(data).encode()
    else:
        from cryptography.hazmat.primitives import serialization
        key = serialization.load_der_private_key(data, password=None)
        text = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())
    out = os.path.join(tmp, what + ".pem")
    fd = os.open(out, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(text)
    return out


def dumps(body) -> str:
    return json.dumps(body, separators=(",", ":"))
