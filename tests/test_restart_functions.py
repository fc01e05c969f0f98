"""A restart of the runtime (built, run, stopped with its outputs held, built again from the
same file: warm from the retained state, or from the device's read-back without one) does not
bump a split-range loop's outputs or a selector's output: each continues from the value it had
(runtime/restart.py, runtime/split_range.py, runtime/selector.py), against a real Modbus TCP
server (sim_plant.serve_modbus.ModbusPlantServer, in this process) that holds the outputs."""

from __future__ import annotations

import pytest

from runtime.block import Mode
from runtime.clock import RealTimeClock
from runtime.config.build import build
from runtime.config.validate import load_config

PCT = {"raw": [0, 10000], "eu": [0, 100]}
DRIVER = {"inputs": [{"name": n, "register": r, "encoding": "float32"}
                     for n, r in (("t1", 0), ("f1", 2), ("p1", 4))],
          "outputs": [{"name": n, "register": r, "scaling": PCT, "on_stop": "hold",
                       "safe_value": 0.0} for n, r in (("cool", 100), ("heat", 101),
                                                       ("fv1", 102))]}

CONFIG = """\
scan: {{period: 0.1}}
drivers:
  plc:
    kind: modbus_tcp
    host: 127.0.0.1
    port: {port}
    timeout: 2.0
    inputs: [{{name: t1, register: 0, encoding: float32}}, {{name: f1, register: 2, encoding: float32}},
             {{name: p1, register: 4, encoding: float32}}]
    outputs:
      - {{name: cool, register: 100, scaling: {pct}, on_stop: hold, safe_value: 0.0}}
      - {{name: heat, register: 101, scaling: {pct}, on_stop: hold, safe_value: 0.0}}
      - {{name: fv1, register: 102, scaling: {pct}, on_stop: hold, safe_value: 0.0}}
loops:
  TIC1:
    law: pid
    model: {{kind: foptd, gain: 1.0, tau: 1.0, dead_time: 0.1}}
    tuning: auto
    pv: t1
    split:
      - {{output: cool, op_range: [0, 45], out_range: [100, 0]}}
      - {{output: heat, op_range: [55, 100], out_range: [0, 100]}}
    initial_mode: manual
    initial_output: 50.0
  FIC1:
    law: pid
    model: {{kind: foptd, gain: 1.0, tau: 1.0, dead_time: 0.1}}
    tuning: auto
    pv: f1
    op_low: 0.0
    op_high: 100.0
    initial_mode: auto
    initial_sp: 30.0
    initial_output: 10.0
  PIC1:
    law: pid
    model: {{kind: foptd, gain: 0.5, tau: 1.0, dead_time: 0.1}}
    tuning: auto
    pv: p1
    op_low: 0.0
    op_high: 100.0
    initial_mode: auto
    initial_sp: 40.0
    initial_output: 10.0
selectors:
  FV1: {{select: low, loops: [FIC1, PIC1], output: fv1, safe_output: 0.0}}
retain:
  path: {dir}/retained.json
  period: 0.5
"""


@pytest.fixture
def plant():
    from sim_plant.catalog import device
    from sim_plant.serve_modbus import ModbusPlantServer

    dev = device({"dt": 0.01, "channels": [
        {"plant": {"name": "foptd", "gain": 1.0, "tau": 1.0, "dead_time": 0.1},
         "actuator": "heat", "sensor": "t1"},
        {"plant": {"name": "foptd", "gain": 1.0, "tau": 1.0, "dead_time": 0.1},
         "actuator": "fv1", "sensor": "f1"},
        {"plant": {"name": "foptd", "gain": 0.5, "tau": 1.0, "dead_time": 0.1},
         "actuator": "fv1", "sensor": "p1"}]})
    server = ModbusPlantServer(dev, DRIVER, port=0).start_in_thread()
    try:
        yield server
    finally:
        server.stop_thread()


def _start(cfg):
    rt = build(load_config(str(cfg)), clock=RealTimeClock())
    rt.open()
    return rt, {p.loop: p for p in rt.start_outputs()}


def _first_scan(rt) -> dict[str, float]:
    rt.executive.run(scans=1, open_drivers=False, report=False)
    return dict(rt.executive.outputs)


