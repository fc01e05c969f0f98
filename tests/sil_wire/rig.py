"""Software-in-the-loop over a real transport: the runtime end (executive, loop block, field
driver on a virtual clock) and the simulator end (``python -m sim_plant`` as a
subprocess, or the servers in-process).

The loop is the one :func:`tests.sil.rig` builds for the in-process reference (same loop
config, law and period), so a trend over Modbus or CAN can be compared row for row with
``tests.sil.rig(...).trend``. Kept free of numpy/scipy imports: the vcan acceptance test imports
it inside the slow QEMU guest.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers.base import Driver
from drivers.can import CanDriver
from drivers.lockstep import in_lockstep
from runtime.block import LawSpec, LoopBlock, LoopConfig
from runtime.clock import Clock, VirtualClock
from runtime.models import FOPTD
from runtime.scan import Executive, LoopBinding

ROOT = Path(__file__).resolve().parents[2]

#: Ts of the SIL runs (s)
PERIOD = 0.1
#: case 4.1, IM-SMC with Table 1's tuning (the law of tests/sil.py)
IMSMC_41 = LawSpec("imsmc", FOPTD(1.0, 1.3, 5.68), dict(lam=0.10, kd=0.90, delta=0.69))
#: case 4.2, TDSMC with Table 2's tuning (KD from eq 23, docs/paper-notes.md, 'Table 2')
TDSMC_42 = LawSpec("tdsmc", FOPTD(1, 1.3, 10.68), dict(ks=1.07, kd=0.145, delta=0.695))


def loop_config(**overrides: Any) -> LoopConfig:
    """The loop of :func:`tests.sil.rig`: AUTO, unit set-point step at t = 0, OP in [-2, 3]."""
    base: dict[str, Any] = dict(op_low=-2.0, op_high=3.0, initial_mode="auto", initial_sp=1.0)
    base.update(overrides)
    return LoopConfig("tic1", **base)


def modbus_io(period: float = PERIOD, timeout: float = 2.0) -> dict[str, Any]:
    """Driver config: y (float64 input registers 0-3, ack 4-5: one read), u (float64 holding
    100-103, tick 104-105: one write)."""
    return {
        "device_id": 1,
        "inputs": [{"name": "y", "register": 0, "encoding": "float64"}],
        "outputs": [{"name": "u", "register": 100, "encoding": "float64", "safe_value": 0.0}],
        "lockstep": {"tick_register": 104, "ack_register": 4, "period": period, "timeout": timeout},
    }


def can_io(interface: str, channel: str, period: float = PERIOD, timeout: float = 2.0,
           embed: bool = False) -> dict[str, Any]:
    """Driver config: y and u as 8-byte IEEE doubles in frames 0x101 / 0x201, tick 0x7F0,
    ack 0x7F1; ``embed``: lockstep protocol version 2 (tick and ack as trailers: 16-byte CAN FD
    frames, ``fd: true`` on SocketCAN)."""
    if embed:
        cfg = can_io(interface, channel, period, timeout)
        cfg["lockstep"]["embed"] = True
        if interface != "virtual":
            cfg["bus_options"] = {"fd": True}
        return cfg
    return {
        "interface": interface,
        "channel": channel,
        "inputs": [{"name": "y", "id": 0x101, "start": 0, "length": 64, "float": True}],
        "outputs": [{"name": "u", "id": 0x201, "start": 0, "length": 64, "float": True, "safe_value": 0.0}],
        "lockstep": {"tick_id": 0x7F0, "ack_id": 0x7F1, "period": period, "timeout": timeout},
    }


def device_spec(plant: Any = "eq36", period: float = PERIOD, loads: list | None = None) -> dict[str, Any]:
    """The ``device`` section of a simulator SPEC: one channel u -> y."""
    chan: dict[str, Any] = {"plant": plant, "actuator": "u", "sensor": "y"}
    if loads:
        chan["loads"] = loads
    return {"dt": period, "channels": [chan]}


@dataclass
class SilRun:
    executive: Executive
    block: LoopBlock
    driver: Driver
    trend: list

    def run(self, seconds: float) -> None:
        self.executive.run(duration=seconds, open_drivers=False)


def runtime(make_driver: Callable[[Callable[[], float]], Driver], law: LawSpec = IMSMC_41,
            period: float = PERIOD, config: LoopConfig | None = None, open_driver: bool = True,
            clock: Clock | None = None) -> SilRun:
    """Executive on a virtual clock (or ``clock``) with one loop (PV ``y``, OP ``u``) on the
    driver that ``make_driver(clock)`` builds; the trend rows are those of
    :func:`tests.sil.rig`."""
    clock = clock or VirtualClock()
    driver = make_driver(clock.now_s)
    if open_driver:
        driver.open()
    block = LoopBlock(config or loop_config(), law, period)
    trend: list = []

    def record(ex: Executive, t: float) -> None:
        b = block
        # the members' values (``_value_``: an attribute; ``.value`` is a property, about
        # 0.16 us each per scan in bench/sil.py's figures)
        trend.append((t, b.sp, b.pv, b.op, b.mode._value_, b.pv_quality._value_, b.limited))

    ex = Executive(period, {"io": driver}, [LoopBinding(block, "y", "u")], clock=clock,
                   housekeeping=[record])
    return SilRun(ex, block, driver, trend)


def field_driver(cls: type[Driver], config: Mapping[str, Any], **kw: Any) -> Driver:
    """A ``cls`` driver from ``config`` (a driver section without ``kind``) and ``kw``, in
    lockstep when the section has ``lockstep`` (what the driver registry builds)."""
    cfg = {**config, **kw}
    ls = cfg.pop("lockstep", None)
    return cls(**cfg) if ls is None else in_lockstep(cls, lockstep=ls, **cfg)


def modbus_driver(port: int, io: Mapping[str, Any] | None = None, **kw: Any) -> Driver:
    """The Modbus TCP driver of ``io`` (default :func:`modbus_io`) on 127.0.0.1:``port``."""
    from drivers.modbus import ModbusTcpDriver  # pymodbus: not needed by the CAN runs

    return field_driver(ModbusTcpDriver, io or modbus_io(), host="127.0.0.1", port=port, **kw)


def modbus_runtime(port: int, io: Mapping[str, Any] | None = None, **kw: Any) -> SilRun:
    return runtime(lambda clock: modbus_driver(port, io, clock=clock, backoff_min=0.05, backoff_max=0.2), **kw)


def can_runtime(io: Mapping[str, Any], **kw: Any) -> SilRun:
    return runtime(lambda clock: field_driver(CanDriver, io, clock=clock), **kw)


def sim_runtime(device: Any, **kw: Any) -> SilRun:
    """The in-process reference: the same loop on :class:`sim_plant.driver.SimDriver` bound to
    ``device`` (what ``tests.sil.rig`` does, for any device)."""
    from drivers.base import AnalogInput, AnalogOutput
    from sim_plant.driver import SimDriver

    return runtime(lambda clock: SimDriver(device, [AnalogInput("y")], [AnalogOutput("u", safe_value=0.0)],
                                           clock=clock), **kw)


def max_difference(a: list, b: list) -> float:
    """Largest |difference| of the numeric trend columns (t, sp, pv, op); inf when the rows
    differ in number or in the mode/quality/limited columns."""
    if len(a) != len(b):
        return float("inf")
    worst = 0.0
    for ra, rb in zip(a, b):
        if ra[4:] != rb[4:]:
            return float("inf")
        for x, y in zip(ra[:4], rb[:4]):
            worst = max(worst, abs(x - y))
    return worst


def assert_same_trend(trend: list, reference: list, rows: int, exact: bool = True) -> None:
    """The SIL acceptance: ``rows`` rows, every PV GOOD, equal to ``reference`` to 1e-9 (and,
    with ``exact``, bit for bit: float64 registers and IEEE double frames lose nothing)."""
    assert len(trend) == len(reference) == rows
    assert {row[5] for row in trend} == {"good"}
    assert max_difference(trend, reference) <= 1e-9
    if exact:
        assert trend == reference


class SimProcess:
    """``python -m sim_plant SPEC`` as a subprocess (``serve_word``: spelled
    ``python -m sim_plant serve SPEC``, the same program); :attr:`ready` is its READY line.

    ``start()`` waits (bounded) for the READY line; the Modbus port it reports is
    :attr:`modbus_port`. ``kill()`` sends SIGKILL (a crash), ``stop()`` SIGTERM.
    """

    def __init__(self, spec: Mapping[str, Any] | None, path: Path, args: list[str] = (), timeout: float = 60.0,
                 serve_word: bool = False):
        self.path = Path(path)
        self.serve_word = serve_word
        if spec is not None:  # None: serve the SPEC file at ``path`` as it is
            self.path.write_text(json.dumps(spec))
        self.args = list(args)
        self.timeout = timeout
        self.proc: subprocess.Popen | None = None
        self.ready = ""
        self.stderr = ""

    def start(self) -> SimProcess:
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sim_plant", *(["serve"] if self.serve_word else []), str(self.path), *self.args],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line: list[str] = []
        reader = threading.Thread(target=lambda: line.append(self.proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(self.timeout)
        if not line or not line[0].startswith("READY"):
            self.kill()
            err = self.proc.stderr.read() if self.proc.stderr else ""
            raise RuntimeError(f"simulator did not become ready: {line!r} {err}")
        self.ready = line[0].strip()
        return self

    @property
    def modbus_port(self) -> int:
        for word in self.ready.split()[1:]:
            if word.startswith("modbus="):
                return int(word.rpartition(":")[2])
        raise ValueError(f"no modbus in {self.ready!r}")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)

    def stop(self) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        if self.proc.stderr is not None:
            self.stderr = self.proc.stderr.read()
        return self.proc.returncode
