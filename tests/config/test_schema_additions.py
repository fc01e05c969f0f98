"""What the configuration layer offers of the drivers and the simulator: lockstep keys as the
drivers accept them, float64 / float signals, the canopen schema against its driver, plants of
the catalog (nonlinear ones from their own operating point), ``--set`` overrides, the
interfaces section in validation, the clock the builder picks, and plant faults of the
simulator's fault layer in a scenario."""

from __future__ import annotations

import inspect
import json
from pathlib import Path

import pytest

from runtime.clock import VirtualClock
from runtime.config import ConfigError, build, load_config
from drivers.can_config import CanDriverSchema
from drivers.canopen_config import CanopenDriverSchema
from drivers.lockstep_config import CanLockstepSchema, ModbusLockstepSchema
from drivers.modbus_config import ModbusTcpSchema
from tests.config.cli import run_inprocess


def write(tmp_path, text, name="c.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def issues(path, overrides=()):
    with pytest.raises(ConfigError) as e:
        load_config(path, overrides)
    return [str(i) for i in e.value.issues]


def test_lockstep_schemas_hold_exactly_the_keys_the_protocol_accepts():
    from drivers.lockstep import CanLockstep, ModbusLockstep
    assert set(ModbusLockstepSchema.model_fields) == set(ModbusLockstep.KEYS)
    assert set(CanLockstepSchema.model_fields) == set(CanLockstep.KEYS)
    for schema, cls in ((ModbusLockstepSchema, ModbusLockstep), (CanLockstepSchema, CanLockstep)):
        for name, f in schema.model_fields.items():      # the same defaults
            if not f.is_required():
                assert f.default == getattr(cls, name), name


@pytest.mark.parametrize("schema, kind", [(CanopenDriverSchema, "canopen"),
                                          (CanDriverSchema, "can"),
                                          (ModbusTcpSchema, "modbus_tcp")])
def test_driver_schemas_name_the_constructor_keywords(schema, kind):
    from drivers.base import Driver
    from drivers.registry import driver_class
    cls = driver_class(kind)
    params = {}
    for c in reversed(cls.__mro__):
        if "__init__" in c.__dict__ and issubclass(c, Driver) and c is not Driver:
            params.update(inspect.signature(c.__dict__["__init__"]).parameters)
    if "lockstep" in schema.model_fields:  # the keyword of the lockstep layer around the driver
        from drivers.lockstep import LockstepLayer, lockstep_class
        assert issubclass(lockstep_class(cls), cls)
        params.update(inspect.signature(LockstepLayer.__init__).parameters)
    accepted = set(params) - {"self", "args", "kw", "name", "clock"}
    assert set(schema.model_fields) - {"kind"} <= accepted
    if kind == "canopen":          # every key of the driver is configurable, with its default
        assert set(schema.model_fields) - {"kind"} == accepted
        for k, f in schema.model_fields.items():
            if k != "kind" and not f.is_required() and k not in ("inputs", "outputs"):
                assert f.default == params[k].default or (f.default == {} and
                                                          params[k].default is None), k


SIL = """
scan: {period: 0.1}
drivers:
  plc:
    kind: modbus_tcp
    host: 127.0.0.1
    port: 5020
    inputs: [{name: y, register: 0, encoding: float64}]
    outputs: [{name: u, register: 100, encoding: float64, safe_value: 0.0}]
    lockstep: {tick_register: 104, ack_register: 4, period: 0.1}
  can.bus:
    kind: can
    interface: virtual
    channel: x
    inputs: [{name: y2, id: 0x101, start: 0, length: 64, float: true}]
    outputs: [{name: u2, id: 0x201, start: 0, length: 32, float: true}]
    lockstep: {tick_id: 0x7F0, ack_id: 0x7F1, period: 0.1, embed: false}
loops:
  tic1:
    law: imsmc
    model: {kind: foptd, gain: 1.0, tau: 1.3, dead_time: 5.68}
    pv: y
    op: u
"""


def test_lockstep_drivers_validate_and_build_on_a_virtual_clock(tmp_path):
    cfg = load_config(write(tmp_path, SIL))
    assert cfg.drivers["plc"].lockstep["ack_register"] == 4
    assert cfg.drivers["can.bus"].section["inputs"][0]["float"] is True
    rt = build(cfg)
    assert rt.lockstep == ["plc", "can.bus"]
    assert isinstance(rt.executive.clock, VirtualClock)
    assert rt.drivers["plc"].lockstep.tick_register == 104
    assert rt.drivers["can.bus"].lockstep.ack_id == 0x7F1


def test_lockstep_errors_name_the_key(tmp_path):
    p = write(tmp_path, SIL.replace("ack_id: 0x7F1", "ack_id: 0x7F0"))
    assert issues(p) == [f"{p}:17:40: drivers.can.bus.lockstep.ack_id: must differ from "
                         "tick_id (both 0x7F0)"]
    # the driver's own checks once the schema's pass: placed at the key they refuse
    p = write(tmp_path, SIL.replace("length: 32, float: true", "length: 16, float: true")
              .replace("tick_register: 104", "tick_register: 102"))
    assert issues(p) == [
        f"{p}:10:31: drivers.plc.lockstep.tick_register: lockstep: tick_register 102 overlaps point 'u'",
        f"{p}:16:55: drivers.can.bus.outputs[0].length: CAN point 'u2': a float signal has length 32 "
        "or 64, got 16",
    ]


def test_set_overrides_apply_before_validation_and_name_the_option(tmp_path, capsys):
    p = write(tmp_path, SIL)
    cfg = load_config(p, ["drivers.plc.port=6001", "drivers.can.bus.channel=other",
                          "drivers.plc.inputs.0.register=8", "retain.path=r.json"])
    assert cfg.drivers["plc"].section["port"] == 6001
    assert cfg.drivers["can.bus"].section["channel"] == "other"     # a name with a dot
    assert cfg.drivers["plc"].section["inputs"][0]["register"] == 8
    assert cfg.schema.retain.path == "r.json"                     # a section created
    assert issues(p, ["drivers.plc.port=70000", "loops.tic1.op_hihg=1"]) == [
        "--set:1:18: drivers.plc.port: must be <= 65535 (got 70000)",
        "--set:2:1: loops.tic1.op_hihg: unknown key (did you mean 'op_high'?)",
    ]
    rc, _, err = run_inprocess(capsys, "validate", str(p), "--set", "drivers.plc.inputs.5.x=1")
    assert rc == 2
    assert "--set:1:1: --set drivers.plc.inputs.5.x: drivers.plc.inputs is a list of 1" in err


def test_interfaces_are_checked_by_validation(tmp_path):
    p = write(tmp_path, SIL + "interfaces:\n  modbus_view: {port: 5021, writable: {tic2: [sp]}}\n"
                              "  opcua: {prot: 1}\n")
    f = str(p)
    # each interface kind is validated on its own: one's error does not hide another's
    assert issues(p) == [f"{f}:25:40: interfaces.modbus_view.writable.tic2: unknown loop "
                         "'tic2' (did you mean 'tic1'?); loops: tic1",
                         f"{f}:26:11: interfaces.opcua.prot: unknown key (did you mean "
                         "'port'?)"]
    p = write(tmp_path, SIL + "interfaces:\n  modbus_view: {port: 5021, writable: {tic2: [sp]}}\n")
    assert issues(p) == [f"{p}:25:40: interfaces.modbus_view.writable.tic2: unknown loop "
                         "'tic2' (did you mean 'tic1'?); loops: tic1"]
    ok = load_config(write(tmp_path, SIL + "interfaces:\n  modbus_view: {writable: {tic1: [sp]}}\n"))
    assert ok.schema.interfaces["modbus_view"].writable == {"tic1": ["sp"]}


TANK = """
scan: {period: 0.5}
drivers:
  plant:
    kind: sim
    seed: 3
    channels:
      - plant: {name: mixing_tank, flow: 2.0, temperature: 50.0}
        actuator: TV1
        sensor: TT1
        sensor_model: {tau: 2.0, noise_std: 0.05}
        actuator_model: {low: 0, high: 100, rate: 20}
loops:
  tic1:
    law: imsmc
    model: {kind: foptd, gain: 0.5, tau: 30.0, dead_time: 5.0}
    pv: TT1
    op: TV1
    op_low: 0
    op_high: 100
    initial_mode: auto
    initial_sp: 50.0
    initial_output: 43.6
"""


def test_nonlinear_plant_from_its_own_operating_point(tmp_path, capsys):
    cfg = load_config(write(tmp_path, TANK))
    (ch,) = cfg.drivers["plant"].plant.device.channels
    assert ch.u0 is None and ch.sensor.noise_std == 0.05
    scen = write(tmp_path, "duration: 60\nevents:\n"
                           "  - {at: 10, sensor: TT1, disturbance: {cold_flow: 1.2}}\n"
                           "  - {at: 20, sensor: TT1, noise: false}\n"
                           "  - {at: 30, actuator: TV1, fault: stuck, duration: 10}\n"
                           "  - {at: 45, sensor: TT1, fault: bias, value: 1.5}\n", "s.yaml")
    outs = []
    for _ in range(2):
        rc, out, err = run_inprocess(capsys, "sim", str(write(tmp_path, TANK)), "--scenario",
                                     str(scen), "--json")
        assert rc == 0, err
        outs.append(json.loads(out))
    assert outs[0] == {**outs[1], "wall_s": outs[0]["wall_s"]}       # seeded: reproducible
    names = [p["name"] for p in outs[0]["loops"]["tic1"]["phases"]]
    assert names[1:] == ["disturbance {'cold_flow': 1.2} on TT1", "noise False on TT1",
                         "fault stuck on TV1", "fault bias on TT1"]
    # starts at the tank's steady state: 50 degC at 2 kg/s, before any disturbance
    assert abs(outs[0]["loops"]["tic1"]["phases"][0]["iae"]) < 2.0


def test_plant_errors_at_their_key(tmp_path):
    bad = TANK.replace("flow: 2.0, temperature", "flw: 2.0, temperature")
    p = write(tmp_path, bad)
    (msg,) = issues(p)
    assert msg == f"{p}:8:36: drivers.plant.channels[0].plant.flw: unknown key (did you mean 'flow'?)"
    p = write(tmp_path, TANK.replace("plant: {name: mixing_tank, flow: 2.0, temperature: 50.0}",
                                     "plant: {name: foptd, gain: 1.0, tau: -3}"))
    assert issues(p) == [f"{p}:8:46: drivers.plant.channels[0].plant.tau: must be > 0 (s) (got -3)"]
    p = write(tmp_path, TANK.replace("noise_std: 0.05", "noise_sdt: 0.05"))
    (msg,) = issues(p)
    assert msg == (f"{p}:11:34: drivers.plant.channels[0].sensor_model.noise_sdt: "
                   "unknown key (did you mean 'noise_std'?)")


def test_trend_backups_zero_is_refused_at_its_position():
    """0 backups cannot rotate (the recorder refuses it): a ConfigError, not a silent 1."""
    from pathlib import Path
    root = Path(__file__).resolve().parents[2]
    found = issues(root / "config/examples/paper-4.1-imsmc.yaml",
                   ["trend.path=t.csv", "trend.backups=0"])
    assert len(found) == 1 and "trend.backups" in found[0] and ">= 1" in found[0]


def test_smcrt_run_freezes_the_collector_unless_told_not_to():
    """``scan.realtime.freeze_gc`` defaults to true (``gc.freeze()`` after start-up, for
    ``smcrt run``); ``false`` keeps the collector as it is."""
    example = Path(__file__).resolve().parents[2] / "config/examples/paper-4.1-imsmc.yaml"
    assert load_config(example).schema.scan.realtime.freeze_gc is True
    off = load_config(example, ["scan.realtime.freeze_gc=false"])
    assert off.schema.scan.realtime.freeze_gc is False


def test_cpu_dma_latency_is_off_by_default_and_checked():
    """``scan.realtime.cpu_dma_latency`` (us, held by ``smcrt run``): none by default; a
    negative value is refused at its key."""
    root = Path(__file__).resolve().parents[2]
    example = root / "config/examples/paper-4.1-imsmc.yaml"
    assert load_config(example).schema.scan.realtime.cpu_dma_latency is None
    on = load_config(example, ["scan.realtime.cpu_dma_latency=0"])
    assert on.schema.scan.realtime.cpu_dma_latency == 0
    found = issues(example, ["scan.realtime.cpu_dma_latency=-5"])
    assert len(found) == 1 and "scan.realtime.cpu_dma_latency" in found[0], found
