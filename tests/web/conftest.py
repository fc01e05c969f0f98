"""The web faceplate under ``smcrt run`` (the real CLI, the built-in sim plant, the interface
process serving ``interfaces.web`` on an ephemeral port of 127.0.0.1), plain HTTP clients,
and a real browser: Debian's chromium driven by selenium through chromium-driver.

``SMCRT_BROWSER``: ``auto`` (default: without chromium or chromedriver the browser tests are
skipped with the reason), ``require`` (``.ci/run`` sets it after ``.ci/browser-packages.sh``:
missing is a failure), ``off`` (skip them)."""

from __future__ import annotations

import http.cookiejar
import json
import os
import re
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from runtime.opcua_logins import PasswordFile
from runtime.web.browser import chromium, find_chromium
from tests.interfaces.helpers import free_port
from tests.peers import missing, policy

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "config" / "examples" / "paper-4.1-imsmc.yaml"
USERS = {"alice": ("operator pw", "operator"), "victor": ("viewer pw", "viewer"),
         "erin": ("engineer pw", "engineer")}
SP_LIMITS = (-1.0, 2.0)
PV_HIGH = 0.5
DESCRIPTION = "reactor jacket temperature"   # tic1's


def until(what, timeout: float, every: float = 0.2):
    """``what()`` once it is truthy (AssertionError after ``timeout`` s)."""
    end = time.monotonic() + timeout
    while True:
        got = what()
        if got:
            return got
        if time.monotonic() > end:
            raise AssertionError(f"not within {timeout} s: {what.__doc__ or what}")
        time.sleep(every)


def smcrt_status(sock: Path) -> dict:
    """``smcrt status --json`` of the runtime (the real CLI)."""
    st = subprocess.run([sys.executable, "-m", "runtime.cli.main", "status", "--json",
                         "--socket", str(sock)], capture_output=True, text=True, timeout=60)
    assert st.returncode == 0, st.stderr
    return json.loads(st.stdout)


@dataclass
class WebRuntime:
    proc: subprocess.Popen
    url: str
    sock: Path
    config: Path
    err: list = field(default_factory=list)

    def status(self) -> dict:
        return smcrt_status(self.sock)

    def command_lines(self, source: str) -> list[str]:
        """The executive's log lines of the commands from ``source`` (``web:alice``):
        ``t=... command from SOURCE: LOOP ACTION=VALUE: applied|refused|withdrawn (...)``."""
        return [ln for ln in list(self.err) if f"command from {source}:" in ln]


LOOPS = {  # name: (PV unit, OP unit, initial mode); all at rest (SP 0, OP 0) until moved
    "tic1": ("PV", "OP", "auto"), "tic2": ("degC", "%", "manual"),
    "fic3": ("m3/h", "%", "auto")}


def _config(tmp: Path, port: int, sock: Path, **web) -> Path:
    """Three IM-SMC loops on the paper's eq 36 plants (50 ms scan; :data:`LOOPS`); ``tic1``
    with SP limits :data:`SP_LIMITS` and ``pv_high`` :data:`PV_HIGH`."""
    users = tmp / "users"
    for name, (pw, role) in USERS.items():
        PasswordFile.set_entry(users, name, pw, role=role)
    chans = ins = outs = lps = ""
    for i, (name, (pu, ou, mode)) in enumerate(LOOPS.items()):
        chans += f"      - {{plant: eq36, actuator: u{i}, sensor: y{i}}}\n"
        ins += f"      - {{name: y{i}, unit: {json.dumps(pu)}}}\n"
        outs += f"      - {{name: u{i}, unit: {json.dumps(ou)}, safe_value: 0.0}}\n"
        extra = (f", sp_low: {SP_LIMITS[0]}, sp_high: {SP_LIMITS[1]}, "
                 f"alarms: {{pv_high: {PV_HIGH}}}, description: {json.dumps(DESCRIPTION)}"
                 if name == "tic1" else "")
        lps += (f"  {name}: {{law: imsmc, model: {{kind: foptd, gain: 1.0, tau: 1.3, "
                f"dead_time: 5.68}}, tuning: auto, pv: y{i}, op: u{i}, op_low: -2.0, "
                f"op_high: 3.0, initial_mode: {mode}, initial_sp: 0.0, "
                f"bad_pv_action: hold{extra}}}\n")
    section = {"port": port, "users_file": "users", "publish_interval": 0.1,
               "update_interval": 0.2, "write_timeout": 5.0, "trend_minutes": 2.0, **web}
    p = tmp / "cfg.yaml"
    p.write_text("description: tests/web\nscan:\n  period: 0.05\n"
                 f"drivers:\n  plant:\n    kind: sim\n    channels:\n{chans}"
                 f"    inputs:\n{ins}    outputs:\n{outs}loops:\n{lps}"
                 "interfaces:\n"
                 f"  control_socket: {{path: {sock}}}\n"
                 f"  web: {json.dumps(section)}\n")
    return p


