"""Lockstep SIL over the python-can virtual bus, both ends in-process on separate threads: the
runtime executive with the real CAN driver here, the simulator's CAN node answering on its
receive thread. The trend must equal the in-process SIL through ``sim_plant/driver.py``, with the
protocol version 1 (tick and ack frames) and version 2 (embedded trailers, CAN FD frames)."""

from __future__ import annotations

import itertools

import pytest

from drivers.can import CanDriver
from drivers.quality import Quality, Reason
from sim_plant.device import StepLoads
from sim_plant.device import Channel, PlantDevice
from sim_plant.plants import PAPER_PLANTS
from sim_plant.serve_can import CanPlantNode, mirror_config
from tests.sil import rig
from drivers.lockstep import encode_tick
from tests.sil_wire.rig import PERIOD, assert_same_trend, can_io, can_runtime, field_driver

LOADS = [[100.0, 0.1]]
_channels = itertools.count()


def _device(load=None) -> PlantDevice:
    return PlantDevice([Channel(PAPER_PLANTS["eq36"], "u", "y", load=load)], PERIOD)


@pytest.fixture(params=[1, 2], ids=["v1", "v2"])
def io(request):
    """Protocol version 1 (tick and ack frames) and 2 (embedded in the signal frames)."""
    return can_io("virtual", f"sil-can-{next(_channels)}", embed=request.param == 2)


@pytest.fixture
def node(io):
    nodes: list[CanPlantNode] = []

    def start(device=None, config=None) -> CanPlantNode:
        n = CanPlantNode(device or _device(), config or io)
        nodes.append(n)
        return n.start()

    yield start
    for n in nodes:
        n.stop()


def test_case_41_imsmc_over_virtual_can_equals_in_process(io, node):
    node(_device(StepLoads(LOADS)))
    run = can_runtime(io)
    try:
        run.run(150.0)
    finally:
        run.driver.close()
    ref = rig(period=PERIOD, load=StepLoads(LOADS))
    ref.run(150.0)
    assert_same_trend(run.trend, ref.trend, 1500)


def test_no_simulator_is_bad_timeout_within_the_lockstep_timeout(io):
    cfg = {**io, "lockstep": {**io["lockstep"], "timeout": 0.2}}
    d = field_driver(CanDriver, cfg, clock=lambda: 0.0).open()
    try:
        s = d.read_inputs()["y"]
        assert (s.quality, s.reason) == (Quality.BAD, Reason.TIMEOUT)
        assert d.stats.timeouts == 1
    finally:
        d.close()


def test_duplicate_ticks_do_not_advance_the_plant(io, node):
    n = node()
    d = field_driver(CanDriver, io, clock=lambda: 0.0).open()
    try:
        d.read_inputs()
        d.write_outputs({"u": 1.0})  # tick 0
        d.send_frame(0x7F0, False, encode_tick(0))  # the same tick again (a retransmission)
        assert d.read_inputs()["y"].good
        d.write_outputs({"u": 1.0})
        assert d.read_inputs()["y"].good
        assert n.plant.state == 2 and n.plant.advanced == 2 and n.plant.ignored >= 1
    finally:
        d.close()


def test_mirror_config_swaps_directions_and_drops_runtime_concerns(io):
    cfg = {**io, "inputs": [{**io["inputs"][0], "max_age": 1.0, "scaling": {"type": "identity"}}]}
    m = mirror_config(cfg)
    assert [p["name"] for p in m["inputs"]] == ["u"] and [p["name"] for p in m["outputs"]] == ["y"]
    assert "max_age" not in m["outputs"][0] and "scaling" not in m["outputs"][0]
    assert "safe_value" not in m["inputs"][0] and "lockstep" not in m and m["tx_mode"] == "cyclic"


def test_lockstep_ids_may_not_be_signal_frames(io):
    bad = {**io, "lockstep": {**io["lockstep"], "ack_id": 0x101}}
    with pytest.raises(ValueError, match="ack_id 0x101 is also a signal frame") as e:
        field_driver(CanDriver, bad)
    assert e.value.path == ("lockstep", "ack_id")


def test_version_2_moves_two_frames_per_scan(io, node):
    n = node()
    run = can_runtime(io)
    try:
        run.run(5.0)
    finally:
        run.driver.close()
    c = run.driver.stats.snapshot()["counters"]
    scans = len(run.trend)
    if io["lockstep"].get("embed"):
        # one output frame (u + tick) per scan; the first read's sync request is a tick frame
        assert run.driver.stats.counters["frames_tx"] == scans
        assert c["lockstep_ticks"] == 1
        assert n.node.stats.counters["frames_tx"] == n.publishes and n.ack_frames == 0  # y + ack
    else:
        assert c["lockstep_ticks"] == scans + 1  # a tick frame per scan, plus the sync request
        assert n.ack_frames == n.publishes


def test_a_lockstep_driver_with_a_listener_keeps_the_notifier(io, node):
    """Extra listeners need the notifier thread: the read then waits on the condition variable
    the listener signals, with the same values as the scan-thread receive."""
    import can

    node()
    seen: list[int] = []

    class Spy(can.Listener):
        def on_message_received(self, msg):
            seen.append(msg.arbitration_id)

    d = field_driver(CanDriver, io, clock=lambda: 0.0)
    d.add_listener(Spy())
    d.open()
    try:
        assert d.has_notifier
        ys = []
        for _ in range(60):
            s = d.read_inputs()["y"]
            assert s.good
            ys.append(s.value)
            d.write_outputs({"u": 1.0})
    finally:
        d.close()
    ref = _device()
    ref.advance_to(0.0)
    want = []
    for k in range(60):
        want.append(ref.read(["y"])["y"])
        ref.write({"u": 1.0})
        ref.advance_to((k + 1) * PERIOD)
    assert ys == want and ys[-1] > 0.0  # 5 s dead time: the step shows from scan 51
    assert 0x101 in seen
