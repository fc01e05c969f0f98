"""asyncua's server with what it leaves open closed, by subclassing (site-packages untouched).

:class:`GuardedServer` is an ``asyncua.Server`` whose connections are served by
:class:`_Processor` (a ``UaProcessor``) and whose sessions are :class:`_Session` (an
``InternalSession``); :class:`Guard` holds what they enforce:

* **Secure channels** (asyncua logs a refusal and never answers): an OpenSecureChannel
  asking for a security policy the server does not offer gets ``BadSecurityPolicyRejected``,
  for a mode it does not offer with that policy ``BadSecurityModeRejected`` (OPC 10000-4
  5.5.2.3); a signed or encrypted channel whose client certificate the
  :class:`~runtime.opcua_trust.TrustList` refuses gets ``BadCertificateUntrusted`` (or
  ``BadCertificateTimeInvalid``/``BadCertificateInvalid``), and the certificate is kept in the
  rejected folder, unless ``reject_untrusted`` is off; any other failure to open a channel (a
  bad signature) ``BadSecurityChecksFailed``. A request the server could decrypt and verify
  is answered with a ServiceFault secured as the request was (as OPC 10000-6 asks for an
  error found after the message's security was verified), any other with an ERR message
  (OPC 10000-6 7.1.5); then the connection is closed.
* **Sessions** (:class:`~runtime.opcua_limits.SessionTable`): CreateSession beyond
  ``max_sessions`` or ``max_sessions_per_connection`` gets ``BadTooManySessions``; the
  requested timeout is revised; a session without a request for its timeout is closed by a
  sweeper (asyncua's counter is process-wide, and a session a connection replaced by a newer
  one was never closed); when a connection drops, all its sessions are closed at once (asyncua
  cannot resume a session on another channel, so keeping them would only hold their slots).
  A request on a closed session gets ``BadSessionIdInvalid``.
* **ActivateSession** is awaited, not called: the password check of
  :class:`~runtime.opcua_logins.Logins` runs in a worker thread with its backoff; on a plain
  channel the server does not offer (``none`` not in ``security``) a user name token is refused
  with ``BadSecurityModeInsufficient`` before anything is decrypted or hashed.
* **New connections** are served at most ``new_connections_per_s`` per second, the others
  wait with their reading paused (:class:`~runtime.connection_pacer.ConnectionPacer`): a
  client reconnecting in a loop cannot make the server do more handshakes than that.
* **Operations**: subscriptions per session (``BadTooManySubscriptions``), publishing interval,
  lifetime, keep-alive and queue sizes revised, and a request with more operations than its
  limit gets ``BadTooManyOperations``; :func:`publish_limits` writes the limits into the
  ServerCapabilities and OperationLimits nodes.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import struct
from dataclasses import dataclass, field

from asyncua import Server, ua
from asyncua.common.utils import ServiceError, create_nonce
from asyncua.crypto import uacrypto
from asyncua.crypto.permission_rules import User, UserRole
from asyncua.server.binary_server_asyncio import BinaryServer, OPCUAProtocol
from asyncua.server.internal_server import InternalServer
from asyncua.server.internal_session import InternalSession, SessionState
from asyncua.server.uaprocessor import UaProcessor
from asyncua.ua.ua_binary import struct_from_binary, uatcp_to_binary

from runtime.connection_pacer import ConnectionPacer
from runtime.opcua_limits import (
    OpcUaLimits, SessionTable, TooManySessions, revise_monitored_item, revise_session_timeout,
    revise_subscription)
from runtime.opcua_logins import Logins
from runtime.opcua_trust import TrustList
from runtime.rate_limited_log import RateLimitedLog

log = logging.getLogger("runtime.opcua")

__all__ = ["Guard", "GuardedServer", "guarded_server", "publish_limits"]


def _bad(name: str) -> ServiceError:
    return ServiceError(getattr(ua.StatusCodes, name))


def _type(name: str) -> ua.NodeId:
    return ua.NodeId(getattr(ua.ObjectIds, f"{name}Request_Encoding_DefaultBinary"))


_CREATE_SESSION, _ACTIVATE_SESSION, _CLOSE_SESSION = (
    _type("CreateSession"), _type("ActivateSession"), _type("CloseSession"))
_SESSIONLESS = {_CREATE_SESSION, _ACTIVATE_SESSION, _CLOSE_SESSION, _type("FindServers"),
                _type("GetEndpoints"), _type("RegisterServer"), _type("RegisterServer2"),
                _type("CloseSecureChannel")}



def _skip_view(b) -> None:
    struct_from_binary(ua.ViewDescription, b)   # ViewId, Timestamp, ViewVersion
    b.read(4)                                   # RequestedMaxReferencesPerNode


# Services whose requests carry an array of operations: how to skip the fields before it, and
# the limit that bounds its length (checked on the encoding, before asyncua decodes the
# array: 10,000 BrowseDescriptions take it about 45 ms, which every other client of the
# interface process would wait).
_OPERATIONS = {
    _type("Browse"): (_skip_view, "max_nodes_per_browse"),
    _type("Read"): (lambda b: b.read(12), "max_nodes_per_read"),   # MaxAge, TimestampsToReturn
    _type("Write"): (None, "max_nodes_per_write"),
    _type("Call"): (None, "max_nodes_per_method_call"),
    _type("TranslateBrowsePathsToNodeIds"): (None, "max_nodes_per_translate_browse_paths"),
    _type("CreateMonitoredItems"): (lambda b: b.read(8), "max_monitored_items_per_call"),
    _type("ModifyMonitoredItems"): (lambda b: b.read(8), "max_monitored_items_per_call"),
}


def _operations(skip, body) -> int | None:
    """The length of a request's operations array, read from its encoding (``None`` when it
    cannot be read: asyncua's own decoding then reports the malformed request)."""
    b = body.copy()
    try:
        if skip is not None:
            skip(b)
        return struct.unpack("<i", b.read(4))[0]
    except Exception:
        return None

