"""The lockstep protocol pieces: messages, configuration checks, the simulator's state machine,
float64 registers, the Modbus server in-process, and the simulator's SPEC loading."""

from __future__ import annotations

import json
import math
import struct

import pytest

from drivers.base import ConfigKeyError
from drivers.scaling import RegisterFormat
from runtime.config.loader import ConfigError
from sim_plant.cli import build_device, load_spec
from sim_plant.device import Channel, PlantDevice, StepLoads
from drivers.lockstep import (
    SEQ_MOD,
    TICK_ADVANCE,
    TICK_SYNC,
    CanLockstep,
    LockstepPlant,
    ModbusLockstep,
    decode_ack,
    decode_tick,
    encode_ack,
    encode_tick,
    seq_next,
    seq_prev,
    sim_time,
)
from sim_plant.plants import PAPER_PLANTS
from sim_plant.serve_modbus import ModbusPlantServer
from tests.sil_wire.rig import PERIOD, modbus_driver, modbus_io


# ------------------------------------------------------------------------------ messages
def test_sequence_numbers_wrap_at_32_bits():
    assert seq_next(SEQ_MOD - 1) == 0 and seq_prev(0) == SEQ_MOD - 1 and seq_next(41) == 42


@pytest.mark.parametrize("n", [0, 1, 12345, SEQ_MOD - 1])
def test_tick_and_ack_frames_round_trip(n):
    assert decode_tick(encode_tick(n)) == (n, TICK_ADVANCE)
    assert decode_tick(encode_tick(n, TICK_SYNC)) == (n, TICK_SYNC)
    assert decode_ack(encode_ack(n)) == n
    assert encode_tick(n)[:4] == struct.pack("<I", n)  # little-endian uint32, then the kind


def test_malformed_frames_are_rejected():
    assert decode_tick(b"\x00\x00\x00\x00") is None  # 4 bytes: no kind
    assert decode_tick(b"\x00\x00\x00\x00\x07") is None  # unknown kind
    assert decode_ack(b"\x00\x00\x00") is None


def test_simulated_time_is_the_executives_expression():
    # runtime.scan.Executive: t = k * period_ns / 1e9 with period_ns = round(period * 1e9)
    assert [sim_time(k, 100_000_000) for k in (0, 3, 1000)] == [0.0, 3 * 100_000_000 / 1e9, 100.0]


# ------------------------------------------------------------------------------- configs
def test_modbus_lockstep_config_defaults_and_errors():
    ls = ModbusLockstep.from_config({"tick_register": 10, "ack_register": 4, "period": 0.1})
    assert (ls.ack_table, ls.timeout, ls.period_ns) == ("input", 2.0, 100_000_000)
    with pytest.raises(ValueError, match="'period' is required"):
        ModbusLockstep.from_config({"tick_register": 10, "ack_register": 4})
    with pytest.raises(ValueError, match="unknown keys"):
        ModbusLockstep.from_config({"tick_register": 10, "ack_register": 4, "period": 0.1, "tick": 1})
    with pytest.raises(ValueError, match="timeout must be > 0"):
        ModbusLockstep.from_config({"tick_register": 10, "ack_register": 4, "period": 0.1, "timeout": 0})
    with pytest.raises(ValueError, match="ack_table"):
        ModbusLockstep.from_config({"tick_register": 1, "ack_register": 4, "period": 0.1, "ack_table": "coil"})


def test_can_lockstep_config_errors():
    with pytest.raises(ValueError, match="must differ"):
        CanLockstep.from_config({"tick_id": 0x10, "ack_id": 0x10, "period": 0.1})
    with pytest.raises(ValueError, match="tick_id must be in"):
        CanLockstep.from_config({"tick_id": 0x800, "ack_id": 0x10, "period": 0.1})
    assert CanLockstep.from_config({"tick_id": 0x800, "ack_id": 0x10, "period": 0.1, "extended": True}).extended


def test_modbus_driver_rejects_lockstep_registers_on_points():
    io = modbus_io()
    with pytest.raises(ValueError, match="ack_register 2 overlaps point 'y'") as e:
        modbus_driver(502, {**io, "lockstep": {**io["lockstep"], "ack_register": 2}})
    assert e.value.path == ("lockstep", "ack_register")  # placed within the driver's section
    with pytest.raises(ValueError, match="tick_register 103 overlaps point 'u'") as e:
        modbus_driver(502, {**io, "lockstep": {**io["lockstep"], "tick_register": 103}})
    assert e.value.path == ("lockstep", "tick_register")
    with pytest.raises(ValueError, match="'period' is required") as e:
        modbus_driver(502, {**io, "lockstep": {"tick_register": 104, "ack_register": 4}})
    assert e.value.path[0] == "lockstep"


