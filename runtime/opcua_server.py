"""OPC UA server for operators and SCADA (asyncua), in its own thread and event loop.

Address space (namespace ``urn:smc-runtime``, string node ids; ``docs/operator-interfaces.md``
has the full table)::

    Objects/SMCRuntime/
      Scan/        Period (s), Time (s), Scans, Overruns, SkippedPeriods, WatchdogTrips,
                   MaxLatencyUs, CommandsLogged
      Loops/<loop>/
                   SP (writable), WorkingSP, PV, OP (writable in MANUAL), Mode (writable),
                   Quality, Limited, Fallback, Tracking, WatchdogTripped, Alarms, Law,
                   SPLow, SPHigh, OPLow, OPHigh, Tuning/<param>, TuningJSON

Values come from the scan thread's snapshots (:class:`runtime.interfaces.ScanBridge`); this thread
never reads a block. PV carries the quality of its sample as the OPC UA status code (GOOD:
Good, STALE: UncertainLastUsableValue, OUT_OF_RANGE: UncertainEngineeringUnitsExceeded, BAD:
BadSensorFailure).

Security model: anonymous sessions may read, browse and subscribe, never write (the service is
refused with BadUserAccessDenied). Authenticated users (username/password checked against a
file of scrypt or PBKDF2 hashes, see :func:`hash_password`; or a trusted client certificate
mapped to a user name) may write SP, Mode and OP, nothing else. Every write becomes a
:class:`~runtime.scan.Command` with source ``opcua:<user>``, applied at the start of the next
scan; the write is answered after that scan: Good when applied, BadOutOfRange for a value
outside the loop's limits (or an unknown mode; nothing is applied), BadInvalidState when the
loop's state forbids it (OP outside MANUAL, SP in CASCADE, AUTO with a bad PV),
BadTypeMismatch for a value of the wrong type, BadTimeout when no scan took it within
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

# (tag, snapshot key, variant type name); writable tags map to command actions
_LOOP_TAGS = [
    ("SP", "sp_target", "Double"), ("WorkingSP", "sp", "Double"), ("PV", "pv", "Double"),
    ("OP", "op", "Double"), ("Mode", "mode", "String"), ("Quality", "quality", "String"),
    ("Limited", "limited", "Boolean"), ("Fallback", "fallback", "String"),
    ("Tracking", "tracking", "Boolean"), ("WatchdogTripped", "watchdog_tripped", "Boolean"),
    ("AwaitingPV", "awaiting_pv", "Boolean"),
    ("Alarms", "alarms", "String"), ("Law", "law", "String"),
]
_WRITABLE = {"SP": "sp", "OP": "output", "Mode": "mode"}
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
        executive: the running (or about to run) :class:`~runtime.scan.Executive`.
        bridge: the :class:`~runtime.interfaces.ScanBridge` giving snapshots and command
            completions (one is created, at ``publish_interval``, when omitted).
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

    def __init__(self, executive, bridge=None, *, host: str = "127.0.0.1", port: int = 4840,
                 users=None, certificate_users: dict | None = None, certificate=None,
                 private_key=None, security=("none",), allow_anonymous: bool = True,
                 publish_interval: float = 0.5, write_timeout: float = 2.0,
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
        super().__init__(executive, bridge, publish_interval, write_timeout)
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
        self._tuning_keys = {n: dict(b.law_spec.tuning) for n, b in executive.blocks.items()}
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
    def from_config(cls, section: OpcUaSchema, *, executive, context) -> OpcUaServer:
        def res(key, v):
            return str(context.resolve(key if isinstance(key, tuple) else (key,), v)) if v else None
        trust = section.trust_list
        return cls(executive, context.bridge, host=section.host, port=section.port,
                   users=res("users_file", section.users_file),
                   certificate_users={n: str(context.resolve(("certificate_users", n), p))
                                      for n, p in section.certificate_users.items()},
                   certificate=res("certificate", section.certificate),
                   private_key=res("private_key", section.private_key),
                   security=section.security, allow_anonymous=section.allow_anonymous,
                   publish_interval=section.publish_interval,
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
            """Writes to SP/Mode/OP become commands; anything else as asyncua does it."""

            async def write(self, params, user=None):
                from asyncua.crypto.permission_rules import User, UserRole
                user = user if user is not None else User(role=UserRole.Admin)
                out = []
                for wv in params.NodesToWrite:
                    target = handler._targets.get(wv.NodeId)
                    if target is None:
                        out.extend(await super().write(
                            ua.WriteParameters(NodesToWrite=[wv]), user))
                    else:
                        out.append(await handler._write(target, wv, user))
                return out

        server.iserver.attribute_service = CommandWrites(self._aspace)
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
        root = await server.nodes.objects.add_object(ua.NodeId("SMCRuntime", idx), f"{idx}:SMCRuntime")
        scan = await root.add_object(ua.NodeId("Scan", idx), f"{idx}:Scan")
        for tag, _key, vt in _SCAN_TAGS:
            await self._var(scan, idx, f"Scan.{tag}", tag, vt)
        loops = await root.add_folder(ua.NodeId("Loops", idx), f"{idx}:Loops")
        for name, cfg in self._configs.items():
            obj = await loops.add_object(ua.NodeId(name, idx), f"{idx}:{name}")
            for tag, _key, vt in _LOOP_TAGS:
                array = tag == "Alarms"
                var = await self._var(obj, idx, f"{name}.{tag}", tag, vt, array=array)
                if tag in _WRITABLE:
                    await var.set_writable()
                    self._targets[var.nodeid] = (name, _WRITABLE[tag])
            for tag, v in (("SPLow", cfg.sp_low), ("SPHigh", cfg.sp_high),
                           ("OPLow", cfg.op_low), ("OPHigh", cfg.op_high)):
                await self._var(obj, idx, f"{name}.{tag}", tag, "Double", init=float(v))
            tun = await obj.add_object(ua.NodeId(f"{name}.Tuning", idx), f"{idx}:Tuning")
            for key, v in self._tuning_keys[name].items():
                await self._var(tun, idx, f"{name}.Tuning.{key}", key, _vtype(v), init=v)
            await self._var(obj, idx, f"{name}.TuningJSON", "TuningJSON", "String")

    async def _var(self, parent, idx, nid: str, browse: str, vt: str, array: bool = False,
                   init=None):
        from asyncua import ua
        vtype = getattr(ua.VariantType, vt)
        if init is None:
            init = [] if array else {"Double": math.nan, "String": "", "Boolean": False,
                                     "UInt64": 0}[vt]
        node_id = ua.NodeId(nid, idx)
        var = await parent.add_variable(node_id, f"{idx}:{browse}", ua.Variant(init, vtype))
        self._nodes[node_id] = [vtype, None]
        return var

    # -- values from the scan thread -----------------------------------------------------------
    async def _apply(self, snap: dict) -> None:
        from asyncua import ua
        idx = self._ns
        sc = snap["scan"]
        for tag, key, _vt in _SCAN_TAGS:
            await self._set(ua.NodeId(f"Scan.{tag}", idx), snap["t"] if key is None else sc[key])
        for name, st in snap["loops"].items():
            for tag, key, _vt in _LOOP_TAGS:
                v = st[key]
                status = None
                if tag == "PV":
                    status = _QUALITY_STATUS.get(st["quality"], "BadSensorFailure")
                if v is None:
                    v = ""
                await self._set(ua.NodeId(f"{name}.{tag}", idx), v, status)
            tuning = st["tuning"]
            for key, v in tuning.items():
                nid = ua.NodeId(f"{name}.Tuning.{key}", idx)
                if nid in self._nodes:
                    await self._set(nid, v)
            await self._set(ua.NodeId(f"{name}.TuningJSON", idx),
                            json.dumps(tuning, sort_keys=True, default=str))

    async def _set(self, nid, value, status: str | None = None) -> None:
        """Write a value into the address space (subscriptions see it) if it changed."""
        from asyncua import ua
        entry = self._nodes[nid]
        vtype = entry[0]
        if vtype == ua.VariantType.Double:
            value = float(value)
        elif vtype == ua.VariantType.UInt64:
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
                          StatusCode_=ua.StatusCode(getattr(ua.StatusCodes, status or "Good")))
        await self._aspace.write_attribute_value(nid, ua.AttributeIds.Value, dv)

    # -- writes from clients -------------------------------------------------------------------
    async def _write(self, target, wv, user):
        from asyncua import ua
        from asyncua.crypto.permission_rules import UserRole

        from runtime.interfaces import refusal_is_out_of_range

        def bad(name):
            return ua.StatusCode(getattr(ua.StatusCodes, name))

        loop_name, action = target
        if user.role not in (UserRole.User, UserRole.Admin) or not user.name:
            return bad("BadUserAccessDenied")
        if wv.AttributeId != ua.AttributeIds.Value:
            return bad("BadNotWritable")
        if wv.IndexRange:
            return bad("BadWriteNotSupported")
        v = wv.Value.Value.Value if wv.Value is not None and wv.Value.Value is not None else None
        if action == "mode":
            if not isinstance(v, str):
                return bad("BadTypeMismatch")
            value = v.strip().lower()
        else:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                return bad("BadTypeMismatch")
            value = float(v)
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
    users = {ua.NodeId(t) for t in USER_TYPES}
    readers = {ua.NodeId(t) for t in USER_TYPES if t not in write_like}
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
        PasswordFile.set_entry(args.file, args.user, password, args.scheme, args.group)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"{args.user} written to {args.file}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
