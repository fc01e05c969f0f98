"""OPC UA secure channels refused with a status code (runtime/opcua_stack.py) and the trust
list of client certificates (runtime/opcua_trust.py): a policy not offered gets an ERR
message BadSecurityPolicyRejected (raw socket), an untrusted certificate BadCertificateUntrusted
and is kept in rejected/, from where moving it to trusted/ lets it in without a restart;
certificate users are trusted implicitly; the trust_list and limits settings are checked with
their positions."""

from __future__ import annotations

import asyncio
import datetime as dt
import shutil
import socket

import pytest

asyncua = pytest.importorskip("asyncua")
pytest.importorskip("cryptography")
from asyncua import ua  # noqa: E402
from asyncua.crypto import cert_gen  # noqa: E402
from asyncua.ua.ua_binary import (  # noqa: E402
    header_from_binary, header_to_binary, struct_from_binary, struct_to_binary, uatcp_to_binary)
from asyncua.common.utils import Buffer  # noqa: E402
from cryptography import x509  # noqa: E402
from cryptography.hazmat.primitives import hashes  # noqa: E402
from cryptography.hazmat.primitives.serialization import Encoding  # noqa: E402
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID  # noqa: E402

from runtime.config.build import interfaces_schema  # noqa: E402
from runtime.config.loader import ConfigError  # noqa: E402
from runtime.config.validate import load_config  # noqa: E402
from runtime.opcua_trust import TrustList, thumbprint  # noqa: E402
from tests.interfaces.helpers import running_opcua  # noqa: E402
from tests.interfaces.test_config import _config  # noqa: E402
from tests.interfaces.test_opcua_certs import (  # noqa: E402
    ENG_URI, NS, SERVER_URI, _secure_client, _self_signed, _sp, _write_sp, channel_refusal)

FRIEND_URI = "urn:smc-runtime:test:friend"
INTRUDER_URI = "urn:smc-runtime:test:intruder"
SIGN = ua.MessageSecurityMode.Sign


def run(coro):
    return asyncio.run(coro)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    certs = {name: _self_signed(d, name, uri, use) for name, uri, use in [
        ("server", SERVER_URI, ExtendedKeyUsageOID.SERVER_AUTH),
        ("eng", ENG_URI, ExtendedKeyUsageOID.CLIENT_AUTH),
        ("friend", FRIEND_URI, ExtendedKeyUsageOID.CLIENT_AUTH),
        ("intruder", INTRUDER_URI, ExtendedKeyUsageOID.CLIENT_AUTH)]}
    trusted, rejected = d / "trusted", d / "rejected"
    trusted.mkdir()
    rejected.mkdir()
    der = certs["friend"][0].read_bytes()
    pem = x509.load_der_x509_certificate(der).public_bytes(Encoding.PEM)
    (trusted / "friend.pem").write_bytes(pem)                       # PEM is read too
    return certs, trusted, rejected


@pytest.fixture(scope="module")
def server(pki, tmp_path_factory):
    """A server offering sign only, with a trust list and the default reject_untrusted."""
    certs, trusted, rejected = pki
    with running_opcua(tmp_path_factory.mktemp("opcua"), certificate=str(certs["server"][0]),
                       private_key=str(certs["server"][1]), security=["sign"],
                       certificate_users={"eng": str(certs["eng"][0])}, trusted=str(trusted),
                       rejected=str(rejected)) as (r, srv):
        yield r, srv


async def _client(srv, certs, name, uri, timeout=10.0):
    cert, key = certs[name]
    return await _secure_client(srv, SIGN, cert, key, uri, certs["server"][0], timeout=timeout)


def test_a_policy_not_offered_gets_bad_security_policy_rejected(server):
    """Raw socket: Hello, then an OpenSecureChannel for Basic128Rsa15, which the server does
    not offer (nor can it decrypt the request): an ERR message with BadSecurityPolicyRejected
    comes back and the server closes the connection (asyncua alone logs and stays silent)."""
    _, srv = server
    with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as s:
        s.sendall(uatcp_to_binary(ua.MessageType.Hello, ua.Hello(EndpointUrl=srv.endpoint)))
        ack = _receive(s)
        assert ack[0] == ua.MessageType.Acknowledge
        algo = ua.AsymmetricAlgorithmHeader()
        algo.SecurityPolicyURI = "http://opcfoundation.org/UA/SecurityPolicy#Basic128Rsa15"
        body = struct_to_binary(algo) + bytes(64)
        hdr = ua.Header(ua.MessageType.SecureOpen, ua.ChunkType.Single, 0)
        hdr.body_size = len(body)
        s.sendall(header_to_binary(hdr) + body)
        kind, payload = _receive(s)
        assert kind == ua.MessageType.Error
        err = struct_from_binary(ua.ErrorMessage, Buffer(payload))
        assert ua.StatusCode(err.Error.value).name == "BadSecurityPolicyRejected"
        assert "Basic128Rsa15" in err.Reason
        assert s.recv(1) == b""                          # closed by the server


