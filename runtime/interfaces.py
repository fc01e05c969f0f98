"""The operator interfaces: a registry of interface kinds, snapshots, start and stop.

* :data:`INTERFACES`, the registry: a key under ``interfaces:`` -> ``"module:Class"``,
  imported only when used; plug-ins register through the entry-point group
  ``smc_runtime.interfaces``. Each class is an :class:`Interface`: it declares its
  ``config_schema`` (a pydantic model beside its code), its semantic checks and the loops it
  names, where it runs (``process``), builds itself from its validated section
  (:meth:`Interface.from_config`) and has the same hooks as every other kind (``start``,
  ``stop``, ``describe``, ``ready``, ``stopping``).
* :func:`light_status`, the snapshot the scan thread publishes to the interface process: every
  loop's :meth:`~runtime.block.LoopBlock.status`, the scan counters and the runtime alarms, no
  percentiles (sorting the statistics rings belongs to ``smcrt status``, not to a periodic
  publisher).
* :class:`InterfaceThread`, the base of a network interface served by asyncio in a thread of
  its own in the interface process (:mod:`runtime.opcua_server`, :mod:`runtime.modbus_view`):
  it reads the scan only through a :class:`~runtime.interface_channel.ScanLink` (snapshots
  and commands over the channel of :mod:`runtime.interface_channel`).
* :class:`Interfaces`, the interfaces of one process, by kind, started and stopped together.

The kinds with ``process = "scan"`` (the control socket, systemd) run beside the scan; those
with ``process = "interface"`` run in the interface process, which
:class:`runtime.interface_process.InterfaceProcess` starts and supervises. The control socket
(:mod:`runtime.control`) takes full status snapshots on demand instead (``smcrt status``
wants the percentiles); both snapshots are taken by the scan thread.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, ClassVar

from pydantic import BaseModel, ConfigDict, Field

from drivers.lazy_registry import LazyRegistry, load_target
from runtime.scan import Executive

if TYPE_CHECKING:
    from runtime.interface_channel import Completion, ScanLink

log = logging.getLogger("runtime.interfaces")

__all__ = ["ENTRY_POINT_GROUP", "INTERFACES", "Interface", "InterfaceContext", "InterfaceSchema",
           "InterfaceThread", "Interfaces", "Port", "Seconds", "interface_class",
           "known_kinds", "light_status", "refusal_is_out_of_range"]


# ------------------------------------------------------------------------------ registry
INTERFACES: dict[str, str] = {
    # systemd first: its notifier is up before the servers and closed after them
    "systemd": "runtime.notify:SystemdNotifier",
    "control_socket": "runtime.control:ControlServer",
    # the supervisor of the interface process, serving every kind with process "interface"
    "interface_process": "runtime.interface_process:InterfaceProcess",
    "opcua": "runtime.opcua_server:OpcUaServer",
    "modbus_view": "runtime.modbus_view:ModbusView",
    "web": "runtime.web.app:WebFaceplate",
}
"""Interface kinds: the key under ``interfaces:`` -> ``"module:Class"`` (an entry point's
form). The order is the order of start (stop is the reverse) and of the READY status text;
plug-ins come after."""

ENTRY_POINT_GROUP = "smc_runtime.interfaces"
"""Third-party interface kinds::

    [project.entry-points."smc_runtime.interfaces"]
    faceplate = "mypackage.faceplate:Faceplate"
"""


_REGISTRY = LazyRegistry("interface", INTERFACES, ENTRY_POINT_GROUP)


def known_kinds() -> list[str]:
    """Every interface kind: the built-in ones in :data:`INTERFACES` order, then plug-ins."""
    return _REGISTRY.known()


def interface_class(kind: str) -> type[Interface]:
    """The :class:`Interface` class registered for ``kind`` (imported now).

    ``ValueError`` for an unknown kind; ``ImportError`` naming the kind when its module
    cannot be loaded (a missing optional package); ``TypeError`` when it is no Interface or
    has no ``config_schema``."""
    target = _REGISTRY.target(kind)
    try:
        found = load_target(target)
    except (ImportError, AttributeError) as exc:
        raise ImportError(f"interface {kind!r}: cannot load {target}: {exc}") from exc
    if not (isinstance(found, type) and issubclass(found, Interface)):
        raise TypeError(f"interface {kind!r}: {target} is not an Interface")
    schema = getattr(found, "config_schema", None)
    if not (isinstance(schema, type) and issubclass(schema, BaseModel)):
        raise TypeError(f"interface {kind!r}: {target} declares no config_schema "
                        "(a pydantic model)")
    return found


class InterfaceSchema(BaseModel):
    """Base of an interface kind's ``config_schema``: the rules of every configuration
    section (:mod:`runtime.config.schema`): unknown keys refused, strict types, frozen."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


