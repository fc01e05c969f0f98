"""The interface process: OPC UA and the Modbus view (every kind with ``process =
"interface"``) served beside the scan's process, never in it.

The scan process (``smcrt run``) holds an :class:`InterfaceProcess`, one member of its
:class:`~runtime.interfaces.Interfaces`. Its supervisor thread (created before the real-time
options, so it and its children keep the normal policy) starts::

    python -m runtime.interface_process DATA_FD CONTROL_FD SCAN_CPUS

(``SCAN_CPUS``: the scan's ``scan.realtime.cpus``, comma-separated, empty when not pinned: the
child runs on the other CPUs, :func:`child_cpus`)

with two inherited ``SOCK_SEQPACKET`` sockets: ``DATA`` is the channel of
:mod:`runtime.interface_channel` (snapshots and commands, read by the scan thread);
``CONTROL`` carries the child's ``["ready", [description, ...]]``, ``["error", text]``,
``["heartbeat"]`` and ``["reconfigured", kind, ok, message]`` to the supervisor (JSON: the scan
process never unpickles what the process facing the network sends), and the supervisor's
``["reconfigure", kind, SECTION]`` (an online change, :meth:`InterfaceProcess.reconfigure`;
the section pickled, base64) to the child. The static facts (every kind's validated section and
its file-name resolver, :class:`~runtime.interface_channel.ScanFacts`, the newest snapshot,
the heartbeat interval) are pickled on the child's stdin: the child never reads the YAML.

Supervision (the scan never waits on any of it): a child that exits (a SIGKILL) or sends no
heartbeat for ``heartbeat_timeout`` s (a SIGSTOP, a hung event loop: SIGKILLed then) is
logged, raises the runtime alarm ``interface_process`` (``smcrt status``, and the snapshot)
and is started again after a backoff doubling from :data:`RESTART_MIN` to
``restart_max`` s (back to the minimum after :data:`HEALTHY` s of healthy running); the alarm
clears when the new child serves. The child dies with its parent (``PR_SET_PDEATHSIG`` and end
of file on its sockets). Its log lines go to the same stderr, prefixed ``interfaces:``.
"""

from __future__ import annotations

import base64
import ctypes
import json
import logging
import os
import pickle
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, replace

from runtime.interface_channel import ScanEnd, ScanFacts, ScanLink, channel
from runtime.interfaces import Interface, InterfaceContext, Interfaces, InterfaceSchema, Seconds

log = logging.getLogger("runtime.interfaces")

__all__ = ["HEALTHY", "HEARTBEAT_TIMEOUT", "InterfaceProcess", "InterfaceProcessSchema", "Kind",
           "RESTART_MAX", "RESTART_MIN", "build_served", "child_cpus", "main"]

HEARTBEAT_TIMEOUT = 5.0
"""Seconds without a heartbeat after which the child is taken as hung (killed, restarted)."""
RESTART_MIN = 1.0
"""Seconds before the first restart; doubled at each failure up to ``restart_max``."""
RESTART_MAX = 30.0
HEALTHY = 60.0
"""Seconds of running after which a failure restarts after :data:`RESTART_MIN` again."""
MAX_HISTORY = 100_000
"""Trend rows (one per snapshot) the scan's end keeps at most for a restarted child."""
START_TIMEOUT = 60.0
"""Seconds the child has to serve (import, bind, load certificates) before it is a failure."""


@dataclass(frozen=True)
class Kind:
    """One interface kind for the child: its key, its class (``"module:Class"``), its
    validated section and the resolver of the file names written in it (picklable)."""

    kind: str
    target: str
    section: object
    resolve: object


class InterfaceProcessSchema(InterfaceSchema):
    """``interfaces.interface_process`` (optional): supervision of the interface process."""

    heartbeat_timeout: Seconds = HEARTBEAT_TIMEOUT
    restart_max: Seconds = RESTART_MAX


@dataclass(frozen=True)
class _Facts:
    kinds: tuple
    scan: ScanFacts
    snapshot: dict | None
    heartbeat: float
    history: tuple = ()
    control_socket: str | None = None


