"""OPC UA logins (runtime/opcua_logins.py): one hash of the same parameters for unknown and
known users, the per-address backoff, the check off the server's event loop (a well-behaved
client's reads stay fast while four clients guess passwords in another process), and nothing
of a password in any log."""

from __future__ import annotations

import asyncio
import base64
import hashlib
import logging
import os
import secrets
import subprocess
import sys
import textwrap
import time

import pytest

from runtime import opcua_logins
from runtime.opcua_logins import LoginBackoff, PasswordFile, hash_password

asyncua = pytest.importorskip("asyncua")
from asyncua import Client, ua  # noqa: E402

from tests.interfaces.helpers import running_opcua  # noqa: E402

NS = "urn:smc-runtime"


def run(coro):
    return asyncio.run(coro)


# ------------------------------------------------------------------------- pure parts
def test_unknown_and_known_users_cost_one_hash_of_the_same_parameters(tmp_path, monkeypatch):
    """The issue measured 200 ms for an unknown user (hash + verify) and 104 ms for a known
    one: now each check computes exactly one hash, with the parameters of the file's
    entries."""
    f = tmp_path / "users"
    PasswordFile.set_entry(f, "alice", "pw", scheme="pbkdf2_sha256")
    PasswordFile.set_entry(f, "bob", "pw2", scheme="pbkdf2_sha256")
    PasswordFile.set_entry(f, "carol", "pw3")                     # one scrypt entry
    pf = PasswordFile(f)
    calls = []
    real = hashlib.pbkdf2_hmac

    def counting(name, pw, salt, iterations, dklen=None):
        calls.append((name, len(salt), iterations, dklen))
        return real(name, pw, salt, iterations, dklen)
    monkeypatch.setattr(opcua_logins.hashlib, "pbkdf2_hmac", counting)
    monkeypatch.setattr(opcua_logins.hashlib, "scrypt",
                        lambda *a, **k: pytest.fail("scrypt for a pbkdf2 file"))
    assert pf.check("alice", "pw") and not pf.check("alice", "wrong")
    known = calls[:]
    calls.clear()
    assert not pf.check("mallory", "pw")
    assert calls == known[:1] == [("sha256", 16, 600_000, 32)]


def test_backoff_grows_and_is_forgiven():
    now = [0.0]
    b = LoginBackoff(failures=3, window=60.0, initial=1.0, maximum=8.0, clock=lambda: now[0])
    assert b.failed("10.0.0.1") == 0 and b.failed("10.0.0.1") == 0
    assert b.blocked("10.0.0.1") == 0
    assert b.failed("10.0.0.1") == 1.0                   # the third within the window
    assert b.blocked("10.0.0.1") == 1.0 and b.blocked("10.0.0.2") == 0
    lengths = []
    for _ in range(5):                                   # one failure after each backoff
        now[0] += b.blocked("10.0.0.1")
        lengths.append(b.failed("10.0.0.1"))
    assert lengths == [2.0, 4.0, 8.0, 8.0, 8.0]          # doubled, capped at maximum
    now[0] += 8.0 + 8.5                                  # no failure for longer than maximum
    assert [b.failed("10.0.0.1") for _ in range(3)] == [0, 0, 1.0]
    b.succeeded("10.0.0.1")
    assert b.blocked("10.0.0.1") == 0 and b.failed("10.0.0.1") == 0
    now[0] += 100.0                                      # failures older than the window
    assert b.failed("10.0.0.1") == 0 and b.failed("10.0.0.1") == 0


# ------------------------------------------------------------------------- a server
def _scrypt_entry(password: str, n: int) -> str:
    """A scrypt entry with cost ``n`` (the tests' slow hash)."""
    salt = secrets.token_bytes(16)
    h = hashlib.scrypt(password.encode(), salt=salt, n=n, r=8, p=1, dklen=32,
                       maxmem=256 * 1024 * 1024)
    return (f"scrypt${n}$8$1${base64.b64encode(salt).decode()}$"
            f"{base64.b64encode(h).decode()}")


def slow_users(directory) -> None:
    """Make alice's entry in ``directory``'s users file (:func:`running_opcua`'s) cost 4 x
    the default (scrypt N = 2^16): a check on the event loop stalls every client for a few
    hundred ms. The server reloads the file at its next check."""
    f = directory / "users"
    f.write_text(f"alice:{_scrypt_entry('correct horse', 2 ** 16)}\n")
    os.chmod(f, 0o600)


async def _login(srv, user, password) -> int:
    """0 when the session activates, else the refusal's status code."""
    c = Client(srv.endpoint, timeout=20)
    c.set_user(user)
    c.set_password(password)
    try:
        await c.connect()
    except ua.UaStatusCodeError as exc:
        return exc.code
    await c.disconnect()
    return 0


