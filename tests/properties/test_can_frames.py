"""The CAN driver (:class:`drivers.can.CanDriver`) on python-can's ``virtual`` bus, fed by a
second bus object on the same channel with random frames: known and unknown ids, every DLC
0..8, random payloads (doubles: any float, NaN and infinities among them), remote frames,
error frames (bus-off, restarted, others); random scalings on top of the signals.

``read_inputs`` never raises; every input is ``GOOD``/``STALE``/``OUT_OF_RANGE`` with a finite
value or ``BAD`` with NaN and a reason. For DBC signals the sample is also what an
independent model of the driver's contract gives, frame by frame: bus-off until a known
frame or a restart, ``WRONG_DLC`` for the wrong length, else the signal decoded by cantools
from the DBC file, through the point's scaling, ``STALE`` past ``max_age``.

Writes of any value to DBC and inline outputs never raise; what is reported sent is what a
frame on the bus carries.
"""

from __future__ import annotations

import itertools
import math
import struct
from pathlib import Path

import can
import cantools
from hypothesis import given
from hypothesis import strategies as st

from drivers.base import Quality, Reason
from drivers.can import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED, CanDriver
from tests.drivers.helpers import FakeClock
from tests.properties import bounded
from tests.properties.strategies import (
    ANY_FLOAT, check_input_sample, check_output_sample, valid_scaling_configs, weighted,
)

REPO = Path(__file__).resolve().parents[2]
TANK = REPO / "tests" / "drivers" / "data" / "tank.dbc"
SIL = REPO / "config" / "examples" / "devices" / "sil.dbc"
DB = {TANK: cantools.database.load_file(str(TANK), strict=True),
      SIL: cantools.database.load_file(str(SIL), strict=True)}
DBC_INPUTS = {TANK: ["Level", "Temp", "Pressure", "Flow"], SIL: ["Y"]}
INLINE_INPUTS = [
    # Motorola signed 16 bit at bytes 0-1, 0.5 per bit, offset 10, range +-1000
    {"id": 0x300, "start": 7, "length": 16, "byte_order": "big_endian", "signed": True,
     "scale": 0.5, "offset": 10.0, "min": -1000, "max": 1000},
    {"id": 0x300, "start": 16, "length": 8, "scale": 2.0},          # Intel u8 in byte 2
    {"id": 0x301, "start": 0, "length": 32, "float": True},         # IEEE 754 single
    {"id": 0x302, "start": 0, "length": 64, "signed": True, "scale": 1e-300},
    {"id": 0x303, "start": 0, "length": 64, "float": True, "scale": 2.0},     # not plain
    {"id": 0x1ABCDE, "extended": True, "start": 4, "length": 4, "dlc": 1},    # exact DLC
]
# (an integer-valued scale such as 1e300 makes cantools decode in Python ints, which overflow
# the driver's float(): see test_regressions.py, test_can_integer_signal_beyond_the_float_...)
INLINE_IDS = [(0x300, False, 3), (0x301, False, 4), (0x302, False, 8), (0x303, False, 8),
              (0x1ABCDE, True, 1)]
_channels = itertools.count()


SCALING = weighted((2, st.none()), (1, valid_scaling_configs()))
MAX_AGE = st.sampled_from([None, None, 0.5])


def _data(fid: int, ext: bool, payload: bytes) -> can.Message:
    return can.Message(arbitration_id=fid, is_extended_id=ext, data=payload)


def _payloads(length: int):
    """Payloads for a frame of ``length`` bytes: mostly that long (random bytes; a double of
    any float, NaN and infinities among them, at byte 0), else any length 0..8."""
    double = weighted((2, ANY_FLOAT), (1, st.sampled_from([math.nan, math.inf, -math.inf])))
    right = weighted((2, st.binary(min_size=length, max_size=length)),
                     (1, double.map(lambda v: (struct.pack("<d", v) + bytes(8))[:length])))
    return weighted((3, right), (1, st.binary(max_size=8)), (1, st.integers(0, 8).map(bytes)))