@dataclass
class Guard:
    """What one server enforces (see the module docstring).

    ``trust``: the trust list for signed/encrypted channels; ``reject_untrusted``: refuse a
    channel it does not trust (else it is opened, read-only unless a certificate user);
    ``plain_offered``: ``none`` is one of the configured security modes; ``certificate_users``:
    DER certificate -> user name."""

    limits: OpcUaLimits
    logins: Logins
    trust: TrustList
    reject_untrusted: bool = True
    plain_offered: bool = True
    allow_anonymous: bool = True
    certificate_users: dict[bytes, str] = field(default_factory=dict)
    sessions: SessionTable = field(init=False)
    pacer: ConnectionPacer = field(init=False)

    def __post_init__(self):
        self.sessions = SessionTable(self.limits)
        self.pacer = ConnectionPacer(self.limits.new_connections_per_s,
                                     self.limits.new_connections_burst,
                                     self.limits.max_waiting_connections)

    def certificate_user(self, certificate: bytes | None) -> User | None:
        """The user of a session without a password: a certificate user's (its X509 token or
        its channel's certificate), else anonymous if allowed, else ``None``."""
        name = self.certificate_users.get(certificate) if certificate else None
        if name is not None:
            log.info("OPC UA: certificate user %s authenticated", name)
            return User(role=UserRole.User, name=name)
        return User(role=UserRole.Anonymous) if self.allow_anonymous else None


class _Refused(Exception):
    """A secure channel refused, then closed. ``answer``: (request handle, sequence header)
    of a verified OpenSecureChannel request, answered with a secured ServiceFault; without
    it, an ERR message."""

    def __init__(self, status: str, reason: str, answer: tuple | None = None):
        super().__init__(reason)
        self.status = status
        self.answer = answer


