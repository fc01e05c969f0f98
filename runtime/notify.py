"""systemd notifications from the scan thread: ``READY``, ``STOPPING``, ``STATUS`` and the
``WATCHDOG=1`` pings.

:class:`SystemdNotifier` is a housekeeping hook run by the scan thread at the end of a scan
(cheap, non-blocking): ``WATCHDOG=1`` once per *healthy* batch of scans (``interval`` seconds
of scan time, by default half of systemd's ``WatchdogSec``), ``STATUS=`` lines when the summary
changes. A batch is healthy when the scan watchdog did not trip during it; a hung scan runs no
hook at all, so the pings stop and systemd restarts the service after ``WatchdogSec``.

:func:`sd_notify` is the protocol of ``sd_notify(3)`` without libsystemd: one datagram of
``KEY=VALUE`` lines to the ``AF_UNIX`` socket named by ``$NOTIFY_SOCKET`` (a path, or a name
in the abstract namespace when it starts with ``@``). See systemd's ``sd_notify(3)`` and
``systemd.service(5)`` (``Type=notify``, ``WatchdogSec=``, ``$WATCHDOG_USEC``,
``$WATCHDOG_PID``).

The operator interfaces' plumbing (scan snapshots for OPC UA and the Modbus view, the
interfaces started and stopped together) is :mod:`runtime.interfaces`.
"""

from __future__ import annotations

import logging
import os
import socket

from runtime.interfaces import Interface, InterfaceSchema, Seconds
from runtime.scan import Executive

log = logging.getLogger("runtime.notify")

__all__ = ["Notifier", "SystemdNotifier", "SystemdSchema", "sd_notify", "watchdog_interval"]


# ------------------------------------------------------------------------------ sd_notify
def _address(name: str) -> str | bytes:
    if name.startswith("@"):
        return b"\0" + name[1:].encode()      # abstract namespace (Linux)
    return name


class Notifier:
    """A connection to ``$NOTIFY_SOCKET`` (or ``address``); a no-op when there is none.

    :meth:`send` never blocks and never raises: a notification that cannot be delivered is
    dropped (systemd is gone or the service runs outside systemd) and counted in ``errors``.
    """

    def __init__(self, address: str | None = None):
        self.address = address if address is not None else os.environ.get("NOTIFY_SOCKET")
        self.sent = 0
        self.errors = 0
        self._sock: socket.socket | None = None
        if self.address:
            if not (self.address.startswith("/") or self.address.startswith("@")):
                raise ValueError(f"NOTIFY_SOCKET must be an absolute path or an abstract name "
                                 f"starting with '@', got {self.address!r}")
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def send(self, *lines: str) -> bool:
        """Send ``KEY=VALUE`` lines in one datagram; True if it was handed to the kernel."""
        if self._sock is None:
            return False
        try:
            self._sock.sendto("\n".join(lines).encode(), _address(self.address))
        except OSError as exc:
            self.errors += 1
            if self.errors == 1:
                log.warning("sd_notify to %s failed: %s (further failures not logged)",
                            self.address, exc)
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def sd_notify(*lines: str, address: str | None = None) -> bool:
    """One notification, e.g. ``sd_notify("READY=1", "STATUS=running")``; False outside
    systemd (no ``$NOTIFY_SOCKET``) or when it could not be sent."""
    n = Notifier(address)
    try:
        return n.send(*lines)
    finally:
        n.close()


def watchdog_interval(environ: dict | None = None) -> float | None:
    """Seconds between ``WATCHDOG=1`` pings: half of ``$WATCHDOG_USEC`` (as systemd
    recommends), or ``None`` when systemd expects none (unset, or ``$WATCHDOG_PID`` names
    another process)."""
    env = os.environ if environ is None else environ
    usec = env.get("WATCHDOG_USEC")
    if not usec:
        return None
    pid = env.get("WATCHDOG_PID")
    if pid and pid.isdigit() and int(pid) != os.getpid():
        return None
    try:
        v = int(usec)
    except ValueError:
        log.warning("WATCHDOG_USEC=%r is not an integer: no watchdog pings", usec)
        return None
    return v / 2e6 if v > 0 else None


