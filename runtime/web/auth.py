"""Who may do what on the web faceplate: roles, sessions and CSRF tokens.

* Users and roles come from the password file the OPC UA server uses
  (:class:`runtime.opcua_logins.PasswordFile`, ``name:hash[:role]``); the password check is
  :class:`runtime.opcua_logins.Logins` (hash in a worker thread, one hash for an unknown user,
  per-address backoff).
* :data:`MAY`: the command actions each role may send (:data:`runtime.opcua_logins.ROLES`).
* :class:`Sessions`: a random session id (the ``smcrt_session`` cookie: HttpOnly,
  SameSite=Strict, Secure over HTTPS) -> :class:`Session` (user, role, CSRF token, expiry).
  Every POST of a logged-in user carries the session's CSRF token in the ``X-CSRF-Token``
  header (session-bound); the login form, before any session, a double-submit token (the
  ``smcrt_login`` cookie and the form field must be equal).
"""

from __future__ import annotations

import hmac
import secrets
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["ANONYMOUS", "MAY", "Session", "Sessions", "same_token"]

OPERATOR_ACTIONS = frozenset({"sp", "mode", "output", "ack", "shelve", "unshelve"})
MAY: dict[str, frozenset] = {
    "viewer": frozenset(),
    "operator": OPERATOR_ACTIONS,
    "engineer": OPERATOR_ACTIONS | {"tuning", "model", "apply"},
}
"""Role -> the command actions (:class:`runtime.scan.Command`) it may send, and ``apply``:
the review and apply of a proposal (:mod:`runtime.web.proposals`)."""

ANONYMOUS = "anonymous"
"""The user name of a visitor without a session (``allow_anonymous``: a viewer)."""


def same_token(a: str | None, b: str | None) -> bool:
    """Whether two tokens are present and equal (constant-time compare)."""
    return bool(a) and bool(b) and hmac.compare_digest(str(a).encode(), str(b).encode())


@dataclass
class Session:
    """One logged-in browser: ``user``, ``role``, ``csrf`` (its token for POSTs),
    ``expires`` (monotonic s; renewed by every request)."""

    id: str
    user: str
    role: str
    csrf: str
    expires: float

    def may(self, action: str) -> bool:
        return action in MAY.get(self.role, ())


class Sessions:
    """The sessions of one server (event-loop thread only).

    ``timeout``: s of inactivity after which a session ends; ``limit``: sessions kept at
    most (a new one beyond ends the least recently used)."""

    def __init__(self, timeout: float = 1800.0, limit: int = 1024,
                 clock: Callable[[], float] = time.monotonic):
        if not timeout > 0:
            raise ValueError(f"session_timeout must be > 0 s, got {timeout!r}")
        self.timeout = float(timeout)
        self.limit = int(limit)
        self.clock = clock
        self._by_id: OrderedDict[str, Session] = OrderedDict()

    def new(self, user: str, role: str) -> Session:
        while len(self._by_id) >= self.limit:
            self._by_id.popitem(last=False)
        s = Session(secrets.token_urlsafe(32), user, role, secrets.token_urlsafe(32),
                    self.clock() + self.timeout)
        self._by_id[s.id] = s
        return s

    def get(self, sid: str | None) -> Session | None:
        """The live session of id ``sid`` (renewed), ``None`` when unknown or expired."""
        if not sid:
            return None
        s = self._by_id.get(sid)
        if s is None:
            return None
        now = self.clock()
        if now >= s.expires:
            del self._by_id[sid]
            return None
        s.expires = now + self.timeout
        self._by_id.move_to_end(sid)
        return s

    def end(self, sid: str | None) -> None:
        self._by_id.pop(sid or "", None)

    def __len__(self) -> int:
        return len(self._by_id)