# ------------------------------------------------------------------------- connections
class _Processor(UaProcessor):
    """One connection: channel refusals, sessions through the guard's table, an awaited
    ActivateSession."""

    def __init__(self, iserver, transport, limits, guard: Guard):
        super().__init__(iserver, transport, limits)
        self.guard = guard
        self._factories: list = []

    def set_policies(self, policies):
        self._factories = list(policies)
        super().set_policies(policies)

    @property
    def address(self) -> str:
        return self.name[0] if isinstance(self.name, tuple) else str(self.name)

    def _refuse(self, refused: _Refused) -> bool:
        status = ua.StatusCode(getattr(ua.StatusCodes, refused.status))
        log.warning("OPC UA: secure channel from %s refused (%s): %s", self.address,
                    refused.status, refused)
        if refused.answer is not None:
            fault = ua.ServiceFault()
            fault.ResponseHeader.ServiceResult = status
            try:
                self.send_response(*refused.answer, fault, ua.MessageType.SecureOpen)
                return False
            except Exception as exc:           # the client's certificate cannot encrypt it
                log.debug("OPC UA: no secured refusal for %s: %s", self.address, exc)
        err = ua.ErrorMessage(status, str(refused))
        self._transport.write(uatcp_to_binary(ua.MessageType.Error, err))
        return False          # the protocol closes the connection

    async def process(self, header, body):
        opening = header.MessageType == ua.MessageType.SecureOpen and not self._connection.is_open()
        try:
            if opening:
                algo = struct_from_binary(ua.AsymmetricAlgorithmHeader,
                                          body.copy(header.body_size))
                if not any(f.matches(algo.SecurityPolicyURI) for f in self._factories):
                    raise _Refused("BadSecurityPolicyRejected",
                                   f"security policy {algo.SecurityPolicyURI} is not offered")
            return await super().process(header, body)
        except _Refused as exc:
            return self._refuse(exc)
        except Exception as exc:
            if not opening:
                raise
            return self._refuse(_Refused("BadSecurityChecksFailed", f"{type(exc).__name__}: {exc}"))

    def open_secure_channel(self, algohdr, seqhdr, body):
        if not self._connection.is_open():
            request = struct_from_binary(ua.OpenSecureChannelRequest, body.copy())
            mode, uri = request.Parameters.SecurityMode, algohdr.SecurityPolicyURI
            answer = (request.RequestHeader.RequestHandle, seqhdr)
            if not any(f.matches(uri, mode) for f in self._factories):
                raise _Refused("BadSecurityModeRejected",
                               f"security mode {mode.name} of {uri} is not offered", answer)
            if mode != ua.MessageSecurityMode.None_:
                # the request's signature has been verified with this certificate
                status = self.guard.trust.check(algohdr.SenderCertificate)
                if status is not None and (self.guard.reject_untrusted
                                           or status != "BadCertificateUntrusted"):
                    kept = self.guard.trust.reject(algohdr.SenderCertificate)
                    raise _Refused(status, "client certificate refused"
                                   + (f", kept as {kept}" if kept else ""), answer)
        super().open_secure_channel(algohdr, seqhdr, body)

    async def _process_message(self, typeid, requesthdr, seqhdr, body):
        sessions = self.guard.sessions
        if self.session is not None:
            if self.session not in sessions and typeid not in _SESSIONLESS:
                raise _bad("BadSessionIdInvalid")        # expired, or never admitted
            sessions.touch(self.session)
        if typeid == _CREATE_SESSION:
            try:
                sessions.admit(self)
            except TooManySessions as exc:
                log.warning("OPC UA: session from %s refused: %s", self.address, exc)
                raise _bad("BadTooManySessions") from None
            done = await super()._process_message(typeid, requesthdr, seqhdr, body)
            sessions.add(self, self.session, self.session.session_timeout)
            return done
        if typeid == _ACTIVATE_SESSION:
            return await self._activate_session(requesthdr, seqhdr, body)
        bounded = _OPERATIONS.get(typeid)
        if bounded is not None:
            n = _operations(bounded[0], body)
            if n is not None and n > getattr(self.guard.limits, bounded[1]):
                raise _bad("BadTooManyOperations")
        done = await super()._process_message(typeid, requesthdr, seqhdr, body)
        if typeid == _CLOSE_SESSION and self.session is not None:
            sessions.remove(self.session)
        return done

    async def _activate_session(self, requesthdr, seqhdr, body) -> bool:
        """asyncua's ActivateSession branch, with the session's activation awaited."""
        params = struct_from_binary(ua.ActivateSessionParameters, body)
        if not self.session:
            raise _bad("BadSessionIdInvalid")
        policy = self._connection.security_policy
        data = self.session.nonce if policy.host_certificate is None else (
            policy.host_certificate + self.session.nonce)
        policy.asymmetric_cryptography.verify(data, params.ClientSignature.Signature)
        result = await self.session.activate(params, policy.peer_certificate, policy.Mode,
                                             self.address)
        response = ua.ActivateSessionResponse()
        response.Parameters = result
        self.send_response(requesthdr.RequestHandle, seqhdr, response)
        return True

    async def _session_watchdog_loop(self):
        """Nothing: every session (not only a connection's newest) expires in the guard's
        table, swept by :class:`GuardedServer`."""

    async def close(self):
        """The connection is gone: close every session made on it."""
        for s in self.guard.sessions.of(self):
            self.guard.sessions.remove(s)
            if s is not self.session:
                await s.close_session(True)
        await super().close()


