"""Transport faults implemented by the simulator's serving side, seen through the runtime's real
drivers and a loop block: CAN sensor frames stop (STALE through ``max_age``) or come late,
the Modbus server goes down and comes back (BAD, then GOOD on the same port). Each time the
loop takes its bad-PV action (``hold``) and returns to automatic after ``auto_return``.

The faults come from a scenario (:mod:`runtime.scenario_format`) scheduled on the device, as
``python -m sim_plant SPEC --scenario`` does. CAN runs in lockstep on the virtual bus
(deterministic: the fault's times are simulated times); Modbus runs in real time against the
server in a thread of this process (a server outage stops every tick, so lockstep would count
it on the wall clock anyway).
"""

from __future__ import annotations

import itertools
import time

import pytest

from drivers.can import CanDriver
from drivers.modbus import ModbusTcpDriver
from drivers.quality import Quality, Reason
from runtime.block import BadPVAction, Mode
from runtime.clock import RealTimeClock
from sim_plant.cli import apply_scenario, serve
from sim_plant.device import Channel, PlantDevice
from sim_plant.plants import PAPER_PLANTS, lags
from runtime.scenario_format import parse_scenario
from sim_plant.serve_can import CanPlantNode
from sim_plant.serve_modbus import ModbusPlantServer
from tests.sil_wire.rig import PERIOD, can_io, can_runtime, loop_config, runtime

_channels = itertools.count()


def _scenario(*events: str):
    return parse_scenario("events:\n" + "".join(f"  - {e}\n" for e in events))


def _device(plant=PAPER_PLANTS["eq36"], dt=PERIOD) -> PlantDevice:
    return PlantDevice([Channel(plant, "u", "y")], dt)


def _can_io(embed: bool, max_age: float | None = None):
    io = can_io("virtual", f"faults-{next(_channels)}", embed=embed)
    if max_age is not None:
        io["inputs"] = [{**io["inputs"][0], "max_age": max_age}]
    return io


def _can_stop_run(embed: bool, event: str, seconds: float):
    """Lockstep over the virtual bus, PV max_age 0.35 s, the loop with auto_return 1 s, the
    device with the scenario ``event``; the finished run."""
    io = _can_io(embed, max_age=0.35)
    dev = _device()
    apply_scenario(dev, _scenario(event))
    node = CanPlantNode(dev, io).start()
    run = can_runtime(io, config=loop_config(auto_return=1.0))
    try:
        run.run(seconds)
    finally:
        run.driver.close()
        node.stop()
    return run


def _by_time(trend):
    return {round(row[0], 6): row for row in trend}


@pytest.mark.parametrize("embed", [False, True], ids=["v1", "v2"])
def test_can_frames_stop_is_stale_hold_then_automatic_again(embed):
    run = _can_stop_run(embed, "{at: 20, transport: can, fault: frames_stop, duration: 3}", 30.0)
    rows = _by_time(run.trend)
    q = {t: r[5] for t, r in rows.items()}
    # before: GOOD; the last frames are those of state 199 (t = 19.9, published before the
    # fault applied at t = 20); they age past max_age 0.35 s at t = 20.3 (age 0.4)
    assert {q[round(k * PERIOD, 6)] for k in range(0, 200)} == {"good"}
    assert q[20.2] == "good" and q[20.3] == "stale"
    stale = [t for t, v in q.items() if v == "stale"]
    assert min(stale) == 20.3 and max(stale) == 22.9  # the fault ends at t = 23: frames again
    assert all(rows[t][2] == rows[19.9][2] for t in stale)  # the last value, ageing
    assert q[23.0] == "good"
    # the bad-PV action: the output held from the first STALE scan on
    ops = {rows[t][3] for t in stale}
    assert len(ops) == 1 and ops == {rows[20.3][3]}
    # auto_return 1 s of GOOD PV: automatic again, the output moves
    assert run.block.fallback is None and run.block.mode is Mode.AUTO
    assert rows[25.0][3] != rows[22.9][3]
    assert run.driver.stats.snapshot()["errors"] == 0  # the lockstep exchange never broke


