"""OPC UA server for operators and SCADA (asyncua), in its own thread and event loop.

Address space (namespace ``urn:smc-runtime``, string node ids; ``docs/operator-interfaces.md``
has the full table; the types are :mod:`runtime.opcua_space`)::

    Objects/SMCRuntime/
      Scan/        Period (s), Time (s), Scans, Overruns, SkippedPeriods, WatchdogTrips,
                   MaxLatencyUs, CommandsLogged
      Loops/<loop>/                                           (SmcLoopType)
                   SP (writable), WorkingSP, PV, OP (writable in MANUAL)  (AnalogItemType,
                   EngineeringUnits, EURange), Mode (SmcMode enumeration, writable),
                   Quality, Limited, Fallback, Tracking, WatchdogTripped, Alarms, Law,
                   SPLow, SPHigh, OPLow, OPHigh, Tuning/<param>, TuningJSON,
                   SetMode(), SetSetpoint(), SetOutput(), Acknowledge(),
                   <alarm> (AlarmConditionType, once raised),
                   Ratio (writable in CASCADE, EURange the ratio limits), WildFlow
                   (AnalogItemType; a loop with a ratio station only)

It runs in the interface process: values come from the scan thread's snapshots and writes go
to the scan as commands, both over the channel (:class:`runtime.interface_channel.ScanLink`);
nothing here reads a block. Each value carries Source and Server timestamps = the wall clock
of the scan that produced it (the snapshot's ``wall_time``). PV carries the quality of its
sample as the OPC UA status code (GOOD: Good, STALE: UncertainLastUsableValue, OUT_OF_RANGE:
UncertainEngineeringUnitsExceeded, BAD: BadSensorFailure). Loop alarms are
AlarmConditionType events on the loop object and the Server object.

Security model: anonymous sessions may read, browse and subscribe, never write (the service is
refused with BadUserAccessDenied). Authenticated users (username/password checked against a
file of scrypt or PBKDF2 hashes, see :func:`hash_password`; or a trusted client certificate
mapped to a user name) may write SP, Mode, OP and Ratio (and call the loop methods), nothing else; a
user of the role ``viewer`` (``name:hash:viewer``, :data:`runtime.opcua_logins.ROLES`) gets the
anonymous rights
(BadNotWritable; BadNodeIdUnknown for no such node). Every write or call becomes a
:class:`~runtime.scan.Command` with source ``opcua:<user>``, applied at the start of the next
scan; the write is answered after that scan: Good when applied, BadOutOfRange for a value
outside the loop's limits (or an unknown mode; nothing is applied), BadInvalidState when the
loop's state forbids it (OP outside MANUAL, SP or Ratio not as CASCADE allows, AUTO with a
bad PV),
BadTypeMismatch for a value of the wrong type (not a Double on SP/OP; neither the SmcMode
Int32 nor a mode name on Mode), BadTimeout when no scan took it within
``write_timeout`` seconds (it is then withdrawn and never applied later). Without ``none`` in ``security`` a plain
channel serves only discovery and session set-up (GetEndpoints, Create/ActivateSession, and
no user name there: BadSecurityModeInsufficient before any hashing); every other service on
it is refused with BadUserAccessDenied. The server binds to 127.0.0.1 unless configured
otherwise. Session and request limits, the password check (in a worker thread, with a
per-address backoff), refused secure channels and the trust list of client certificates are
:mod:`runtime.opcua_stack`'s (with :mod:`runtime.opcua_limits`, :mod:`runtime.opcua_logins`,
:mod:`runtime.opcua_trust`); ``_setup`` wires them.

The password helper needs neither ``smcrt`` nor asyncua::

    python3 -m runtime.opcua_server passwd /etc/smc-runtime/opcua-users alice
"""

from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from drivers.base import ConfigKeyError
from runtime.interfaces import InterfaceSchema, Port, Seconds
from runtime.interfaces import InterfaceThread as _InterfaceThread
from runtime.opcua_limits import OpcUaLimits
from runtime.opcua_logins import (
    LoginBackoff, LoginBackoffSchema, PasswordFile, hash_password, verify_password)
from runtime.opcua_trust import TrustListSchema

log = logging.getLogger("runtime.opcua")

__all__ = ["OpcUaSchema", "OpcUaServer", "PasswordFile", "hash_password", "verify_password"]