_WARN = RateLimitedLog(log)


class _Protocol(OPCUAProtocol):
    """A connection, read only once the guard's pacer admits it."""

    def __init__(self, *args, guard: Guard, **kw):
        super().__init__(*args, **kw)
        self.guard = guard
        self._admission: asyncio.Task | None = None

    def connection_made(self, transport):
        super().connection_made(transport)
        self.processor = _Processor(self.iserver, transport, self.limits, self.guard)
        self.processor.set_policies(self.policies)
        transport.pause_reading()
        self._admission = asyncio.ensure_future(self._admit(transport))

    async def _admit(self, transport) -> None:
        if await self.guard.pacer.admit():
            if not transport.is_closing():
                transport.resume_reading()
            return
        _WARN.warning("paced", "OPC UA: %d connections wait for their turn "
                      "(max_waiting_connections): closed a new one from %s",
                      self.guard.pacer.max_waiting, self.peer_name)
        transport.close()

    def connection_lost(self, ex):
        if self._admission is not None and not self._admission.done():
            self._admission.cancel()
        super().connection_lost(ex)


class _BinaryServer(BinaryServer):
    def __init__(self, iserver, hostname, port, limits, guard: Guard):
        super().__init__(iserver, hostname, port, limits)
        self.guard = guard

    def _make_protocol(self):
        return _Protocol(iserver=self.iserver, policies=self._policies, clients=self.clients,
                         closing_tasks=self.closing_tasks, limits=self.limits, guard=self.guard)


