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


def test_bench_sil_long_runs_report_the_cost_per_scan_of_each_duration():
    out = smcrt("bench", "sil", "--json", "--", "--setups", "in_process", "--seconds", "2",
                "--repeat", "1", "--long", "20,2")
    assert out.returncode == 0, out.stderr
    lr = json.loads(out.stdout)["long_runs"]
    assert lr["config"] == "config/examples/paper-4.1-imsmc.yaml"
    assert list(lr["runs"]) == ["2", "20"]                  # shortest first, whatever the order given
    assert [r["scans"] for r in lr["runs"].values()] == [40, 400]     # Ts = 0.05 s
    assert lr["goal_ratio"] == 1.1
    assert lr["ratio"] == lr["runs"]["20"]["wall_per_scan_us"] / lr["runs"]["2"]["wall_per_scan_us"]


def test_bench_sil_rejects_a_duration_that_is_not_positive():
    out = smcrt("bench", "sil", "--", "--setups", "in_process", "--long", "200,-1")
    assert out.returncode == 2 and "--long: every duration must be > 0 s" in out.stderr