Seconds = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Port = Annotated[int, Field(ge=0, le=65535)]
"""A TCP port; 0 asks the OS for a free one."""


@dataclass(frozen=True)
class InterfaceContext:
    """What :meth:`Interface.from_config` gets beside its section.

    ``resolve(path_within_section, value)``: a file name written in the section, relative to
    the file holding it; ``socket_path``: the command line's control socket
    (``smcrt run --socket``), ``None`` without one; for a kind of the interface process, the
    scan process's control socket wherever it is (``None``: it has none); ``scan``: the
    :class:`~runtime.interface_channel.ScanLink` of a kind that runs in the interface process
    (``None`` for the others); ``served``: the kinds that run in the interface process
    (:class:`runtime.interface_process.Kind`, for the ``interface_process`` kind);
    ``online``: the runtime's :class:`runtime.online_change.Reloader` (``None``: no reload);
    ``scan_cpus``: the CPUs the scan is pinned to (``scan.realtime.cpus``; ``None``: not
    pinned), which the interface process keeps off."""

    resolve: Callable[[tuple, str], Path]
    socket_path: Path | None = None
    scan: ScanLink | None = None
    served: tuple = ()
    online: object = None
    scan_cpus: tuple[int, ...] | None = None


class Interface:
    """An operator interface kind (a key under ``interfaces:``, registered in
    :data:`INTERFACES` or the entry-point group).

    Class attributes:
        config_schema: the pydantic model of its section (an :class:`InterfaceSchema`).
        process: where it runs: ``"scan"`` (in the scan's process, given the executive: the
            control socket, systemd) or ``"interface"`` (in the interface process, given a
            :class:`~runtime.interface_channel.ScanLink` as ``context.scan`` and no executive:
            OPC UA, the Modbus view). An ``"interface"`` kind's schema has
            ``publish_interval`` (s; snapshots come at the smallest of them) and
            ``write_timeout`` (s).

    Life cycle (:class:`Interfaces`): :meth:`from_config` (nothing opened), :meth:`start`,
    :meth:`ready` with the status line made of every :meth:`describe`, :meth:`stopping`
    when the scan has ended, :meth:`stop`.
    """

    config_schema: ClassVar[type[BaseModel]]
    process: ClassVar[str] = "scan"

    # -- configuration (class side) ----------------------------------------------------------
    @classmethod
    def check_config(cls, section: BaseModel) -> None:
        """Semantic checks of a section the schema accepted: raise a ``ValueError`` with a
        ``path`` within the section (:class:`drivers.base.ConfigKeyError`)."""

    @classmethod
    def loop_references(cls, section: BaseModel) -> Iterable[tuple[tuple, str]]:
        """``(path within the section, loop name)`` of every loop the section names; the
        validator refuses those that do not exist (at the key when the path ends in it)."""
        return ()

    @classmethod
    def loop_name_clashes(cls, section: BaseModel,
                          loops: Iterable[str]) -> Iterable[tuple[str, str]]:
        """``(loop name, why)`` of every loop the interface cannot serve under its name (it
        clashes with something the interface creates); the validator refuses them at the
        loop's name."""
        return ()

    @classmethod
    def implicit_section(cls, context: InterfaceContext) -> BaseModel | None:
        """The section to run with when the configuration has none (``None``: not run)."""
        return None

    @classmethod
    def from_config(cls, section: BaseModel, *, executive: Executive | None,
                    context: InterfaceContext) -> Interface | None:
        """Build (never start) from the validated ``section``; ``None`` when the section
        asks for nothing to run. ``executive`` is ``None`` in the interface process."""
        raise NotImplementedError

    # -- life cycle --------------------------------------------------------------------------
    def start(self) -> None:
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError

    def reconfigure(self, section: BaseModel) -> list[str]:
        """Take the settings of ``section`` that change without a new process (an online
        change: :data:`runtime.online_change.ONLINE` lists them); notes of what changed.
        ``ValueError`` when this interface changes nothing online."""
        raise ValueError(f"{type(self).__name__} takes its settings when it starts: restart")

    def describe(self) -> str | None:
        """Where it serves, for the READY status (``"OPC UA opc.tcp://..."``), after start."""
        return None

    def ready(self, status: str) -> None:
        """The runtime is up (every interface started, drivers open): ``status`` is the
        line made of every interface's description."""

    def stopping(self) -> None:
        """The scan has ended; outputs go to their safe values next."""


