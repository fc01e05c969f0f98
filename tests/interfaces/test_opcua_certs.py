"""The OPC UA server with signed and encrypted channels (Basic256Sha256) and certificate
users: a trusted client certificate writes as its user, an untrusted one only reads, a client
without security finds no endpoint, and a plain channel the server does not offer gets no
service. Real asyncua server and clients; the certificates are made for the test."""

from __future__ import annotations

import asyncio
import ipaddress
import socket
from dataclasses import dataclass
from pathlib import Path

import pytest

asyncua = pytest.importorskip("asyncua")
pytest.importorskip("cryptography")
from asyncua import Client, ua  # noqa: E402
from asyncua.crypto import cert_gen  # noqa: E402
from asyncua.crypto.security_policies import (  # noqa: E402
    SecurityPolicyBasic256Sha256, SecurityPolicyNone)
from asyncua.ua.ua_binary import nodeid_from_binary, struct_from_binary  # noqa: E402
from cryptography import x509  # noqa: E402
from cryptography.hazmat.primitives.serialization import Encoding  # noqa: E402
from cryptography.x509.oid import ExtendedKeyUsageOID  # noqa: E402

from runtime.opcua_server import OpcUaServer, PasswordFile  # noqa: E402
from tests.interfaces.helpers import free_port, running_rig, scan_link  # noqa: E402

NS = "urn:smc-runtime"
# OpcUaServer's default application URI; the server certificate names it
SERVER_URI = "urn:smc-runtime:server"
ENG_URI = "urn:smc-runtime:test:eng"
INTRUDER_URI = "urn:smc-runtime:test:intruder"
MODES = {"sign": ua.MessageSecurityMode.Sign,
         "sign_encrypt": ua.MessageSecurityMode.SignAndEncrypt}


@dataclass
class Pki:
    """Certificate (DER) and key (PEM) paths of the server and of two client applications."""
    server: Path
    server_key: Path
    eng: Path
    eng_key: Path
    intruder: Path
    intruder_key: Path


