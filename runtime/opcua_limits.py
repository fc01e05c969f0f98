"""Limits of the OPC UA server: sessions, their timeouts, subscriptions, operations per request.

asyncua leaves these open: its session counter is process-wide and never freed by a session
it forgets (a connection that creates a second session orphans the first; asyncua serves only
the newest), requested timeouts, lifetimes and queue sizes are granted as asked, and it
advertises 10 000 nodes per request. :class:`OpcUaLimits` is the ``interfaces.opcua.limits``
section; :class:`SessionTable` keeps the server's sessions by connection with their expiry;
the ``revise_*`` functions revise a client's requested parameters to the limits (OPC 10000-4
5.6.2 CreateSession, 5.13.2 CreateSubscription, 5.12.2 CreateMonitoredItems). The asyncua side
(where requests are refused or revised) is :mod:`runtime.opcua_stack`.

Units: the configuration is in seconds; OPC UA carries milliseconds (session timeout,
publishing interval) and counts of publishing intervals (lifetime, keep-alive).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Annotated

from pydantic import Field

from runtime.interfaces import InterfaceSchema, Seconds

__all__ = ["OpcUaLimits", "SessionTable", "TooManySessions", "revise_monitored_item",
           "revise_session_timeout", "revise_subscription"]

Count = Annotated[int, Field(ge=1, le=2 ** 31 - 1)]


class OpcUaLimits(InterfaceSchema):
    """``interfaces.opcua.limits``; every value is also what the server's ServerCapabilities
    and OperationLimits nodes say.

    Sessions: ``max_sessions`` in total, ``max_sessions_per_connection``; the session timeout a
    client asks for is revised into ``min_session_timeout..max_session_timeout`` (s), and a
    session without a request for that long is closed (its slot freed). Subscriptions:
    ``max_subscriptions_per_session``; the publishing interval is revised into
    ``min_publishing_interval..max_subscription_lifetime/3`` (s), the lifetime (lifetime count
    x publishing interval) to at most ``max_subscription_lifetime`` (s), the keep-alive to at
    most a third of it; monitored items' queue sizes to ``1..max_monitored_items_queue``.
    Operations per request (more: ``BadTooManyOperations``): ``max_nodes_per_read``,
    ``_write``, ``_browse``, ``_method_call``, ``_translate_browse_paths``,
    ``max_monitored_items_per_call``. New connections
    (:class:`~runtime.connection_pacer.ConnectionPacer`): served at most
    ``new_connections_per_s`` per second (``new_connections_burst`` at once after a quiet
    spell), the others wait in arrival order, at most ``max_waiting_connections`` (a newer one
    beyond is closed unread)."""

    max_sessions: Count = 32
    max_sessions_per_connection: Count = 2
    min_session_timeout: Seconds = 10.0
    max_session_timeout: Seconds = 600.0
    max_subscriptions_per_session: Count = 10
    min_publishing_interval: Seconds = 0.05
    max_subscription_lifetime: Seconds = 3600.0
    max_monitored_items_queue: Count = 100
    max_nodes_per_read: Count = 1000
    max_nodes_per_write: Count = 100
    max_nodes_per_browse: Count = 100
    max_nodes_per_method_call: Count = 100
    max_nodes_per_translate_browse_paths: Count = 500
    max_monitored_items_per_call: Count = 1000
    new_connections_per_s: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 20.0
    new_connections_burst: Count = 10
    max_waiting_connections: Annotated[int, Field(ge=0, le=10_000)] = 32

    def check(self) -> None:
        """``ValueError`` with a ``path`` for limits that contradict each other."""
        from drivers.base import ConfigKeyError
        if self.min_session_timeout > self.max_session_timeout:
            raise ConfigKeyError(("min_session_timeout",),
                                 f"min_session_timeout {self.min_session_timeout} s is above "
                                 f"max_session_timeout {self.max_session_timeout} s")
        if 3 * self.min_publishing_interval > self.max_subscription_lifetime:
            raise ConfigKeyError(("max_subscription_lifetime",),
                                 "max_subscription_lifetime must be at least 3 x "
                                 f"min_publishing_interval ({3 * self.min_publishing_interval} s)")


# ------------------------------------------------------------------------- revisions
def _clamp(value: float, low: float, high: float) -> float:
    """``value`` into ``low..high``; NaN (and what is not a number) gives ``low``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return low
    if not v >= low:        # NaN too
        return low
    return min(v, high)