def test_modbus_driver_plans_one_read_and_one_write_per_scan():
    d = modbus_driver(502)
    assert d.read_requests_per_scan == 1 and len(d._write_blocks) == 1
    assert [n for n, _, _ in d._write_blocks[0].points][-1] == "<lockstep tick>"


# ---------------------------------------------------------------------- the simulator side
def test_lockstep_plant_advances_only_on_the_current_tick():
    dev = PlantDevice([Channel(PAPER_PLANTS["eq36"], "u", "y")], PERIOD)
    p = LockstepPlant(dev, PERIOD, ["y"])
    p.start()
    assert p.tick(0, {"u": 1.0}) and p.state == 1
    assert not p.tick(0, {"u": 5.0}) and not p.tick(7, {"u": 5.0})  # duplicate, foreign
    assert (p.state, p.advanced, p.ignored, dev.steps) == (1, 1, 2, 1)
    assert dev.actuator("u") == 1.0  # an ignored tick does not touch the actuators
    assert p.t == 0.1


# -------------------------------------------------------------------------------- float64
@pytest.mark.parametrize("word_order", ["big", "little"])
@pytest.mark.parametrize("byte_order", ["big", "little"])
@pytest.mark.parametrize("x", [math.pi / 7, -1e-300, 1e300, 0.1 + 0.2, 5e-324])
def test_float64_registers_carry_every_bit(word_order, byte_order, x):
    f = RegisterFormat("float64", word_order, byte_order)
    regs, saturated = f.encode(x)
    assert f.registers == 4 and len(regs) == 4 and not saturated
    assert f.decode(regs) == x


def test_float64_register_layout_is_ieee_big_endian_by_default():
    regs, _ = RegisterFormat("float64").encode(1.0)
    assert regs == [0x3FF0, 0, 0, 0]
    assert RegisterFormat("float64", word_order="little").encode(1.0)[0] == [0, 0, 0, 0x3FF0]


# ------------------------------------------------------------------ Modbus server in-process
@pytest.fixture
def server():
    servers: list[ModbusPlantServer] = []

    def start(io) -> ModbusPlantServer:
        dev = PlantDevice([Channel(PAPER_PLANTS["eq36"], "u", "y")], PERIOD)
        s = ModbusPlantServer(dev, io).start_in_thread()
        servers.append(s)
        return s

    yield start
    for s in servers:
        s.stop_thread()


def test_modbus_second_runtime_resyncs_and_ticks_are_idempotent(server):
    io = modbus_io()
    s = server(io)
    d = modbus_driver(s.port, io, clock=lambda: 0.0).open()
    for _ in range(3):
        d.read_inputs()
        d.write_outputs({"u": 1.0})
    d.write_outputs({"u": 1.0})  # tick 2 again: ignored
    d.close()
    assert (s.plant.state, s.plant.ignored) == (3, 1)
    d2 = modbus_driver(s.port, io, clock=lambda: 0.0).open()
    try:
        assert d2.read_inputs()["y"].good  # unsynchronised: takes state 3 as it is
        d2.write_outputs({"u": 1.0})
        assert d2.read_inputs()["y"].good and s.plant.state == 4
        assert "lockstep_resyncs" not in d2.stats.counters
    finally:
        d2.close()


def test_modbus_simulator_serves_one_address_space_per_device():
    io = modbus_io()
    clash = {**io, "inputs": [{"name": "y", "register": 100, "encoding": "float64", "table": "input"}],
             "lockstep": {**io["lockstep"], "ack_register": 4}}
    dev = PlantDevice([Channel(PAPER_PLANTS["eq36"], "u", "y")], PERIOD)
    with pytest.raises(ValueError, match="register 100 of device 1 is used by"):
        ModbusPlantServer(dev, clash)


