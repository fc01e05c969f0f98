"""A real-time plant served by ``python -m sim_plant`` over Modbus TCP and ``smcrt run`` on it,
both subprocesses, for the planned-stop and warm-restart tests.

The plant: ``y = 2 e^{-0.3 s}/(s + 1) u`` (``tic1``, output ``u``, ``on_stop: hold``) and
``y2 = u2/(s + 1)`` (``tic2``, output ``u2``, ``on_stop: safe``, safe value 5 %). Outputs are
uint16 registers scaled 0-10000 = 0-100 % (resolution 0.01 %); a fresh plant rests at
``u = 0``, ``y = 0``, so a runtime started late finds it as it would have at t = 0.
"""

from __future__ import annotations

import datetime as dt
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from runtime.trend import read_trend
from tests.sil_wire.rig import ROOT, SimProcess

#: plant gain of tic1 (% of PV per % of output)
GAIN = 2.0
#: register counts per % of output
COUNTS = 100.0

CONFIG = """\
scan:
  period: 0.1
drivers:
  plc:
    kind: modbus_tcp
    host: 127.0.0.1
    port: {port}
    timeout: 1.0               # s: generous, the machine is shared with other tests
    connect_timeout: 3.0
    inputs:
      - {{name: y, register: 0, encoding: float32}}
      - {{name: y2, register: 2, encoding: float32}}
    outputs:
      - {{name: u, register: 100, on_stop: {on_stop}, safe_value: 0.0,
         scaling: {{raw: [0, 10000], eu: [0, 100]}}}}
      - {{name: u2, register: 101, safe_value: 5.0, scaling: {{raw: [0, 10000], eu: [0, 100]}}}}
loops:
  tic1:
    law: imsmc
    model: {{kind: foptd, gain: 2.0, tau: 1.0, dead_time: 0.3}}
    tuning: auto
    pv: y
    op: u
    op_low: 0.0
    op_high: 100.0
    initial_mode: auto
    initial_sp: 10.0
    startup_grace: 2.0         # s: a PV not yet read at the start holds the output
  tic2:
    law: imsmc
    model: {{kind: foptd, gain: 1.0, tau: 1.0, dead_time: 0.1}}
    tuning: auto
    pv: y2
    op: u2
    op_low: 0.0
    op_high: 100.0
    initial_mode: auto
    initial_sp: 20.0
    startup_grace: 2.0
retain:
  path: {dir}/state.json
trend:
  path: {dir}/trend.csv         # each test run sets its own (--set trend.path=...)
"""

SPEC = """\
device:
  dt: 0.01
  channels:
    - {{plant: {{name: foptd, gain: 2.0, tau: 1.0, dead_time: 0.3}}, actuator: u, sensor: y,
       actuator_model: {{scaling: {{raw: [0, 10000], eu: [0, 100]}}}}}}
    - {{plant: {{name: foptd, gain: 1.0, tau: 1.0, dead_time: 0.1}}, actuator: u2, sensor: y2,
       actuator_model: {{scaling: {{raw: [0, 10000], eu: [0, 100]}}}}}}
runtime_config: {config}
modbus: {{driver: plc{extra}}}
"""


def write_rig(directory: Path, on_stop: str = "hold", spec_extra: str = "") -> tuple[Path, Path]:
    """The runtime's config and the simulator's SPEC in ``directory`` (port set later)."""
    cfg = directory / "plant.yaml"
    cfg.write_text(CONFIG.format(port=5020, on_stop=on_stop, dir=directory))
    spec = directory / "plant.spec.yaml"
    spec.write_text(SPEC.format(config=cfg.name, extra=spec_extra))
    return cfg, spec


def simulator(spec: Path) -> SimProcess:
    return SimProcess(None, spec, ["--modbus", "127.0.0.1:0", "--log-level", "INFO"]).start()


class Runtime:
    """``smcrt run CONFIG`` in a subprocess, its log (stderr) in ``NAME.log`` and its trend in
    ``NAME.csv`` beside CONFIG."""

    def __init__(self, config: Path, port: int, name: str, *args: str):
        self.log = config.with_name(f"{name}.log")
        self.trend_path = config.with_name(f"{name}.csv")
        self._out = open(self.log, "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "runtime.cli.main", "run", str(config), "--status-every", "0",
             "--set", f"drivers.plc.port={port}", "--set", f"trend.path={self.trend_path}",
             *args],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=self._out,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def text(self) -> str:
        return self.log.read_text()

    def wait_running(self, timeout: float = 60.0) -> None:
        end = time.monotonic() + timeout
        while "running " not in self.text():
            assert self.proc.poll() is None, self.text()
            assert time.monotonic() < end, self.text()
            time.sleep(0.02)

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 30.0) -> int:
        self.proc.send_signal(sig)
        return self.wait(timeout)

    def wait(self, timeout: float = 60.0) -> int:
        """The exit status (the process ends by itself or was signalled)."""
        rc = self.proc.wait(timeout)
        self._out.close()
        return rc

    def stamp(self, needle: str) -> float:
        """The wall time (s since the epoch) of the first log line containing ``needle``."""
        for line in self.text().splitlines():
            if needle in line:
                return dt.datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()
        raise AssertionError(f"no {needle!r} in the log:\n{self.text()}")

    def trend(self, loop: str = "tic1") -> dict:
        """The run's trend of ``loop`` (:func:`runtime.trend.read_trend` columns)."""
        return read_trend(self.trend_path)[loop]


def holding(port: int, address: int, count: int) -> list[int]:
    """Holding registers read with a plain Modbus TCP client (what a device holds)."""
    from pymodbus.client import ModbusTcpClient

    c = ModbusTcpClient("127.0.0.1", port=port)
    assert c.connect()
    try:
        rr = c.read_holding_registers(address, count=count, device_id=1)
        assert not rr.isError(), rr
        return list(rr.registers)
    finally:
        c.close()


def write_holding(port: int, address: int, values: list[int]) -> None:
    from pymodbus.client import ModbusTcpClient

    c = ModbusTcpClient("127.0.0.1", port=port)
    assert c.connect()
    try:
        assert not c.write_registers(address, values, device_id=1).isError()
    finally:
        c.close()
