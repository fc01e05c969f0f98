"""OPC UA logins: the password file, its hashes, the check off the event loop, and a per-address
backoff after failed logins.

* :func:`hash_password` / :func:`verify_password`: salted scrypt or PBKDF2 entries.
* :class:`PasswordFile`: ``name:entry`` or ``name:entry:role`` lines (:data:`ROLES`; without a
  role a user is an ``operator``, as every user of a file of the first format may write); an
  unknown user is checked against a dummy entry of the file's own parameters, so it costs what
  a known user costs (one hash).
* :class:`LoginBackoff` (``interfaces.opcua.login_backoff``, :class:`LoginBackoffSchema`):
  after ``failures`` failed logins from one address within ``window`` s, that address's logins
  are refused without a check for ``initial`` s, and every further failure before it is
  forgiven (no failure for ``maximum`` s, or a successful login) doubles that, up to
  ``maximum`` s.
* :class:`Logins`: one server's checks: the hash runs in a worker thread (hashlib releases
  the GIL), so other clients are served meanwhile; the backoff is consulted first; failures
  are logged with the address and user name, never the password.

Needs neither asyncua nor ``smcrt`` (``python3 -m runtime.opcua_server passwd`` uses it).
"""

from __future__ import annotations

import asyncio
import base64
import grp
import hashlib
import hmac
import logging
import os
import secrets
import time
from collections import Counter, deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

from pydantic import Field

from runtime.interfaces import InterfaceSchema, Seconds

log = logging.getLogger("runtime.opcua")

__all__ = ["DEFAULT_ROLE", "LoginBackoff", "LoginBackoffSchema", "Logins", "PasswordFile", "ROLES",
           "hash_password", "verify_password"]

ROLES = ("viewer", "operator", "engineer")
"""A user's role, least to most: ``viewer`` reads; ``operator`` also writes SP, mode, manual
output and acknowledges or shelves alarms; ``engineer`` also changes model and tuning."""
DEFAULT_ROLE = "operator"
"""The role of a ``name:entry`` line (no role written)."""

# ------------------------------------------------------------------------- hashes
_SCRYPT = dict(n=2 ** 14, r=8, p=1)
_PBKDF2_ITERATIONS = 600_000


def _b64(b: bytes) -> str:
    return base64.b64encode(b).decode()


def hash_password(password: str, scheme: str = "scrypt") -> str:
    """A salted hash entry for ``password``.

    ``scrypt$N$r$p$salt$hash`` (RFC 7914; N = 2^14, r = 8, p = 1, as recommended for
    interactive logins) or ``pbkdf2_sha256$iterations$salt$hash`` (RFC 8018, 600 000
    iterations, the OWASP 2023 figure for PBKDF2-HMAC-SHA256); salt and hash base64.
    """
    if not password:
        raise ValueError("password must not be empty")
    salt = secrets.token_bytes(16)
    pw = password.encode()
    if scheme == "scrypt":
        h = hashlib.scrypt(pw, salt=salt, dklen=32, **_SCRYPT)
        return f"scrypt${_SCRYPT['n']}${_SCRYPT['r']}${_SCRYPT['p']}${_b64(salt)}${_b64(h)}"
    if scheme == "pbkdf2_sha256":
        h = hashlib.pbkdf2_hmac("sha256", pw, salt, _PBKDF2_ITERATIONS)
        return f"pbkdf2_sha256${_PBKDF2_ITERATIONS}${_b64(salt)}${_b64(h)}"
    raise ValueError(f"scheme must be 'scrypt' or 'pbkdf2_sha256', got {scheme!r}")


def verify_password(password: str, entry: str) -> bool:
    """True if ``password`` matches a :func:`hash_password` entry (constant-time compare)."""
    try:
        parts = entry.split("$")
        pw = password.encode()
        if parts[0] == "scrypt" and len(parts) == 6:
            n, r, p = (int(x) for x in parts[1:4])
            salt, want = base64.b64decode(parts[4]), base64.b64decode(parts[5])
            got = hashlib.scrypt(pw, salt=salt, n=n, r=r, p=p, dklen=len(want),
                                 maxmem=256 * 1024 * 1024)
        elif parts[0] == "pbkdf2_sha256" and len(parts) == 4:
            salt, want = base64.b64decode(parts[2]), base64.b64decode(parts[3])
            got = hashlib.pbkdf2_hmac("sha256", pw, salt, int(parts[1]), len(want))
        else:
            return False
    except (ValueError, TypeError):
        return False
    return hmac.compare_digest(got, want)


