"""The SIL and CANopen examples run as shipped (ports and buses overridden with ``--set``):

* ``modbus-sil.yaml`` with ``smcrt sim`` against ``python -m sim_plant
  modbus-sil.plant.yaml`` in a subprocess on an ephemeral loopback port;
* ``can-sil.yaml`` over python-can's virtual bus, the simulator's CAN node (built from
  ``can-sil.plant.yaml`` as ``python -m sim_plant`` builds it) in this process;
* ``canopen-cia401.yaml`` with ``smcrt run`` (real time, 1.5 s) against a simulated CiA 401
  module on the virtual bus (:class:`tests.drivers.test_canopen.Cia401Slave`).

The two SIL trends must equal, bit for bit, the same loop on the in-process ``sim`` driver: the
configuration path adds nothing between the drivers and the plant.
"""

from __future__ import annotations

import itertools
import json
import re
import threading
import time

import pytest

from runtime.trend import read_trend
from tests.config.cli import EXAMPLES, run_inprocess
from tests.sil_wire.rig import SimProcess

_buses = itertools.count()


def in_process_twin(tmp_path, example: str, plant: str, load: tuple[float, float],
                    sensor: str = "y") -> tuple:
    """The example with its SIL driver replaced by a ``sim`` driver of the same plant, and
    its scenario plus the simulator's load step: the in-process reference."""
    text = (EXAMPLES / example).read_text()
    sim = (f"  plant:\n    kind: sim\n    channels:\n      - {{plant: {plant}, actuator: u, "
           f"sensor: {sensor}}}\n    outputs: [{{name: u, safe_value: 0.0}}]\n")
    text = re.sub(r"(?ms)^drivers:\n.*?^loops:", "drivers:\n" + sim + "\nloops:", text)
    scen_name = re.search(r"scenario: (\S+)", text).group(1)
    scen = (EXAMPLES / scen_name).read_text()
    scen += f"  - {{at: {load[0]:g}, sensor: {sensor}, load: {load[1]:g}}}\n"
    (tmp_path / scen_name).write_text(scen)
    cfg = tmp_path / example
    cfg.write_text(text)
    return cfg


def sim(capsys, config, *args: str) -> dict:
    rc, out, err = run_inprocess(capsys, "sim", str(config), "--json", *args)
    assert rc == 0, err
    return json.loads(out)


def shipped_spec(path) -> SimProcess:
    """:class:`tests.sil_wire.rig.SimProcess` on a SPEC file as shipped (not rewritten),
    listening on an ephemeral loopback port."""
    return SimProcess(None, path, ["--modbus", "127.0.0.1:0"])


def test_modbus_sil_example_runs_against_the_simulator_process(tmp_path, capsys):
    simulator = shipped_spec(EXAMPLES / "modbus-sil.plant.yaml").start()
    try:
        wire = sim(capsys, "config/examples/modbus-sil.yaml", "--set",
                   f"drivers.plc.port={simulator.modbus_port}", "--out",
                   str(tmp_path / "wire.csv"))
    finally:
        assert simulator.stop() == 0           # SIGTERM: a clean stop
    assert wire["duration"] == pytest.approx(150.0) and wire["scans"] == 1500
    final = wire["loops"]["tic1"]["final"]
    assert final["quality"] == "good" and final["mode"] == "auto"
    # the load (+0.1 at 100 s, in the simulator's SPEC) is rejected: OP = 1 - 0.1
    assert final["pv"] == pytest.approx(1.0, abs=5e-3)
    assert final["op"] == pytest.approx(0.9, abs=5e-3)
    twin = in_process_twin(tmp_path, "modbus-sil.yaml", "eq36", (100.0, 0.1))
    ref = sim(capsys, twin, "--out", str(tmp_path / "ref.csv"))
    assert read_trend(tmp_path / "wire.csv") == read_trend(tmp_path / "ref.csv")
    assert wire["loops"]["tic1"]["final"] == ref["loops"]["tic1"]["final"]


