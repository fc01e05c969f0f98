"""Planned stop and warm restart over a real Modbus TCP link: ``smcrt run`` and ``python -m
sim_plant`` (real time), both subprocesses; registers read with a plain Modbus client.

The rig (:mod:`tests.sil_wire.restart_rig`): tic1 on ``u`` (``on_stop`` as the test says),
tic2 on ``u2`` (``on_stop: safe``, safe value 5 %); uint16 registers, 100 counts per %.
"""

from __future__ import annotations

import time

import pytest

from tests.interfaces.helpers import free_port
from tests.sil_wire.restart_rig import (COUNTS, GAIN, Runtime, holding, simulator, write_holding,
                                        write_rig)


@pytest.fixture
def rig(tmp_path):
    cfg, spec = write_rig(tmp_path)
    sim = simulator(spec)
    try:
        yield cfg, sim
    finally:
        sim.stop()


def run_for(cfg, port, name, seconds, *args) -> Runtime:
    """``smcrt run`` for ``seconds`` of scanning, then SIGTERM (a planned stop)."""
    rt = Runtime(cfg, port, name, *args)
    rt.wait_running()
    time.sleep(seconds)
    assert rt.stop() == 0, rt.text()
    return rt


def test_sigterm_holds_hold_outputs_and_sets_safe_ones(rig):
    cfg, sim = rig
    rt = run_for(cfg, sim.modbus_port, "run1", 2.0)
    last_u = rt.trend("tic1")["op"][-1]
    last_u2 = rt.trend("tic2")["op"][-1]
    assert 1.0 < last_u < 100.0 and abs(last_u2 - 5.0) > 1.0     # both loops were moving
    u, u2 = holding(sim.modbus_port, 100, 2)
    assert u == round(last_u * COUNTS)                  # held: the last output, to a count
    assert u2 == 500                                    # safe: 5 %
    log = rt.text()
    assert f"driver plc: planned stop: held u at {last_u:.6g}; set safe u2 = 5" in log
    assert "1 output held (on_stop: hold), the others at safe values" in log
    time.sleep(0.5)                                     # the device keeps it: nobody writes
    assert holding(sim.modbus_port, 100, 2) == [u, 500]