class InterfaceProcess(Interface):
    """The scan side of the interface process: starts, watches and restarts it.

    Args:
        executive: the executive; a :class:`~runtime.interface_channel.ScanEnd` hook is added
            to it at :meth:`start`, publishing every ``publish_interval`` s of scan time.
        kinds: the :class:`Kind` entries to serve.
        heartbeat_timeout, restart_max: supervision (s).

    :meth:`start` returns once the first child serves and raises its error (``RuntimeError``:
    a port in use, a missing password file) when it cannot; later failures are restarts.
    The ``interface_process`` kind: built whenever a kind with ``process = "interface"`` is
    configured (its section only tunes the supervision).
    """

    process = "scan"
    config_schema = InterfaceProcessSchema

    @classmethod
    def implicit_section(cls, context) -> InterfaceProcessSchema:
        return InterfaceProcessSchema()

    @classmethod
    def from_config(cls, section: InterfaceProcessSchema, *, executive,
                    context) -> InterfaceProcess | None:
        if not context.served:
            return None
        return cls(executive, context.served,
                   publish_interval=min(k.section.publish_interval for k in context.served),
                   heartbeat_timeout=section.heartbeat_timeout, restart_max=section.restart_max,
                   avoid_cpus=context.scan_cpus)

    def __init__(self, executive, kinds, *, publish_interval: float = 0.5,
                 heartbeat_timeout: float = HEARTBEAT_TIMEOUT, restart_max: float = RESTART_MAX,
                 avoid_cpus: Iterable[int] | None = None):
        self.executive = executive
        #: the scan's CPUs (``scan.realtime.cpus``): the child runs on the others, if any
        self.avoid_cpus = tuple(sorted(set(avoid_cpus))) if avoid_cpus else ()
        self.kinds = tuple(kinds)
        self.publish_interval = float(publish_interval)
        self.heartbeat_timeout = float(heartbeat_timeout)
        self.restart_max = float(restart_max)
        self.facts = ScanFacts.of(executive)
        #: the scan process's control socket (set by the builder when it has one): the
        #: served kinds' ``context.socket_path`` (the web faceplate's proposals and apply)
        self.control_socket: str | None = None
        # trend rows kept for a restarted child: the longest trend a kind shows
        self.history = min(MAX_HISTORY, max(
            [int(getattr(k.section, "trend_minutes", 0) * 60 / self.publish_interval) + 1
             for k in self.kinds if getattr(k.section, "trend_minutes", 0)] or [0]))
        self.end: ScanEnd | None = None
        self.descriptions: list[str] = []
        self.pid: int | None = None
        self._proc: subprocess.Popen | None = None
        self._ctl: socket.socket | None = None
        self._retired: socket.socket | None = None      # the last child's data socket
        self._stop = threading.Event()
        self._replies: queue.Queue = queue.Queue()      # the child's "reconfigured" answers
        self._reconfiguring = threading.Lock()
        self._first = threading.Event()
        self._first_error: str | None = None
        self._thread: threading.Thread | None = None

    # -- life cycle (main thread) ----------------------------------------------------------
    def start(self) -> None:
        # a kind that shows trends (the web faceplate) also gets the statistics samples
        self.end = ScanEnd(self.executive, self.publish_interval, self.history,
                           samples=self.history > 0)
        self._thread = threading.Thread(target=self._supervise, name="interface-supervisor",
                                        daemon=True)
        self._thread.start()
        self._first.wait()
        if self._first_error is not None:
            self._thread.join(10)
            self.end.close()
            raise RuntimeError(self._first_error)

    def describe(self) -> str | None:
        return ", ".join(self.descriptions) or None

    def stop(self) -> None:
        self._stop.set()
        self._terminate()
        if self._thread is not None:
            self._thread.join(15)
            self._thread = None
        if self.end is not None:
            self.end.close()
        if self._retired is not None:
            self._retired.close()
            self._retired = None

    # -- supervisor thread -----------------------------------------------------------------
    def _supervise(self) -> None:
        backoff = RESTART_MIN
        while not self._stop.is_set():
            started = time.monotonic()
            error = self._spawn()
            if not self._first.is_set():
                self._first_error = error
                self._first.set()
                if error is not None:
                    self._reap()
                    return
            if error is None:
                if self.end.fault is not None:
                    log.info("interface process %d serves again (%s): alarm %s cleared",
                             self.pid, ", ".join(self.descriptions), ScanEnd.ALARM)
                self.end.fault = None
                reason = self._watch()
            else:
                reason = f"failed to start: {error}"
            self._reap()
            if self._stop.is_set():
                return
            if time.monotonic() - started >= HEALTHY:
                backoff = RESTART_MIN
            self.end.fault = f"interface process {reason}; restarting in {backoff:g} s"
            log.error("interface process %s: alarm %s raised, the scan goes on; restarting it "
                      "in %g s", reason, ScanEnd.ALARM, backoff)
            if self._stop.wait(backoff):
                return
            backoff = min(backoff * 2, self.restart_max)

    def _spawn(self) -> str | None:
        """Start a child and wait until it serves: ``None``, or what stopped it."""
        if self._retired is not None:          # detached a backoff ago: no scan uses it
            self._retired.close()
            self._retired = None
        scan_data, child_data = channel()
        sup_ctl, child_ctl = channel()
        facts = _Facts(self.kinds, self.facts, self.end.latest, self.heartbeat_timeout / 5,
                       tuple(self.end.rows.copy()),   # copy(): one C call, atomic
                       self.control_socket)
        try:
            proc = subprocess.Popen(
                [sys.executable, "-m", "runtime.interface_process", str(child_data.fileno()),
                 str(child_ctl.fileno()), ",".join(map(str, self.avoid_cpus))],
                stdin=subprocess.PIPE,
                pass_fds=(child_data.fileno(), child_ctl.fileno()), close_fds=True)
        except OSError as exc:
            for s in (scan_data, child_data, sup_ctl, child_ctl):
                s.close()
            return f"cannot run {sys.executable}: {exc}"
        child_data.close()
        child_ctl.close()
        self._proc, self._ctl, self.pid = proc, sup_ctl, proc.pid
        self.end.attach(scan_data)
        try:
            proc.stdin.write(pickle.dumps(facts))
            proc.stdin.close()
        except OSError:
            pass                                # it died at once: its error follows
        sup_ctl.settimeout(START_TIMEOUT)
        try:
            msg = self._recv()
        except TimeoutError:
            return f"did not serve within {START_TIMEOUT:g} s"
        if msg is None:
            return f"exited at start ({_exit_text(proc.wait())})"
        if msg[0] != "ready":
            return str(msg[1]) if msg[0] == "error" else f"unexpected message {msg!r}"
        self.descriptions = [str(d) for d in msg[1]]
        return None

    def _watch(self) -> str:
        """Wait for heartbeats until the child fails (or :meth:`stop`): what happened."""
        proc, ctl = self._proc, self._ctl
        ctl.settimeout(min(1.0, self.heartbeat_timeout / 5))
        last = time.monotonic()
        while not self._stop.is_set():
            try:
                msg = self._recv()
            except TimeoutError:
                msg = ()
            if msg is None:
                return f"{proc.pid} exited ({_exit_text(proc.wait())})"
            if msg:
                last = time.monotonic()
                if msg[0] == "reconfigured":
                    self._replies.put(msg[1:])
            elif time.monotonic() - last > self.heartbeat_timeout:
                proc.kill()
                return (f"{proc.pid} sent no heartbeat for {self.heartbeat_timeout:g} s (hung): "
                        "killed")
        return "stopped"

    def reconfigure(self, kind: str, section, timeout: float = 5.0) -> tuple[bool, str]:
        """Serve ``kind`` with ``section`` from now on (an online change of what the
        interface can change without a new process: :mod:`runtime.online_change` decides):
        the running child applies it in place, a child started later starts with it.
        ``(ok, message)``; the caller's thread waits at most ``timeout`` s."""
        self.kinds = tuple(replace(k, section=section) if k.kind == kind else k
                           for k in self.kinds)
        with self._reconfiguring:
            ctl = self._ctl
            if ctl is None or self.end is None or self.end.fault is not None:
                return True, f"{kind}: the interface process restarts with the new settings"
            while not self._replies.empty():
                self._replies.get_nowait()              # a late answer to an earlier call
            body = base64.b64encode(pickle.dumps(section)).decode()
            try:
                ctl.send(json.dumps(["reconfigure", kind, body]).encode())
                got, ok, message = self._replies.get(timeout=timeout)
            except (OSError, queue.Empty):
                return False, (f"{kind}: the interface process did not answer within "
                               f"{timeout:g} s; its next start takes the new settings")
            return bool(ok), f"{got}: {message}"

    def _recv(self):
        """The next control message; ``None`` at end of file (the child is gone)."""
        try:
            data = self._ctl.recv(1 << 16)
        except TimeoutError:
            raise
        except OSError:
            return None
        if not data:
            return None
        try:
            return json.loads(data)
        except ValueError:
            return ["error", f"unreadable control message {data[:80]!r}"]

    def _reap(self) -> None:
        """SIGKILL the child (if alive), wait for it, close its sockets."""
        proc = self._proc
        self._retired = self.end.detach() or self._retired
        if proc is not None:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
        if self._ctl is not None:
            self._ctl.close()

    def _terminate(self) -> None:
        proc = self._proc
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()