# --------------------------------------------------------------------------------- SPEC
def test_spec_resolves_a_driver_of_the_runtime_config(tmp_path):
    (tmp_path / "runtime.json").write_text(json.dumps({"drivers": {"io1": {"kind": "modbus_tcp", "host": "127.0.0.1", **modbus_io()}}}))
    (tmp_path / "spec.json").write_text(json.dumps({
        "device": {"channels": [{"plant": "eq36", "actuator": "u", "sensor": "y"}]},
        "runtime_config": "runtime.json", "modbus": {"driver": "io1", "port": 0}}))
    spec = load_spec(tmp_path / "spec.json")
    assert spec["modbus"]["lockstep"]["tick_register"] == 104 and spec["modbus"]["port"] == 0
    dev = build_device(spec["device"], default_dt=0.1)
    assert isinstance(dev, PlantDevice) and dev.dt == 0.1


@pytest.mark.parametrize("spec, message", [
    ({"modbus": {}}, "device: required key is missing"),
    ({"device": {}}, "nothing to serve"),
    ({"device": {}, "can": {"driver": "x"}}, "can.driver: needs 'runtime_config'"),
    ({"device": {}, "modbus": {"a": 1}, "extra": 1}, "extra: unknown key"),
])
def test_spec_errors_name_the_problem(tmp_path, spec, message):
    (tmp_path / "s.json").write_text(json.dumps(spec))
    with pytest.raises(ConfigError, match=message):
        load_spec(tmp_path / "s.json")


def test_step_loads_and_device_errors():
    load = StepLoads([[100, 0.1], [50, -0.05]])
    assert (load(49.9), load(50.0), load(100.0)) == (0.0, -0.05, -0.05 + 0.1)
    with pytest.raises(ConfigKeyError, match="required key is missing") as exc:
        build_device({"channels": [{"plant": "eq36", "actuator": "u", "sensor": "y"}]})
    assert exc.value.path == ("dt",)
    with pytest.raises(ConfigKeyError, match="unknown plant 'eq99'") as exc:
        build_device({"dt": 0.1, "channels": [{"plant": "eq99", "actuator": "u", "sensor": "y"}]})
    assert exc.value.path == ("channels", 0, "plant")


# ------------------------------------------------------------- the guest's scipy-free plant
def test_modal_eq38_is_the_paper_plant_to_rounding():
    """The vcan acceptance test's plant (no scipy in the guest) equals PlantDevice(eq38), the
    in-process SIL's plant, under the same input sequence."""
    from tests.sil_wire.modal import eq38_device

    modal, exact = eq38_device(PERIOD), PlantDevice([Channel(PAPER_PLANTS["eq38"], "u", "y")], PERIOD)
    worst = 0.0
    for k in range(400):
        u = 1.0 if k < 150 else -0.5 + 0.01 * (k % 7)
        for d in (modal, exact):
            d.advance_to(k * PERIOD)
            d.write({"u": u})
        worst = max(worst, abs(modal.read(["y"])["y"] - exact.read(["y"])["y"]))
    assert exact.read(["y"])["y"] != 0.0 and worst < 1e-12


# ------------------------------------------------------------------- protocol version 2
def test_trailer_round_trip_classic_and_fd_lengths():
    from drivers.lockstep import KIND_ACK, TRAILER_SIZE, append_trailer, fd_length, split_trailer

    assert TRAILER_SIZE == 6 and [fd_length(n) for n in (0, 8, 9, 13, 14, 25, 64)] == [0, 8, 12, 16, 16, 32, 64]
    with pytest.raises(ValueError):
        fd_length(65)
    payload = struct.pack("<d", 1.25)
    data, fd = append_trailer(payload, SEQ_MOD - 1, TICK_ADVANCE)  # 8 + 6 bytes -> FD 16
    assert (len(data), fd) == (16, True) and data[:8] == payload and data[14:] == b"\0\0"
    assert split_trailer(data, 8) == (payload, (SEQ_MOD - 1, TICK_ADVANCE))
    small, fd = append_trailer(b"\x01\x02", 7, KIND_ACK)  # 2 + 6 bytes: still a classic frame
    assert (len(small), fd) == (8, False) and split_trailer(small, 2) == (b"\x01\x02", (7, KIND_ACK))
    assert append_trailer(payload, SEQ_MOD + 3, TICK_SYNC)[0][8:12] == struct.pack("<I", 3)  # wraps