def revise_session_timeout(limits: OpcUaLimits, requested_ms: float) -> float:
    """The session timeout granted for ``requested_ms`` (ms): within the configured range;
    0, negative or NaN (no wish) gives the maximum."""
    low, high = limits.min_session_timeout * 1e3, limits.max_session_timeout * 1e3
    try:
        if not float(requested_ms) > 0:
            return high
    except (TypeError, ValueError):
        return high
    return _clamp(requested_ms, low, high)


def revise_subscription(limits: OpcUaLimits, params) -> None:
    """Revise ``params`` (CreateSubscriptionParameters: RequestedPublishingInterval ms,
    RequestedLifetimeCount, RequestedMaxKeepAliveCount) in place, before asyncua grants them
    as asked: interval within ``min_publishing_interval..max_subscription_lifetime/3``; 0 or
    negative gives the fastest (OPC 10000-4 5.13.2.2); keep-alive 0 gives 1; lifetime at least
    3 keep-alives and at most ``max_subscription_lifetime``."""
    lifetime_ms = limits.max_subscription_lifetime * 1e3
    interval = _clamp(params.RequestedPublishingInterval, limits.min_publishing_interval * 1e3,
                      lifetime_ms / 3)
    most = max(3, math.floor(lifetime_ms / interval))         # publishing intervals
    keep_alive = int(_clamp(params.RequestedMaxKeepAliveCount, 1, most // 3))
    lifetime = int(_clamp(params.RequestedLifetimeCount, 3 * keep_alive, most))
    params.RequestedPublishingInterval = interval
    params.RequestedMaxKeepAliveCount = keep_alive
    params.RequestedLifetimeCount = lifetime


def revise_monitored_item(limits: OpcUaLimits, parameters) -> None:
    """Revise MonitoringParameters in place: QueueSize within 1..max_monitored_items_queue
    (0 asks for the default, 1)."""
    parameters.QueueSize = int(_clamp(parameters.QueueSize, 1, limits.max_monitored_items_queue))


# ------------------------------------------------------------------------- sessions
class TooManySessions(Exception):
    """A session beyond the limits (``str``: which one)."""


class SessionTable:
    """The sessions of one server, each with its connection, timeout (s) and the time of its
    last request (s, ``clock``: monotonic).

    Sessions and connections are opaque keys here; :mod:`runtime.opcua_stack` closes what
    :meth:`expired` and :meth:`of` return."""

    def __init__(self, limits: OpcUaLimits, clock: Callable[[], float] = time.monotonic):
        self.limits = limits
        self.clock = clock
        self._sessions: dict = {}          # session -> [connection, timeout, last request]

    def __len__(self) -> int:
        return len(self._sessions)

    def __iter__(self):
        return iter(list(self._sessions))

    def __contains__(self, session) -> bool:
        return session in self._sessions

    def of(self, connection) -> list:
        """The sessions created on ``connection``, oldest first."""
        return [s for s, (c, _, _) in self._sessions.items() if c is connection]

    def admit(self, connection) -> None:
        """Raise :class:`TooManySessions` unless one more session may be created on
        ``connection``."""
        if len(self._sessions) >= self.limits.max_sessions:
            raise TooManySessions(f"the server has {len(self._sessions)} sessions "
                                  f"(max_sessions {self.limits.max_sessions})")
        n = len(self.of(connection))
        if n >= self.limits.max_sessions_per_connection:
            raise TooManySessions(f"the connection has {n} sessions (max_sessions_per_connection "
                                  f"{self.limits.max_sessions_per_connection})")

    def add(self, connection, session, timeout: float) -> None:
        self._sessions[session] = [connection, float(timeout), self.clock()]

    def touch(self, session) -> None:
        """A request for ``session``: its timeout starts again."""
        entry = self._sessions.get(session)
        if entry is not None:
            entry[2] = self.clock()

    def remove(self, session) -> None:
        self._sessions.pop(session, None)

    def expired(self) -> list:
        """Sessions without a request for longer than their timeout (still in the table)."""
        now = self.clock()
        return [s for s, (_, timeout, last) in self._sessions.items() if now - last > timeout]