def _exit_text(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


# ------------------------------------------------------------------------------ the child
def child_cpus(avoid: Iterable[int], cpus: Iterable[int]) -> set[int]:
    """The CPUs the interface process runs on: ``cpus`` (the machine's) without the scan's
    (``avoid``); all of them when the scan has them all (or is not pinned)."""
    rest = set(cpus) - set(avoid)
    return rest or set(cpus)


def _reset_scheduling(avoid: Iterable[int] = ()) -> None:
    """Normal policy, on the CPUs the scan is not pinned to (:func:`child_cpus`), whatever
    the scan's real-time options gave the parent."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    try:
        os.sched_setaffinity(0, child_cpus(avoid, range(os.cpu_count() or 1)))
    except (AttributeError, OSError, ValueError):
        pass


def _die_with_parent() -> None:
    """SIGTERM when the thread that started us (the supervisor) or its process ends."""
    PR_SET_PDEATHSIG = 1
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def build_served(kinds, link: ScanLink, control_socket: str | None = None) -> Interfaces:
    """The interfaces of the :class:`Kind` entries ``kinds`` on ``link`` (not started), in
    the order given: what the child serves; ``control_socket``: the scan process's (their
    ``context.socket_path``)."""
    from drivers.lazy_registry import load_target

    members = {}
    for k in kinds:
        cls = load_target(k.target)
        iface = cls.from_config(k.section, executive=None,
                                context=InterfaceContext(resolve=k.resolve, scan=link,
                                                         socket_path=control_socket))
        if iface is not None:
            members[k.kind] = iface
    return Interfaces(None, members)


def _reconfigurations(ctl: socket.socket, ifaces: Interfaces) -> None:
    """The child's side of :meth:`InterfaceProcess.reconfigure`: apply, answer."""
    while True:
        try:
            data = ctl.recv(1 << 20)
        except OSError:
            return
        if not data:
            return
        try:
            _, kind, body = json.loads(data)
            section = pickle.loads(base64.b64decode(body))
            notes = ifaces[kind].reconfigure(section)
            answer = ["reconfigured", kind, True, "; ".join(notes) or "applied"]
        except Exception as exc:            # an interface refusing must not end the child
            log.exception("reconfigure: %s", exc)
            answer = ["reconfigured", locals().get("kind", "?"), False, str(exc)]
        try:
            ctl.send(json.dumps(answer).encode())
        except OSError:
            return


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    _die_with_parent()
    _reset_scheduling([int(c) for c in argv[2].split(",") if c] if len(argv) > 2 else ())
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="interfaces: %(levelname)s %(name)s: %(message)s")
    logging.getLogger("asyncua").setLevel(logging.WARNING)
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
    data = socket.socket(fileno=int(argv[0]))
    ctl = socket.socket(fileno=int(argv[1]))
    facts: _Facts = pickle.load(sys.stdin.buffer)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    link = ScanLink(data, facts.scan, facts.snapshot, facts.history)
    ifaces = build_served(facts.kinds, link, facts.control_socket)
    try:
        ifaces.start()
    except Exception as exc:
        ctl.send(json.dumps(["error", str(exc)]).encode())
        return 1
    try:
        ctl.send(json.dumps(["ready", [d for d in (i.describe() for i in ifaces.values())
                                       if d]]).encode())
        threading.Thread(target=_reconfigurations, args=(ctl, ifaces), daemon=True,
                         name="reconfigure").start()
        threads = [i for i in ifaces.values() if hasattr(i, "responsive")]
        while not (stop.wait(facts.heartbeat) or link.closed.is_set()):
            if all(i.responsive(facts.heartbeat) for i in threads):
                try:
                    ctl.send(b'["heartbeat"]')
                except OSError:
                    break                       # the supervisor is gone
    finally:
        ifaces.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