def frames(ids: list[tuple[int, bool, int]]):
    """Frames for a driver listening on ``ids`` (id, extended, length): those ids (and
    others) with any DLC and payload, remote frames and error frames."""
    known = st.sampled_from(ids).flatmap(
        lambda k: _payloads(k[2]).map(lambda p: _data(k[0], k[1], p)))
    other = st.builds(_data, st.integers(0, 0x7FF), st.just(False), st.binary(max_size=8)) | \
        st.builds(_data, st.integers(0, 0x1FFFFFFF), st.just(True), st.binary(max_size=8))
    data = weighted((4, known), (1, other))
    remote = st.builds(lambda key, n: can.Message(arbitration_id=key[0],
                                                  is_extended_id=key[1], is_remote_frame=True,
                                                  dlc=n),
                       st.sampled_from(ids), st.integers(0, 8))
    error = st.builds(lambda bits: can.Message(arbitration_id=bits, is_error_frame=True,
                                               is_extended_id=True),
                      st.sampled_from([CAN_ERR_BUSOFF, CAN_ERR_RESTARTED, 0x4, 0x1]))
    return st.lists(weighted((6, data), (1, remote), (1, error)), min_size=1, max_size=12)


def deliver(d: CanDriver, channel: str, msgs: list[can.Message]) -> None:
    """Send ``msgs`` from a peer bus; the driver's own listener takes each frame its bus
    receives, as its notifier thread would (the driver receives itself, no thread: each
    example is deterministic and closes at once)."""
    peer = can.Bus(interface="virtual", channel=channel)
    try:
        for m in msgs:
            peer.send(m)
    finally:
        peer.shutdown()
    n = 0
    while (m := d.bus.recv(0.0)) is not None:
        d.handle_frame(m)
        n += 1
    assert n == len(msgs)


def expected(dbc: Path, points: list[dict], d: CanDriver, msgs, age: float) -> dict:
    """The model of the driver's contract for DBC inputs after ``msgs``, ``age`` s after
    they came."""
    db = DB[dbc]
    by_signal = {s.name: m for m in db.messages for s in m.signals}
    keys = {(by_signal[p["signal"]].frame_id, by_signal[p["signal"]].is_extended_frame)
            for p in points}
    bus_off, last = False, {}
    for m in msgs:
        if m.is_error_frame:
            if m.arbitration_id & CAN_ERR_BUSOFF:
                bus_off = True
            elif m.arbitration_id & CAN_ERR_RESTARTED:
                bus_off = False
            continue
        if m.is_remote_frame:          # no data: counted and ignored (drivers/can.py)
            continue
        key = (m.arbitration_id, m.is_extended_id)
        if key in keys:
            bus_off = False
            last[key] = bytes(m.data)
    out = {}
    for p in points:
        msg = by_signal[p["signal"]]
        key = (msg.frame_id, msg.is_extended_frame)
        if bus_off:
            out[p["name"]] = (Quality.BAD, Reason.BUS_OFF, None)
        elif key not in last:
            out[p["name"]] = (Quality.BAD, Reason.NO_DATA, None)
        elif len(last[key]) != msg.length:
            out[p["name"]] = (Quality.BAD, Reason.WRONG_DLC, None)
        else:
            raw = float(msg.decode(last[key], decode_choices=False)[p["signal"]])
            value, quality, reason = d.inputs[p["name"]].scaling.to_eu(raw)
            if quality is not Quality.BAD and p.get("max_age") is not None \
                    and age > p["max_age"]:
                quality, reason = Quality.STALE, Reason.STALE
            out[p["name"]] = (quality, reason, None if quality is Quality.BAD else value)
    return out


def make(**kw) -> CanDriver | None:
    """The driver on a virtual bus, receiving itself (:func:`deliver`), or ``None`` when it
    refuses the points (``ValueError``, its config check)."""
    try:
        d = CanDriver(interface="virtual", **kw)
    except ValueError as exc:
        assert str(exc)
        return None
    d.receive_in_caller = True       # as the simulator's CAN node: no notifier thread
    return d


@bounded(60)
@given(dbc=st.sampled_from([TANK, SIL]), data=st.data())
def test_any_frames_give_dbc_inputs_their_decoded_value_or_a_reason(dbc, data):
    points = [{"name": s.lower(), "signal": s} for s in DBC_INPUTS[dbc]]
    for p in points:
        if (sc := data.draw(SCALING)) is not None:
            p["scaling"] = sc
        if (age := data.draw(MAX_AGE)) is not None:
            p["max_age"] = age
    channel = f"smc-prop-{next(_channels)}"
    clock = FakeClock(100.0)
    d = make(channel=channel, dbc=dbc, inputs=points, clock=clock)
    if d is None:
        return
    ids = [(m.frame_id, m.is_extended_frame, m.length) for m in DB[dbc].messages]
    msgs = data.draw(frames(ids))
    with d:
        deliver(d, channel, msgs)
        age = data.draw(st.sampled_from([0.0, 0.5, 0.51, 10.0]))
        clock.t += age
        samples = d.read_inputs()
    model = expected(dbc, points, d, msgs, age)
    for p in points:
        s = samples[p["name"]]
        check_input_sample(s.value, s.quality, s.reason)
        quality, reason, value = model[p["name"]]
        assert (s.quality, s.reason) == (quality, reason), (p, s, msgs)
        if value is not None:
            assert s.value == value, (p, s, msgs)