def test_can_frames_stop_trend_is_the_same_over_both_protocol_versions():
    event = "{at: 5, transport: can, fault: frames_stop, duration: 2}"
    trends = [_can_stop_run(embed, event, 12.0).trend for embed in (False, True)]
    assert trends[0] == trends[1]
    assert "stale" in {row[5] for row in trends[0]}


def test_can_frames_delay_in_lockstep_shows_the_plant_late():
    """frames_delay 0.3 s at Ts = 0.1: while it lasts, the read at scan k sees y(t_(k-3));
    nothing new arrives in the first 3 scans of the fault."""
    plant = lags(1.0, [2.0], 0.0)  # no dead time: the PV moves every scan
    manual = loop_config(initial_mode="manual", initial_output=1.0)
    ref_dev = _device(plant)
    ref_node = CanPlantNode(ref_dev, io := _can_io(True)).start()
    ref = can_runtime(io, config=manual)
    ref.run(6.0)
    ref.driver.close()
    ref_node.stop()

    dev = _device(plant)
    apply_scenario(dev, _scenario("{at: 2, transport: can, fault: frames_delay, delay: 0.3, duration: 2}"))
    node = CanPlantNode(dev, io := _can_io(True)).start()
    run = can_runtime(io, config=manual)
    try:
        run.run(6.0)
    finally:
        run.driver.close()
        node.stop()
    want = [row[2] for row in ref.trend]
    got = [row[2] for row in run.trend]
    assert got[:20] == want[:20]                  # before the fault: y(t_k)
    assert got[20:23] == [want[19]] * 3           # frames of states 20-22 still in flight
    assert got[23:40] == want[20:37]              # y(t_(k-3))
    assert got[40:] == want[40:]                  # the fault ended at t = 4: on time again
    assert {row[5] for row in run.trend} == {"good"}  # late, not stale: no max_age
    assert node.delayed == 17


def _modbus_cfg(**kw):
    return {"device_id": 1,
            "inputs": [{"name": "y", "register": 0, "encoding": "float64", **kw}],
            "outputs": [{"name": "u", "register": 100, "encoding": "float64", "safe_value": 0.0}]}


@pytest.mark.parametrize("kind", ["server_down", "frames_stop", "malformed"])
def test_modbus_server_down_is_bad_hold_then_back_on_the_same_port(kind):
    """Real time: the server closes its socket (server_down), stops answering (frames_stop) or
    answers reads one register short (malformed) for 0.6 s at t = 0.5 s, then serves again on
    the same port; the driver reconnects by itself and the loop returns to automatic."""
    dev = _device(lags(1.0, [0.5], 0.0), dt=0.01)
    apply_scenario(dev, _scenario(f"{{at: 0.5, transport: modbus, fault: {kind}, duration: 0.6}}"))
    server = ModbusPlantServer(dev, _modbus_cfg(), realtime_step=0.01).start_in_thread()
    port = server.port
    run = runtime(lambda clock: ModbusTcpDriver(host="127.0.0.1", port=port, clock=clock, timeout=0.2,
                                                backoff_min=0.02, backoff_max=0.05, **_modbus_cfg()),
                  period=0.02, config=loop_config(auto_return=0.2), clock=RealTimeClock(spin_ns=0))
    ex, block = run.executive, run.block
    seen: list[tuple[Quality, Reason, float]] = []
    try:
        deadline = time.monotonic() + 20.0
        phase = "before"
        while time.monotonic() < deadline:
            ex.run(scans=1, open_drivers=False)
            s = ex.image["y"]
            seen.append((s.quality, s.reason, block.op))
            if phase == "before" and s.quality is Quality.BAD:
                phase = "down"
                assert block.fallback is BadPVAction.HOLD
            elif phase == "down" and s.quality is Quality.GOOD:
                phase = "back"
            elif phase == "back" and block.fallback is None:
                break
        assert phase == "back" and block.fallback is None and block.mode is Mode.AUTO
    finally:
        run.driver.close()
        server.stop_thread()
    qualities = [q for q, _, _ in seen]
    first_bad = qualities.index(Quality.BAD)
    back = qualities.index(Quality.GOOD, first_bad)
    assert Quality.GOOD in qualities[:first_bad]
    assert {r for q, r, _ in seen[first_bad:back]} <= {Reason.COMMS_LOST, Reason.TIMEOUT,
                                                       Reason.MALFORMED_REPLY}
    held = {op for _, _, op in seen[first_bad:back]}
    assert len(held) == 1  # hold: the last good output, frozen through the outage
    assert server.outages == (kind == "server_down") and server.port == port
    assert (server.malformed > 0) == (kind == "malformed")
    if kind == "malformed":
        assert Reason.MALFORMED_REPLY in {r for q, r, _ in seen[first_bad:back]}
    assert run.driver.stats.reconnects >= 1


