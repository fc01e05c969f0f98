"""The web faceplate with plain HTTP clients (no browser): the CSRF check, roles, login,
cookies, the command path's answers, ``/metrics`` parsed by prometheus_client, ``/healthz``,
the users file's roles and the configuration's errors with their positions."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from prometheus_client.parser import text_string_to_metric_families

from runtime.opcua_logins import PasswordFile
from tests.web.conftest import SP_LIMITS, USERS, Client, until


@pytest.fixture
def alice(web_runtime):
    c = Client(web_runtime.url)
    assert c.login("alice", USERS["alice"][0]) == 200
    return c


def _sp(rt) -> float:
    return rt.status()["loops"]["tic1"]["sp_target"]


def test_a_post_without_the_csrf_token_is_refused_and_nothing_is_queued(web_runtime, alice):
    before = _sp(web_runtime)
    target = 1.5 if before != 1.5 else 1.25
    for token in (None, "forged-" + alice.csrf[:8]):
        status, _, body = alice.post_json("/api/loops/tic1/sp", {"value": target}, csrf=token)
        assert status == 403
        assert json.loads(body)["message"] == "CSRF token missing or wrong"
    time.sleep(0.5)                       # several scans: nothing arrives late either
    assert _sp(web_runtime) == before
    assert not [ln for ln in web_runtime.command_lines("web:alice") if f"sp={target}" in ln]
    # logout needs it as well: without it the session stays
    status, _, _ = alice.request("POST", "/logout", b"", {})
    assert status == 403
    assert alice.get("/api/session")[0] == 200


def test_a_write_is_answered_after_the_scan_that_applied_it(web_runtime, alice):
    status, _, body = alice.post_json("/api/loops/tic1/sp", {"value": 0.75})
    out = json.loads(body)
    assert status == 200 and out["ok"], out
    assert _sp(web_runtime) == 0.75              # applied when answered
    doc = json.loads(alice.get("/api/status")[2])
    assert doc["scan"]["scans"] >= out["scans"] and doc["loops"]["tic1"]["sp_target"] == 0.75
    line = until(lambda: [ln for ln in web_runtime.command_lines("web:alice")
                          if "tic1 sp=0.75: applied" in ln], 10)
    assert line


def test_a_refusal_carries_the_blocks_words(web_runtime, alice):
    status, _, body = alice.post_json("/api/loops/tic1/sp", {"value": 300})
    assert status == 409
    assert json.loads(body)["message"] == f"set point 300 outside [{SP_LIMITS[0]}, {SP_LIMITS[1]}]"
    status, _, body = alice.post_json("/api/loops/tic1/nonsense", {"value": 1})
    assert status == 404 and "unknown action" in json.loads(body)["message"]
    status, _, body = alice.request("POST", "/api/loops/tic1/sp", b"{not json",
                                    {"X-CSRF-Token": alice.csrf})
    assert status == 400


def test_a_viewer_reads_but_may_not_write(web_runtime):
    v = Client(web_runtime.url)
    assert v.login("victor", USERS["victor"][0]) == 200
    info = json.loads(v.get("/api/session")[2])
    assert info["role"] == "viewer" and info["may"] == []
    assert json.loads(v.get("/api/status")[2])["loops"]["tic1"]["mode"] in ("auto", "manual")
    before = _sp(web_runtime)
    status, _, body = v.post_json("/api/loops/tic1/sp", {"value": 0.1})
    assert status == 403 and json.loads(body)["message"] == "victor (viewer) may not sp"
    assert _sp(web_runtime) == before
    assert not web_runtime.command_lines("web:victor")


def test_engineer_only_changes_tuning(web_runtime, alice):
    status, _, body = alice.post_json("/api/loops/tic1/tuning", {"value": {"lam": 0.2}})
    assert status == 403 and "may not tuning" in json.loads(body)["message"]
    e = Client(web_runtime.url)
    assert e.login("erin", USERS["erin"][0]) == 200
    assert "tuning" in json.loads(e.get("/api/session")[2])["may"]


def test_login_cookies_logout_and_anonymous_refused(web_runtime):
    c = Client(web_runtime.url)
    assert c.get("/api/session")[0] == 401              # anonymous_access is off
    status, headers, _ = c.request("GET", "/")
    assert status == 200 and "/login" in c.opener.open(web_runtime.url + "/").url
    assert c.login("alice", "wrong") == 401
    assert c.cookie("smcrt_session") is None
    assert c.login("nobody", "x") == 401
    assert c.login("alice", USERS["alice"][0]) == 200
    ck = c.cookie("smcrt_session")
    assert ck is not None and ck.has_nonstandard_attr("HttpOnly")
    assert ck.get_nonstandard_attr("SameSite") == "Strict" and not ck.secure
    status, _, _ = c.request("POST", "/logout", f"csrf={c.csrf}".encode(),
                             {"Content-Type": "application/x-www-form-urlencoded"})
    assert status == 200                               # redirected to the login page
    assert c.get("/api/session")[0] == 401
    # a login form without its double-submit token is refused
    c2 = Client(web_runtime.url)
    status, _, _ = c2.request("POST", "/login", b"user=alice&password=x&csrf=abc",
                              {"Content-Type": "application/x-www-form-urlencoded"})
    assert status == 403


def test_metrics_parse_with_the_expected_names(web_runtime, alice):
    assert alice.post_json("/api/loops/tic1/sp", {"value": 0.5})[0] == 200
    assert alice.post_json("/api/loops/tic1/sp", {"value": 300})[0] == 409
    c = Client(web_runtime.url)
    status, headers, body = c.get("/metrics")
    assert status == 200 and headers["Content-Type"].startswith("text/plain")
    families = {f.name: f for f in text_string_to_metric_families(body.decode())}
    expected = {"smcrt_scan_latency_seconds", "smcrt_task_execution_seconds", "smcrt_scans",
                "smcrt_scan_overruns", "smcrt_watchdog_trips", "smcrt_commands",
                "smcrt_web_commands", "smcrt_loop_pv", "smcrt_loop_sp", "smcrt_loop_op",
                "smcrt_loop_mode", "smcrt_loop_quality", "smcrt_loop_alarms_active",
                "smcrt_scan_period_seconds"}
    assert expected <= set(families), expected - set(families)
    assert all(name.startswith("smcrt_") for name in families)
    st = web_runtime.status()
    scans = next(s.value for s in families["smcrt_scans"].samples if s.name == "smcrt_scans_total")
    assert 0 < scans <= st["scans"]
    hist = {s.labels.get("le"): s.value for s in families["smcrt_scan_latency_seconds"].samples
            if s.name.endswith("_bucket")}
    assert hist["+Inf"] > 0 and list(hist.values()) == sorted(hist.values())
    verdicts = {s.labels["verdict"]: s.value for s in families["smcrt_commands"].samples
                if s.name == "smcrt_commands_total"}
    assert set(verdicts) == {"applied", "refused", "withdrawn"}
    assert verdicts["applied"] >= 1 and verdicts["refused"] >= 1     # answered: counted
    web = {s.labels["outcome"]: s.value for s in families["smcrt_web_commands"].samples
           if s.name == "smcrt_web_commands_total"}
    assert web["applied"] >= 1 and web["refused"] >= 1
    modes = {s.labels["mode"]: s.value for s in families["smcrt_loop_mode"].samples}
    assert sum(modes.values()) == 1.0
    assert families["smcrt_scan_period_seconds"].samples[0].value == st["period"]


def test_every_asset_comes_from_the_package(web_runtime, alice):
    """No CDN: the pages name only their own /static/ files, served from the package, and
    the policy forbids anything else."""
    import re
    from importlib.resources import files
    status, headers, page = alice.get("/")
    assert status == 200
    assert headers["Content-Security-Policy"].startswith("default-src 'self'")
    _, _, login = Client(web_runtime.url).get("/login")
    refs = set(re.findall(rb'(?:src|href)="([^"#]*)"', page + login))
    assert {b"/static/app.js", b"/static/style.css"} <= refs
    assert refs <= {b"/static/app.js", b"/static/style.css", b"/logout", b"/login", b""}
    for name, ctype in (("app.js", "text/javascript"), ("style.css", "text/css")):
        status, headers, body = alice.get(f"/static/{name}")
        assert status == 200 and headers["Content-Type"].startswith(ctype)
        assert body == files("runtime.web").joinpath("static", name).read_bytes()
    assert not re.search(rb"https?://", alice.get("/static/app.js")[2])
    assert not re.search(rb"url\(|@import|https?://", alice.get("/static/style.css")[2])
    assert alice.get("/static/../app.py")[0] == 404
    assert alice.get("/static/app.py")[0] == 404
    assert alice.get("/static/login.html")[0] == 404           # pages only at / and /login


def test_healthz(web_runtime):
    status, _, body = Client(web_runtime.url).get("/healthz")
    out = json.loads(body)
    assert status == 200 and out["status"] == "ok" and out["scans"] > 0
    assert out["snapshot_age_s"] < 5


def test_roles_in_the_users_file(tmp_path):
    p = tmp_path / "users"
    PasswordFile.set_entry(p, "old", "pw")
    PasswordFile.set_entry(p, "v", "pw", role="viewer")
    PasswordFile.set_entry(p, "e", "pw", role="engineer")
    f = PasswordFile(p)
    assert (f.role("old"), f.role("v"), f.role("e"), f.role("nobody")) == (
        "operator", "viewer", "engineer", None)
    assert f.check("v", "pw") and not f.check("v", "wrong")
    assert p.read_text().splitlines()[0].count(":") == 1     # the first format stays
    with pytest.raises(ValueError, match="role must be one of"):
        PasswordFile.set_entry(p, "x", "pw", role="admin")
    p.write_text(p.read_text() + "bad:scrypt$1$2$3$4$5:root\n")
    with pytest.raises(ValueError, match=r"users:4: role 'root' of 'bad' is not one of"):
        PasswordFile(p)
    out = subprocess.run([sys.executable, "-m", "runtime.opcua_server", "passwd", str(tmp_path / "u2"),
                          "ann", "--password-stdin", "--role", "viewer"], input="pw\n",
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert PasswordFile(tmp_path / "u2").role("ann") == "viewer"


@pytest.mark.parametrize("web, where", [
    ("{port: 8080, colour: red}", "colour"),
    ("{port: 8080, update_interval: 0}", "update_interval"),
    ("{port: 8080, certificate: server.pem}", "private_key"),
])
def test_the_section_is_checked_with_positions(tmp_path, web, where):
    from tests.web.conftest import PAPER
    p = tmp_path / "cfg.yaml"
    p.write_text(PAPER.read_text().split("\nsim:")[0] + f"\ninterfaces:\n  web: {web}\n")
    line = len(p.read_text().splitlines())
    out = subprocess.run([sys.executable, "-m", "runtime.cli.main", "validate", str(p)],
                         capture_output=True, text=True)
    assert out.returncode == 2, out.stdout + out.stderr
    text = out.stdout + out.stderr
    assert f"cfg.yaml:{line}:" in text and where in text, text


def test_https_with_the_opcua_servers_der_certificate(tmp_path):
    """The OPC UA server's certificate (DER, as ``tests/interfaces/test_opcua_certs.py``
    makes it) and key serve HTTPS; the session cookie is then Secure."""
    import ssl
    import urllib.request

    from cryptography.x509.oid import ExtendedKeyUsageOID

    from tests.interfaces.test_opcua_certs import _self_signed
    from tests.web.conftest import start_runtime, stop_runtime
    cert, key = _self_signed(tmp_path, "server", "urn:smc-runtime:server",
                             ExtendedKeyUsageOID.SERVER_AUTH)
    rt = start_runtime(tmp_path, certificate=str(cert), private_key=str(key), scheme="https")
    try:
        ctx = ssl.create_default_context(cadata=ssl.DER_cert_to_PEM_cert(cert.read_bytes()))
        c = Client(rt.url)
        c.opener = urllib.request.build_opener(urllib.request.HTTPSHandler(context=ctx),
                                               urllib.request.HTTPCookieProcessor(c.jar))
        assert rt.url.startswith("https://")
        assert json.loads(c.get("/healthz")[2])["status"] == "ok"
        assert c.login("alice", USERS["alice"][0]) == 200
        assert c.cookie("smcrt_session").secure
        with pytest.raises(OSError):                # not served in clear text
            urllib.request.urlopen(rt.url.replace("https", "http") + "/healthz", timeout=5)
    finally:
        stop_runtime(rt)


def _events(url: str, seconds: float) -> tuple[int, list[dict]]:
    """Read ``GET /events`` for ``seconds`` s: (HTTP status, the documents received)."""
    import socket
    import urllib.request
    docs = []
    try:
        r = urllib.request.urlopen(url + "/events", timeout=seconds)
    except urllib.error.HTTPError as e:
        return e.code, []
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            line = r.readline()
            if line.startswith(b"data: "):
                docs.append(json.loads(line[6:]))
    except (TimeoutError, socket.timeout):
        pass
    finally:
        r.close()
    return r.status, docs


def test_anonymous_reading_stream_limit_and_a_stale_scan(tmp_path):
    """``allow_anonymous``: a visitor reads (overview, events) and may not write; the live
    stream sends at most one document per ``update_interval``; ``max_streams`` refuses the
    next with 503; ``/healthz`` turns 503 when the scan stops publishing (its process
    SIGSTOPped) and 200 again when it goes on."""
    import os
    import signal
    import threading
    import urllib.error

    from tests.web.conftest import start_runtime, stop_runtime
    rt = start_runtime(tmp_path, allow_anonymous=True, max_streams=2, update_interval=0.5)
    try:
        c = Client(rt.url)
        info = json.loads(c.get("/api/session")[2])
        assert (info["user"], info["role"], info["may"]) == ("anonymous", "viewer", [])
        assert c.get("/")[0] == 200
        status, _, body = c.post_json("/api/loops/tic1/sp", {"value": 0.5}, csrf=None)
        assert status == 403 and "anonymous visitors read only" in json.loads(body)["message"]
        # two streams held open while a third is asked for
        held = []
        threads = [threading.Thread(target=lambda: held.append(_events(rt.url, 4.0)))
                   for _ in range(2)]
        for t in threads:
            t.start()
        time.sleep(1.5)
        assert _events(rt.url, 2.0)[0] == 503
        for t in threads:
            t.join()
        for status, docs in held:
            assert status == 200 and docs and set(docs[0]["loops"]) >= {"tic1"}
            # at most one per 0.5 s, counted on the documents' own clock (the scan's wall
            # time): a client thread scheduled late reads what was sent meanwhile
            span = docs[-1]["wall_time"] - docs[0]["wall_time"]
            assert len(docs) <= span / 0.5 + 2, (len(docs), span)
            scans = [d["scan"]["scans"] for d in docs]
            assert scans == sorted(scans) and scans[-1] > scans[0]
        # a closed stream frees its slot at its next update (within update_interval)
        until(lambda: _events(rt.url, 1.0)[0] == 200, 10)
        os.kill(rt.proc.pid, signal.SIGSTOP)                    # the scan's process
        try:
            def stale():
                code, _, body = Client(rt.url).get("/healthz")
                return (code, json.loads(body)) if code == 503 else None
            code, body = until(stale, 30)
            assert body["status"] == "stale" and "no snapshot for" in body["reason"]
        finally:
            os.kill(rt.proc.pid, signal.SIGCONT)
        until(lambda: Client(rt.url).get("/healthz")[0] == 200, 30)
    finally:
        stop_runtime(rt)


def test_a_port_in_use_stops_smcrt_run_with_the_reason(tmp_path):
    import os
    import socket

    from tests.interfaces.helpers import free_port
    from tests.web.conftest import _config
    port = free_port()
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", port))
        taken.listen()
        cfg = _config(tmp_path, port, tmp_path / "control.sock")
        env = {k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"}
        out = subprocess.run([sys.executable, "-m", "runtime.cli.main", "run", str(cfg),
                              "--duration", "30", "--status-every", "0", "--cold-start"],
                             cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 1, out.stderr[-2000:]
    assert (f"cannot start the operator interfaces: web: cannot listen on 127.0.0.1:{port}"
            in out.stderr), out.stderr[-2000:]