def test_frames_without_a_valid_trailer_pass_whole():
    from drivers.lockstep import append_trailer, split_trailer

    plain = bytes(range(8))
    assert split_trailer(plain, 8) == (plain, None)  # no room for a trailer
    data, _ = append_trailer(plain, 5, TICK_ADVANCE)
    assert split_trailer(data[:13], 8)[1] is None  # truncated
    bad_version = data[:13] + b"\x03" + data[14:]
    assert split_trailer(bad_version, 8) == (bad_version, None)
    bad_kind = data[:12] + b"\x09" + data[13:]
    assert split_trailer(bad_kind, 8)[1] is None


def test_can_lockstep_embed_config():
    base = {"tick_id": 0x10, "ack_id": 0x11, "period": 0.1}
    assert CanLockstep.from_config(base).version == 1
    assert CanLockstep.from_config({**base, "embed": True}).version == 2
    with pytest.raises(ValueError, match="embed must be true or false"):
        CanLockstep.from_config({**base, "embed": "yes"})


def test_embed_on_socketcan_needs_fd_for_8_byte_frames():
    from drivers.can import CanDriver
    from tests.sil_wire.rig import can_io, field_driver

    classic = can_io("socketcan", "vcan0")
    classic["lockstep"]["embed"] = True
    with pytest.raises(ValueError, match=r"frame 0x101 \(8 bytes\) needs CAN FD.*fd: true") as e:
        field_driver(CanDriver, classic)
    assert e.value.path == ("lockstep", "embed")
    field_driver(CanDriver, can_io("socketcan", "vcan0", embed=True))  # bus_options fd: true: accepted
    # a 2-byte signal frame plus the trailer fits a classic frame: no FD needed
    small = {**classic, "inputs": [{"name": "y", "id": 0x101, "start": 0, "length": 16}],
             "outputs": [{"name": "u", "id": 0x201, "start": 0, "length": 16}]}
    field_driver(CanDriver, small)


def test_spec_scenario_is_resolved_next_to_the_spec_and_checked(tmp_path):
    from sim_plant.cli import apply_scenario

    (tmp_path / "sub").mkdir()
    spec = tmp_path / "sub" / "sim.json"
    spec.write_text(json.dumps({"device": {"dt": 0.1, "channels": [
        {"plant": "eq36", "actuator": "u", "sensor": "y"}]}, "modbus": modbus_io(),
        "scenario": "faults.yaml"}))
    assert load_spec(spec)["scenario"] == str(tmp_path / "sub" / "faults.yaml")
    spec.write_text(json.dumps({"device": {}, "modbus": modbus_io(), "scenario": 3}))
    with pytest.raises(ConfigError, match="scenario: must be a file name or a mapping"):
        load_spec(spec)
    events = {"events": [{"at": 1, "sensor": "nope", "load": 1.0}]}
    dev = PlantDevice([Channel(PAPER_PLANTS["eq36"], "u", "y")], PERIOD)
    with pytest.raises(ValueError, match="nope"):
        apply_scenario(dev, events)  # the scenario must fit the device
    with pytest.raises(ValueError, match="has no schedule"):
        apply_scenario(object(), {"events": []})
    sc = apply_scenario(dev, {"events": [{"at": 1, "sensor": "y", "load": 0.5},
                                          {"at": 0, "loop": "tic1", "sp": 2.0}]})
    assert len(sc.commands()) == 1  # the loop event is the runtime's, not applied here
    dev.advance_to(0.0)
    dev.advance_to(1.0)
    assert dev._row("y").level == 0.5


@pytest.mark.parametrize("length", [0, 1, 2, 6, 7, 8, 9, 16, 40, 58])
def test_trailer_packer_gives_append_trailer_bytes(length):
    import random

    from drivers.lockstep import KIND_ACK, append_trailer, trailer_packer

    rng = random.Random(length)
    pack, fd = trailer_packer(length)
    for n in (0, 1, SEQ_MOD - 1, SEQ_MOD, SEQ_MOD + 5, *(rng.getrandbits(40) for _ in range(20))):
        for kind in (TICK_ADVANCE, TICK_SYNC, KIND_ACK):
            payload = bytes(rng.getrandbits(8) for _ in range(length))
            want, want_fd = append_trailer(payload, n, kind)
            assert pack(payload, n, kind) == want and fd == want_fd
            assert pack(bytearray(payload), n, kind) == want