# ------------------------------------------------------------------------------ snapshots
def refusal_is_out_of_range(config, action: str, value) -> bool:
    """Whether a refused command's value lies outside what the loop accepts at all (its
    limits, finite numbers, known modes), as opposed to a refusal because of its state."""
    if action == "mode":
        return str(value) not in ("manual", "auto", "cascade")
    try:
        v = float(value)
    except (TypeError, ValueError):
        return True
    if not math.isfinite(v):
        return True
    if action == "sp":
        return not config.sp_low <= v <= config.sp_high
    if action == "output":
        return not config.op_low <= v <= config.op_high
    if action == "ratio" and config.ratio is not None:
        return not config.ratio.limits[0] <= v <= config.ratio.limits[1]
    return False



def light_status(ex: Executive, t: float) -> dict:
    """A snapshot cheap enough for the scan thread to take often (no percentiles).

    ``t``: the scan time (s; virtual in lockstep); ``wall_time``: the wall clock
    (``time.time()``, s since the epoch) read at the end of the scan whose values these are,
    in lockstep too (the real time at which the virtual scan ran), for the interfaces' source
    timestamps. ``loops``: :meth:`LoopBlock.status` of each loop plus its ``manual_op`` (and,
    for a selector's loop, ``selector`` and ``selected``); ``selectors``: each override
    selector's :meth:`~runtime.selector.Selector.status`;
    ``scan``: counters of the base scan and of every task (executions, overruns, skipped
    periods, maximum start latency and execution time in microseconds; ``commands``: the
    entries of the bounded command log, ``command_counts``: commands since start by verdict,
    applied, refused, withdrawn); ``alarms``: the
    runtime-level alarms (:attr:`Executive.alarms`, e.g. ``interface_process``) as
    ``Alarm.to_dict``; ``bumptest``: the live bump test's progress
    (:meth:`runtime.commission.bumptest.BumpTest.progress`, the last one's once it is done;
    ``None`` before any).
    """
    tasks = {}
    for name, st in ex.stats.items():
        tasks[name] = {"executions": st.executions, "overruns": st.overruns,
                       "skipped_periods": st.skipped,
                       "max_latency_us": st.latency_ns.max / 1e3,
                       "max_execution_us": st.exec_ns.max / 1e3}
    ss = ex.scan_stats
    return {
        "t": t, "wall_time": time.time(),
        "scan": {"period": ex.period, "scans": ex.scans, "overruns": ss.overruns,
                 "skipped_periods": ss.skipped, "max_latency_us": ss.latency_ns.max / 1e3,
                 "watchdog_trips": ex.watchdog.trips if ex.watchdog else 0,
                 "commands": len(ex.command_log),
                 "command_counts": dict(ex.command_counts), "tasks": tasks},
        "loops": {n: {**b.status(), "manual_op": b.manual_op, **ex.selection_of(n)}
                  for n, b in ex.blocks.items()},
        "selectors": {n: s.status() for n, s in ex.selectors.items()},
        "alarms": ex.alarms.to_dict(),
        "bumptest": ex.bumptest.progress() if ex.bumptest is not None else None,
    }


