"""The CAN driver against can-utils on a real SocketCAN ``vcan0``: ``cansend`` (C, the kernel's
CAN_RAW socket; not python-can) sends the frames the driver decodes, ``candump`` records the
frames the driver sends. The expected bytes are written out by hand from the signal layout.

Marked ``vcan`` (natively where vcan0 exists, else in the QEMU guest with the other vcan
tests: one boot; see tests/conftest.py, docs/vcan.md). can-utils missing: skipped with the
reason, failed under ``SMCRT_PEERS=require`` (tests/peers.py). Every wait is a liveness bound.
"""

from __future__ import annotations

import subprocess
import time

import pytest

from drivers.base import Quality, Reason
from drivers.can import CanDriver
from tests.conftest import VCAN_CHANNEL
from tests.drivers.helpers import FakeClock, wait_until
from tests.peers import peer_program

pytestmark = pytest.mark.vcan

# 0x123: level, Intel unsigned 16 bit in bytes 0-1, 0.1/bit, exactly 2 bytes; max_age 0.5 s
INPUTS = [{"name": "level", "id": 0x123, "start": 0, "length": 16, "scale": 0.1, "dlc": 2,
           "max_age": 0.5}]
# 0x201: valve, Intel unsigned 16 bit at bytes 0-1, 0.01/bit; trim, Motorola signed 16 bit at
# bytes 2-3 (DBC start bit 23 = the MSB of byte 2), 0.1/bit
OUTPUTS = [{"name": "valve", "id": 0x201, "start": 0, "length": 16, "scale": 0.01},
           {"name": "trim", "id": 0x201, "start": 23, "length": 16, "byte_order": "big_endian",
            "signed": True, "scale": 0.1}]


def cansend(frame: str) -> None:
    exe = peer_program("cansend", "can-utils")
    out = subprocess.run([exe, VCAN_CHANNEL, frame], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr


def count(d: CanDriver, key: str) -> int:
    return d.stats.counters.get(key, 0)


def test_cansend_frames_to_the_driver():
    clock = FakeClock()
    with CanDriver(interface="socketcan", channel=VCAN_CHANNEL, inputs=INPUTS, clock=clock) as d:
        assert d.read_inputs()["level"].reason is Reason.NO_DATA
        cansend("123#E803")                                   # 0x03E8 = 1000 -> 100.0
        assert wait_until(lambda: count(d, "frames_rx") >= 1, 20.0)
        s = d.read_inputs()["level"]
        assert (s.quality, s.value) == (Quality.GOOD, 100.0)
        cansend("123#D00700")                                 # 3 bytes where 2 are required
        assert wait_until(lambda: count(d, "wrong_dlc") == 1, 20.0)
        assert (d.read_inputs()["level"].quality, d.read_inputs()["level"].reason) == (
            Quality.BAD, Reason.WRONG_DLC)
        cansend("123#D007")                                   # 2000 -> 200.0: back
        assert wait_until(lambda: d.read_inputs()["level"].good, 20.0)
        assert d.read_inputs()["level"].value == 200.0
        cansend("123#R")                                      # a remote request for 0x123
        assert wait_until(lambda: count(d, "remote_frames") == 1, 20.0)
        s = d.read_inputs()["level"]
        assert (s.quality, s.value) == (Quality.GOOD, 200.0)  # RTR carries no data: ignored
        clock.t += 0.6                                        # silence beyond max_age
        s = d.read_inputs()["level"]
        assert (s.quality, s.reason, s.value) == (Quality.STALE, Reason.STALE, 200.0)
        assert count(d, "wrong_dlc") == 1 and count(d, "frames_rx") >= 3


def test_candump_records_the_driver_frames():
    exe = peer_program("candump", "can-utils")
    dump = subprocess.Popen([exe, "-L", "-n", "1", f"{VCAN_CHANNEL},201:7FF"], text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        with CanDriver(interface="socketcan", channel=VCAN_CHANNEL, outputs=OUTPUTS,
                       clock=FakeClock()) as d:
            end = time.monotonic() + 30.0            # candump may start after the first frame
            while dump.poll() is None and time.monotonic() < end:
                r = d.write_outputs({"valve": 12.34, "trim": -5.0})
                assert all(x.good for x in r.values()), r
                time.sleep(0.05)
        out, err = dump.communicate(timeout=10)
    finally:
        if dump.poll() is None:
            dump.kill()
            dump.wait()
    # (timestamp) vcan0 201#D204FFCE: 1234 = 0x04D2 little-endian, -50 = 0xFFCE big-endian
    assert dump.returncode == 0, err
    assert out.split()[1:] == [VCAN_CHANNEL, "201#D204FFCE"], out
