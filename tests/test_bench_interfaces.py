"""bench/interfaces.py runs end to end (a real `smcrt run`, real clients in their own
processes) and reports every figure as JSON. Shape and completion only: its timings are
figures for docs/benchmarks.md, never assertions here."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("asyncua")

ROOT = Path(__file__).resolve().parents[1]
LATENCY_KEYS = {"p50_us", "p99_us", "p99_9_us", "max_us"}


@pytest.mark.slow
def test_bench_interfaces_runs_every_phase_and_reports_json():
    out = subprocess.run([sys.executable, str(ROOT / "bench" / "interfaces.py"), "--phase", "1",
                          "--ramp", "0.2", "--json"], cwd=ROOT, capture_output=True, text=True,
                         timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    data = json.loads(out.stdout)
    assert data["benchmark"] == "interfaces" and data["loops"] == 16 and data["period_ms"] == 10
    assert list(data["phases"]) == ["idle", "browse", "passwords", "halfopen", "sessions", "all"]
    for name, ph in data["phases"].items():
        scan = ph["scan"]
        assert scan["scans"] > 0, name                   # the runtime scanned in every window
        assert set(scan["start_latency_us"]) == LATENCY_KEYS
        assert set(scan["execution_time_us"]) == LATENCY_KEYS
        assert isinstance(scan["overruns"], int) and isinstance(scan["watchdog_trips"], int)
        assert isinstance(ph["loadavg1_end"], float)
        assert set(ph["reads"]) == {"opcua_reader", "modbus_reader"}
        assert set(ph["probe"]) == {"opcua", "modbus"}
        assert all(isinstance(p["ok"], bool) for p in ph["probe"].values())
    assert data["phases"]["idle"]["attacks"] == {}
    assert set(data["phases"]["all"]["attacks"]) == {"browse", "passwords", "halfopen",
                                                     "sessions"}
    # every attacker ran and reported (no worker that failed to start or stop)
    for name, ph in data["phases"].items():
        for role, summary in ph["attacks"].items():
            assert "worker_errors" not in summary, (name, role, summary)
        assert ph["attackers_not_ready"] == [], name
    assert data["phases"]["halfopen"]["attacks"]["halfopen"]["opened"] >= 200
    assert data["phases"]["passwords"]["attacks"]["passwords"]["clients"] == 4
    assert set(data["ratios"]) == set(data["phases"]) - {"idle"}
    assert set(data["goals"]) == {"p99_under_attack_le_1.2x_idle",
                                  "no_overrun_attributable_to_a_client", "no_lockout",
                                  "well_behaved_read_p99_le_50ms"}
    assert all(isinstance(g["met"], bool) for g in data["goals"].values())
    cost = data["status_cost"]
    assert cost["ring_samples"] == 65536 and cost["scan_thread_status_before"]["median_us"] > 0
    assert data["runtime"]["exit_code"] == 0            # `smcrt run` stopped cleanly on SIGINT
