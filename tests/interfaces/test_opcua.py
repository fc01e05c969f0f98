"""The OPC UA server with an asyncua client: reads, authenticated writes through the command
path, refused anonymous and out-of-range writes, and the password file."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys

import pytest

asyncua = pytest.importorskip("asyncua")
from asyncua import Client, ua  # noqa: E402

from runtime.opcua_server import PasswordFile, hash_password, verify_password  # noqa: E402
from tests.interfaces.helpers import running_opcua  # noqa: E402

NS = "urn:smc-runtime"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running_opcua(tmp_path_factory.mktemp("opcua")) as (r, srv):
        yield r, srv


def run(coro):
    return asyncio.run(coro)


async def _session(srv, user=None, password=None):
    c = Client(srv.endpoint, timeout=10)
    if user:
        c.set_user(user)
        c.set_password(password)
    await c.connect()
    ns = await c.get_namespace_index(NS)
    return c, ns


def node(c, ns, nid):
    return c.get_node(ua.NodeId(nid, ns))


async def _write(c, ns, nid, value, vtype):
    await node(c, ns, nid).write_value(ua.DataValue(ua.Variant(value, vtype)))


async def _wait_value(n, want, tries=200):
    for _ in range(tries):
        v = await n.read_value()
        if v == want:
            return v
        await asyncio.sleep(0.02)
    return v


def test_reads_every_tag(server):
    r, srv = server

    async def go():
        c, ns = await _session(srv)
        async with c:
            uris = {e.Server.ApplicationUri for e in await c.get_endpoints()}
            assert uris == {"urn:smc-runtime:server"}        # application_uri's default
            # wait for a snapshot with scans in it
            scans = node(c, ns, "Scan.Scans")
            for _ in range(200):
                if await scans.read_value() > 0:
                    break
                await asyncio.sleep(0.02)
            loop_obj = node(c, ns, "tic1")
            values = {}
            for child in await loop_obj.get_children():
                name = (await child.read_browse_name()).Name
                if await child.read_node_class() == ua.NodeClass.Variable:
                    values[name] = await child.read_value()
                else:
                    for sub in await child.get_children():
                        values[f"{name}.{(await sub.read_browse_name()).Name}"] = \
                            await sub.read_value()
            scan = {(await ch.read_browse_name()).Name: await ch.read_value()
                    for ch in await node(c, ns, "Scan").get_children()}
            return values, scan
    values, scan = run(go())
    expected = {"SP", "WorkingSP", "PV", "OP", "Mode", "Quality", "Limited", "Fallback",
                "Tracking", "WatchdogTripped", "AwaitingPV", "Alarms", "Law", "SPLow", "SPHigh", "OPLow",
                "OPHigh", "TuningJSON", "Tuning.lam", "Tuning.kd", "Tuning.delta"}
    assert expected <= set(values)
    assert values["SP"] == 1.0 and values["Mode"] == 1 and values["Quality"] == "good"   # SmcMode auto
    assert values["AwaitingPV"] is False
    assert values["Law"] == "imsmc" and values["Tuning.lam"] == 0.1
    assert (values["SPLow"], values["SPHigh"], values["OPLow"], values["OPHigh"]) == \
        (-5.0, 5.0, -2.0, 3.0)
    assert -2.0 <= values["OP"] <= 3.0 and isinstance(values["Alarms"], list)
    assert set(scan) == {"Period", "Time", "Scans", "Overruns", "SkippedPeriods",
                         "WatchdogTrips", "MaxLatencyUs", "CommandsLogged"}
    assert scan["Period"] == 0.01 and scan["Scans"] > 0


def test_authenticated_set_point_is_applied_by_the_scan(server):
    r, srv = server
    before = len(r.executive.command_log)

    async def go():
        c, ns = await _session(srv, "alice", "correct horse")
        async with c:
            await _write(c, ns, "tic1.SP", 1.75, ua.VariantType.Double)
            # the write returns after the scan applied it: the log already has it
            entry = r.executive.command_log[-1]
            readback = await _wait_value(node(c, ns, "tic1.SP"), 1.75)
            await _write(c, ns, "tic1.SP", 1.0, ua.VariantType.Double)
            return entry, readback
    entry, readback = run(go())
    assert entry["source"] == "opcua:alice" and entry["action"] == "sp"
    assert entry["value"] == 1.75 and entry["ok"] is True
    assert readback == 1.75
    assert len(r.executive.command_log) == before + 2


def test_anonymous_writes_are_refused(server):
    r, srv = server
    before = len(r.executive.command_log)

    async def go():
        c, ns = await _session(srv)
        async with c:
            with pytest.raises(ua.UaStatusCodeError) as exc:
                await _write(c, ns, "tic1.SP", 2.0, ua.VariantType.Double)
            return exc.value
    err = run(go())
    assert err.code == ua.StatusCodes.BadUserAccessDenied
    assert len(r.executive.command_log) == before       # nothing reached the loop


def test_a_viewer_reads_and_may_not_write(server):
    """A user of the role ``viewer`` (``name:hash:viewer``, the web faceplate's roles) gets
    the anonymous rights: reads, no Write and no Call."""
    r, srv = server
    PasswordFile.set_entry(srv.users.path, "victor", "viewer pw", role="viewer")
    before = len(r.executive.command_log)

    async def go():
        c, ns = await _session(srv, "victor", "viewer pw")
        async with c:
            sp = await node(c, ns, "tic1.SP").read_value()
            with pytest.raises(ua.UaStatusCodeError) as exc:
                await _write(c, ns, "tic1.SP", 2.0, ua.VariantType.Double)
            return sp, exc.value
    sp, err = run(go())
    assert isinstance(sp, float)
    assert err.code == ua.StatusCodes.BadUserAccessDenied
    assert len(r.executive.command_log) == before


def test_out_of_range_and_state_refusals(server):
    r, srv = server

    async def go():
        c, ns = await _session(srv, "alice", "correct horse")
        codes = {}
        async with c:
            for label, nid, v, vt in [
                    ("sp_high", "tic1.SP", 99.0, ua.VariantType.Double),
                    ("sp_nan", "tic1.SP", float("nan"), ua.VariantType.Double),
                    ("mode", "tic1.Mode", "turbo", ua.VariantType.String),
                    ("op_in_auto", "tic1.OP", 0.5, ua.VariantType.Double),
                    ("type", "tic1.SP", "high", ua.VariantType.String),
                    ("readonly", "tic1.PV", 1.0, ua.VariantType.Double)]:
                try:
                    await _write(c, ns, nid, v, vt)
                    codes[label] = 0
                except ua.UaStatusCodeError as exc:
                    codes[label] = exc.code
        return codes
    sp_before = r.block.sp_target
    codes = run(go())
    assert codes["sp_high"] == ua.StatusCodes.BadOutOfRange
    assert codes["sp_nan"] == ua.StatusCodes.BadOutOfRange
    assert codes["mode"] == ua.StatusCodes.BadOutOfRange
    assert codes["op_in_auto"] == ua.StatusCodes.BadInvalidState
    assert codes["type"] == ua.StatusCodes.BadTypeMismatch
    assert codes["readonly"] == ua.StatusCodes.BadNotWritable
    assert r.block.sp_target == sp_before and r.block.mode.value == "auto"
    refused = [e for e in r.executive.command_log if not e["ok"]]
    assert {e["value"] for e in refused if e["action"] == "sp"} >= {99.0}
    assert all(e["source"] == "opcua:alice" for e in refused)


def test_wrong_password_is_refused(server):
    _, srv = server
    with pytest.raises(ua.UaStatusCodeError) as exc:
        run(_session(srv, "alice", "wrong"))
    assert exc.value.code == ua.StatusCodes.BadUserAccessDenied


def test_password_hashes(tmp_path):
    for scheme in ("scrypt", "pbkdf2_sha256"):
        e = hash_password("s3cret", scheme)
        assert e.startswith(scheme + "$") and "s3cret" not in e
        assert verify_password("s3cret", e) and not verify_password("s3cret!", e)
    assert hash_password("x") != hash_password("x")          # salted
    assert not verify_password("x", "md5$abc")
    with pytest.raises(ValueError, match="scheme"):
        hash_password("x", "md5")
    f = tmp_path / "users"
    PasswordFile.set_entry(f, "bob", "pw1")
    PasswordFile.set_entry(f, "bob", "pw2")                   # replaced, not duplicated
    assert oct(os.stat(f).st_mode & 0o777) == "0o600"
    pf = PasswordFile(f)
    assert pf.check("bob", "pw2") and not pf.check("bob", "pw1") and not pf.check("eve", "pw2")
    os.chmod(f, 0o644)
    with pytest.raises(PermissionError, match="world-readable"):
        PasswordFile(f)


def test_passwd_helper_needs_no_smcrt(tmp_path):
    f = tmp_path / "users"
    out = subprocess.run([sys.executable, "-m", "runtime.opcua_server", "passwd", str(f),
                          "carol", "--password-stdin", "--scheme", "pbkdf2_sha256"],
                         input="hunter2\n", capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert PasswordFile(f).check("carol", "hunter2")
