"""The minimal failing examples the properties of this package found, as plain tests."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import can
import pytest

from drivers.can import CanDriver
from drivers.modbus import ModbusTcpDriver
from drivers.quality import Quality, Reason
from drivers.scaling import IDENTITY, s7_unipolar, scaling_from_config
from runtime.block import LawSpec, LoopBlock, LoopConfig
from runtime.config import load_config
from runtime.config.loader import ConfigError
from runtime.models import FOPTD
from tests.config.cli import EXAMPLES
from tests.drivers.helpers import FakeClock
from tests.drivers.modbus_server import ServerThread

TDSMC = LawSpec("tdsmc", FOPTD(1.0, 1.3, 5.68), dict(ks=1.0, kd=0.2, delta=0.7))


def config_error(path) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_config(path)
    return info.value


# -------------------------------------------------------------------------------- config
def test_control_character_is_a_syntax_error_at_its_position(tmp_path):
    """PyYAML's reader refuses control characters before parsing (``ReaderError``, not a
    ``MarkedYAMLError``); it escaped ``load_config`` (found: a NUL inserted into a file)."""
    f = tmp_path / "c.yaml"
    f.write_text("scan:\n  period: 0.1\x07\n", encoding="utf-8")
    (issue,) = config_error(f).issues
    assert str(issue) == (f"{f}:2:14: YAML syntax error: unacceptable character #x0007 "
                          "(special characters are not allowed)")


def test_control_character_in_an_included_file_is_placed_in_that_file(tmp_path):
    (tmp_path / "dev.yaml").write_text("kind: sim\x00\n", encoding="utf-8")
    f = tmp_path / "c.yaml"
    f.write_text("scan: {period: 0.1}\ndrivers:\n  d: !include dev.yaml\n", encoding="utf-8")
    (issue,) = config_error(f).issues
    assert issue.mark.file.endswith("dev.yaml")
    assert (issue.mark.line, issue.mark.column) == (1, 10)
    assert "unacceptable character #x0000" in issue.message


@pytest.mark.parametrize("period", ["1e-12", "1.680193767859218e-188"])
def test_dead_time_of_too_many_samples_is_refused_at_the_dead_time(tmp_path, period):
    """A tiny scan period made the dead-time buffers ``dead_time / period`` samples long:
    ``MemoryError`` (1e-12 s) or ``OverflowError`` (1.7e-188 s) out of ``load_config`` from
    the law, "cannot simulate this plant: MemoryError: " from the sim plant (found:
    ``scan.period`` of bumptest-tank.yaml replaced)."""
    text = (EXAMPLES / "bumptest-tank.yaml").read_text()
    assert "  period: 0.5 " in text
    f = tmp_path / "bumptest-tank.yaml"
    f.write_text(text.replace("  period: 0.5 ", f"  period: {period} ", 1))
    (tmp_path / "bumptest-tank.scenario.yaml").write_text(
        (EXAMPLES / "bumptest-tank.scenario.yaml").read_text())
    plant, loop = config_error(f).issues
    ts = float(period)
    assert plant.path == ("drivers", "plant", "channels", 0, "plant")
    assert plant.message == (f"dead time 6 s is {6.0 / ts:.6g} samples of dt {ts:g} s; the "
                             "simulation holds it sample by sample, at most 1000000")
    assert loop.path == ("loops", "TIC101", "model", "dead_time")
    assert loop.message == (f"is {4.0 / ts:.6g} samples of the loop's period {ts:g} s; the law "
                            "holds the dead time sample by sample, at most 1000000 (got 4 s)")


def test_dead_time_at_the_sample_limit_is_accepted(tmp_path):
    text = (EXAMPLES / "bumptest-tank.yaml").read_text()
    f = tmp_path / "bumptest-tank.yaml"
    f.write_text(text.replace("dead_time: 4.0}", "dead_time: 500000.0}", 1))
    (tmp_path / "bumptest-tank.scenario.yaml").write_text(
        (EXAMPLES / "bumptest-tank.scenario.yaml").read_text())
    assert load_config(f).loops["TIC101"].model.dead_time == 500000.0    # 10^6 periods of 0.5 s


def test_tuning_integer_beyond_the_float_range_is_a_config_error():
    """An integer no float holds (401 digits) in ``tuning`` reached the law's constructor,
    whose ``float()`` raised ``OverflowError`` out of ``load_config``."""
    with pytest.raises(ConfigError) as info:
        load_config(EXAMPLES / "can-sil.yaml", ["loops.fic1.tuning.ks=1" + "0" * 400])
    (issue,) = info.value.issues
    assert issue.path == ("loops", "fic1", "tuning", "ks")
    assert issue.message == f"must be finite (got {10**400})"


# --------------------------------------------------------------------------- loop block
def manual_block(law=TDSMC) -> LoopBlock:
    return LoopBlock(LoopConfig("tic1", op_low=-2.0, op_high=3.0, initial_sp=1.0,
                                initial_output=0.5), law, 0.05)


@pytest.mark.parametrize("value, message", [
    ("0", "must be a number, got '0'"),          # was TypeError: '<=' float and str
    ("", "must be a number, got ''"),            # was ValueError from float('')
    (None, "must be a number, got None"),        # was TypeError from float(None)
    (True, "must be a number, got True"),        # was accepted as 1.0
    (10**400, f"must be finite, got {10**400}"),  # was OverflowError
])
def test_set_point_and_output_not_a_number_are_refused(value, message):
    """The block's set-point and output commands raised on a value that is not a number;
    a command is refused with a message, never raises."""
    b = manual_block()
    assert b.set_sp(value) == (False, f"set point {message}")
    assert b.set_output(value) == (False, f"output {message}")
    assert (b.sp_target, b.manual_op) == (1.0, 0.5)


def test_tuning_beyond_the_float_range_is_refused():
    """``set_tuning({"ks": 10**400})``: the law's ``float()`` raised ``OverflowError``
    through the block (and the executive, which catches only TypeError/ValueError)."""
    b = manual_block()
    law = b.law
    assert b.set_tuning({"ks": 10**400}) == (False, "tuning refused: int too large to convert "
                                                    "to float")
    assert b.law is law and b.law_spec is TDSMC


# ------------------------------------------------------------------------------- scaling
@pytest.mark.parametrize("cfg", [
    {"type": "4-20mA", "raw": [0.0, 1.7976931348623157e308], "eu": [0, 1]},  # OverflowError
    {"type": "s7", "eu": [0.0, 5e-324]},           # slope 0: ZeroDivisionError in to_raw
    {"type": "linear", "raw": [-1e308, 1e308], "eu": [0, 1]},     # raw span inf: slope 0
    {"type": "linear", "raw": [0, 1], "eu": [-1e308, 1e308]},     # eu span inf: slope inf
    {"type": "linear", "raw": [0, 1], "eu": [0, 1], "raw_limits": [2, 3]},   # disjoint
])
def test_scaling_without_a_usable_line_is_refused(cfg):
    """Scalings whose slope no float holds, or whose output limits exclude every value,
    were built and failed later (or wrote outside the span they clamp to)."""
    with pytest.raises(ValueError):
        scaling_from_config(cfg)


def test_extrapolation_beyond_the_float_range_is_bad():
    """``clamp: false`` extrapolated 2876309020 raw counts of a 4-20 mA line to 1e300 EU
    to inf, reported OUT_OF_RANGE with an infinite value."""
    s = scaling_from_config({"type": "4-20mA", "clamp": False, "eu": [0.0, 1e300],
                             "namur": False})
    value, quality, reason = s.to_eu(2876309020.0)
    assert math.isnan(value) and (quality, reason) == (Quality.BAD, Reason.DECODE_ERROR)
    assert s.to_eu(20.0) == (1e300, Quality.GOOD, Reason.NONE)


def test_output_integer_beyond_the_float_range_is_an_invalid_value():
    """``to_raw(10**400)`` raised OverflowError (not the ValueError drivers turn into
    BAD/INVALID_VALUE)."""
    with pytest.raises(ValueError, match="must be finite"):
        s7_unipolar(0.0, 100.0).to_raw(10**400)


# -------------------------------------------------------------------------------- modbus
@pytest.fixture(scope="module")
def modbus_server():
    s = ServerThread().start()
    yield s
    s.stop()


def test_identity_output_beyond_its_encoding_is_clamped_and_said_so(modbus_server):
    """An identity output on an integer or float32 register wrote 32768.0 to an int16 as
    32767 (3.5e38 to a float32 as its largest float) and reported GOOD with the value asked."""
    outputs = [{"name": "s16", "register": 250, "encoding": "int16"},
               {"name": "f32", "register": 251, "encoding": "float32"},
               {"name": "f64", "register": 253, "encoding": "float64"}]
    with ModbusTcpDriver("127.0.0.1", modbus_server.port, outputs=outputs, timeout=5.0,
                         connect_timeout=5.0) as d:
        assert d.outputs["f64"].scaling is IDENTITY          # every finite float fits
        r = d.write_outputs({"s16": 32768.0, "f32": 3.5e38, "f64": 3.5e38}, budget=10.0)
        f32_max = struct.unpack(">f", b"\x7f\x7f\xff\xff")[0]
        assert r["s16"][:3] == (32767.0, Quality.OUT_OF_RANGE, Reason.CLAMPED)
        assert r["f32"][:3] == (f32_max, Quality.OUT_OF_RANGE, Reason.CLAMPED)
        assert r["f64"][:3] == (3.5e38, Quality.GOOD, Reason.NONE)
        assert modbus_server.get(250, 3) == [0x7FFF, 0x7F7F, 0xFFFF]
        r = d.write_outputs({"s16": -1.0}, budget=10.0)
        assert r["s16"][:3] == (-1.0, Quality.GOOD, Reason.NONE)


def test_bounded_identity_output_beyond_its_encoding_is_refused():
    with pytest.raises(ValueError, match=r"scaling raw limits \[0.0, 70000.0\] do not fit "
                                         "uint16"):
        ModbusTcpDriver("127.0.0.1", 1, outputs=[
            {"name": "u", "register": 0, "scaling": {"type": "identity", "eu": [0, 70000]}}])


# ------------------------------------------------- CAN (reported, drivers/can.py not changed)
TANK_DBC = Path(__file__).resolve().parents[1] / "drivers" / "data" / "tank.dbc"


def self_receiving_can_driver(channel: str, **kw) -> CanDriver:
    """A CAN driver on a virtual bus that takes its frames in the calling thread (as the
    simulator's node does): :func:`feed` hands them to its listener."""
    d = CanDriver(interface="virtual", channel=channel, clock=FakeClock(), **kw)
    d.receive_in_caller = True
    return d


def feed(d: CanDriver, channel: str, *msgs: can.Message) -> None:
    peer = can.Bus(interface="virtual", channel=channel)
    for m in msgs:
        peer.send(m)
    peer.shutdown()
    while (m := d.bus.recv(0.0)) is not None:
        d.handle_frame(m)


def test_can_integer_signal_beyond_the_float_range_is_bad_not_an_exception():
    pts = [{"name": "big", "id": 0x302, "start": 0, "length": 64, "signed": True,
            "scale": 1e300}]
    with self_receiving_can_driver("regress-ovf", inputs=pts) as d:
        feed(d, "regress-ovf", can.Message(arbitration_id=0x302, is_extended_id=False,
                                           data=bytes(7) + b"\x01"))
        s = d.read_inputs()["big"]
    assert math.isnan(s.value) and (s.quality, s.reason) == (Quality.BAD, Reason.DECODE_ERROR)


def test_can_frame_is_not_poisoned_by_another_signal_value():
    outputs = [{"name": "valve", "signal": "Valve", "scaling": {"type": "identity"}},
               {"name": "pump", "signal": "Pump"}]
    peer = can.Bus(interface="virtual", channel="regress-poison")
    try:
        with self_receiving_can_driver("regress-poison", dbc=TANK_DBC, outputs=outputs) as d:
            r = d.write_outputs({"valve": 101.0, "pump": 0.0})
            assert r["valve"][1:3] == (Quality.BAD, Reason.INVALID_VALUE)
            assert r["pump"][:3] == (0.0, Quality.GOOD, Reason.NONE), r   # its neighbour goes out
            assert peer.recv(0.0) is not None
            r = d.write_outputs({"pump": 5.0})          # pump alone, in its range
            assert r["pump"][:3] == (5.0, Quality.GOOD, Reason.NONE), r
            assert peer.recv(0.0) is not None
    finally:
        peer.shutdown()
