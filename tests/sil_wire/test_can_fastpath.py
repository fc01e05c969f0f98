"""The CAN driver's per-frame fast paths against the general ones they replace: a plain IEEE
double frame is encoded and decoded with ``struct`` instead of cantools (same bytes, same
values, same range errors), and the driver's frames deep-copy slot by slot (python-can's
``virtual`` bus copies every frame it delivers)."""

from __future__ import annotations

import copy
import itertools
import math
import random
import struct

import can
import pytest

from drivers.base import Reason
from drivers.can import CanDriver, _Msg, _msg

_channels = itertools.count()


def _driver(**signal) -> CanDriver:
    spec = {"name": "u", "id": 0x201, "start": 0, "length": 64, "float": True, **signal}
    return CanDriver(interface="virtual", channel=f"fastpath-{next(_channels)}",
                     inputs=[{**spec, "name": "y", "id": 0x101}], outputs=[spec])


def _values() -> list[float]:
    rng = random.Random(20261212)
    special = [0.0, -0.0, 1.0, -1.0, 0.1, 1e-310, -5e-324, 1.7976931348623157e308, math.pi,
               math.inf, -math.inf, math.nan, 2.0 ** 52 + 1]
    return special + [rng.uniform(-1e6, 1e6) for _ in range(300)] + [
        struct.unpack("<d", rng.getrandbits(64).to_bytes(8, "little"))[0] for _ in range(300)]


def test_plain_double_frames_take_the_fast_path_and_others_do_not():
    d = _driver()
    assert d._tx[(0x201, False)].double and d._rx[(0x101, False)].double
    for other in ({"scale": 2.0}, {"offset": 1.0}, {"byte_order": "big_endian", "start": 7},
                  {"length": 32}):
        e = _driver(**other)
        assert not e._tx[(0x201, False)].double, other
    f = CanDriver(interface="virtual", channel="fastpath-int",
                  outputs=[{"name": "u", "id": 0x201, "start": 0, "length": 16}])
    assert not f._tx[(0x201, False)].double


@pytest.mark.parametrize("signal", [{}, {"min": -10.0, "max": 10.0}, {"dlc": 8}])
def test_fast_encode_gives_cantools_bytes_and_errors(signal):
    frame = _driver(**signal)._tx[(0x201, False)]
    assert frame.double
    for v in _values():
        try:
            want = frame.message.encode({"u": v}, scaling=True, strict=True)
        except Exception as exc:
            with pytest.raises(type(exc)):
                frame.encode({"u": v})
            continue
        got = frame.encode({"u": v})
        assert got == want == struct.pack("<d", v), v


def test_fast_decode_gives_cantools_values():
    d = _driver(min=-10.0, max=10.0)
    d.open()
    try:
        frame = d._rx[(0x101, False)]
        for i, v in enumerate(_values()):
            data = struct.pack("<d", v) + (b"\x55" * (i % 3))  # longer frames: the signal bytes count
            want = frame.message.decode(data, decode_choices=False, allow_truncated=True)["y"]
            before = d.stats.counters.get("out_of_range", 0)
            d.handle_frame(can.Message(arbitration_id=0x101, is_extended_id=False, data=data))
            got = d.latest["y"].value
            assert struct.pack("<d", got) == struct.pack("<d", want), v
            out = not (-10.0 <= want <= 10.0) and not math.isnan(want)
            assert d.stats.counters.get("out_of_range", 0) - before == out, v
        d.handle_frame(can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes(7)))
        assert d.latest["y"].reason is Reason.WRONG_DLC
    finally:
        d.close()


def test_an_out_of_range_write_is_invalid_value_as_with_cantools():
    d = _driver(min=-1.0, max=1.0)
    faults = d.write_frames({"u": 5.0}) if d.bus else None
    assert faults is None  # not open: nothing sent
    d.open()
    try:
        faults = d.write_frames({"u": 5.0})
        assert faults["u"].reason is Reason.INVALID_VALUE
    finally:
        d.close()


def test_driver_frames_deep_copy_field_for_field():
    for m in (_Msg(arbitration_id=0x101, is_extended_id=False, data=bytes(range(16)), is_fd=True,
                   bitrate_switch=True, channel="c", timestamp=12.5),
              _Msg(arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\x01\x02", is_rx=False,
                   error_state_indicator=True, channel=("tuple", 1))):
        c = copy.deepcopy(m)
        assert type(c) is _Msg and c is not m and c.data is not m.data
        assert isinstance(c.data, bytearray)
        ref = can.Message.__deepcopy__(m, {})
        for slot in can.Message.__slots__[1:]:
            assert getattr(c, slot) == getattr(ref, slot), slot
        assert c.equals(m, timestamp_delta=None)
        c.data[0] ^= 0xFF
        assert m.data[0] != c.data[0]


@pytest.mark.parametrize("ext, data, fd", [(False, bytes(range(16)), True), (True, b"\x01\x02", False),
                                           (False, bytearray(b"\xff" * 8), False), (False, b"", False)])
def test_slot_built_frames_equal_can_message_init(ext, data, fd):
    m = _msg(0x101 if not ext else 0x1ABCDE, ext, data, fd)
    ref = _Msg(arbitration_id=0x101 if not ext else 0x1ABCDE, is_extended_id=ext, data=data, is_fd=fd)
    assert type(m) is _Msg and isinstance(m.data, bytearray) and m.data is not data
    for slot in can.Message.__slots__[1:]:
        assert getattr(m, slot) == getattr(ref, slot), slot
    assert type(m.dlc) is int and m.dlc == len(data)