# ------------------------------------------------------------------------- sessions
class _Session(InternalSession):
    """A client's session: its subscriptions limited and revised, an awaited activation, and
    none of asyncua's process-wide session counter."""

    @property
    def _limits(self) -> OpcUaLimits:
        return self.iserver.guard.limits

    async def create_session(self, params, sockname=None):
        params.RequestedSessionTimeout = revise_session_timeout(self._limits,
                                                                params.RequestedSessionTimeout)
        return await super().create_session(params, sockname=sockname)

    def activate_session(self, params, peer_certificate):
        raise _bad("BadInternalError")          # only :meth:`activate` activates

    async def activate(self, params, peer_certificate, channel_mode, address: str):
        """Activate with the identity token of ``params`` (ActivateSessionParameters);
        ``peer_certificate``, ``channel_mode``: of the secure channel."""
        guard: Guard = self.iserver.guard
        if self.state != SessionState.Created:
            raise _bad("BadSessionIdInvalid")
        token = params.UserIdentityToken
        if isinstance(token, ua.ExtensionObject) and token.TypeId == ua.NodeId(ua.ObjectIds.Null):
            token = ua.AnonymousIdentityToken()       # OPC 10000-4 5.6.3: null is anonymous
        if not isinstance(token, self.iserver.supported_tokens):
            raise _bad("BadIdentityTokenRejected")
        if isinstance(token, ua.UserNameIdentityToken):
            if channel_mode == ua.MessageSecurityMode.None_ and not guard.plain_offered:
                log.warning("OPC UA: login of a user name from %s refused: plain channel not "
                            "offered", address)
                raise _bad("BadSecurityModeInsufficient")
            try:
                username, password = self.iserver.decrypt_user_token(self, token)
            except Exception:
                raise _bad("BadIdentityTokenInvalid") from None
            if isinstance(password, bytes):
                password = password.decode("utf-8", "replace")
            ok = await guard.logins.check(address, username or "", password or "")
            # a viewer (runtime.opcua_logins.ROLES) reads only: the anonymous rights, named
            role = (UserRole.Anonymous if guard.logins.role(username or "") == "viewer"
                    else UserRole.User)
            user = User(role=role, name=username) if ok else None
        elif isinstance(token, ua.X509IdentityToken):
            try:
                certificate = self.iserver.verify_x509_token(self, token, params.UserTokenSignature)
            except (ServiceError, ua.UaStatusCodeError):
                raise
            except Exception:
                raise _bad("BadIdentityTokenInvalid") from None
            user = guard.certificate_user(certificate)
        else:
            user = guard.certificate_user(peer_certificate)
        if user is None:
            raise _bad("BadUserAccessDenied")
        if self.state != SessionState.Created or self not in guard.sessions:
            raise _bad("BadSessionIdInvalid")          # expired or closed meanwhile
        result = ua.ActivateSessionResult()
        result.Results = [ua.StatusCode() for _ in params.ClientSoftwareCertificates]
        self.user = user
        self.nonce = create_nonce(32)
        result.ServerNonce = self.nonce
        self.state = SessionState.Activated
        return result

    async def close_session(self, delete_subs=True):
        self.state = SessionState.Closed
        if delete_subs:
            await self.delete_subscriptions(
                [i for i, s in self.subscription_service.subscriptions.items()
                 if s.session_id == self.session_id])

    # -- revisions of requests (counts of operations: :class:`_Processor`, on the encoding) --
    async def create_subscription(self, params, callback, request_callback=None):
        mine = sum(1 for s in self.subscription_service.subscriptions.values()
                   if s.session_id == self.session_id)
        if mine >= self._limits.max_subscriptions_per_session:
            raise _bad("BadTooManySubscriptions")
        revise_subscription(self._limits, params)
        return await super().create_subscription(params, callback, request_callback)

    async def create_monitored_items(self, params):
        for item in params.ItemsToCreate:
            revise_monitored_item(self._limits, item.RequestedParameters)
        return await super().create_monitored_items(params)

    async def modify_monitored_items(self, params):
        for item in params.ItemsToModify:
            revise_monitored_item(self._limits, item.RequestedParameters)
        return await super().modify_monitored_items(params)


class _InternalServer(InternalServer):
    def __init__(self, guard: Guard):
        super().__init__(user_manager=_NoUser())
        self.guard = guard

    def create_session(self, name, user=None, external=False):
        return _Session(self, self.aspace, self.subscription_service, name,
                        user=user or User(role=UserRole.Anonymous), external=external)


class _NoUser:
    """asyncua's user manager: never consulted (sessions activate through the guard); refuses
    everyone should anything ask it."""

    def get_user(self, iserver, username=None, password=None, certificate=None):
        return None