# ------------------------------------------------------------------------------ together
class Interfaces(Mapping):
    """The operator interfaces of one runtime by kind (a read-only mapping), started and
    stopped together.

    Made by :func:`runtime.config.build.build_interfaces` from the ``interfaces`` section, or
    by hand: ``Interfaces(executive, {"control_socket": ControlServer(...), ...})``; members
    start in the mapping's order and stop in reverse. In the interface process
    ``executive`` is ``None`` (no :meth:`status` line there).
    """

    def __init__(self, executive: Executive | None, members: Mapping[str, Interface] | None = None):
        self.executive = executive
        self._members = dict(members or {})
        self._started: list[Interface] = []

    def __getitem__(self, kind: str) -> Interface:
        return self._members[kind]

    def __iter__(self) -> Iterator[str]:
        return iter(self._members)

    def __len__(self) -> int:
        return len(self._members)

    def start(self) -> None:
        """Start every interface (on a failure, stop those already started and re-raise)."""
        try:
            for iface in self._members.values():
                iface.start()
                self._started.append(iface)
        except BaseException:
            self.stop()
            raise

    def reconfigure(self, kind: str, section: BaseModel) -> tuple[bool, str]:
        """An online change of ``kind``'s settings: by the member in this process, or by the
        interface process serving it. ``(ok, message)``."""
        member = self._members.get(kind)
        if member is None:
            member = next((m for m in self._members.values()
                           if kind in (k.kind for k in getattr(m, "kinds", ()))), None)
            if member is None:
                return False, f"no interface {kind!r} runs"
            return member.reconfigure(kind, section)
        try:
            notes = member.reconfigure(section)
        except ValueError as exc:
            return False, f"{kind}: {exc}"
        return True, f"{kind}: " + ("; ".join(notes) or "no change")

    def status(self) -> str:
        """``running: N loop(s), <each interface's description>``."""
        parts = [f"{len(self.executive.blocks)} loop(s)"]
        parts += [d for d in (i.describe() for i in self._started) if d]
        return "running: " + ", ".join(parts)

    def ready(self) -> None:
        """Tell every interface the runtime is up (after :meth:`start` and the drivers' open;
        systemd gets READY=1 with :meth:`status`)."""
        status = self.status()
        for iface in self._started:
            iface.ready(status)

    def stopping(self) -> None:
        for iface in self._started:
            iface.stopping()

    def stop(self) -> None:
        while self._started:
            iface = self._started.pop()
            try:
                iface.stop()
            except Exception:
                log.exception("stopping %r failed", iface)


