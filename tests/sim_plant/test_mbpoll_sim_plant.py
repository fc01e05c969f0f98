"""``mbpoll`` (Debian package, on libmodbus) as a Modbus master of ``sim-plant``: a real
simulator process serving a plant over Modbus TCP in real time. mbpoll reads the sensors and
the actuators' registers and writes the actuators; what it sees is checked against what the
plant SPEC says (operating point, gains, the transmitter's S7 counts, float32 word orders),
worked out here by hand, not by the runtime's code. Skipped with the reason when mbpoll is
missing, failed under ``SMCRT_PEERS=require`` (tests/peers.py).

mbpoll's float is the low word first (CDAB) unless ``-B`` (ABCD); it has no byte swap within a
register, so BADC/DCBA are checked against libmodbus in tests/drivers/test_modbus_libmodbus.py.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.peers import peer_program
from tests.sil_wire.rig import SimProcess

REPO = Path(__file__).resolve().parents[2]

SPEC = {
    "description": "three channels behind float32 ABCD / CDAB and S7-card int16 registers",
    "device": {"dt": 0.01, "channels": [
        # y = 150 + 2 (u - 10), in float32 ABCD; u in float32 CDAB
        {"plant": {"name": "foptd", "gain": 2.0, "tau": 0.05}, "actuator": "u", "sensor": "y",
         "u0": 10.0, "y0": 150.0},
        # z = 20 + (v - 0) % through a 4-20 mA transmitter on an S7 card (0..27648 counts);
        # v commanded in counts 0..10000 = 0..100 %
        {"plant": {"name": "foptd", "gain": 1.0, "tau": 0.05}, "actuator": "v", "sensor": "z",
         "y0": 20.0,
         "sensor_model": {"transmitter": {"eu": [0, 100], "raw": [0, 27648], "raw_integer": True}},
         "actuator_model": {"scaling": {"type": "linear", "raw": [0, 10000], "eu": [0, 100]}}},
        # w = -7.5 - (q - 0), in float32 CDAB; q in float32 ABCD
        {"plant": {"name": "foptd", "gain": -1.0, "tau": 0.05}, "actuator": "q", "sensor": "w",
         "y0": -7.5},
    ]},
    "modbus": {"host": "127.0.0.1", "device_id": 1, "inputs": [
        {"name": "y", "register": 0, "table": "input", "encoding": "float32"},
        {"name": "z", "register": 2, "table": "input", "encoding": "int16",
         "scaling": {"type": "4-20mA", "eu": [0, 100], "raw": [0, 27648]}},
        {"name": "w", "register": 4, "table": "input", "encoding": "float32", "word_order": "little"},
    ], "outputs": [
        {"name": "u", "register": 100, "encoding": "float32", "word_order": "little"},
        {"name": "v", "register": 102, "encoding": "int16",
         "scaling": {"type": "linear", "raw": [0, 10000], "eu": [0, 100]}},
        {"name": "q", "register": 104, "encoding": "float32"},
    ]},
}  # fmt: skip


@pytest.fixture(scope="module")
def plant(tmp_path_factory):
    peer_program("mbpoll", "mbpoll")
    sim = SimProcess(SPEC, tmp_path_factory.mktemp("mbpoll") / "spec.json",
                     ["--modbus", "127.0.0.1:0"], serve_word=True).start()
    try:
        yield sim.modbus_port
    finally:
        sim.stop()


def mbpoll(port: int, *args: str, values: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    """One request (``-1``), zero-based references (``-0``), 3 s timeout."""
    exe = peer_program("mbpoll", "mbpoll")
    return subprocess.run([exe, "-1", "-0", "-o", "3", "-p", str(port), *args, "127.0.0.1",
                           *values], capture_output=True, text=True, timeout=30)


def read(port: int, ref: int, *args: str) -> float:
    out = mbpoll(port, "-r", str(ref), *args)
    assert out.returncode == 0, out.stderr
    got = re.findall(rf"^\[{ref}\]: \t(\S+)$", out.stdout, re.M)
    assert len(got) == 1, out.stdout
    return float(got[0])


def write(port: int, ref: int, value: str, *args: str) -> None:
    out = mbpoll(port, "-r", str(ref), *args, values=(value,))
    assert out.returncode == 0 and "Written 1 references" in out.stdout, out.stderr


def settles(port: int, ref: int, want: float, *args: str, tol: float = 1e-3) -> float:
    """The value at ``ref`` once within ``tol`` of ``want`` (the plant's lag: tau 0.05 s)."""
    end = time.monotonic() + 10.0
    while True:
        v = read(port, ref, *args)
        if abs(v - want) <= tol or time.monotonic() > end:
            return v
        time.sleep(0.1)


Y_ABCD, W_CDAB = ("-B", "-t", "3:float"), ("-t", "3:float")          # FC 4
U_CDAB, Q_ABCD = ("-t", "4:float"), ("-B", "-t", "4:float")          # FC 3 / 16


def test_mbpoll_reads_the_operating_point(plant):
    assert read(plant, 0, *Y_ABCD) == 150.0
    assert read(plant, 2, "-t", "3") == 5530                 # round(27648 * 20 / 100)
    assert read(plant, 4, *W_CDAB) == -7.5
    # the word order matters: the same registers read the other way are another number
    assert read(plant, 4, *Y_ABCD) != -7.5


def test_mbpoll_reads_the_actuators_where_the_device_is_before_any_write(plant):
    """A fresh simulator's actuator registers hold the device's commands (u0 = 10 for u), not
    zeros: a runtime reading its outputs back at a warm start finds what the device does.
    (Runs before the write test below, which changes them.)"""
    assert read(plant, 100, *U_CDAB) == 10.0
    assert read(plant, 104, *Q_ABCD) == 0.0


def test_mbpoll_writes_the_actuators_and_the_plant_answers(plant):
    write(plant, 100, "12.5", *U_CDAB)
    write(plant, 102, "2500", "-t", "4")                         # 25 %
    write(plant, 104, "2.5", *Q_ABCD)
    assert read(plant, 100, *U_CDAB) == 12.5
    assert read(plant, 102, "-t", "4") == 2500
    assert read(plant, 104, *Q_ABCD) == 2.5
    assert settles(plant, 0, 155.0, *Y_ABCD) == pytest.approx(155.0, abs=1e-3)   # 150 + 2 * 2.5
    assert settles(plant, 2, 12442, "-t", "3", tol=0) == 12442   # round(27648 * 45 / 100)
    assert settles(plant, 4, -10.0, *W_CDAB) == pytest.approx(-10.0, abs=1e-3)  # -7.5 - 2.5


def test_a_scaling_the_device_does_not_apply_is_refused(tmp_path):
    """Found by the mbpoll test: the simulator serves raw values, so an S7-scaled point on a
    channel without a transmitter put 20 (EU) in the register, which the runtime read as 20
    counts (0.07 %) without a word. Now ``smcrt sim-plant`` refuses such a SPEC, naming each
    point, and starts nothing; a raw channel behind an unscaled point likewise."""
    spec = json.loads(json.dumps(SPEC))
    channels = spec["device"]["channels"]
    del channels[1]["sensor_model"], channels[1]["actuator_model"]          # z, v now in EU
    channels[2]["sensor_model"] = {"transmitter": {"eu": [-20, 0]}}         # w now raw mA
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec))
    r = subprocess.run([sys.executable, "-m", "runtime.cli.main", "sim-plant", str(path),
                        "--modbus", "127.0.0.1:0"], cwd=REPO, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and r.stdout == "", r.stdout
    assert r.stderr == (
        "sim-plant: error: modbus: the driver points and the device disagree: "
        "'z' has a scaling but its channel has no sensor_model transmitter, so the EU number "
        "would go on the wire as the raw value; "
        "'w' has no scaling but its channel has a sensor_model transmitter, so the runtime "
        "would take the raw value as EU; "
        "'v' has a scaling but its channel has no actuator_model scaling, so the EU number "
        "would go on the wire as the raw value\n")
