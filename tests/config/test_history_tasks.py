"""The in-memory history keeps a loop's own executions: a loop in a slower or phased task has
samples only at the scans its task ran (none with a NaN PV before its first execution)."""

import math
from pathlib import Path

from runtime.clock import VirtualClock
from runtime.config import build, load_config

CONFIG = """\
scan:
  period: 0.1
  tasks:
    main: {}
    slow: {period: 0.3, phase: 2}
drivers:
  plant:
    kind: sim
    channels:
      - {plant: eq36, actuator: u1, sensor: y1}
      - {plant: eq36, actuator: u2, sensor: y2}
    inputs: [{name: y1}, {name: y2}]
    outputs: [{name: u1}, {name: u2}]
loops:
  fast:
    law: imsmc
    model: {kind: foptd, gain: 1.0, tau: 1.3, dead_time: 5.68}
    tuning: auto
    pv: y1
    op: u1
    initial_mode: auto
    initial_sp: 1.0
  slow:
    law: imsmc
    model: {kind: foptd, gain: 1.0, tau: 1.3, dead_time: 5.68}
    tuning: auto
    task: slow
    pv: y2
    op: u2
    initial_mode: auto
    initial_sp: 1.0
"""


def test_history_has_one_sample_per_execution_of_the_loop(tmp_path: Path):
    p = tmp_path / "c.yaml"
    p.write_text(CONFIG)
    rt = build(load_config(p), clock=VirtualClock(), history=True)
    rt.open()
    rt.executive.run(scans=12, open_drivers=False)
    fast, slow = rt.history.loops["fast"], rt.history.loops["slow"]
    assert len(fast["t"]) == 12 == rt.blocks["fast"].executions
    # divisor 3, phase 2: scans 2, 5, 8, 11
    assert [round(t, 9) for t in slow["t"]] == [0.2, 0.5, 0.8, 1.1]
    assert len(slow["t"]) == rt.blocks["slow"].executions
    assert all(math.isfinite(v) for c in ("sp", "pv", "op") for v in slow[c])