@pytest.mark.parametrize("warm", [True, False])
def test_split_and_selector_outputs_continue_across_a_restart(plant, tmp_path, warm):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(CONFIG.format(port=plant.port, pct=PCT, dir=tmp_path), encoding="utf-8")
    rt, plans = _start(cfg)
    b = rt.blocks["TIC1"]
    assert b.set_output(70.0)[0]                      # cool 0, heat 33.3
    rt.executive.run(duration=3.0, open_drivers=False, report=False)
    held = dict(rt.executive.outputs)
    sel = rt.executive.selectors["FV1"]
    assert sel.selected in ("FIC1", "PIC1") and held["fv1"] == sel.value
    assert held["heat"] == pytest.approx(100 * 15 / 45) and held["cool"] == 0.0
    rt.shutdown()                                      # planned: every output held
    if not warm:
        for f in tmp_path.glob("retained.json*"):      # the file and its backup
            f.unlink()
    rt, plans = _start(cfg)
    try:
        # the devices' values first (as for a loop with one output), warm or not
        assert {p.source for p in plans.values()} == {"read-back"}, plans
        assert plans["TIC1"].value == pytest.approx(70.0, abs=0.05), plans["TIC1"].describe()
        for loop in ("FIC1", "PIC1"):          # every member from the selector's output
            assert plans[loop].value == pytest.approx(held["fv1"], abs=0.01)
        assert rt.executive.selectors["FV1"].value == pytest.approx(held["fv1"], abs=0.01)
        first = _first_scan(rt)
        assert first["heat"] == pytest.approx(held["heat"], abs=0.01)
        assert first["cool"] == pytest.approx(held["cool"], abs=0.01)
        # the selected loop continues from the output it held: no step beyond one scan's move
        assert first["fv1"] == pytest.approx(held["fv1"], abs=0.5), (first, held)
        assert rt.blocks["TIC1"].mode is Mode.MANUAL
    finally:
        rt.shutdown()


def test_split_outputs_that_disagree_fall_to_the_retained_output_and_say_why(plant, tmp_path):
    from tests.test_restart import registers
    from tests.sil_wire.restart_rig import write_holding

    cfg = tmp_path / "c.yaml"
    cfg.write_text(CONFIG.format(port=plant.port, pct=PCT, dir=tmp_path), encoding="utf-8")
    rt, _ = _start(cfg)
    assert rt.blocks["TIC1"].set_output(70.0)[0]
    rt.executive.run(duration=1.5, open_drivers=False, report=False)
    rt.shutdown()
    write_holding(plant.port, 100, [5000])           # cool moved by hand to 50 %, heat 33 %
    assert registers(plant.port, 100, 2) == [5000, 3333]
    rt, plans = _start(cfg)
    try:
        p = plans["TIC1"]
        assert (p.source, p.value) == ("retained", 70.0), p.describe()
        assert ("read-back: the outputs read back (cool 50, heat 33.33) are given by no one "
                "loop output in [0, 100]") in p.describe()
    finally:
        rt.shutdown()


def test_a_selector_holds_while_its_members_wait_for_their_first_pv():
    """At a start the members' start-up grace holds them (PV not yet read): the selector
    holds its starting output instead of going to its safe value."""
    from drivers.quality import Quality
    from runtime.alarms import AlarmSet
    from runtime.block import LawSpec, LoopBlock, LoopConfig
    from runtime.models import FOPTD
    from runtime.selector import Selector, SelectorConfig

    blocks = [LoopBlock(LoopConfig(n, op_low=0.0, op_high=100.0, initial_mode=Mode.AUTO,
                                   initial_sp=30.0, initial_output=10.0, startup_grace=1.0),
                        LawSpec("pid", FOPTD(1.0, 1.0, 0.1), {"kc": 1.0, "ti": 1.0}), 0.1)
              for n in ("A", "B")]
    for b, op in zip(blocks, (42.0, 55.0)):
        b.start_from(op, Mode.AUTO)
    image: dict[str, float] = {}
    sel = Selector(SelectorConfig("S", "low", ("A", "B"), "v", 0.0), blocks, image,
                   AlarmSet("runtime", []), 10.0)
    sel.start_from()
    assert image["v"] == 42.0
    for k in range(5):                                  # 0.5 s of the 1 s grace
        for b in blocks:
            b.execute(0.1 * k, float("nan"), Quality.BAD)
        assert sel.apply(0.1 * k) == 42.0 and "selector:S" not in sel._alarms.active
    for k in range(5, 12):                              # the grace over: the safe value
        for b in blocks:
            b.execute(0.1 * k, float("nan"), Quality.BAD)
        out = sel.apply(0.1 * k)
    assert out == 0.0 and "selector:S" in sel._alarms.active