def test_can_sil_example_runs_over_the_virtual_bus(tmp_path, capsys):
    from sim_plant.cli import build_device, load_spec
    from sim_plant.serve_can import CanPlantNode

    spec = load_spec(EXAMPLES / "can-sil.plant.yaml")   # its DBC relative to can-sil.yaml, not the cwd
    cfg = spec["can"]
    bus = f"can-sil-example-{next(_buses)}"
    node = CanPlantNode(build_device(spec["device"], 0.1), cfg, interface="virtual",
                        channel=bus).start()
    try:
        wire = sim(capsys, "config/examples/can-sil.yaml", "--duration", "450",
                   "--set", "drivers.can0.interface=virtual",
                   "--set", f"drivers.can0.channel={bus}", "--out", str(tmp_path / "wire.csv"))
        # the last scan's tick has no read after it to wait for its ack: the node may still
        # be taking it when the run returns (a loaded machine: 4499 seen once in CI)
        deadline = time.monotonic() + 10.0
        while node.plant.advanced < 4500 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        node.stop()
    assert node.plant.advanced == 4500
    final = wire["loops"]["fic1"]["final"]
    assert final["quality"] == "good" and final["pv"] == pytest.approx(0.1, abs=2e-3)
    twin = in_process_twin(tmp_path, "can-sil.yaml", "eq38", (400.0, 0.05))
    ref = sim(capsys, twin, "--duration", "450", "--out", str(tmp_path / "ref.csv"))
    assert read_trend(tmp_path / "wire.csv") == read_trend(tmp_path / "ref.csv")


def test_sil_example_without_its_simulator_reads_bad_and_holds(capsys):
    """No simulator on the port: the lockstep reads are BAD (no link), the loop holds."""
    from tests.interfaces.helpers import free_port

    res = sim(capsys, "config/examples/modbus-sil.yaml", "--duration", "0.5",
              "--set", f"drivers.plc.port={free_port()}", "--set", "drivers.plc.connect_timeout=0.05")
    final = res["loops"]["tic1"]["final"]
    assert final["quality"] == "bad" and final["op"] == 0.0


def test_canopen_example_runs_against_a_cia401_module(tmp_path, capsys, caplog):
    from tests.drivers.test_canopen import Cia401Slave

    bus = f"canopen-example-{next(_buses)}"
    slave = Cia401Slave("virtual", bus)
    seen: list[int] = []
    on_rpdo = slave._on_rpdo

    def record(m):
        on_rpdo(m)
        seen.append(slave.received.get(1))
    slave._on_rpdo = record
    stop = threading.Event()

    def transmit():            # the module's analog input 1: 11059 counts = 40.0 % (S7)
        slave.set_inputs({1: 11059})
        while not stop.wait(0.02):
            if slave.state == "OPERATIONAL":
                slave.send_inputs()
    feeder = threading.Thread(target=transmit, daemon=True)
    feeder.start()
    trend = tmp_path / "t.csv"
    try:
        rc, _, err = run_inprocess(
            capsys, "run", "config/examples/canopen-cia401.yaml", "--duration", "1.5",
            "--status-every", "0", "--set", "drivers.io.interface=virtual",
            "--set", f"drivers.io.channel={bus}", "--set", f"trend.path={trend}")
    finally:
        stop.set()
        feeder.join(2)
        slave.close()
    assert rc == 0, err
    assert "outputs at safe values, drivers closed" in caplog.text
    tr = read_trend(trend)["LIC301"]
    good = [i for i, q in enumerate(tr["quality"]) if q == "GOOD"]
    assert good and all(tr["pv"][i] == pytest.approx(40.0, abs=0.01) for i in good)
    # the module received the loop's outputs as S7 counts (27648 = 100 %), then the safe 0 %
    sent = {round(op * 276.48) for op in tr["op"]}
    assert len(set(seen[:-1])) > 1 and set(seen[:-1]) <= sent
    assert seen[-1] == 0