@bounded(60)
@given(data=st.data())
def test_any_frames_give_inline_inputs_a_classified_value(data):
    points = []
    for i, sig in enumerate(INLINE_INPUTS):
        p = {"name": f"s{i}", **sig}
        if (sc := data.draw(SCALING)) is not None:
            p["scaling"] = sc
        points.append(p)
    channel = f"smc-prop-{next(_channels)}"
    d = make(channel=channel, inputs=points, clock=FakeClock(100.0))
    if d is None:
        return
    msgs = data.draw(frames(INLINE_IDS))
    with d:
        deliver(d, channel, msgs)
        samples = d.read_inputs()
    assert set(samples) == {p["name"] for p in points}
    for s in samples.values():
        check_input_sample(s.value, s.quality, s.reason)


DBC_OUTPUTS = {TANK: ["Valve", "Pump"], SIL: ["U"]}
SIGNALS = {s.name: s for db in DB.values() for m in db.messages for s in m.signals}


def check_sent(p: dict, asked, r, d: CanDriver, sent: dict) -> None:
    """One output's result against the frames on the bus (``sent``: signal -> value)."""
    check_output_sample(r.value, r.quality, r.reason)
    sig = SIGNALS[p["signal"]]
    try:
        raw, eu, _ = d.outputs[p["name"]].scaling.to_raw(asked)
    except ValueError:       # not a finite number: refused, nothing sent for it
        assert (r.quality, r.reason) == (Quality.BAD, Reason.INVALID_VALUE), (p, asked, r)
        return
    if r.quality is Quality.BAD:
        assert r.reason is Reason.INVALID_VALUE, (p, asked, r)
        return
    assert r.value == eu, (p, asked, r)
    assert p["signal"] in sent, (p, asked, r)
    assert math.isclose(sent[p["signal"]], raw, rel_tol=1e-12,
                        abs_tol=sig.scale / 2 + 1e-9), (p, asked, r, sent)
OUTPUT_VALUE = weighted((3, st.floats(-50.0, 3500.0)), (2, ANY_FLOAT),
                        (1, st.sampled_from([10**400, -1.0, 100.004, 1e300, 5e-324])),
                        (1, st.sampled_from(["1.5", None, [1.0]])))


@bounded(60)
@given(dbc=st.sampled_from([TANK, SIL]), data=st.data())
def test_any_output_value_is_sent_as_reported(dbc, data):
    """Every write of any values: each point ``GOOD``/``OUT_OF_RANGE`` with the value the
    frame on the bus carries, or ``BAD``/``INVALID_VALUE``. (That a value its signal holds is
    also sent whatever else its frame was given is not asserted: it is not so, see
    test_regressions.py, test_can_frame_poisoned_by_another_signal_value.)"""
    points = [{"name": s.lower(), "signal": s} for s in DBC_OUTPUTS[dbc]]
    for p in points:
        if (sc := data.draw(SCALING)) is not None:
            p["scaling"] = sc
    channel = f"smc-prop-{next(_channels)}"
    d = make(channel=channel, dbc=dbc, outputs=points, clock=FakeClock(100.0))
    if d is None:
        return
    db = DB[dbc]
    peer = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        with d:
            for _ in range(data.draw(st.integers(1, 4))):
                names = data.draw(st.lists(st.sampled_from([p["name"] for p in points]),
                                           min_size=1, unique=True))
                values = {n: data.draw(OUTPUT_VALUE) for n in names}
                results = d.write_outputs(values)
                assert set(results) == set(values)
                sent = {}
                while (m := peer.recv(0.0)) is not None:
                    sent.update(db.decode_message(m.arbitration_id, bytes(m.data),
                                                  decode_choices=False))
                for p in points:
                    if p["name"] not in results:
                        continue
                    check_sent(p, values[p["name"]], results[p["name"]], d, sent)
    finally:
        peer.shutdown()
