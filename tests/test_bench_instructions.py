"""bench/instructions.py counts the instructions of a lockstep scan under cachegrind (figures
only, never a timing assertion)."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "instructions.py"

def needs_valgrind():
    """Skip without valgrind, unless SMCRT_VALGRIND=require (CI, once .ci/bench-packages.sh
    installed it): then its absence fails."""
    if shutil.which("valgrind") is None:
        if os.environ.get("SMCRT_VALGRIND") == "require":
            pytest.fail("valgrind not found and SMCRT_VALGRIND=require")
        pytest.skip("needs valgrind (.ci/bench-packages.sh)")


def run(*args):
    return subprocess.run([sys.executable, str(BENCH), *args], capture_output=True, text=True,
                          timeout=600)


@pytest.mark.slow
def test_instructions_per_scan_of_one_loop_are_counted_from_two_runs():
    needs_valgrind()
    out = run("--rig", "loops", "--loops", "1", "--scans", "5", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["rig"] == "loops" and data["loops"] == 1 and data["scans"] == [5, 15]
    # one IM-SMC loop's scan is tens of thousands of instructions (about 97,000 in session 8):
    # the start-up, counted in both runs, has cancelled out, and the difference is per scan
    assert 20_000 < data["instructions_per_scan"] < 1_000_000


def test_a_loop_count_below_one_is_a_usage_error():
    out = run("--rig", "loops", "--loops", "0")
    assert out.returncode == 2 and "--loops must be >= 1" in out.stderr