# ------------------------------------------------------------------------- the server
_QUALITY_STATUS = {"good": "Good", "stale": "UncertainLastUsableValue",
                   "out_of_range": "UncertainEngineeringUnitsExceeded",
                   "bad": "BadSensorFailure"}

LOOP_TYPE = "SmcLoopType"
MODE_TYPE = "SmcMode"
RESERVED_IDS = ("SMCRuntime", "Scan", "Loops", LOOP_TYPE, MODE_TYPE)
"""String node ids the server creates beside the loops (and ``<id>.`` children)."""


def reserved_clash(name: str, loops) -> str | None:
    """Why loop ``name`` cannot be served (its node ids would clash), or ``None``."""
    for rid in RESERVED_IDS:
        if name == rid or name.startswith(rid + "."):
            return (f"clashes with the OPC UA server's node {rid!r}; reserved: "
                    f"{', '.join(RESERVED_IDS)}")
    for other in loops:
        if other != name and name.startswith(other + "."):
            return f"clashes with the OPC UA node ids of loop {other!r} ({other}.<tag>)"
    return None


_SCAN_TAGS = [
    ("Period", "period", "Double"), ("Time", None, "Double"), ("Scans", "scans", "UInt64"),
    ("Overruns", "overruns", "UInt64"), ("SkippedPeriods", "skipped_periods", "UInt64"),
    ("WatchdogTrips", "watchdog_trips", "UInt64"), ("MaxLatencyUs", "max_latency_us", "Double"),
    ("CommandsLogged", "commands", "UInt64"),
]


class OpcUaSchema(InterfaceSchema):
    """``interfaces.opcua`` (:class:`OpcUaServer`); file names relative to the file holding
    them; ``publish_interval``: s of scan time between snapshots."""

    host: str = "127.0.0.1"
    port: Port = 4840
    users_file: str | None = None
    certificate: str | None = None
    private_key: str | None = None
    certificate_users: dict[str, str] = {}
    security: Annotated[list[Literal["none", "sign", "sign_encrypt"]],
                        Field(min_length=1)] = ["none"]
    allow_anonymous: bool = True
    publish_interval: Seconds = 0.5
    write_timeout: Seconds = 2.0
    namespace: str = "urn:smc-runtime"
    application_uri: str = "urn:smc-runtime:server"
    limits: OpcUaLimits = OpcUaLimits()
    login_backoff: LoginBackoffSchema = LoginBackoffSchema()
    trust_list: TrustListSchema | None = None
    reject_untrusted: bool = True


def _check_keys(security, certificate, private_key, certificate_users, trust_list=None) -> None:
    """Signing, certificate users and a trust list need the server's own certificate and
    key, a trust list a signing mode too (:class:`ConfigKeyError` at the key that asks for
    them)."""
    if set(security) != {"none"} and not (certificate and private_key):
        raise ConfigKeyError(("security",),
                             "security sign/sign_encrypt needs certificate and private_key")
    if certificate_users and not (certificate and private_key):
        raise ConfigKeyError(("certificate_users",),
                             "certificate_users needs the server's certificate and private_key")
    if trust_list is not None and set(security) == {"none"}:
        raise ConfigKeyError(("trust_list",),
                             "trust_list is for sign/sign_encrypt channels; security has none")