# ------------------------------------------------------------------------------ systemd
class SystemdSchema(InterfaceSchema):
    """``interfaces.systemd``: READY/STOPPING/STATUS when ``$NOTIFY_SOCKET`` is set (unless
    ``notify`` is false), WATCHDOG=1 per healthy batch when systemd set ``$WATCHDOG_USEC``
    (``watchdog``); ``status_interval``: s between STATUS checks (see :class:`SystemdNotifier`)."""

    notify: bool = True
    watchdog: bool = True
    status_interval: Seconds | None = None


class SystemdNotifier(Interface):
    """Housekeeping hook: ``WATCHDOG=1`` per healthy batch, ``STATUS=`` on change.

    Args:
        executive: the executive; the notifier appends itself to its housekeeping hooks.
        notifier: where to send (default ``$NOTIFY_SOCKET``).
        interval: seconds of scan time per batch; default :func:`watchdog_interval` (half of
            ``WatchdogSec``), else 5 s for ``STATUS`` lines alone; never longer than
            :func:`watchdog_interval` while pinging.
        watchdog: send ``WATCHDOG=1`` (default: when systemd set ``$WATCHDOG_USEC``).

    :meth:`ready` (after start-up) and :meth:`stopping` are called by the runner.

    The ``systemd`` interface kind: on whenever ``$NOTIFY_SOCKET`` is set (a ``Type=notify``
    unit waits for READY), with or without its section, unless ``notify: false``.
    """

    config_schema = SystemdSchema

    @classmethod
    def implicit_section(cls, context) -> SystemdSchema | None:
        return SystemdSchema() if os.environ.get("NOTIFY_SOCKET") else None

    @classmethod
    def from_config(cls, section: SystemdSchema, *, executive: Executive,
                    context) -> SystemdNotifier | None:
        if not (os.environ.get("NOTIFY_SOCKET") and section.notify):
            return None
        return cls(executive, interval=section.status_interval,
                   watchdog=None if section.watchdog else False)

    def start(self) -> None:
        """Nothing to start: the hook runs from construction, READY waits for :meth:`ready`."""

    def stop(self) -> None:
        self.notifier.close()

    def __init__(self, executive: Executive, notifier: Notifier | None = None,
                 interval: float | None = None, watchdog: bool | None = None):
        self.executive = executive
        self.notifier = notifier if notifier is not None else Notifier()
        wd = watchdog_interval()
        if interval is None:
            interval = wd if wd is not None else 5.0
        elif wd is not None and (watchdog is None or watchdog):
            interval = min(interval, wd)
        if not interval > 0:
            raise ValueError(f"interval must be > 0 s, got {interval!r}")
        self.interval = float(interval)
        self.watchdog = (wd is not None) if watchdog is None else bool(watchdog)
        self._next_t: float | None = None
        self._trips = 0
        self._status = ""
        self.pings = 0
        self.unhealthy_batches = 0
        executive.housekeeping.append(self)

    def summary(self) -> str:
        ex = self.executive
        auto = sum(1 for b in ex.blocks.values() if b.automatic)
        alarms = sum(len(b.alarms.active) for b in ex.blocks.values())
        trips = ex.watchdog.trips if ex.watchdog else 0
        return (f"running: {len(ex.blocks)} loop(s), {auto} automatic, {alarms} alarm(s) "
                f"active; overruns {ex.scan_stats.overruns}, watchdog trips {trips}")

    def ready(self, message: str | None = None) -> bool:
        self._status = message or self.summary()
        return self.notifier.send("READY=1", f"STATUS={self._status}", f"MAINPID={os.getpid()}")

    def stopping(self, message: str = "stopping: outputs to safe values") -> bool:
        return self.notifier.send("STOPPING=1", f"STATUS={message}")

    def __call__(self, ex: Executive, t: float) -> None:
        if self._next_t is None:
            self._next_t = t + self.interval
            self._trips = ex.watchdog.trips if ex.watchdog else 0
            return
        if t + 1e-9 < self._next_t:
            return
        self._next_t = t + self.interval
        trips = ex.watchdog.trips if ex.watchdog else 0
        healthy = trips == self._trips
        self._trips = trips
        lines = []
        if self.watchdog:
            if healthy:
                lines.append("WATCHDOG=1")
                self.pings += 1
            else:
                self.unhealthy_batches += 1
        status = self.summary()
        if status != self._status:
            self._status = status
            lines.append(f"STATUS={status}")
        if lines:
            self.notifier.send(*lines)