_GUESSER = textwrap.dedent("""
    import asyncio, sys, time
    from asyncua import Client, ua

    async def guess(i, until):
        n = 0
        while time.monotonic() < until:
            c = Client(sys.argv[1], timeout=30)
            c.set_user("alice" if i % 2 else f"nobody{i}")
            c.set_password(f"guess{n}")
            try:
                await c.connect()
                await c.disconnect()
            except ua.UaStatusCodeError:
                pass
            n += 1
        return n

    async def main():
        until = time.monotonic() + float(sys.argv[2])
        print(sum(await asyncio.gather(*(guess(i, until) for i in range(4)))))
    asyncio.run(main())
""")


def test_reads_stay_fast_while_four_clients_guess_passwords(tmp_path):
    """Four clients (another process) guess passwords as fast as the server answers, with
    the backoff out of the way; a well-behaved anonymous client's reads meanwhile stay far
    below the 833 ms the issue measured (p90 < 200 ms; on the event loop each slow check
    alone stalls it for about 0.3 s)."""
    with running_opcua(tmp_path, login_backoff=LoginBackoff(failures=10 ** 6)) as (_, srv):
        slow_users(tmp_path)

        async def go():
            c = Client(srv.endpoint, timeout=20)
            async with c:
                ns = await c.get_namespace_index(NS)
                pv = c.get_node(ua.NodeId("tic1.PV", ns))
                guessers = await asyncio.create_subprocess_exec(
                    sys.executable, "-c", _GUESSER, srv.endpoint, "6",
                    stdout=asyncio.subprocess.PIPE)
                checks0 = srv.guard.logins.checks
                while srv.guard.logins.checks == checks0:     # guessing has started
                    await asyncio.sleep(0.05)
                latencies = []
                t_end = time.monotonic() + 4.0
                while time.monotonic() < t_end:
                    t0 = time.perf_counter()
                    await pv.read_value()
                    latencies.append(time.perf_counter() - t0)
                    await asyncio.sleep(0.02)
                checks = srv.guard.logins.checks - checks0
                out, _ = await guessers.communicate()
            return sorted(latencies), checks, int(out)
        latencies, checks, guesses = run(go())
    p90 = latencies[int(0.9 * len(latencies))]
    assert guesses >= 8 and checks >= 8               # the guessing kept the hash busy
    assert p90 < 0.2, f"read p90 {p90 * 1e3:.0f} ms during guessing"


def test_backoff_refuses_unchecked_and_logs_no_password(tmp_path, caplog):
    """Three failed logins from 127.0.0.1: the fourth, even with the right password, is
    refused without a hash, logged once with the address and user; after the backoff the
    right password logs in. No log record of the server holds a password."""
    backoff = LoginBackoff(failures=3, window=60, initial=1.5, maximum=10)
    with running_opcua(tmp_path, login_backoff=backoff) as (_, srv):
        logins = srv.guard.logins
        caplog.set_level(logging.DEBUG)
        codes = [run(_login(srv, "alice", f"wrong{i}")) for i in range(3)]
        checks = logins.checks
        t0 = time.monotonic()
        blocked = run(_login(srv, "alice", "correct horse"))
        unchecked = logins.checks == checks
        blocked_unknown = run(_login(srv, "eve", "eve's guess"))
        while time.monotonic() - t0 < 1.6:
            time.sleep(0.05)
        after = run(_login(srv, "alice", "correct horse"))
    denied = ua.StatusCodes.BadUserAccessDenied
    assert codes == [denied] * 3 and blocked == denied and blocked_unknown == denied
    assert unchecked and logins.checks == checks + 1
    assert after == 0
    server_records = [r for r in caplog.records if not r.name.startswith("asyncua.client")]
    backoffs = [r.getMessage() for r in server_records if "refused unchecked for" in r.getMessage()]
    assert backoffs == ["OPC UA: failed logins from 127.0.0.1 (last as user 'alice'): its "
                        "logins are refused unchecked for 1.5 s"]
    for r in server_records:
        text = r.getMessage() + (str(r.exc_info) if r.exc_info else "")
        for secret in ("correct horse", "wrong0", "wrong1", "wrong2", "eve's guess"):
            assert secret not in text, (r.name, text)


def test_existing_password_file_keeps_its_mode_and_group(tmp_path):
    """deploy.md installs the file root:smcrt 0640, then adds users with the helper: the
    helper must keep the group and mode (a 0600 root file is unreadable by the service)."""
    f = tmp_path / "users"
    f.write_text("# users\n")
    groups = [g for g in os.getgroups() if g != os.getgid()]
    gid = groups[0] if groups else os.getgid()
    if os.geteuid() == 0:
        gid = 4242                                     # root may give any group
    os.chown(f, -1, gid)
    os.chmod(f, 0o640)
    out = subprocess.run([sys.executable, "-m", "runtime.opcua_server", "passwd", str(f),
                          "dave", "--password-stdin"], input="s3cret\n", capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    st = os.stat(f)
    assert (oct(st.st_mode & 0o777), st.st_gid) == ("0o640", gid)
    assert PasswordFile(f).check("dave", "s3cret")
    assert not list(tmp_path.glob("*.tmp"))
    with pytest.raises(ValueError, match="no group"):
        PasswordFile.set_entry(f, "erin", "x", group="no-such-group-smcrt")
    assert hash_password("x").startswith("scrypt$16384$8$1$")