# ------------------------------------------------------------------------------ base
class InterfaceThread(Interface):
    """Base of a network interface served by asyncio in its own thread and event loop, in the
    interface process.

    Subclasses implement ``async _setup()`` (bind and build; runs in the interface's loop),
    ``async _teardown()`` and ``async _apply(snapshot)`` (values into the served image).
    Snapshots arrive from the scan through ``scan`` (a
    :class:`~runtime.interface_channel.ScanLink`); a backlog is coalesced to the newest one.
    Static facts: ``self._configs`` (loop -> :class:`~runtime.block.LoopConfig`).
    """

    thread_name = "interface"
    process = "interface"

    def __init__(self, scan: ScanLink, write_timeout: float):
        if not write_timeout > 0:
            raise ValueError(f"write_timeout must be > 0 s, got {write_timeout!r}")
        self.scan = scan
        self.write_timeout = float(write_timeout)
        self._configs = dict(scan.configs)
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop_async: asyncio.Event | None = None
        self._pending_snap: dict | None = None
        self._served_scans = -1                 # the scan count of the last snapshot served
        self._served = asyncio.Event()          # set (and replaced) after each one
        self.writes = 0

    def start(self, timeout: float = 30.0) -> None:
        """Start the thread; returns once it serves (raises what stopped it)."""
        self._thread = threading.Thread(target=self._thread_main, name=self.thread_name,
                                        daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise TimeoutError(f"{self.thread_name} did not start within {timeout} s")
        if self._error is not None:
            raise self._error

    def reconfigure(self, section: BaseModel) -> list[str]:
        """``write_timeout`` (s) of the writes from now on."""
        notes = []
        if section.write_timeout != self.write_timeout:
            notes.append(f"write_timeout {self.write_timeout:g} -> {section.write_timeout:g} s")
            self.write_timeout = float(section.write_timeout)
        return notes

    def stop(self, timeout: float = 10.0) -> None:
        self.scan.unsubscribe(self._on_snapshot)
        loop, ev = self._loop, self._stop_async
        if loop is not None and ev is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(ev.set)
            except RuntimeError:
                pass
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    def responsive(self, timeout: float) -> bool:
        """Whether the event loop runs a callback within ``timeout`` s (any thread but the
        loop's own): the interface process's heartbeat."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return False
        done = threading.Event()
        try:
            loop.call_soon_threadsafe(done.set)
        except RuntimeError:
            return False
        return done.wait(timeout)

    def _thread_main(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        except BaseException as exc:        # reported to start() if it has not returned
            if not self._ready.is_set():
                self._error = exc
            else:
                log.exception("%s stopped on an error", self.thread_name)
        finally:
            self._ready.set()
            loop.close()

    async def _main(self) -> None:
        await self._setup()
        try:
            self._stop_async = asyncio.Event()
            self.scan.subscribe(self._on_snapshot)
            if self.scan.latest is not None:
                await self._apply_snapshot(self.scan.latest)
            self._ready.set()
            await self._stop_async.wait()
        finally:
            await self._teardown()

    async def _setup(self) -> None:
        raise NotImplementedError

    async def _teardown(self) -> None:
        raise NotImplementedError

    async def _apply(self, snapshot: dict) -> None:
        raise NotImplementedError

    # -- link reader thread -> loop --------------------------------------------------------------
    def _on_snapshot(self, snap: dict) -> None:
        """Called in the link's reader thread: hand the snapshot over without waiting."""
        loop = self._loop
        first = self._pending_snap is None
        self._pending_snap = snap
        if first and loop is not None:
            try:
                loop.call_soon_threadsafe(self._schedule_apply)
            except RuntimeError:           # loop closed while stopping
                pass

    def _schedule_apply(self) -> None:
        snap, self._pending_snap = self._pending_snap, None
        if snap is not None:
            asyncio.ensure_future(self._apply_snapshot(snap))

    async def _apply_snapshot(self, snap: dict) -> None:
        """:meth:`_apply`, then wake the writes waiting for the scan count it shows."""
        await self._apply(snap)
        self._served_scans = max(self._served_scans, int(snap["scan"]["scans"]))
        served, self._served = self._served, asyncio.Event()
        served.set()

    async def _served_after(self, scans: int, timeout: float) -> bool:
        """Wait until a snapshot of ``scans`` or later is served (False after ``timeout`` s)."""
        end = asyncio.get_running_loop().time() + timeout
        while self._served_scans < scans:
            left = end - asyncio.get_running_loop().time()
            if left <= 0:
                return False
            try:
                await asyncio.wait_for(self._served.wait(), left)
            except (asyncio.TimeoutError, TimeoutError):
                return False
        return True

    async def command(self, loop_name: str, action: str, value, source: str) -> Completion | None:
        """Send a command to the scan and wait (without blocking the loop) for the scan that
        applies it: its outcome (``.ok``, ``.message``), or ``None`` when the channel is full
        or no scan took it within ``write_timeout`` (it is then withdrawn by the scan: never
        applied later)."""
        self.writes += 1
        done = await self.scan.command(loop_name, action, value, source, self.write_timeout)
        if done is None:
            log.warning("%s: %s %s=%r from %s not taken by a scan within %.1f s: withdrawn, "
                        "never applied", self.thread_name, loop_name, action, value, source,
                        self.write_timeout)
        elif done.ok:
            # answer once the served image shows it: a client that reads back after "Good"
            # sees the new value (bounded: the outcome stands even if the snapshot is late)
            await self._served_after(done.scans, self.write_timeout)
        return done