def _dummy_entry(entries) -> str:
    """An entry nobody's password matches, with the parameters (scheme, cost, salt and hash
    lengths) most entries of ``entries`` have: verifying it costs what they cost. Default
    scrypt parameters for no entry."""
    shapes = Counter()
    for entry in entries:
        head, _, tail = entry.rpartition("$")
        prefix, _, salt = head.rpartition("$")
        try:
            shapes[(prefix, len(base64.b64decode(salt)), len(base64.b64decode(tail)))] += 1
        except ValueError:
            continue
    prefix, n_salt, n_hash = (shapes.most_common(1)[0][0] if shapes else
                              (f"scrypt${_SCRYPT['n']}${_SCRYPT['r']}${_SCRYPT['p']}", 16, 32))
    return f"{prefix}${_b64(secrets.token_bytes(n_salt))}${_b64(secrets.token_bytes(n_hash))}"


class PasswordFile:
    """Users and password hashes, one ``name:entry`` or ``name:entry:role`` per line (``#``
    comments; role one of :data:`ROLES`, :data:`DEFAULT_ROLE` when absent).

    The file should be readable by the runtime's user only (``0600`` or ``0640`` with the
    runtime's group); a world-readable file is refused. Reloaded when its mtime changes.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._mtime = None
        self._users: dict[str, str] = {}
        self._roles: dict[str, str] = {}
        self._dummy = _dummy_entry(())
        self._load()

    def _load(self) -> None:
        st = self.path.stat()
        if st.st_mode & 0o004:
            raise PermissionError(f"{self.path} is world-readable; chmod o-r it")
        users, roles = {}, {}
        for n, line in enumerate(self.path.read_text().splitlines(), 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            name, sep, entry = line.partition(":")
            entry, _, role = entry.partition(":")
            if not sep or not name or not entry:
                raise ValueError(f"{self.path}:{n}: expected 'user:hash' or 'user:hash:role'")
            role = role.strip() or DEFAULT_ROLE
            if role not in ROLES:
                raise ValueError(f"{self.path}:{n}: role {role!r} of {name!r} is not one of "
                                 f"{', '.join(ROLES)}")
            users[name], roles[name] = entry, role
        self._users, self._roles = users, roles
        self._dummy = _dummy_entry(users.values())
        self._mtime = st.st_mtime_ns

    def check(self, user: str, password: str) -> bool:
        """Whether ``password`` is ``user``'s; one hash whether the user exists or not."""
        try:
            if self.path.stat().st_mtime_ns != self._mtime:
                self._load()
        except (OSError, ValueError) as exc:
            log.error("password file %s: %s (keeping the previous users)", self.path, exc)
        entry = self._users.get(user)
        if entry is None:
            verify_password(password, self._dummy)
            return False
        return verify_password(password, entry)

    def role(self, user: str) -> str | None:
        """``user``'s role (:data:`ROLES`) as the file last read says; ``None``: no such user."""
        return self._roles.get(user)

    @staticmethod
    def set_entry(path: str | os.PathLike, user: str, password: str,
                  scheme: str = "scrypt", group: str | None = None,
                  role: str | None = None) -> None:
        """Add or replace ``user`` in the file at ``path``, atomically; ``role`` (one of
        :data:`ROLES`) is written after the hash, none means :data:`DEFAULT_ROLE`.

        An existing file keeps its owner, group and mode (never readable by others); a new
        one is created with mode 0600. ``group``: the file's group becomes that one, with
        mode 0640 (for a service that reads the file as a member of the group)."""
        if not user or ":" in user or any(c.isspace() for c in user):
            raise ValueError(f"user name must be non-empty without ':' or spaces, got {user!r}")
        if role is not None and role not in ROLES:
            raise ValueError(f"role must be one of {', '.join(ROLES)}, got {role!r}")
        p = Path(path)
        st = p.stat() if p.exists() else None
        lines = p.read_text().splitlines() if st is not None else []
        lines = [ln for ln in lines if ln.partition(":")[0].strip() != user]
        lines.append(f"{user}:{hash_password(password, scheme)}" + (f":{role}" if role else ""))
        mode = 0o600 if st is None else st.st_mode & 0o770
        uid, gid = (-1, -1) if st is None else (st.st_uid, st.st_gid)
        if group is not None:
            try:
                gid = grp.getgrnam(group).gr_gid
            except KeyError:
                raise ValueError(f"no group {group!r}") from None
            mode = 0o640
        tmp = p.with_name(p.name + ".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            with os.fdopen(fd, "w") as f:
                os.fchown(f.fileno(), uid, gid)
                os.fchmod(f.fileno(), mode)
                f.write("\n".join(lines) + "\n")
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        os.replace(tmp, p)


# ------------------------------------------------------------------------- backoff
class LoginBackoffSchema(InterfaceSchema):
    """``interfaces.opcua.login_backoff`` (:class:`LoginBackoff`)."""

    failures: Annotated[int, Field(ge=1)] = 3
    window: Seconds = 60.0
    initial: Seconds = 1.0
    maximum: Seconds = 300.0


@dataclass
class _Address:
    failures: deque = field(default_factory=deque)   # times of recent failures
    level: int = 0                                    # backoffs since last forgiven
    until: float = 0.0                                # refused until this time
    last: float = 0.0                                 # time of the last failure


class LoginBackoff:
    """Failed logins per client address and the backoff they earn (see the module
    docstring); times in s of ``clock`` (monotonic)."""

    _PRUNE_AT = 4096

    def __init__(self, failures: int = 3, window: float = 60.0, initial: float = 1.0,
                 maximum: float = 300.0, clock: Callable[[], float] = time.monotonic):
        if failures < 1 or not (window > 0 and initial > 0 and maximum >= initial):
            raise ValueError("login backoff needs failures >= 1, window > 0 and "
                             "0 < initial <= maximum")
        self.failures, self.window = int(failures), float(window)
        self.initial, self.maximum = float(initial), float(maximum)
        self.clock = clock
        self._addresses: dict[str, _Address] = {}

    @classmethod
    def from_schema(cls, s: LoginBackoffSchema) -> LoginBackoff:
        return cls(s.failures, s.window, s.initial, s.maximum)

    def blocked(self, address: str) -> float:
        """Seconds ``address`` is still refused without a check (0: not refused)."""
        a = self._addresses.get(address)
        return 0.0 if a is None else max(0.0, a.until - self.clock())

    def failed(self, address: str) -> float:
        """Record a failed login; the length (s) of the backoff it starts, 0 for none."""
        now = self.clock()
        a = self._addresses.get(address)
        if a is None:
            if len(self._addresses) >= self._PRUNE_AT:
                self._prune(now)
            a = self._addresses[address] = _Address()
        elif now - a.last > self.maximum:
            a.level = 0                                # forgiven
        a.last = now
        while a.failures and now - a.failures[0] > self.window:
            a.failures.popleft()
        a.failures.append(now)
        if a.level == 0 and len(a.failures) < self.failures:
            return 0.0
        duration = min(self.initial * 2 ** a.level, self.maximum)
        a.level += 1
        a.until = now + duration
        a.failures.clear()
        return duration

    def succeeded(self, address: str) -> None:
        self._addresses.pop(address, None)

    def _prune(self, now: float) -> None:
        for k in [k for k, a in self._addresses.items()
                  if now - a.last > self.maximum + self.window and now >= a.until]:
            del self._addresses[k]


# ------------------------------------------------------------------------- the checks
def _shown(user: str) -> str:
    """A user name as logged: repr, at most 64 characters of it."""
    return repr(user[:64] + ("..." if len(user) > 64 else ""))


class Logins:
    """The password checks of one server (see the module docstring).

    Args:
        passwords: the :class:`PasswordFile` (``None``: no password user exists; a login is
            still hashed against a dummy entry).
        backoff: the :class:`LoginBackoff` of failed logins.
        server: the server's name in the log lines (``"OPC UA"``, ``"web"``).

    ``checks``: how many passwords were hashed (the refusals of the backoff hash nothing).
    """

    def __init__(self, passwords: PasswordFile | None, backoff: LoginBackoff,
                 server: str = "OPC UA"):
        self.passwords = passwords
        self.backoff = backoff
        self.server = server
        self.checks = 0
        self._dummy = _dummy_entry(())
        self._executor = ThreadPoolExecutor(
            max_workers=1, thread_name_prefix=server.lower().replace(" ", "") + "-login")

    def role(self, user: str) -> str | None:
        """The role of ``user`` in the password file (:data:`ROLES`), ``None`` without one."""
        return None if self.passwords is None else self.passwords.role(user)

    def _check(self, user: str, password: str) -> bool:
        if self.passwords is None:
            verify_password(password, self._dummy)
            return False
        return self.passwords.check(user, password)

    async def check(self, address: str, user: str, password: str) -> bool:
        """Whether ``user``/``password`` may log in from ``address``; awaits the hash in the
        worker thread."""
        left = self.backoff.blocked(address)
        if left > 0:
            log.debug("%s: login of user %s from %s refused unchecked (backoff, %.1f s "
                      "left)", self.server, _shown(user), address, left)
            return False
        self.checks += 1
        ok = await asyncio.get_running_loop().run_in_executor(
            self._executor, self._check, user, password)
        if ok:
            self.backoff.succeeded(address)
            log.info("%s: user %s authenticated from %s", self.server, _shown(user), address)
            return True
        log.warning("%s: refused login of user %s from %s", self.server, _shown(user), address)
        duration = self.backoff.failed(address)
        if duration:
            log.warning("%s: failed logins from %s (last as user %s): its logins are "
                        "refused unchecked for %g s", self.server, address, _shown(user), duration)
        return False

    def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)