def _self_signed(d: Path, name: str, uri: str, use) -> tuple[Path, Path]:
    """A self-signed OPC UA application certificate (OPC 10000-6 6.2.2: the application URI
    in subjectAltName, key usage for signing and key encipherment, ``use`` as extended key
    usage), valid for 2 days, and its 2048-bit RSA key."""
    key = cert_gen.generate_private_key()
    names = [x509.UniformResourceIdentifier(uri), x509.DNSName("localhost"),
             x509.DNSName(socket.gethostname()), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    cert = cert_gen.generate_self_signed_app_certificate(
        key, name, {"organizationName": "smc-runtime tests"}, names, [use], days=2)
    cert_path, key_path = d / f"{name}.der", d / f"{name}.pem"
    cert_path.write_bytes(cert.public_bytes(Encoding.DER))
    key_path.write_bytes(cert_gen.dump_private_key_as_pem(key))
    return cert_path, key_path


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Pki:
    d = tmp_path_factory.mktemp("pki")
    return Pki(*_self_signed(d, "server", SERVER_URI, ExtendedKeyUsageOID.SERVER_AUTH),
               *_self_signed(d, "eng", ENG_URI, ExtendedKeyUsageOID.CLIENT_AUTH),
               *_self_signed(d, "intruder", INTRUDER_URI, ExtendedKeyUsageOID.CLIENT_AUTH))


@pytest.fixture(scope="module", params=sorted(MODES))
def server(request, pki, tmp_path_factory):
    """A rig and a server offering only ``request.param`` (one server per mode) that opens
    channels with untrusted certificates, read-only (``reject_untrusted=False``; the refusal
    is tested in test_opcua_trust.py)."""
    users = tmp_path_factory.mktemp("opcua-users") / "users"
    PasswordFile.set_entry(users, "alice", "correct horse")
    with running_rig() as r:
        srv = OpcUaServer(scan_link(r.executive, 0.05), host="127.0.0.1", port=free_port(),
                          users=users, certificate=str(pki.server),
                          private_key=str(pki.server_key), security=[request.param],
                          certificate_users={"eng": str(pki.eng)}, reject_untrusted=False)
        srv.start()
        try:
            yield r, srv, MODES[request.param]
        finally:
            srv.stop()


def run(coro):
    return asyncio.run(coro)


async def _secure_client(srv, mode, cert, key, uri, server_cert, timeout: float = 10.0):
    """A client whose secure channel is signed (and encrypted) with ``cert``/``key``;
    ``server_cert`` None: learn it from the server's endpoints (GetEndpoints, plain).
    ``timeout``: seconds the client waits for each answer."""
    c = Client(srv.endpoint, timeout=timeout)
    c.application_uri = uri
    await c.set_security(SecurityPolicyBasic256Sha256, str(cert), str(key),
                         server_certificate=None if server_cert is None else str(server_cert),
                         mode=mode)
    return c


def _sp(c, ns):
    return c.get_node(ua.NodeId("tic1.SP", ns))


async def _write_sp(c, ns, value: float) -> int:
    """Write tic1.SP; 0 when Good, else the refusal's status code."""
    try:
        await _sp(c, ns).write_value(ua.DataValue(ua.Variant(value, ua.VariantType.Double)))
        return 0
    except ua.UaStatusCodeError as exc:
        return exc.code


def test_trusted_certificate_writes_the_set_point(server, pki):
    r, srv, mode = server
    before = len(r.executive.command_log)

    async def go():
        c = await _secure_client(srv, mode, pki.eng, pki.eng_key, ENG_URI, pki.server)
        async with c:
            channel = (c.security_policy.URI, c.security_policy.Mode)
            ns = await c.get_namespace_index(NS)
            code = await _write_sp(c, ns, 1.5)
            # the write is answered after the scan applied it
            applied, entry = r.block.sp_target, r.executive.command_log[-1]
            restore = await _write_sp(c, ns, 1.0)
            return channel, code, applied, entry, restore
    channel, code, applied, entry, restore = run(go())
    assert channel == (SecurityPolicyBasic256Sha256.URI, mode)
    assert code == 0 and restore == 0
    assert applied == 1.5
    assert (entry["source"], entry["action"], entry["value"], entry["ok"]) == \
        ("opcua:eng", "sp", 1.5, True)
    assert len(r.executive.command_log) == before + 2
    assert r.block.sp_target == 1.0


def test_untrusted_certificate_reads_but_may_not_write(server, pki):
    r, srv, mode = server
    before = len(r.executive.command_log)

    async def go():
        c = await _secure_client(srv, mode, pki.intruder, pki.intruder_key, INTRUDER_URI,
                                 pki.server)
        async with c:
            ns = await c.get_namespace_index(NS)
            sp = await _sp(c, ns).read_value()
            loop_mode = await c.get_node(ua.NodeId("tic1.Mode", ns)).read_value()
            return sp, loop_mode, await _write_sp(c, ns, 2.0)
    sp, loop_mode, code = run(go())
    assert sp == r.block.sp_target == 1.0 and loop_mode == 1     # SmcMode auto
    assert code == ua.StatusCodes.BadUserAccessDenied
    assert len(r.executive.command_log) == before       # nothing reached the loop


def test_trusted_identity_token_on_an_untrusted_channel(server, pki):
    """The certificate user can also be an X509 identity token (signed with its key over
    the server's certificate and nonce), whatever certificate the channel uses; an untrusted
    X509 token gives an anonymous, read-only session (the server allows anonymous)."""
    r, srv, mode = server

    async def go(user_cert, user_key):
        c = await _secure_client(srv, mode, pki.intruder, pki.intruder_key, INTRUDER_URI,
                                 pki.server)
        await c.load_client_certificate(str(user_cert))
        await c.load_private_key(user_key)
        async with c:
            ns = await c.get_namespace_index(NS)
            code = await _write_sp(c, ns, 1.25)
            entry = r.executive.command_log[-1] if r.executive.command_log else None
            if code == 0:
                await _write_sp(c, ns, 1.0)
            return code, entry
    code, entry = run(go(pki.eng, pki.eng_key))
    assert code == 0
    assert (entry["source"], entry["value"], entry["ok"]) == ("opcua:eng", 1.25, True)
    before = len(r.executive.command_log)
    code, _ = run(go(pki.intruder, pki.intruder_key))
    assert code == ua.StatusCodes.BadUserAccessDenied
    assert len(r.executive.command_log) == before and r.block.sp_target == 1.0


def test_server_certificate_is_learnt_from_the_endpoints(server, pki):
    """A client that does not know the server's certificate fetches it with GetEndpoints on
    a plain channel (discovery stays open), then connects securely with it."""
    _, srv, mode = server

    async def go():
        c = await _secure_client(srv, mode, pki.eng, pki.eng_key, ENG_URI, None)
        async with c:
            ns = await c.get_namespace_index(NS)
            return c.security_policy.peer_certificate, await _sp(c, ns).read_value()
    peer, sp = run(go())
    assert peer == pki.server.read_bytes() and sp == 1.0


def test_client_without_security_finds_no_endpoint(server):
    """The server advertises only the configured mode; asyncua's client, asked for no
    security, opens the plain channel, creates a session and then finds no endpoint."""
    _, srv, mode = server

    async def endpoints():
        c = Client(srv.endpoint, timeout=10)
        return await c.connect_and_get_server_endpoints()
    eps = run(endpoints())
    assert [(e.SecurityPolicyUri, e.SecurityMode) for e in eps] == \
        [(SecurityPolicyBasic256Sha256.URI, mode)]
    assert {t.TokenType for t in eps[0].UserIdentityTokens} == {
        ua.UserTokenType.Anonymous, ua.UserTokenType.UserName, ua.UserTokenType.Certificate}

    with pytest.raises(ua.UaError) as exc:
        run(Client(srv.endpoint, timeout=10).connect())
    assert str(exc.value) == (f"No matching endpoints: {ua.MessageSecurityMode.None_}, "
                              f"{SecurityPolicyNone.URI}")


async def channel_refusal(c: Client) -> str | None:
    """Open ``c``'s secure channel (``c`` set up, not connected): the status code name of the
    server's refusal as the client received it, a ServiceFault in the OpenSecureChannel
    response or an ERR message; ``None`` when the channel opened. (asyncua's client itself
    cannot read a ServiceFault there: it fails on the missing channel parameters.)"""
    await c.connect_socket()
    conn = c.uaclient.protocol._connection
    receive, seen = conn.receive_from_header_and_body, []

    def spy(header, body):
        msg = receive(header, body)
        if isinstance(msg, ua.ErrorMessage):
            seen.append(ua.StatusCode(msg.Error.value).name)
        elif isinstance(msg, ua.Message) and header.MessageType == ua.MessageType.SecureOpen:
            data = msg.body()
            if nodeid_from_binary(data) == ua.NodeId(ua.ObjectIds.ServiceFault_Encoding_DefaultBinary):
                seen.append(struct_from_binary(ua.ResponseHeader, data).ServiceResult.name)
        return msg
    conn.receive_from_header_and_body = spy
    try:
        await c.send_hello()
        await c.open_secure_channel()
    except Exception:
        pass
    finally:
        c.uaclient.disconnect_socket()
    return seen[0] if seen else None


def test_the_other_mode_is_refused(server, pki):
    """A client asking for the security mode the server does not offer is answered with
    BadSecurityModeRejected (a ServiceFault secured as the request was) and the connection
    closed (asyncua's server alone logs it and never answers)."""
    r, srv, mode = server
    other = (ua.MessageSecurityMode.SignAndEncrypt if mode == ua.MessageSecurityMode.Sign
             else ua.MessageSecurityMode.Sign)
    before = len(r.executive.command_log)

    async def go():
        c = await _secure_client(srv, other, pki.eng, pki.eng_key, ENG_URI, pki.server,
                                 timeout=3.0)
        return await channel_refusal(c)
    assert run(go()) == "BadSecurityModeRejected"
    assert len(r.executive.command_log) == before


class _IgnoresEndpoints(Client):
    """A client that carries on over a plain channel although no endpoint offers it (as a
    client of another stack, or a hostile one, may): asyncua's own check is skipped."""

    async def create_session(self):
        try:
            return await super().create_session()
        except ua.UaError as exc:
            if not str(exc).startswith("No matching endpoints"):
                raise
            return None


def test_plain_channel_not_offered_gets_no_service(server, pki):
    """Only sign (or sign_encrypt) is configured: a plain channel still opens (discovery) and
    an anonymous session activates, but may neither read nor write; a password user is
    refused at ActivateSession (BadSecurityModeInsufficient) before the password is hashed."""
    r, srv, mode = server
    before = len(r.executive.command_log)

    async def namespace_index():
        c = await _secure_client(srv, mode, pki.eng, pki.eng_key, ENG_URI, pki.server)
        async with c:
            return await c.get_namespace_index(NS)

    async def go(ns, user=None, password=None):
        c = _IgnoresEndpoints(srv.endpoint, timeout=10)
        if user:
            c.set_user(user)
            c.set_password(password)
        codes = {}
        async with c:
            assert (c.security_policy.URI, c.security_policy.Mode) == \
                (SecurityPolicyNone.URI, ua.MessageSecurityMode.None_)
            try:
                await _sp(c, ns).read_value()
                codes["read"] = 0
            except ua.UaStatusCodeError as exc:
                codes["read"] = exc.code
            codes["write"] = await _write_sp(c, ns, 2.5)
        return codes
    ns = run(namespace_index())
    anonymous = run(go(ns))
    checks = srv.guard.logins.checks
    with pytest.raises(ua.UaStatusCodeError) as exc:
        run(go(ns, "alice", "correct horse"))
    refused = {"read": ua.StatusCodes.BadUserAccessDenied,
               "write": ua.StatusCodes.BadUserAccessDenied}
    assert anonymous == refused
    assert exc.value.code == ua.StatusCodes.BadSecurityModeInsufficient
    assert srv.guard.logins.checks == checks          # nothing hashed
    assert len(r.executive.command_log) == before and r.block.sp_target == 1.0
