"""Configs on the simulated plant and ways to run ``smcrt bumptest`` (in-process, subprocess)."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
from pathlib import Path

from runtime.cli.main import main as smcrt_main

REPO = Path(__file__).resolve().parents[2]

FOPTD_PLANT = """\
description: "FOPTD plant 2 e^{-4s}/(3s+1) for the bump test"
scan:
  period: 0.1
drivers:
  plant:
    kind: sim
    channels:
      - plant: {num: [2.0], den: [3.0, 1.0], dead_time: 4.0}   # K 2, tau 3 s, theta 4 s
        actuator: u
        sensor: y
        u0: 10.0
        y0: 50.0
loops:
  tic1:
    law: imsmc
    model: {kind: foptd, gain: 1.0, tau: 2.0, dead_time: 2.0}   # a first guess
    tuning: auto
    pv: y
    op: u
    op_low: 0.0
    op_high: 20.0
    initial_mode: auto
    initial_sp: 50.0
    initial_output: 10.0
"""
"""``2 e^{-4 s}/(3 s + 1)`` around OP 10, PV 50; the loop starts in AUTO at rest."""

EQ36_PLANT = """\
description: "paper eq 36 for the bump test; model eq 37"
scan:
  period: 0.05
drivers:
  plant:
    kind: sim
    channels:
      - {plant: eq36, actuator: u, sensor: y}
loops:
  tic1:
    law: imsmc
    model: {kind: foptd, gain: 1.0, tau: 1.3, dead_time: 5.68}
    tuning: auto
    pv: y
    op: u
    op_low: -2.0
    op_high: 3.0
    initial_mode: auto
"""


def write(tmp_path: Path, text: str, name: str = "plant.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def run(capsys, *args: str) -> tuple[int, dict | str, str]:
    """``smcrt bumptest ARGS`` in this process; stdout parsed as JSON when ``--json``."""
    rc = smcrt_main(["bumptest", *args])
    out = capsys.readouterr()
    return rc, (json.loads(out.out) if "--json" in args else out.out), out.err


def module_args() -> list[str]:
    """How a subprocess runs ``smcrt`` from this checkout."""
    return ["-m", "runtime.cli.main"]


def smcrt_argv(*args: str) -> list[str]:
    return [sys.executable, *module_args(), *args]


def smcrt(*args: str, timeout: float = 120, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run(smcrt_argv(*args), cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=dict(os.environ, PYTHONUNBUFFERED="1"))


@contextlib.contextmanager
def runtime_process(cfg: Path, sock: Path):
    """``smcrt run CFG`` in a process of its own (cold start), yielded once its control
    socket ``sock`` answers with a scan done; terminated at the end."""
    import time

    from runtime.control import request

    proc = subprocess.Popen(smcrt_argv("run", str(cfg), "--status-every", "0", "--cold-start"),
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(300):
            if proc.poll() is not None:
                raise RuntimeError(f"smcrt run exited: {proc.communicate()[1]}")
            try:
                if request(sock, {"op": "status"}, timeout=2.0)["status"]["scans"] > 0:
                    break
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.1)
        else:
            raise RuntimeError("the runtime's control socket did not answer")
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