class OpcUaServer(_InterfaceThread):
    """The OPC UA server of an executive (see the module docstring); the ``opcua`` interface
    kind.

    Args:
        scan: the :class:`~runtime.interface_channel.ScanLink` giving the loops' configs,
            snapshots and the command path.
        host, port: where to listen (default 127.0.0.1:4840).
        users: a :class:`PasswordFile` (or its path) of users allowed to write.
        certificate_users: ``{user name: client certificate path}``, trusted for writes
            (needs ``certificate``/``private_key`` and a signing security policy).
        certificate, private_key: the server's own certificate and key (PEM or DER).
        security: security policies: ``none``, ``sign``, ``sign_encrypt``
            (Basic256Sha256).
        allow_anonymous: anonymous read-only sessions (default True).
        write_timeout: seconds a write waits for the scan to apply it.
        namespace: the namespace URI.
        application_uri: the server's ApplicationUri (OPC 10000-4 ApplicationDescription); with
            signing, the server certificate's subjectAltName must name the same URI.
        limits: sessions, timeouts, subscriptions, operations per request
            (:class:`~runtime.opcua_limits.OpcUaLimits`; its defaults when omitted).
        login_backoff: the :class:`~runtime.opcua_logins.LoginBackoff` of failed logins.
        trusted, rejected: the trust list's folders (:mod:`runtime.opcua_trust`): client
            certificates that may open a signed channel, and where refused ones are kept.
        reject_untrusted: refuse a signed channel whose certificate is neither in ``trusted``
            nor a certificate user's (``BadCertificateUntrusted``); False: open it read-only.
    """

    def __init__(self, scan, *, host: str = "127.0.0.1", port: int = 4840,
                 users=None, certificate_users: dict | None = None, certificate=None,
                 private_key=None, security=("none",), allow_anonymous: bool = True,
                 write_timeout: float = 2.0,
                 namespace: str = "urn:smc-runtime", application_uri: str = "urn:smc-runtime:server",
                 limits: OpcUaLimits | None = None, login_backoff: LoginBackoff | None = None,
                 trusted=None, rejected=None, reject_untrusted: bool = True):
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be in 0..65535, got {port!r}")
        bad = set(security) - {"none", "sign", "sign_encrypt"}
        if bad or not security:
            raise ValueError(f"security must be a non-empty list of none, sign, sign_encrypt; "
                             f"got {list(security)!r}")
        _check_keys(security, certificate, private_key, certificate_users, trusted)
        self.limits = limits if limits is not None else OpcUaLimits()
        self.limits.check()
        super().__init__(scan, write_timeout)
        self.host, self.port = host, int(port)
        self.users = PasswordFile(users) if isinstance(users, (str, os.PathLike)) else users
        self.certificate_users = dict(certificate_users or {})
        self.certificate, self.private_key = certificate, private_key
        self.security = list(security)
        self.allow_anonymous = allow_anonymous
        self.namespace = namespace
        self.application_uri = str(application_uri)
        self.login_backoff = login_backoff if login_backoff is not None else LoginBackoff()
        self.trusted, self.rejected = trusted, rejected
        self.reject_untrusted = bool(reject_untrusted)
        self._tuning_keys = {n: dict(t) for n, t in scan.tuning.items()}
        self._server = None

    thread_name = "opcua-server"
    config_schema = OpcUaSchema

    @classmethod
    def check_config(cls, section: OpcUaSchema) -> None:
        _check_keys(section.security, section.certificate, section.private_key,
                    section.certificate_users, section.trust_list)
        try:
            section.limits.check()
        except ConfigKeyError as exc:
            raise exc.within("limits") from None

    @classmethod
    def loop_name_clashes(cls, section: OpcUaSchema, loops):
        loops = list(loops)
        for name in loops:
            why = reserved_clash(name, loops)
            if why is not None:
                yield name, why

    @classmethod
    def from_config(cls, section: OpcUaSchema, *, executive, context) -> OpcUaServer:
        def res(key, v):
            return str(context.resolve(key if isinstance(key, tuple) else (key,), v)) if v else None
        trust = section.trust_list
        return cls(context.scan, host=section.host, port=section.port,
                   users=res("users_file", section.users_file),
                   certificate_users={n: str(context.resolve(("certificate_users", n), p))
                                      for n, p in section.certificate_users.items()},
                   certificate=res("certificate", section.certificate),
                   private_key=res("private_key", section.private_key),
                   security=section.security, allow_anonymous=section.allow_anonymous,
                   write_timeout=section.write_timeout, namespace=section.namespace,
                   application_uri=section.application_uri, limits=section.limits,
                   login_backoff=LoginBackoff.from_schema(section.login_backoff),
                   trusted=trust and res(("trust_list", "trusted"), trust.trusted),
                   rejected=trust and res(("trust_list", "rejected"), trust.rejected),
                   reject_untrusted=section.reject_untrusted)

    @property
    def endpoint(self) -> str:
        return f"opc.tcp://{self.host}:{self.port}/smc-runtime/"

    def describe(self) -> str:
        return f"OPC UA {self.endpoint}"

    # -- set-up ----------------------------------------------------------------------------
    async def _setup(self) -> None:
        from asyncua import ua
        from asyncua.server.address_space import AttributeService

        from runtime.opcua_logins import Logins
        from runtime.opcua_stack import guarded_server

        server = await guarded_server(
            self.limits, Logins(self.users, self.login_backoff),
            certificate_users=self.certificate_users, trusted=self.trusted,
            rejected=self.rejected, reject_untrusted=self.reject_untrusted,
            plain_offered="none" in self.security, allow_anonymous=self.allow_anonymous)
        self.guard = server.guard
        await server.set_application_uri(self.application_uri)
        server.set_endpoint(self.endpoint)
        server.set_server_name("smc-runtime")
        server.allow_remote_admin(False)
        policies = {"none": ua.SecurityPolicyType.NoSecurity,
                    "sign": ua.SecurityPolicyType.Basic256Sha256_Sign,
                    "sign_encrypt": ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt}
        server.set_security_policy([policies[s] for s in self.security],
                                   permission_ruleset=_Rules())
        if "none" not in self.security:
            # asyncua keeps a plain channel the server does not offer (a connection's default
            # policy, with no ruleset): such a client could still read, and a password user
            # write, unsigned. Plain channels get a ruleset that refuses every service but
            # discovery and session set-up (GetEndpoints, Create/Activate/CloseSession),
            # which asyncua never checks. Server._policies: the factories start() extends.
            from asyncua.crypto.security_policies import SecurityPolicyFactory, SecurityPolicyNone
            server._policies.append(SecurityPolicyFactory(
                SecurityPolicyNone, ua.MessageSecurityMode.None_,
                permission_ruleset=_Rules(refuse_all=True)))
        tokens = [ua.UserNameIdentityToken]
        if self.allow_anonymous:
            tokens.append(ua.AnonymousIdentityToken)
        if self.certificate_users:
            tokens.append(ua.X509IdentityToken)
        server.set_identity_tokens(tokens)
        if self.certificate:
            await server.load_certificate(str(self.certificate))
            await server.load_private_key(str(self.private_key))
        idx = await server.register_namespace(self.namespace)
        self._ns = idx
        self._nodes: dict = {}          # node id -> [variant type, last (value, status)]
        self._targets: dict = {}        # node id -> (loop, action)
        await self._build(server, idx)
        self._aspace = server.iserver.aspace
        handler = self

        class CommandWrites(AttributeService):
            """Clients' writes to SP/Mode/OP become commands, their other writes are refused
            (the server's own session writes as asyncua does); reads of
            UserAccessLevel/UserExecutable answer for the session's user."""

            async def write(self, params, user=None):
                from asyncua.crypto.permission_rules import User, UserRole
                if user is None or user.role == UserRole.Admin:     # the server's own session
                    return await super().write(params, user or User(role=UserRole.Admin))
                return [await handler._write(wv, user) for wv in params.NodesToWrite]

            def read(self, params):
                return [handler._user_attribute(rv) or dv
                        for rv, dv in zip(params.NodesToRead, super().read(params))]

        server.iserver.attribute_service = CommandWrites(self._aspace)
        server.iserver.history_manager.read_history = self._history_read
        await server.start()
        self._server = server
        log.info("OPC UA server listening on %s (security %s, anonymous %s)",
                 self.endpoint, ",".join(self.security),
                 "read-only" if self.allow_anonymous else "refused")

    async def _teardown(self) -> None:
        if self._server is not None:
            await self._server.stop()
            self._server = None

    async def _build(self, server, idx) -> None:
        from asyncua import ua

        from runtime import opcua_space as sp
        self._aspace = server.iserver.aspace
        await self._identify(server)
        loop_type = await sp.create_types(server, idx)
        root = await server.nodes.objects.add_object(ua.NodeId("SMCRuntime", idx), f"{idx}:SMCRuntime")
        scan = await root.add_object(ua.NodeId("Scan", idx), f"{idx}:Scan")
        for tag, _key, vt in _SCAN_TAGS:
            await self._var(scan, idx, f"Scan.{tag}", tag, vt)
        loops = await root.add_folder(ua.NodeId("Loops", idx), f"{idx}:Loops")
        server_node = server.get_node(ua.ObjectIds.Server)
        self._loop_of: dict = {}        # loop object node id -> loop name
        self._methods: dict = {}        # method node id -> command action
        for name, cfg in self._configs.items():
            obj = await sp.instantiate_loop(loops, loop_type, name, idx)
            self._loop_of[obj.nodeid] = name
            await obj.set_event_notifier([ua.EventNotifier.SubscribeToEvents])
            await server_node.add_reference(obj.nodeid, ua.ObjectIds.HasNotifier)
            ranges = sp.eu_ranges(cfg)
            for tag, _key, vt, analog in sp.LOOP_TAGS:
                nid = ua.NodeId(f"{name}.{tag}", idx)
                self._nodes[nid] = [getattr(ua.VariantType, vt), None]
                if tag in sp.LOOP_WRITABLE:
                    self._targets[nid] = (name, sp.LOOP_WRITABLE[tag])
                if analog:
                    unit = cfg.op_unit if tag == "OP" else cfg.pv_unit
                    low, high = ranges[tag]
                    await self._property(f"{name}.{tag}.EngineeringUnits",
                                         sp.eu_information(unit))
                    await self._property(f"{name}.{tag}.EURange", ua.Range(Low=low, High=high))
            if cfg.ratio is not None:
                for nid, action in (await sp.add_ratio_tags(obj, name, idx, cfg)).items():
                    self._nodes[nid] = [ua.VariantType.Double, None]
                    if action is not None:
                        self._targets[nid] = (name, action)
            for tag, v in (("SPLow", cfg.sp_low), ("SPHigh", cfg.sp_high),
                           ("OPLow", cfg.op_low), ("OPHigh", cfg.op_high)):
                await server.get_node(ua.NodeId(f"{name}.{tag}", idx)).write_value(float(v))
            tun = server.get_node(ua.NodeId(f"{name}.Tuning", idx))
            for key, v in self._tuning_keys[name].items():
                await self._var(tun, idx, f"{name}.Tuning.{key}", key, _vtype(v), init=v)
            self._nodes[ua.NodeId(f"{name}.TuningJSON", idx)] = [ua.VariantType.String, None]
        for method in sp.LOOP_METHODS:
            for owner in (*self._configs, LOOP_TYPE):
                nid = ua.NodeId(f"{owner}.{method}", idx)
                self._methods[nid] = method
                server.link_method(server.get_node(nid), self._method_callback(method))
        ack = ua.NodeId(ua.ObjectIds.AcknowledgeableConditionType_Acknowledge)
        self._methods[ack] = "ack"
        server.link_method(server.get_node(ack), self._acknowledge_condition)
        self._conditions = sp.Conditions(server, idx, {n: o for o, n in self._loop_of.items()})

    async def _identify(self, server) -> None:
        """ServerArray and BuildInfo name smc-runtime (version from the package metadata)."""
        from datetime import datetime, timezone
        from importlib import metadata

        from asyncua import ua
        try:
            version = metadata.version("smc-runtime")
        except metadata.PackageNotFoundError:
            version = "unknown"
        await server.set_build_info(
            product_uri="urn:smc-runtime", manufacturer_name="smc-runtime project",
            product_name="smc-runtime", software_version=version, build_number=version,
            build_date=datetime.fromtimestamp(
                Path(__file__).stat().st_mtime, timezone.utc))
        await server.get_node(ua.ObjectIds.Server_ServerArray).write_value(
            ua.Variant([self.application_uri], ua.VariantType.String))

    async def _property(self, nid: str, value) -> None:
        from asyncua import ua
        await self._aspace.write_attribute_value(
            ua.NodeId(nid, self._ns), ua.AttributeIds.Value,
            ua.DataValue(ua.Variant(value, ua.VariantType.ExtensionObject)))

    async def _var(self, parent, idx, nid: str, browse: str, vt: str, init=None):
        from asyncua import ua
        vtype = getattr(ua.VariantType, vt)
        if init is None:
            init = {"Double": math.nan, "String": "", "Boolean": False, "UInt64": 0}[vt]
        node_id = ua.NodeId(nid, idx)
        var = await parent.add_variable(node_id, f"{idx}:{browse}", ua.Variant(init, vtype))
        self._nodes[node_id] = [vtype, None]
        return var

    # -- values from the scan thread -----------------------------------------------------------
    async def _apply(self, snap: dict) -> None:
        from datetime import datetime, timezone

        from asyncua import ua

        from runtime.opcua_space import LOOP_TAGS, MODES, RATIO_TAGS
        idx = self._ns
        sc = snap["scan"]
        ts = datetime.fromtimestamp(snap["wall_time"], timezone.utc)
        for tag, key, _vt in _SCAN_TAGS:
            await self._set(ua.NodeId(f"Scan.{tag}", idx), snap["t"] if key is None else sc[key],
                            ts)
        for name, st in snap["loops"].items():
            for tag, key, _vt, _analog in LOOP_TAGS:
                v = st[key]
                status = None
                if tag == "PV":
                    status = _QUALITY_STATUS.get(st["quality"], "BadSensorFailure")
                elif tag == "Mode":
                    v = MODES.index(v)
                if v is None:
                    v = ""
                await self._set(ua.NodeId(f"{name}.{tag}", idx), v, ts, status)
            ratio = st.get("ratio")
            if ratio is not None:
                for tag, (key, _action) in RATIO_TAGS.items():
                    v = ratio[key]
                    await self._set(ua.NodeId(f"{name}.{tag}", idx),
                                    math.nan if v is None else v, ts,
                                    None if tag == "Ratio" or ratio["good"]
                                    else "BadSensorFailure")
            tuning = st["tuning"]
            for key, v in tuning.items():
                nid = ua.NodeId(f"{name}.Tuning.{key}", idx)
                if nid in self._nodes:
                    await self._set(nid, v, ts)
            await self._set(ua.NodeId(f"{name}.TuningJSON", idx),
                            json.dumps(tuning, sort_keys=True, default=str), ts)
            await self._conditions.update(name, st["alarm_states"], snap["wall_time"])

    async def _set(self, nid, value, ts, status: str | None = None) -> None:
        """Write a value into the address space (subscriptions see it) if it or its status
        changed; Source and Server timestamps ``ts``, the wall-clock time of its scan."""
        from asyncua import ua
        entry = self._nodes[nid]
        vtype = entry[0]
        if vtype == ua.VariantType.Double:
            value = float(value)
        elif vtype in (ua.VariantType.UInt64, ua.VariantType.Int32):
            value = int(value)
        elif vtype == ua.VariantType.String and not isinstance(value, (str, list)):
            value = "" if value is None else str(value)
        key = (value, status)
        last = entry[1]
        if last is not None and last[1] == status and (
                last[0] == value or (isinstance(value, float) and value != value
                                     and last[0] != last[0])):
            return
        entry[1] = key
        dv = ua.DataValue(ua.Variant(value, vtype),
                          StatusCode_=ua.StatusCode(getattr(ua.StatusCodes, status or "Good")),
                          SourceTimestamp=ts, ServerTimestamp=ts)
        await self._aspace.write_attribute_value(nid, ua.AttributeIds.Value, dv)

    # -- services for the session's user -------------------------------------------------------
    def _user_attribute(self, rv):
        """UserAccessLevel of a writable variable and UserExecutable of a method for the
        session's user (anonymous: read only, not executable); ``None``: as stored."""
        from asyncua import ua

        from runtime.opcua_space import SESSION_USER, is_writer
        if rv.AttributeId == ua.AttributeIds.UserAccessLevel and rv.NodeId in self._targets:
            bits = ua.AccessLevel.CurrentRead.mask
            if is_writer(SESSION_USER.get()):
                bits |= ua.AccessLevel.CurrentWrite.mask
            return ua.DataValue(ua.Variant(bits, ua.VariantType.Byte))
        if rv.AttributeId == ua.AttributeIds.UserExecutable and rv.NodeId in self._methods:
            return ua.DataValue(ua.Variant(is_writer(SESSION_USER.get()), ua.VariantType.Boolean))
        return None

    async def _history_read(self, params):
        """No history is served: BadHistoryOperationUnsupported for every known node."""
        from asyncua import ua
        out = []
        for rv in params.NodesToRead:
            code = ("BadHistoryOperationUnsupported" if rv.NodeId in self._aspace
                    else "BadNodeIdUnknown")
            out.append(ua.HistoryReadResult(StatusCode_=ua.StatusCode(getattr(ua.StatusCodes, code))))
        return out

    # -- writes and calls from clients ---------------------------------------------------------
    async def _write(self, wv, user):
        """A Write of one value: SP/Mode/OP become commands; every other node refuses."""
        from asyncua import ua

        from runtime.opcua_space import MODES, is_writer

        def bad(name):
            return ua.StatusCode(getattr(ua.StatusCodes, name))

        target = self._targets.get(wv.NodeId)
        if target is None:
            if wv.NodeId not in self._aspace:
                return bad("BadNodeIdUnknown")
            if wv.AttributeId not in self._aspace.get(wv.NodeId).attributes:
                return bad("BadAttributeIdInvalid")
            return bad("BadNotWritable")
        if not is_writer(user):
            return bad("BadUserAccessDenied")
        if wv.AttributeId != ua.AttributeIds.Value:
            return bad("BadNotWritable")
        if wv.IndexRange:
            return bad("BadWriteNotSupported")
        variant = wv.Value.Value if wv.Value is not None else None
        vt = variant.VariantType if variant is not None else None
        v = variant.Value if variant is not None else None
        loop_name, action = target
        if action == "mode":
            if vt == ua.VariantType.Int32 and 0 <= v < len(MODES):
                value = MODES[v]
            elif vt == ua.VariantType.Int32:
                return bad("BadOutOfRange")
            elif vt == ua.VariantType.String:
                value = v.strip().lower()       # the mode's name (documented)
            else:
                return bad("BadTypeMismatch")
        elif vt != ua.VariantType.Double:
            return bad("BadTypeMismatch")
        else:
            value = float(v)
        return await self._command_status(loop_name, action, value, user)

    async def _command_status(self, loop_name: str, action: str, value, user):
        """Submit a command as ``opcua:<user>``; its outcome as a StatusCode (see the module
        docstring)."""
        from asyncua import ua

        from runtime.interfaces import refusal_is_out_of_range

        def bad(name):
            return ua.StatusCode(getattr(ua.StatusCodes, name))

        cmd = await self.command(loop_name, action, value, f"opcua:{user.name}")
        if cmd is None:
            return bad("BadTimeout")
        if cmd.ok:
            return ua.StatusCode()
        cfg = self._configs.get(loop_name)
        if cfg is None:
            return bad("BadNodeIdUnknown")
        return bad("BadOutOfRange" if refusal_is_out_of_range(cfg, action, value)
                   else "BadInvalidState")

    async def _call(self, method: str, parent, *args):
        """A loop method (SetMode, SetSetpoint, SetOutput, Acknowledge) on loop object
        ``parent``: one argument of the declared type, then the command as a write is."""
        from asyncua import ua

        from runtime.opcua_space import LOOP_METHODS, MODES, SESSION_USER, is_writer

        def result(code, arg_results=()):
            return _call_result(code, arg_results)

        user = SESSION_USER.get()
        loop_name = self._loop_of.get(parent)
        if loop_name is None:
            return result("BadMethodInvalid")
        if not is_writer(user):
            return result("BadUserAccessDenied")
        action, _arg, vt, _doc = LOOP_METHODS[method]
        if len(args) < 1:
            return result("BadArgumentsMissing")
        if len(args) > 1:
            return result("BadTooManyArguments", ["Good"] + ["BadTooManyArguments"] * (len(args) - 1))
        arg = args[0]
        if arg.VariantType != getattr(ua.VariantType, vt):
            return result("BadInvalidArgument", ["BadTypeMismatch"])
        value = arg.Value
        if action == "mode":
            if not 0 <= value < len(MODES):
                return result("BadInvalidArgument", ["BadOutOfRange"])
            value = MODES[value]
        elif action == "ack":
            value = value or None              # "": every alarm of the loop
        status = await self._command_status(loop_name, action, value, user)
        return ua.CallMethodResult(StatusCode_=status, InputArgumentResults=[ua.StatusCode()])

    def _method_callback(self, method: str):
        """asyncua's method callback for ``method`` (it passes the object, not the method)."""
        async def callback(parent, *args):
            return await self._call(method, parent, *args)
        return callback

    async def _acknowledge_condition(self, parent, *args):
        """Acknowledge (AcknowledgeableConditionType) of a loop alarm's condition node
        ``parent`` with [EventId, Comment]: the ``ack`` command of that alarm."""
        from asyncua import ua

        from runtime.opcua_space import SESSION_USER, is_writer

        def code(name):
            return ua.StatusCode(getattr(ua.StatusCodes, name))

        key = self._conditions.condition_of(parent)
        if key is None:
            return code("BadNodeIdUnknown" if parent not in self._aspace else "BadMethodInvalid")
        user = SESSION_USER.get()
        if not is_writer(user):
            return code("BadUserAccessDenied")
        if len(args) < 2:
            return code("BadArgumentsMissing")
        if args[0].VariantType != ua.VariantType.ByteString:
            return _call_result("BadInvalidArgument", ["BadTypeMismatch", "Good"])
        if args[0].Value != self._conditions.last_event_id(key):
            return code("BadEventIdUnknown")
        if self._conditions.acked(key):
            return code("BadConditionBranchAlreadyAcked")
        return await self._command_status(key[0], "ack", key[1], user)


