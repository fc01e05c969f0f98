"""A runtime process for the SIGKILL tests: ``build()`` of paper case 4.1 with retained state,
on a virtual clock (saves in the scan thread), one scan at a time.

Usage: python -m tests.runtime_retain_child STATE_FILE MODE

* ``sp``: every scan sets the SP to a counter / 1000 (``retain.min_interval`` 0: every change
  saved with fsync). Prints ``warm <sp|cold> <notes>``, then ``saved <n>`` after each scan.
* ``auto``: AUTO at SP 1 with a moving output (``retain.op_interval`` 1 s). Prints
  ``warm <op|cold>``, then ``scan <t> <op> <saves>`` after each scan (``repr`` floats;
  ``saves``: saves of the retained state so far, with and without fsync).
"""

from __future__ import annotations

import sys
from pathlib import Path

from runtime.clock import VirtualClock
from runtime.config.build import build
from runtime.config.validate import load_config
from runtime.scan import Command

EXAMPLE = Path(__file__).resolve().parents[1] / "config/examples/paper-4.1-imsmc.yaml"


def main(path: str, mode: str) -> None:
    sets = [f"retain.path={path}", "retain.period=3600", "loops.tic1.initial_sp=1.0"]
    if mode == "sp":
        sets.append("retain.min_interval=0")
    rt = build(load_config(EXAMPLE, sets), clock=VirtualClock())
    warm = any(n.startswith("retain: warm start") for n in rt.notes)
    block, ex, hook = rt.blocks["tic1"], rt.executive, rt.retain
    rt.open()
    if mode == "sp":
        print("warm", block.sp_target if warm else "cold", len(rt.notes) - 1, flush=True)
        n = int(round(block.sp_target * 1000)) if warm else 0
        while True:
            n += 1
            ex.submit(Command("tic1", "sp", n / 1000.0, source="child"))
            ex.run(scans=1, open_drivers=False)
            print("saved", n, flush=True)
    print("warm", repr(block.op) if warm else "cold", flush=True)
    while True:
        ex.run(scans=1, open_drivers=False)
        t = (ex.k - 1) * ex.period_ns / 1e9       # the scan time the hook was given
        print("scan", repr(t), repr(block.op), hook.saves + hook.op_saves, flush=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