def test_modbus_frames_delay_in_lockstep_delays_the_responses_not_the_values():
    """A response delay changes no value in lockstep (the read still waits for its ack)."""
    from tests.sil_wire.rig import modbus_io, modbus_runtime

    def trend(scenario):
        dev = _device()
        if scenario:
            apply_scenario(dev, scenario)
        server = ModbusPlantServer(dev, modbus_io()).start_in_thread()
        run = modbus_runtime(server.port)
        try:
            run.run(3.0)
        finally:
            run.driver.close()
            server.stop_thread()
        return run.trend, server.delayed

    plain, _ = trend(None)
    late, delayed = trend(_scenario("{at: 1, transport: modbus, fault: frames_delay, delay: 0.002, duration: 5}"))
    assert late == plain and delayed > 0


def test_serve_applies_the_spec_scenario(tmp_path):
    """``serve`` with a SPEC whose 'scenario' names a file: the device gets its events."""
    import asyncio

    (tmp_path / "faults.yaml").write_text(
        "events:\n  - {at: 0, transport: can, fault: frames_stop, duration: 1}\n"
        "  - {at: 0, loop: tic1, sp: 2.0}\n")
    io = _can_io(True)
    spec = {"device": {"dt": PERIOD, "channels": [{"plant": "eq36", "actuator": "u", "sensor": "y"}]},
            "can": io, "scenario": str(tmp_path / "faults.yaml")}

    async def main():
        stop = asyncio.Event()
        task = asyncio.create_task(serve(spec, can_bus=("virtual", io["channel"]), stop=stop))
        await asyncio.sleep(0.3)
        d = can_runtime(io).driver  # opened: the sync request is answered without sensor frames
        s = await asyncio.to_thread(lambda: d.read_inputs()["y"])
        d.close()
        stop.set()
        return s, await task

    s, rc = asyncio.run(main())
    assert rc == 0 and (s.quality, s.reason) == (Quality.BAD, Reason.NO_DATA)


@pytest.mark.parametrize("kind", ["frames_stop", "frames_delay"])
def test_can_faults_in_real_time(kind):
    """Real time (no lockstep): the node's thread steps the plant with the wall clock. Frames
    stop: STALE after max_age, then GOOD. Frames 0.3 s late: STALE at the start (no frame for
    longer than max_age), then GOOD with late values, then GOOD on time."""
    io = {k: v for k, v in _can_io(False, max_age=0.1).items() if k != "lockstep"}
    dev = _device(lags(1.0, [0.5], 0.0), dt=0.01)
    extra = ", delay: 0.3" if kind == "frames_delay" else ""
    apply_scenario(dev, _scenario(f"{{at: 0.3, transport: can, fault: {kind}{extra}, duration: 0.6}}"))
    node = CanPlantNode(dev, io, realtime_step=0.01).start()
    run = runtime(lambda clock: CanDriver(clock=clock, **io), period=0.02,
                  config=loop_config(auto_return=0.1), clock=RealTimeClock(spin_ns=0))
    ex, block = run.executive, run.block
    qualities: list[Quality] = []
    try:
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            ex.run(scans=1, open_drivers=False)
            qualities.append(ex.image["y"].quality)
            if Quality.STALE in qualities and qualities[-1] is Quality.GOOD and block.fallback is None:
                break
    finally:
        run.driver.close()
        node.stop()
    first = qualities.index(Quality.STALE)
    assert Quality.GOOD in qualities[:first] and qualities[-1] is Quality.GOOD
    assert block.fallback is None and block.mode is Mode.AUTO
    if kind == "frames_stop":
        assert node.suppressed > 0
    else:
        assert node.delayed > 0 and node.suppressed == 0