# ------------------------------------------------------------------------- the server
class GuardedServer(Server):
    """``asyncua.Server`` serving through the guard (see the module docstring)."""

    def __init__(self, guard: Guard):
        super().__init__(iserver=_InternalServer(guard))
        self.guard = guard
        self._sweeper: asyncio.Task | None = None

    async def start(self):
        """asyncua's ``Server.start`` with this module's binary server, and the sweeper."""
        if self.iserver.certificate is not None:
            uacrypto.check_certificate(self.iserver.certificate, self._application_uri,
                                       socket.gethostname())
        await self._setup_server_nodes()
        await self.iserver.start()
        try:
            host, port = self._get_bind_socket_info()
            self.bserver = _BinaryServer(self.iserver, host, port, self.limits, self.guard)
            self.bserver.set_policies(self._policies)
            await self.bserver.start()
        except Exception:
            await self.iserver.stop()
            raise
        self._sweeper = asyncio.create_task(self._expire_sessions())

    async def stop(self):
        if self._sweeper is not None:
            self._sweeper.cancel()
            self._sweeper = None
        try:
            await super().stop()
        finally:
            self.guard.logins.close()

    async def _expire_sessions(self) -> None:
        table = self.guard.sessions
        period = min(1.0, self.guard.limits.min_session_timeout / 4)
        while True:
            await asyncio.sleep(period)
            for s in table.expired():
                table.remove(s)
                log.info("OPC UA: session %s of %s closed: no request for %g s",
                         s.session_id.Identifier, s.name, s.session_timeout)
                try:
                    await s.close_session(True)
                except Exception:
                    log.exception("closing an expired session failed")


async def publish_limits(server: Server, limits: OpcUaLimits) -> None:
    """Write ``limits`` into the Server object's ServerCapabilities and OperationLimits
    (asyncua writes 10 000 for every operation limit)."""
    caps = "Server_ServerCapabilities_"
    ops = caps + "OperationLimits_"
    values = {
        ops + "MaxNodesPerRead": limits.max_nodes_per_read,
        ops + "MaxNodesPerWrite": limits.max_nodes_per_write,
        ops + "MaxNodesPerBrowse": limits.max_nodes_per_browse,
        ops + "MaxNodesPerMethodCall": limits.max_nodes_per_method_call,
        ops + "MaxNodesPerTranslateBrowsePathsToNodeIds":
            limits.max_nodes_per_translate_browse_paths,
        ops + "MaxMonitoredItemsPerCall": limits.max_monitored_items_per_call,
        caps + "MaxSessions": limits.max_sessions,
        caps + "MaxSubscriptionsPerSession": limits.max_subscriptions_per_session,
        caps + "MaxMonitoredItemsQueueSize": limits.max_monitored_items_queue,
    }
    params = ua.WriteParameters()
    for name, v in values.items():
        wv = ua.WriteValue()
        wv.NodeId = ua.NodeId(getattr(ua.ObjectIds, name))
        wv.AttributeId = ua.AttributeIds.Value
        wv.Value = ua.DataValue(ua.Variant(v, ua.VariantType.UInt32))
        params.NodesToWrite.append(wv)
    for name, status in zip(values, await server.iserver.isession.write(params)):
        if not status.is_good():
            raise RuntimeError(f"cannot write {name}: {status.name}")


async def guarded_server(limits: OpcUaLimits, logins: Logins, *,
                         certificate_users: dict[str, str], trusted=None, rejected=None,
                         reject_untrusted: bool = True, plain_offered: bool = True,
                         allow_anonymous: bool = True) -> GuardedServer:
    """A :class:`GuardedServer`, initialised (``init``) with ``limits`` published.

    ``certificate_users``: user name -> certificate file (trusted implicitly);
    ``trusted``/``rejected``: the trust list's folders (see :class:`Guard` for the rest)."""
    users = {}
    for name, path in certificate_users.items():
        users[uacrypto.der_from_x509(await uacrypto.load_certificate(path))] = name
    guard = Guard(limits, logins, TrustList(trusted, rejected, implicit=users),
                  reject_untrusted=reject_untrusted, plain_offered=plain_offered,
                  allow_anonymous=allow_anonymous, certificate_users=users)
    server = GuardedServer(guard)
    await server.init()
    await publish_limits(server, limits)
    return server
