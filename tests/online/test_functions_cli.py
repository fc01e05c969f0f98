"""`smcrt apply` of a feedforward proposal (the fragment `smcrt bumptest --disturbance` writes)
to a running `smcrt run` (a process of its own, real time, its real control socket): the
review, the apply into the file and in service, the output without a bump in the trend."""

from __future__ import annotations

import json
import time

from runtime.trend import read_trend
from tests.online.plant import PLANT, write
from tests.online.test_reload import Running

FF_PLANT = PLANT.replace(
    "        y0: 50.0\n", "        y0: 50.0\n        loads: [[0.3, 4.0]]\n        load_sensor: d\n"
).replace("      - {name: y, unit: degC}\n",
          "      - {name: y, unit: degC}\n      - {name: d, unit: \"%\"}\n").replace(
    "    alarms: {pv_high: 80.0}\n", "    alarms: {pv_high: 80.0}\n    ff: {input: d, gain: -0.5}\n")


def test_apply_of_a_feedforward_proposal_is_online_and_bumpless(tmp_path):
    cfg = write(tmp_path, FF_PLANT)
    running = Running(cfg)
    try:
        time.sleep(2.0)
        prop = tmp_path / "plant.tic1.ff.proposal.yaml"
        prop.write_text("# from smcrt bumptest --disturbance (test)\nloops:\n  tic1:\n"
                        "    ff: {input: d, gain: -1.0, lead: 0.6, lag: 0.6, dead_time: 0.0}\n",
                        encoding="utf-8")
        dry = running.cli("apply", str(prop), "--dry-run", "--json")
        assert dry.returncode == 0, dry.stdout + dry.stderr
        assert {c["path"] for c in json.loads(dry.stdout)["changes"]} == {
            "loops.tic1.ff.gain", "loops.tic1.ff.lead", "loops.tic1.ff.lag"}
        out = running.cli("apply", str(prop), "--json")
        assert out.returncode == 0, out.stdout + out.stderr
        ans = json.loads(out.stdout)
        assert ans["applied"] and "written" in ans["message"], ans
        t_apply = ans["scan_time"]
        assert "ff: {input: d, gain: -1.0, lead: 0.6, lag: 0.6, dead_time: 0.0}" in cfg.read_text()
        lp = running.loop()
        assert lp["ff"]["term"] == -4.0 and lp["ff"]["good"] and lp["mode"] == "auto"
        time.sleep(1.5)
    finally:
        log = running.stop()
    assert "loops.tic1.ff.gain: -0.5 -> -1.0" in log
    trend = read_trend(tmp_path / "trend.csv")["tic1"]
    t, op = trend["t"], trend["op"]
    i = next(k for k, tk in enumerate(t) if tk >= t_apply)
    moves = [abs(op[k] - op[k - 1]) for k in range(1, len(t))]
    before = max(m for k, m in enumerate(moves, 1) if t_apply - 1.0 <= t[k] < t_apply)
    # the term stepped by -2 % of OP at t_apply; the output moved no more than the loop did
    assert abs(op[i] - op[i - 1]) <= max(before, 1e-6), (before, op[i] - op[i - 1])
