"""The simulated fallback PLC (sim_plant.plc): its heartbeat watch, selector and hand-back rule
cycle by cycle, and its SPEC section's refusals at file:line (the SIL proof over Modbus TCP is
tests/sil_wire/test_plc_handover.py)."""

from __future__ import annotations

import pytest

from runtime.config.loader import ConfigError
from sim_plant.cli import load_spec
from sim_plant.plc import HANDBACK, PLC, RUNTIME, FallbackPlc, PlcSchema

CYCLE = 0.05


def plc(**kw) -> FallbackPlc:
    base = dict(heartbeat="hb", runtime_output="u", pv="y", track="plc_u",
                in_control="plc_active", kp=0.5, ti=2.0, heartbeat_timeout=0.5, cycle=CYCLE,
                handback_beats=3, handback_tolerance=0.01, handback_timeout=1.0,
                initial_output=10.0)
    return FallbackPlc(PlcSchema(**{**base, **kw}))


def run(p: FallbackPlc, t0: float, seconds: float, pv: float, beat: bool, u=None) -> float:
    """Cycles from ``t0`` for ``seconds``: the runtime beats every other cycle (a 0.1 s scan)
    when ``beat``; ``u``: its output register (a number, or a function of the PLC's track
    value: the runtime tracking it). Returns the time reached."""
    k = 0
    t = t0
    while t < t0 + seconds - 1e-9:
        t = round(t + CYCLE, 9)
        k += 1
        if beat and k % 2 == 0:
            p.heartbeat = (p.heartbeat or 0) + 1
        if u is not None:
            p.runtime_output = u(p.out) if callable(u) else u
        p.step(t, pv)
    return t


def test_starts_in_control_hands_back_when_the_runtime_matches_and_takes_over_again():
    p = plc()
    t = run(p, 0.0, 1.0, pv=20.0, beat=False)
    assert p.state == PLC and p.in_control == 1.0
    assert p.sp == 20.0 and p.out == 10.0           # PV at SP: the PI does not move
    # the runtime beats but writes something else: heartbeats counted, the PLC freezes, waits
    t = run(p, t, 0.3, pv=19.0, beat=True, u=55.0)
    assert p.state == HANDBACK
    frozen = p.out
    t = run(p, t, 0.5, pv=18.0, beat=True, u=55.0)
    assert p.state == HANDBACK and p.out == frozen  # frozen, whatever the PV does
    # ... until the runtime tracks: then the actuator switches to it, within the tolerance
    t = run(p, t, 0.05, pv=18.0, beat=True, u=lambda out: out + 0.005)
    assert p.state == RUNTIME and p.in_control == 0.0
    assert abs(p.out - frozen) <= 0.01
    # in RUNTIME the actuator follows the runtime's register
    t = run(p, t, 0.5, pv=18.0, beat=True, u=33.0)
    assert p.out == 33.0
    # the heartbeat stops: after heartbeat_timeout the PLC takes over from 33 (no bump), at
    # the PV of the takeover as its set point
    t = run(p, t, 0.45, pv=18.0, beat=False, u=33.0)
    assert p.state == RUNTIME
    t = run(p, t, 0.15, pv=18.0, beat=False, u=33.0)
    assert p.state == PLC and p.sp == 18.0
    assert p.out == pytest.approx(33.0, abs=1e-12)
    run(p, t, 1.0, pv=17.0, beat=False, u=33.0)
    assert p.out > 33.0                             # its PI raises the output (PV below SP)


def test_a_runtime_that_never_matches_is_refused_and_the_pi_resumes():
    p = plc()
    t = run(p, 0.0, 0.5, pv=20.0, beat=False)
    t = run(p, t, 0.35, pv=20.0, beat=True, u=90.0)
    assert p.state == HANDBACK
    t = run(p, t, 1.1, pv=20.0, beat=True, u=90.0)
    assert p.state == PLC                           # handback_timeout: refused
    assert any("hand-back refused" in e[2] for e in p.events)
    run(p, t, 0.5, pv=15.0, beat=True, u=90.0)
    assert p.state in (PLC, HANDBACK)               # counting heartbeats again, never 90


def test_plc_section_errors_are_at_their_line(tmp_path):
    cfg = tmp_path / "rt.yaml"
    cfg.write_text("""\
scan: {period: 0.1}
drivers:
  io:
    kind: modbus_tcp
    host: 127.0.0.1
    inputs: [{name: y, register: 0, encoding: float32}, {name: plc_u, register: 2, encoding: float32},
             {name: act, register: 4}]
    outputs: [{name: u, register: 100, encoding: float32}, {name: hb, register: 102}]
""")
    spec = tmp_path / "plant.yaml"
    body = """\
device:
  dt: 0.01
  channels: [{plant: {name: foptd, gain: 1.0, tau: 2.0}, actuator: u, sensor: y}]
runtime_config: rt.yaml
modbus: {driver: io}
plc:
  - {heartbeat: hb, runtime_output: u, pv: y, track: plc_u, in_control: act,
     kp: 0.8, ti: -2, handbak_beats: 3}
"""
    spec.write_text(body)
    with pytest.raises(ConfigError) as exc:
        load_spec(spec)
    assert [str(i) for i in exc.value.issues] == [
        f"{spec}:8:19: plc[0].ti: must be > 0 (got -2)",
        f"{spec}:8:23: plc[0].handbak_beats: unknown key (did you mean 'handback_beats'?)"]
    spec.write_text(body.replace("ti: -2, handbak_beats: 3", "ti: 2")
                    .replace("heartbeat: hb", "heartbeat: y"))
    with pytest.raises(ConfigError) as exc:
        load_spec(spec)
    assert [str(i) for i in exc.value.issues] == [
        f"{spec}:7:17: plc[0].heartbeat: 'y' is not one of the served driver's outputs (hb, u)"]
