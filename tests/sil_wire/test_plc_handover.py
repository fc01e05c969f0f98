"""Hand-over to a PLC, in SIL and in real time: ``smcrt sim-plant`` serving the plant behind a
simulated fallback PLC (:mod:`sim_plant.plc`) over Modbus TCP, and ``smcrt run`` of
``config/examples/plc-handover.yaml``, both real subprocesses; a probe (the project's own
Modbus driver, reading the same registers over its own connection) records what is on the
wire every 20 ms: the PV ``y``, the runtime's output register ``u``, its heartbeat ``hb``, the
PLC's selected output ``plc_u`` (what the actuator gets) and ``plc_active``.

What is proved:

* the heartbeat changes every scan while the runtime runs and freezes when it stops (SIGTERM)
  or stalls (SIGSTOP); the PLC then takes over within ``heartbeat_timeout`` (1 s) plus a PLC
  cycle and the probe's period, and holds the PV near the set point;
* the runtime that comes back starts from the PLC's output (the start source is ``track``;
  its first output is the track value of its first scan, equal within the float32 register's
  resolution, and within 0.01 of the one read at start: the PLC's PI moves that little in
  one read) and not from its configured
  ``initial_output`` (0, a 40 % bump);
* the hand-back follows the documented rule (heartbeats, then the PLC freezes and waits for
  the runtime's output to match within ``handback_tolerance``) and the actuator shows no bump
  around it: its largest move between probe samples, and the runtime's largest per-scan
  output move after it, stay below ``BUMP`` = 0.5 % of the span. Why that bound: the switch
  itself is at most ``handback_tolerance`` (0.01), and the PID starts from the tracked output
  near steady state, so its first moves are ``kc (de + Ts/ti e)`` with ``|e|`` well under 1:
  about 0.1 at most; a restart without the track input would step by about 40.
"""

from __future__ import annotations

import re
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from drivers.modbus import ModbusTcpDriver
from runtime.trend import read_trend
from tests.config.cli import EXAMPLES, smcrt_process
from tests.sil_wire.rig import SimProcess

SPEC = EXAMPLES / "plc-handover.plant.yaml"
CONFIG = EXAMPLES / "plc-handover.yaml"
SP = 40.0
TIMEOUT = 1.0          # the spec's heartbeat_timeout, s
BUMP = 0.5             # % of the 0-100 span; see the module docstring


class Probe:
    """Polls the registers every ``period`` s over its own Modbus connection."""

    def __init__(self, port: int, period: float = 0.02):
        self.driver = ModbusTcpDriver(host="127.0.0.1", port=port, timeout=0.2, inputs=[
            {"name": "y", "register": 0, "encoding": "float32"},
            {"name": "plc_u", "register": 2, "encoding": "float32"},
            {"name": "plc_active", "register": 4, "encoding": "uint16"},
            {"name": "u", "register": 100, "encoding": "float32", "table": "holding"},
            {"name": "hb", "register": 102, "encoding": "uint16", "table": "holding"}])
        self.period = period
        self.rows: list[tuple[float, dict]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> "Probe":
        self.driver.open()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5)
        self.driver.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            s = self.driver.read_inputs(0.2)
            if all(v.good for v in s.values()):
                self.rows.append((time.monotonic(), {n: v.value for n, v in s.items()}))
            self._stop.wait(self.period)

    def last(self) -> dict:
        return self.rows[-1][1] if self.rows else {}

    def wait(self, cond, timeout: float, what: str) -> float:
        """The probe time at which ``cond(row)`` first holds (waiting up to ``timeout`` s)."""
        seen = len(self.rows)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            rows = self.rows
            for t, r in rows[seen:]:
                if cond(r):
                    return t
            seen = len(rows)
            time.sleep(0.01)
        raise AssertionError(f"not within {timeout} s: {what}; last {self.last()}")

    def between(self, t0: float, t1: float) -> list[dict]:
        return [r for t, r in self.rows if t0 <= t <= t1]


def _config(tmp_path: Path, port: int, name: str) -> tuple[Path, Path]:
    data = yaml.safe_load(CONFIG.read_text())
    data["drivers"]["plc"]["port"] = port
    trend = tmp_path / f"{name}.csv"
    data["trend"] = {"path": str(trend), "flush_every": 0.1}
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path, trend


@pytest.fixture
def plant(tmp_path):
    sim = SimProcess(None, SPEC, ["--modbus", "127.0.0.1:0", "--log-level", "WARNING"]).start()
    try:
        with Probe(sim.modbus_port) as probe:
            yield sim, probe
    finally:
        sim.stop()


def _start(tmp_path, sim, name):
    cfg, trend = _config(tmp_path, sim.modbus_port, name)
    return smcrt_process("run", str(cfg)), trend


def _in_service(probe: Probe) -> None:
    """The runtime has the loop (PLC handed back at its start) and the PV is settled at SP."""
    probe.wait(lambda r: r["plc_active"] == 0, 15, "hand-back to the runtime at its start")
    probe.wait(lambda r: abs(r["y"] - SP) < 0.3, 25, "PV settled at SP under the runtime")
    time.sleep(1.0)


def _beats(rows: list[dict]) -> int:
    return len({r["hb"] for r in rows})