def _call_result(code: str, arg_results=()):
    """A method call's result: status ``code`` and one status per input argument (names)."""
    from asyncua import ua

    def status(name):
        return ua.StatusCode(getattr(ua.StatusCodes, name))
    return ua.CallMethodResult(StatusCode_=status(code),
                               InputArgumentResults=[status(c) for c in arg_results])


def _vtype(v) -> str:
    if isinstance(v, bool):
        return "Boolean"
    if isinstance(v, (int, float)):
        return "Double"
    return "String"


def _rules():
    from asyncua import ua
    from asyncua.crypto.permission_rules import USER_TYPES
    write_like = {ua.ObjectIds.WriteRequest_Encoding_DefaultBinary,
                  ua.ObjectIds.CallRequest_Encoding_DefaultBinary}
    # asyncua's list lacks ModifySubscription, which a client sends when the server revised
    # its subscription (runtime.opcua_limits); asyncua answers it with the revised values
    types = [*USER_TYPES, ua.ObjectIds.ModifySubscriptionRequest_Encoding_DefaultBinary]
    users = {ua.NodeId(t) for t in types}
    readers = {ua.NodeId(t) for t in types if t not in write_like}
    return users, readers


class _Rules:
    """Permission ruleset: users may use the user services (never the node management
    services of Admin); anonymous sessions the same without Write and Call. ``refuse_all``:
    every service is refused (for a plain channel the server does not offer)."""

    def __init__(self, refuse_all: bool = False):
        self._users, self._readers = _rules()
        self._refuse_all = refuse_all

    def check_validity(self, user, action_type_id, body) -> bool:
        from asyncua.crypto.permission_rules import UserRole

        from runtime.opcua_space import SESSION_USER
        SESSION_USER.set(user)              # for the services asyncua calls without the user
        if self._refuse_all:
            return False
        role = getattr(user, "role", UserRole.Anonymous)
        if role in (UserRole.User, UserRole.Admin):
            return action_type_id in self._users
        return action_type_id in self._readers