def _receive(s: socket.socket) -> tuple[bytes, bytes]:
    """One OPC UA TCP message: (message type, body)."""
    data = b""
    while len(data) < 8:
        data += s.recv(8 - len(data))
    hdr = header_from_binary(Buffer(data))
    body = b""
    while len(body) < hdr.body_size:
        body += s.recv(hdr.body_size - len(body))
    return hdr.MessageType, body


def test_certificate_user_and_trusted_folder_are_let_in(server, pki):
    r, srv = server
    certs, _, _ = pki

    async def go(name, uri, value):
        c = await _client(srv, certs, name, uri)
        async with c:
            ns = await c.get_namespace_index(NS)
            return await _sp(c, ns).read_value(), await _write_sp(c, ns, value)
    assert run(go("eng", ENG_URI, 1.0)) == (1.0, 0)                # implicitly trusted
    assert r.executive.command_log[-1]["source"] == "opcua:eng"
    sp, code = run(go("friend", FRIEND_URI, 2.0))                   # trusted, no user
    assert sp == 1.0 and code == ua.StatusCodes.BadUserAccessDenied


def test_untrusted_certificate_is_refused_kept_and_trusted_once_moved(server, pki):
    _, srv = server
    certs, trusted, rejected = pki
    der = certs["intruder"][0].read_bytes()

    async def refusal():
        return await channel_refusal(await _client(srv, certs, "intruder", INTRUDER_URI,
                                                   timeout=3.0))

    async def attempt():
        c = await _client(srv, certs, "intruder", INTRUDER_URI)
        async with c:
            ns = await c.get_namespace_index(NS)
            return await _sp(c, ns).read_value()
    assert [run(refusal()) for _ in range(2)] == ["BadCertificateUntrusted"] * 2
    kept = list(rejected.iterdir())
    assert [p.name for p in kept] == [f"intruder [{thumbprint(der)}].der"]   # once
    assert kept[0].read_bytes() == der
    shutil.move(kept[0], trusted / kept[0].name)                    # the administrator
    assert run(attempt()) == 1.0                                    # no restart needed


def test_trust_list_checks(tmp_path, pki):
    certs, _, _ = pki
    key = cert_gen.generate_private_key()
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "old/one")])
    now = dt.datetime.now(dt.timezone.utc)
    expired = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
               .public_key(key.public_key()).serial_number(1)
               .not_valid_before(now - dt.timedelta(days=10))
               .not_valid_after(now - dt.timedelta(days=1))
               .sign(key, hashes.SHA256()).public_bytes(Encoding.DER))
    eng, friend = (certs[n][0].read_bytes() for n in ("eng", "friend"))
    trusted, rejected = tmp_path / "t", tmp_path / "r"
    trusted.mkdir()
    rejected.mkdir()
    bundle = b"".join(x509.load_der_x509_certificate(d).public_bytes(Encoding.PEM)
                      for d in (expired, friend))
    (trusted / "bundle.pem").write_bytes(bundle)
    (trusted / "notes.txt").write_text("ignored")
    (trusted / "broken.der").write_bytes(b"not a certificate")       # logged, skipped
    tl = TrustList(trusted, rejected, implicit=[eng], max_rejected=1)
    assert tl.check(friend) is None and tl.check(eng) is None
    assert tl.check(expired) == "BadCertificateTimeInvalid"
    assert tl.check(b"junk") == tl.check(None) == "BadCertificateInvalid"
    intruder = certs["intruder"][0].read_bytes()
    assert tl.check(intruder) == "BadCertificateUntrusted"
    assert tl.reject(intruder).name == f"intruder [{thumbprint(intruder)}].der"
    assert tl.reject(expired) is None                               # max_rejected reached
    assert TrustList(None, None).check(friend) == "BadCertificateUntrusted"
    with pytest.raises(FileNotFoundError, match="does not exist"):
        TrustList(tmp_path / "nowhere")


def test_settings_are_checked_with_their_positions(tmp_path):
    p = _config(tmp_path, "  opcua:\n    trust_list: {trusted: pki/trusted}\n")
    with pytest.raises(ConfigError, match=r"interfaces\.opcua\.trust_list: trust_list is for "
                                          r"sign/sign_encrypt"):
        interfaces_schema(load_config(p))
    p = _config(tmp_path, "  opcua:\n    limits: {max_sesions: 3, min_session_timeout: 900}\n")
    with pytest.raises(ConfigError) as exc:
        interfaces_schema(load_config(p))
    text = str(exc.value)
    assert "interfaces.opcua.limits.max_sesions" in text and f"{p}:" in text
    p = _config(tmp_path, "  opcua:\n    limits: {min_session_timeout: 900}\n")
    with pytest.raises(ConfigError, match=r"limits\.min_session_timeout: min_session_timeout "
                                          r"900\.0 s is above max_session_timeout"):
        interfaces_schema(load_config(p))
