"""`smcrt bench` runs the benchmarks of the checkout (figures only, never a timing assertion)."""

import json
import subprocess
import sys


def smcrt(*args):
    return subprocess.run([sys.executable, "-m", "runtime.cli.main", *args], capture_output=True,
                          text=True, timeout=300)


def test_bench_laws_runs_and_prints_ratios_as_json():
    out = smcrt("bench", "laws", "--json", "--", "--samples", "2000", "--rounds", "1")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["benchmark"] == "laws"
    assert set(data["laws"]) >= {"pid", "imsmc", "tdsmc", "spsmc"}
    assert all(v["ratio_to_simple_pid"] > 0 for v in data["laws"].values())


def test_unknown_benchmark_is_a_usage_error():
    out = smcrt("bench", "nope")
    assert out.returncode == 2 and "unknown benchmark" in out.stderr


def test_bench_startup_runs_and_prints_ratios_as_json():
    out = smcrt("bench", "startup", "--json", "--", "--rounds", "1")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["benchmark"] == "startup" and data["baseline"]["command"] == "python -c pass"
    assert set(data["commands"]) == {"smcrt --help", "smcrt status --help",
                                     "smcrt validate --help"}
    assert all(v["ratio_best"] > 0 for v in data["commands"].values())
