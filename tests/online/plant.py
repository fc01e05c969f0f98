"""The configuration the online-change tests run: one loop (tic1, IM-SMC) on a fast FOPTD
plant of the built-in simulator (K 2, tau 0.6 s, theta 0.8 s), real time at 20 ms, with a
trend, retained state and a control socket beside the file. ``edit`` makes a variant."""

from __future__ import annotations

import re
from pathlib import Path

PLANT = """\
description: "tic1 on a fast FOPTD plant, for online change"
scan:
  period: 0.02
drivers:
  plant:
    kind: sim
    channels:
      - plant: {num: [2.0], den: [0.6, 1.0], dead_time: 0.8}
        actuator: u
        sensor: y
        u0: 10.0
        y0: 50.0
    inputs:
      - {name: y, unit: degC}
    outputs:
      - {name: u, unit: "%"}
loops:
  tic1:
    law: imsmc
    model: {kind: foptd, gain: 2.0, tau: 0.6, dead_time: 0.8}
    tuning: {lam: 0.6, kd: 0.7, delta: 0.7}
    pv: y
    op: u
    op_low: 0.0
    op_high: 20.0
    sp_low: 0.0
    sp_high: 100.0
    initial_mode: auto
    initial_sp: 55.0          # a step from the plant's rest (PV 50): the loop moves at once
    initial_output: 10.0
    alarms: {pv_high: 80.0}
trend:
  path: trend.csv
  flush_every: 0.2
retain:
  path: retained.json
  period: 1.0
  min_interval: 0.1
  op_interval: 0.1
interfaces:
  control_socket: {path: ctl/control.sock}
"""


def edit(text: str, **subs: str) -> str:
    """``text`` with the line of each key (``op_high='op_high: 15.0'``) replaced; the key's
    indentation is kept. A key not found is an error (the test would test nothing)."""
    for key, line in subs.items():
        new, n = re.subn(rf"^(\s*){key}:.*$", lambda m: m.group(1) + line, text, count=1,
                         flags=re.M)
        if n != 1:
            raise KeyError(key)
        text = new
    return text


def write(directory: Path, text: str = PLANT, name: str = "plant.yaml") -> Path:
    p = Path(directory) / name
    p.write_text(text, encoding="utf-8")
    return p