@pytest.mark.parametrize("on_stop", ["hold", "safe"])
def test_warm_restart_in_auto_continues_without_a_bump(tmp_path, on_stop):
    """Restart during AUTO (in the transient of tic1's set-point step, 10 % from rest) against
    a run without the restart on a second, identical plant.

    * the first output after the restart equals the last before it (to one register count:
      the read-back of the held register);
    * the loop is in AUTO throughout, its PV GOOD;
    * the PV deviation over the restart is what the downtime alone causes. During the
      downtime the plant sees the held output ``u_h`` where the reference run moved its
      output ``u_ref(t)``; the plant's step response is monotone (first order with dead
      time, gain K = 2), so the PV difference is at most ``K * max |u_ref - u_h|`` over the
      downtime. After the restart the loop, started bumplessly, only shrinks it. The bound
      gets a margin for the two runs' time alignment (log stamps, 1 ms, and the scan grid:
      0.1 s at the PV's fastest slope of the window) and the register resolution.

    ``on_stop: safe`` (the behaviour before ``hold`` existed) is the control: the output
    goes to 0 % over the downtime, the restart starts from it, and the same check fails.
    """
    cfg, spec = write_rig(tmp_path, on_stop=on_stop)
    sim = simulator(spec)
    try:
        first = run_for(cfg, sim.modbus_port, "first", 2.5)
        time.sleep(0.5)                                 # downtime: ~0.5 s + the start
        second = run_for(cfg, sim.modbus_port, "second", 3.0)
    finally:
        sim.stop()

    ref_sim = simulator(tmp_path / "plant.spec.yaml")
    try:
        ref = run_for(cfg, ref_sim.modbus_port, "ref", 7.0, "--cold-start")
    finally:
        ref_sim.stop()

    a, b, r = first.trend(), second.trend(), ref.trend()
    u_h = a["op"][-1]
    assert "start: loop tic1: auto, output u starts at" in second.text()
    assert "from read-back" in second.text()
    if on_stop == "safe":
        assert b["op"][0] == pytest.approx(0.0, abs=1e-12) and u_h > 1.0   # the bump
    else:
        assert b["op"][0] == pytest.approx(u_h, abs=1.0 / COUNTS), (u_h, b["op"][:3])
    assert set(a["mode"]) == set(b["mode"]) == {"AUTO"}
    for run in (a, b):          # GOOD from the first read on (the start-up grace covers a
        q = run["quality"]      # connection that a loaded machine makes late)
        assert set(q[q.index("GOOD"):]) == {"GOOD"}

    # the second run's rows on the first run's time axis (both start at their first scan)
    t0_a = first.stamp("running ")
    off = second.stamp("running ") - t0_a
    stop_a = a["t"][-1]
    assert 0.5 < off - stop_a < 10.0                    # a real downtime
    t_r, pv_r, op_r = r["t"], r["pv"], r["op"]

    def ref_at(col, t):
        i = min(range(len(t_r)), key=lambda k: abs(t_r[k] - t))
        return col[i]

    window = [t for t in t_r if stop_a <= t <= off]
    du = max(abs(ref_at(op_r, t) - u_h) for t in window)
    slope = max(abs(pv_r[k + 1] - pv_r[k]) / 0.1 for k in range(len(pv_r) - 1)
                if stop_a <= t_r[k] <= off + b["t"][-1])
    bound = GAIN * (du + 1.0 / COUNTS) + slope * 0.1
    dev = max(abs(pv - ref_at(pv_r, off + t)) for t, pv in zip(b["t"], b["pv"])
              if off + t <= t_r[-1])
    print(f"downtime {off - stop_a:.2f} s, max|u_ref - u_h| {du:.3f} %, PV deviation "
          f"{dev:.3f} %, bound {bound:.3f} %")
    assert (dev <= bound) is (on_stop == "hold")


def test_read_back_beats_retained_and_bad_read_back_falls_to_retained(rig):
    """An operator moves the valve locally while the runtime is down: the restart continues
    from the device's value, not the retained one. With the device unreachable at the
    restart, the retained output is used and the log says why."""
    cfg, sim = rig
    first = run_for(cfg, sim.modbus_port, "first", 1.5)
    last = first.trend()["op"][-1]
    write_holding(sim.modbus_port, 100, [3712])         # 37.12 %, by hand
    second = run_for(cfg, sim.modbus_port, "second", 0.5)
    assert second.trend()["op"][0] == pytest.approx(37.12, abs=1e-9)
    assert "output u starts at 37.12 from read-back" in second.text()
    assert abs(last - 37.12) > 1.0
    # no device: the read-back is BAD, the retained output (second run's last) is used
    retained = second.trend()["op"][-1]
    third = run_for(cfg, free_port(), "third", 0.3, "--set", "drivers.plc.connect_timeout=0.2")
    assert (f"loop tic1: auto, output u starts at {retained:.6g} from retained "
            "(read-back: bad (comms_lost))") in third.text()


def check_restart(cfg, port, *args):
    from tests.config.cli import smcrt

    return smcrt("run", str(cfg), "--check-restart", "--set", f"drivers.plc.port={port}",
                 "--set", "drivers.plc.connect_timeout=0.2", *args, timeout=60)


