"""The issue's attacks on the OPC UA server, made by node-opcua (not asyncua): 999 sessions on
one connection then dropped lock nobody out, failed logins earn a backoff, four clients
guessing passwords leave a well-behaved client's reads fast, and a channel asking for a
security mode or presenting a certificate the server does not accept gets a status code.

Two node processes: one runs the sessions/backoff program and the secure-channel program
concurrently (against two servers), the other the guessers and the reader."""

from __future__ import annotations

import time

import pytest

pytest.importorskip("asyncua")
pytest.importorskip("cryptography")

from cryptography.x509.oid import ExtendedKeyUsageOID  # noqa: E402

from runtime.opcua_limits import OpcUaLimits  # noqa: E402
from runtime.opcua_logins import LoginBackoff  # noqa: E402
from tests.interfaces.helpers import running_opcua  # noqa: E402
from tests.interfaces.test_opcua_certs import SERVER_URI, _self_signed  # noqa: E402
from tests.interfaces.test_opcua_logins import slow_users  # noqa: E402
from tests.interop.node_client import run_node_client  # noqa: E402

pytestmark = pytest.mark.opcua_interop

NS = "nsu=urn:smc-runtime;s="
ALICE = {"name": "alice", "password": "correct horse"}
WRONG = {"name": "alice", "password": "letmein"}


def _read(*nodes):
    return {"op": "read", "nodes": [NS + n for n in nodes]}


def _settle(r):
    deadline = time.monotonic() + 10
    while r.executive.scans < 5 and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.2)


@pytest.fixture(scope="module")
def attacks(tmp_path_factory):
    """Server A (sessions, backoff) and server B (sign only, the default trust rules), one
    node process with a program for each; (server A, server B, results)."""
    d = tmp_path_factory.mktemp("pki")
    cert, key = _self_signed(d, "server", SERVER_URI, ExtendedKeyUsageOID.SERVER_AUTH)
    with running_opcua(tmp_path_factory.mktemp("a"),
                       limits=OpcUaLimits(max_sessions_per_connection=2),
                       login_backoff=LoginBackoff(failures=3, window=60, initial=2.0,
                                                  maximum=10)) as (ra, a), \
            running_opcua(tmp_path_factory.mktemp("b"), certificate=str(cert),
                          private_key=str(key), security=["sign"]) as (rb, b):
        _settle(ra)
        sessions_and_logins = {"endpoint": a.endpoint, "operations": [
            {"op": "open_sessions", "count": 999, "then": "drop", "stop_on_error": False},
            _read("tic1.Mode"),
            {"op": "session", "user": None, "operations": [_read("tic1.SP")]},
            {"op": "login", "user": WRONG, "count": 3},
            {"op": "login", "user": ALICE},            # refused unchecked: backoff
            {"op": "sleep", "seconds": 2.3},
            {"op": "login", "user": ALICE},
        ]}
        other_mode = {"endpoint": b.endpoint, "session": False, "server_certificate": str(cert),
                      "security": {"mode": "SignAndEncrypt", "policy": "Basic256Sha256"}}
        untrusted = {"endpoint": b.endpoint, "session": False,
                     "security": {"mode": "Sign", "policy": "Basic256Sha256"}}
        result = run_node_client({"clients": [sessions_and_logins, other_mode, untrusted]},
                                 timeout=240)
        t0 = time.monotonic()
        while len(a.guard.sessions) and time.monotonic() - t0 < 5:
            time.sleep(0.05)
        yield a, b, result


def test_999_sessions_then_a_drop_lock_nobody_out(attacks):
    a, _, result = attacks
    main = result["clients"][0]
    assert main["session"]["status"] == "Good"
    opened, read, other = main["results"][:3]
    assert opened["opened"] == 2 and opened["errors"] == {"BadTooManySessions": 997}
    assert [v["value"] for v in read["values"]] == [1]                  # SmcMode auto
    assert other["session"]["status"] == "Good"
    assert [v["value"] for v in other["results"][0]["values"]] == [1.0]
    assert len(a.guard.sessions) == 0                  # everything closed again


def test_failed_logins_earn_a_backoff(attacks):
    a, _, result = attacks
    wrong, blocked, _, after = result["clients"][0]["results"][3:7]
    assert [t["status"] for t in wrong["attempts"]] == ["BadUserAccessDenied"] * 3
    assert [t["status"] for t in blocked["attempts"]] == ["BadUserAccessDenied"]
    assert [t["status"] for t in after["attempts"]] == ["Good"]
    assert a.guard.logins.checks == 4                  # the blocked attempt hashed nothing


def test_refused_channels_get_their_status_codes(attacks):
    _, b, result = attacks
    other_mode, untrusted = result["clients"][1:]
    assert (other_mode["connect"]["status"], untrusted["connect"]["status"]) == (
        "BadSecurityModeRejected", "BadCertificateUntrusted"), (other_mode, untrusted)


def test_reads_stay_fast_while_four_node_clients_guess(tmp_path):
    """Four node-opcua clients guess alice's password (a slow scrypt entry, the backoff out
    of the way) while a fifth reads PV every 50 ms: the reads' p90 stays below 200 ms."""
    with running_opcua(tmp_path, login_backoff=LoginBackoff(failures=10 ** 6)) as (r, srv):
        slow_users(tmp_path)
        _settle(r)
        guesser = {"endpoint": srv.endpoint, "session": False, "timeout": 60,
                   "operations": [{"op": "login", "user": WRONG, "count": 6}]}
        reader = {"endpoint": srv.endpoint, "operations": [
            {"op": "sleep", "seconds": 1.0},
            *[op for _ in range(60) for op in (_read("tic1.PV"), {"op": "sleep",
                                                                  "seconds": 0.05})]]}
        result = run_node_client({"clients": [guesser] * 4 + [reader]}, timeout=240)
        checks = srv.guard.logins.checks
    attempts = [t for c in result["clients"][:4] for t in c["results"][0]["attempts"]]
    assert {t["status"] for t in attempts} == {"BadUserAccessDenied"} and checks >= 8
    reads = sorted(x["ms"] for x in result["clients"][4]["results"] if x["op"] == "read")
    assert len(reads) == 60
    assert reads[int(0.9 * len(reads))] < 200, reads