def start_runtime(tmp: Path, scheme: str = "http", **web) -> WebRuntime:
    """``smcrt run`` of :func:`_config`'s loops with the control socket and the web faceplate
    (``web``: more keys of its section); returns once the faceplate answers."""
    sock = tmp / "control.sock"
    port = free_port()
    cfg = _config(tmp, port, sock, **web)
    env = {k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"}
    proc = subprocess.Popen([sys.executable, "-m", "runtime.cli.main", "run", str(cfg),
                             "--duration", "600", "--status-every", "0", "--cold-start"],
                            env=env, cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    rt = WebRuntime(proc, f"{scheme}://127.0.0.1:{port}", sock, cfg)
    threading.Thread(target=lambda: rt.err.extend(proc.stderr), daemon=True).start()

    def healthy():
        if proc.poll() is not None:
            raise AssertionError(f"smcrt run exited {proc.returncode}: {''.join(rt.err)}")
        try:
            with urllib.request.urlopen(rt.url + "/healthz", timeout=2,
                                        context=_unverified()) as r:
                return r.status == 200
        except (OSError, urllib.error.URLError):
            return False
    until(healthy, 90)
    return rt


def _unverified():
    """A TLS context that does not check the server (the start-up probe only)."""
    import ssl
    ctx = ssl.create_default_context()
    ctx.check_hostname = False
    ctx.verify_mode = ssl.CERT_NONE
    return ctx


def stop_runtime(rt: WebRuntime) -> None:
    if rt.proc.poll() is None:
        rt.proc.terminate()
        try:
            rt.proc.wait(30)
        except subprocess.TimeoutExpired:
            rt.proc.kill()
            rt.proc.wait()


def serve(tmp_path_factory, name: str):
    """A fixture's body: :func:`start_runtime` in a new folder ``name``, stopped after."""
    rt = start_runtime(tmp_path_factory.mktemp(name))
    try:
        yield rt
    finally:
        stop_runtime(rt)


@pytest.fixture(scope="module")
def web_runtime(tmp_path_factory):
    yield from serve(tmp_path_factory, "web")


# ------------------------------------------------------------------ a plain HTTP client
class Client:
    """A cookie-keeping HTTP client of the faceplate (urllib): ``get``/``post`` return
    ``(status, headers, body bytes)``, never raise for an HTTP status."""

    def __init__(self, base: str):
        self.base = base
        self.jar = http.cookiejar.CookieJar()
        self.opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(self.jar))
        self.csrf = None

    def request(self, method: str, path: str, data: bytes | None = None, headers=None):
        req = urllib.request.Request(self.base + path, data=data, method=method,
                                     headers=headers or {})
        try:
            with self.opener.open(req, timeout=30) as r:
                return r.status, r.headers, r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.headers, e.read()

    def get(self, path: str):
        return self.request("GET", path)

    def post_json(self, path: str, body, csrf: str | None = "session"):
        headers = {"Content-Type": "application/json"}
        token = self.csrf if csrf == "session" else csrf
        if token:
            headers["X-CSRF-Token"] = token
        return self.request("POST", path, json.dumps(body).encode(), headers)

    def login(self, user: str, password: str) -> int:
        _, _, page = self.get("/login")
        token = re.search(rb'name="csrf" value="([^"]+)"', page).group(1).decode()
        status, _, _ = self.request("POST", "/login", urllib.parse.urlencode(
            {"user": user, "password": password, "csrf": token}).encode(),
            {"Content-Type": "application/x-www-form-urlencoded"})
        if status == 200:
            self.csrf = json.loads(self.get("/api/session")[2])["csrf"]
        return status

    def cookie(self, name: str):
        return next((c for c in self.jar if c.name == name), None)


# ------------------------------------------------------------------ the browser
def _missing(what: str) -> None:
    missing(what, "SMCRT_BROWSER")


def chromium_paths() -> tuple[str, str]:
    if policy("SMCRT_BROWSER") == "off":
        pytest.skip("SMCRT_BROWSER=off")
    browser, driver = find_chromium()
    if browser is None:
        _missing("chromium not found (Debian package chromium, .ci/browser-packages.sh)")
    if driver is None:
        _missing("chromedriver not found (Debian package chromium-driver, "
                 ".ci/browser-packages.sh)")
    try:
        import selenium  # noqa: F401
    except ImportError:
        _missing("selenium not installed (the test extra)")
    return browser, driver


def new_browser(width: int = 1280, height: int = 900):
    """A headless chromium (the Debian one, through its chromedriver; nothing downloaded)."""
    return chromium(*chromium_paths(), width, height)


@pytest.fixture
def browser():
    b = new_browser()
    try:
        yield b
    finally:
        b.quit()