# ------------------------------------------------------------------------- the helper
def _main(argv=None) -> int:
    import argparse
    import getpass
    import sys
    p = argparse.ArgumentParser(prog="python -m runtime.opcua_server",
                                description="Manage the OPC UA password file (needs neither "
                                            "smcrt nor asyncua).")
    sub = p.add_subparsers(dest="cmd", required=True)
    pw = sub.add_parser("passwd", help="add or replace a user in a password file")
    pw.add_argument("file")
    pw.add_argument("user")
    pw.add_argument("--scheme", choices=["scrypt", "pbkdf2_sha256"], default="scrypt")
    pw.add_argument("--password-stdin", action="store_true",
                    help="read the password from the first line of stdin")
    pw.add_argument("--role", choices=["viewer", "operator", "engineer"],
                    help="the user's role (web faceplate; OPC UA: a viewer reads only); "
                         "without it: operator")
    pw.add_argument("--group", help="make the file readable by this group (mode 0640), for "
                                    "a service running as a member of it; without it an "
                                    "existing file keeps its owner, group and mode")
    args = p.parse_args(argv)
    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\n")
    else:
        password = getpass.getpass(f"password for {args.user}: ")
        if getpass.getpass("again: ") != password:
            print("passwords differ", file=sys.stderr)
            return 1
    try:
        PasswordFile.set_entry(args.file, args.user, password, args.scheme, args.group,
                               role=args.role)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"{args.user} written to {args.file}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