def _counters(run) -> dict:
    return run.driver.stats.snapshot()["counters"]


@pytest.mark.parametrize("embed", [False, True], ids=["v1", "v2"])
def test_can_wrong_dlc_is_bad_then_good(embed):
    """Sensor frames cut to 4 bytes for 2 s (lockstep): the PV is BAD from the first cut frame
    (the double needs 8), the loop holds, and is back in automatic once whole frames return.
    With version 2 the ack leaves the cut frame and goes in a frame of its own."""
    run = _can_stop_run(embed, "{at: 10, transport: can, fault: wrong_dlc, duration: 2}", 16.0)
    rows = _by_time(run.trend)
    q = {t: r[5] for t, r in rows.items()}
    bad = sorted(t for t, v in q.items() if v == "bad")
    # the frames of state 100 (t = 10.0, the fault applied) are the first cut ones: the scan
    # at t = 10.0 reads them; state 120 (the fault over) is whole again
    assert bad[0] == 10.0 and bad[-1] == 11.9 and len(bad) == 20
    assert {rows[t][3] for t in bad} == {rows[9.9][3]}        # hold
    assert run.block.fallback is None and run.block.mode is Mode.AUTO
    c = _counters(run)
    assert c["wrong_dlc"] == 20 and run.driver.stats.errors == 0


def test_can_remote_frames_change_nothing():
    """RTR frames on the sensor's id beside every data frame: counted, ignored; the trend is
    the one without the fault, bit for bit."""
    plain = _can_stop_run(False, "{at: 100, transport: can, fault: clear}", 8.0)
    rtr = _can_stop_run(False, "{at: 2, transport: can, fault: remote_frames, duration: 3}", 8.0)
    assert rtr.trend == plain.trend
    assert _counters(rtr)["remote_frames"] == 30 and "remote_frames" not in _counters(plain)


def test_can_bus_off_is_bad_bus_off_then_restarted():
    """bus_off for 2 s: an error frame CAN_ERR_BUSOFF makes every input BAD/BUS_OFF at once
    (no max_age to wait for), silence, CAN_ERR_RESTARTED and frames again: automatic."""
    from drivers.quality import Reason

    io = _can_io(False, max_age=0.35)
    dev = _device()
    apply_scenario(dev, _scenario("{at: 10, transport: can, fault: bus_off, duration: 2}"))
    node = CanPlantNode(dev, io).start()
    run = can_runtime(io, config=loop_config(auto_return=1.0))
    reasons = {}
    try:
        for k in range(160):
            run.executive.run(scans=1, open_drivers=False)
            reasons[k] = run.executive.image["y"].reason
    finally:
        run.driver.close()
        node.stop()
    rows = _by_time(run.trend)
    bad = sorted(t for t, r in rows.items() if r[5] == "bad")
    assert bad[0] == 10.0 and bad[-1] == 11.9      # the scan at t = 10.0 reads after the frame
    assert {reasons[k] for k in range(100, 120)} == {Reason.BUS_OFF}
    assert node.error_frames == 2 and _counters(run)["bus_off"] == 1
    assert run.block.fallback is None and run.block.mode is Mode.AUTO