def test_check_restart_says_what_a_restart_would_do_and_writes_nothing(rig, tmp_path):
    cfg, sim = rig
    run_for(cfg, sim.modbus_port, "first", 1.0)
    state = (tmp_path / "state.json").read_bytes()
    regs = holding(sim.modbus_port, 100, 2)
    u = regs[0] / COUNTS

    res = check_restart(cfg, sim.modbus_port)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert lines[0] == (f"check-restart {cfg}: retained state from {tmp_path / 'state.json'}; "
                        "nothing is written")
    assert lines[1:] == [
        "driver plc (modbus_tcp, reads its outputs back):",
        "  u: on stop hold (a planned stop leaves the device at its last value)",
        f"    start: loop tic1 in auto, output {u:.6g} from read-back",
        "  u2: on stop safe (a planned stop writes 5)",
        "    start: loop tic2 in auto, output 5 from read-back",
    ]
    # the device unreachable: the retained outputs, and exit 1 saying what could not be read
    res = check_restart(cfg, free_port())
    assert res.returncode == 1
    assert "    start: loop tic1 in auto, output" in res.stdout
    assert "from retained\n      not from read-back: bad (comms_lost)" in res.stdout
    assert "check-restart: driver plc: read-back of u is bad (comms_lost)" in res.stderr
    # a cold start: the configured values
    res = check_restart(cfg, sim.modbus_port, "--cold-start")
    assert res.returncode == 0, res.stderr
    assert "cold start: retained state and read-back not used" in res.stdout
    assert "    start: loop tic1 in auto, output 0 from initial" in res.stdout
    # nothing was written: registers, retained state, no trend file
    assert holding(sim.modbus_port, 100, 2) == regs
    assert (tmp_path / "state.json").read_bytes() == state
    assert not (tmp_path / "trend.csv").exists()


def test_a_held_output_goes_safe_by_the_devices_watchdog_if_the_runtime_never_returns(tmp_path):
    """``on_stop: hold`` + the simulated device's ``comm_timeout`` (1 s, safe value 1234 raw
    for u): the register keeps the last output after the stop, then goes to its safe value
    once nobody has written it for ``comm_timeout``, and the simulator logs it."""
    import re

    cfg, spec = write_rig(tmp_path, spec_extra=", comm_timeout: 1.0, comm_safe: {u: 1234}")
    sim = simulator(spec)
    try:
        rt = run_for(cfg, sim.modbus_port, "run", 1.5)
        last_u = rt.trend("tic1")["op"][-1]
        held = round(last_u * COUNTS)
        assert held != 1234 and holding(sim.modbus_port, 100, 1) == [held]
        while holding(sim.modbus_port, 100, 1) == [held]:
            assert time.time() - rt.stamp("planned stop") < 5.0, "the watchdog did not trip"
            time.sleep(0.01)
        time.sleep(0.3)     # u2 was written (its safe 5 %) at the stop, a little later
        assert holding(sim.modbus_port, 100, 2) == [1234, 0]     # u2: its default safe 0
    finally:
        sim.stop()
    # the simulator measures the silence from the actuator's last write; it checks every
    # 0.01 s (a loaded machine may be later, never earlier)
    m = re.search(r"comm watchdog: no write to u for ([0-9.]+) s \(comm_timeout 1 s\): u to "
                  r"its safe value 1234", sim.stderr)
    assert m, sim.stderr
    assert 1.0 <= float(m.group(1)) <= 1.5


def test_a_failed_start_is_a_planned_stop_and_does_not_undo_a_hold(rig):
    """The operator interfaces cannot start (their port is in use): exit 1, the held output
    is not written (the device keeps it), the safe one gets its safe value."""
    cfg, sim = rig
    run_for(cfg, sim.modbus_port, "first", 1.0)
    held = holding(sim.modbus_port, 100, 1)[0]
    write_holding(sim.modbus_port, 101, [1000])         # u2 moved by hand to 10 %
    rt = Runtime(cfg, sim.modbus_port, "failed", "--set",
                 f"interfaces={{modbus_view: {{host: 127.0.0.1, port: {sim.modbus_port}}}}}")
    assert rt.wait() == 1
    log = rt.text()
    assert "cannot start the operator interfaces" in log
    assert "driver plc: planned stop: held u (not written in this run); set safe u2 = 5" in log
    assert holding(sim.modbus_port, 100, 2) == [held, 500]