def _silence(probe: Probe, t_plc: float) -> float:
    """Seconds from the last heartbeat change the probe saw before ``t_plc`` to ``t_plc``."""
    rows = [(t, r["hb"]) for t, r in probe.rows if t <= t_plc]
    last = rows[-1][1]
    changed = next(t for t, hb in reversed(rows) if hb != last)
    first_same = next(t for t, hb in rows if t > changed and hb == last)
    return t_plc - first_same


def _stop(proc, sig=signal.SIGTERM) -> str:
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=20)
    return err


def test_plc_takes_over_on_stop_and_the_restart_hands_back_without_a_bump(plant, tmp_path):
    sim, probe = plant
    rt, _ = _start(tmp_path, sim, "first")
    try:
        _in_service(probe)
        now = time.monotonic()
        running = probe.between(now - 1.0, now)
        assert _beats(running) >= 6, "the heartbeat changes every scan (10 per s)"
    finally:
        err1 = _stop(rt)
    assert rt.returncode == 0, err1
    stopped = time.monotonic()

    t_plc = probe.wait(lambda r: r["plc_active"] == 1, 5, "the PLC takes over")
    assert t_plc - stopped <= TIMEOUT + 0.3, "within heartbeat_timeout (+ PLC cycle, probe)"
    # ... and not before: the PLC waited heartbeat_timeout after the last heartbeat
    assert TIMEOUT - 0.1 <= _silence(probe, t_plc) <= TIMEOUT + 0.3
    time.sleep(3.0)
    under_plc = probe.between(t_plc, time.monotonic())
    assert _beats(under_plc) == 1, "no heartbeat while the runtime is down"
    assert max(abs(r["y"] - SP) for r in under_plc) < 1.0, "the PLC holds the PV near SP"
    assert all(r["plc_active"] == 1 for r in under_plc)
    track_before = probe.last()["plc_u"]
    assert abs(track_before - SP) < 2.0     # the plant's gain is 1: u ~ SP at steady state

    rt2, trend2 = _start(tmp_path, sim, "second")
    try:
        t_back = probe.wait(lambda r: r["plc_active"] == 0, 15, "hand-back to the restarted runtime")
        time.sleep(3.0)
    finally:
        err2 = _stop(rt2)
    assert rt2.returncode == 0, err2

    # the first output after the restart is the track value the runtime read
    line = next(ln for ln in err2.splitlines() if "start: loop tic1:" in ln)
    assert "from track" in line, line
    start_value = float(line.split("starts at ")[1].split()[0])    # 6 digits
    tr = read_trend(trend2)["tic1"]
    first_op = tr["op"][0]
    # the first output is the track value of the first scan (the PLC in control: tracked),
    # to the float32 register's resolution; the start read came one read earlier (the PLC's
    # PI moves < 0.01 in between)
    line = next(ln for ln in err2.splitlines() if "another controller drives" in ln)
    assert "t=0.000 " in line, line
    tracked = float(line.rpartition("= ")[2])      # %.9g: a float32 exactly
    assert np.float32(first_op) == np.float32(tracked)
    assert first_op == pytest.approx(start_value, abs=0.01)
    assert abs(first_op - track_before) < 0.05, "the PLC's output, not initial_output 0"
    assert set(tr["mode"]) == {"AUTO"}, "the loop stays in AUTO through the hand-over"

    # the documented hand-back: heartbeats, the PLC freezes, the runtime's output matches
    sim_err = ""
    around = probe.between(t_back - 1.0, t_back + 3.0)
    ops = tr["op"]
    moves = [abs(b - a) for a, b in zip(ops, ops[1:])]
    act = [r["plc_u"] for r in around]
    act_moves = [abs(b - a) for a, b in zip(act, act[1:])]
    assert max(act_moves) <= BUMP, f"actuator move at hand-back {max(act_moves):.4g}"
    assert max(moves) <= BUMP, f"runtime per-scan move after restart {max(moves):.4g}"
    final = probe.last()
    assert abs(final["y"] - SP) < 1.0
    sim.stop()
    sim_err = sim.stderr
    states = re.findall(r"plc u: t=[0-9.]+ ([A-Z]+): ", sim_err)
    # the first start: PLC (no heartbeat yet), HANDBACK, RUNTIME; the stop and the restart
    assert states == ["HANDBACK", "RUNTIME", "PLC", "HANDBACK", "RUNTIME"], sim_err
    match = [ln for ln in sim_err.splitlines() if "matches the PLC's" in ln][-1]
    rt_out, plc_out = (float(w) for w in match.split("runtime output ")[1].split(
        ": control")[0].split(" matches the PLC's "))
    assert abs(rt_out - plc_out) <= 0.01


def test_a_stalled_scan_stops_the_heartbeat_and_the_plc_takes_over(plant, tmp_path):
    sim, probe = plant
    rt, _ = _start(tmp_path, sim, "stalled")
    try:
        _in_service(probe)
        rt.send_signal(signal.SIGSTOP)        # the scan thread stalls (so does everything)
        stalled = time.monotonic()
        t_plc = probe.wait(lambda r: r["plc_active"] == 1, 5, "the PLC takes over a stalled runtime")
        assert t_plc - stalled <= TIMEOUT + 0.3
        assert TIMEOUT - 0.1 <= _silence(probe, t_plc) <= TIMEOUT + 0.3
        time.sleep(2.5)
        under_plc = probe.between(t_plc, time.monotonic())
        assert _beats(under_plc) == 1
        assert max(abs(r["y"] - SP) for r in under_plc) < 1.0
    finally:
        rt.send_signal(signal.SIGKILL)
        rt.communicate(timeout=20)
