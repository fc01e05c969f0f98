"""The disturbance path's model from a recorded step in the disturbance (runtime/disturbance_id.py,
issue 18's ff bullet) and `smcrt tune ff --disturbance-record`: recovered within stated
tolerances from an exact sampled FOPTD path with noise, and from the project's simulated plant
(a sim channel's measured load, loop in MANUAL) whose path is known; the records a feedback
loop or a moving output spoiled are refused with the reason."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from runtime.disturbance_id import identify_disturbance, load_disturbance_csv
from tests.config.cli import EXAMPLES, run_inprocess


def _write(path, cols: dict[str, list]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(list(cols))
        w.writerows(zip(*cols.values()))


def foptd_path(kd: float, td: float, ld: float, ts: float, d: np.ndarray) -> np.ndarray:
    """Exact zero-order-hold response of ``kd e^(-ld s)/(td s + 1)`` to ``d`` (deviations;
    ``ld`` on the sample grid): ``y[k+1] = a y[k] + (1 - a) kd d[k - n]``."""
    a, n = math.exp(-ts / td), int(round(ld / ts))
    y = np.zeros(len(d))
    for k in range(len(d) - 1):
        y[k + 1] = a * y[k] + (1 - a) * kd * (d[k - n] if k >= n else d[0])
    return y


def _record(tmp_path, kd=1.5, td=20.0, ld=60.0, noise=0.01, **extra) -> str:
    ts, n = 1.0, 600
    t = np.arange(n) * ts
    d = np.where(t >= 100.0, 14.0, 10.0)                     # the disturbance steps 10 -> 14
    rng = np.random.default_rng(7)
    y = 50.0 + foptd_path(kd, td, ld, ts, d - 10.0) + rng.normal(0.0, noise, n)
    cols = {"t": t.tolist(), "d": d.tolist(), "y": y.tolist(), "op": [42.0] * n}
    cols.update(extra)
    path = tmp_path / "dstep.csv"
    _write(path, cols)
    return str(path)


def test_tune_ff_identifies_the_disturbance_path_and_prints_the_ff_section(capsys, tmp_path):
    """Kd 1.5, Td 20 s, Ld 60 s, noise 0.01 on a PV change of 6: recovered within 2 % (gain,
    time constant) and 1 s (dead time); the ff section is that of the true model within the
    same tolerances (the true one: gain -0.75, lead 30, lag 20, dead_time 15)."""
    rec = _record(tmp_path)
    args = ("tune", "ff", "--gain", "2", "--tau", "30", "--dead-time", "45",
            "--disturbance-record", rec, "--input", "FT2")
    rc, out, err = run_inprocess(capsys, *args, "--json")
    assert rc == 0, err
    res = json.loads(out)
    m = res["disturbance"]["model"]
    assert m["gain"] == pytest.approx(1.5, rel=0.02)
    assert m["tau"] == pytest.approx(20.0, rel=0.02)
    assert m["dead_time"] == pytest.approx(60.0, abs=1.0)
    ff = res["ff"]
    assert ff["input"] == "FT2" and ff["lead"] == 30.0
    assert ff["gain"] == pytest.approx(-0.75, rel=0.02)
    assert ff["lag"] == pytest.approx(20.0, rel=0.02)
    assert ff["dead_time"] == pytest.approx(15.0, abs=1.0)
    rc, out, err = run_inprocess(capsys, *args)
    assert rc == 0, err
    assert "disturbance path identified from" in out and "R^2 0.99" in out
    line = next(s for s in out.splitlines() if s.startswith("ff: {input: FT2, gain: -0.7"))
    assert "lead: 30, lag: " in line and "dead_time: " in line


def test_the_simulated_plants_measured_load_path_is_recovered(tmp_path, capsys):
    """feedforward.yaml's plant (FOPTD gain 1, tau 10 s, dead time 20 s; the load enters at
    its input, measured by d1): TIC1 in MANUAL, a load step of +10 at 100 s, the scan's image
    recorded every scan. The identified path is the plant's own within 3 % (gain, tau) and one
    sample (dead time); the ff section is the static -1 (lead = lag)."""
    from runtime.clock import VirtualClock
    from runtime.config import build, load_config

    cfg = load_config(EXAMPLES / "feedforward.yaml", overrides=["loops.TIC1.initial_mode=manual"])
    rt = build(cfg, clock=VirtualClock(), use_retain=False, use_config_trend=False,
               use_journal=False)
    rows = []

    def record(ex, t):
        im = ex.image
        rows.append((t, im["d1"].value, im["y1"].value, ex.blocks["TIC1"].op,
                     ex.blocks["TIC1"].mode.value))

    rt.executive.add_housekeeping(record)
    rt.loads["y1"].set(100.0, 10.0)
    for d in rt.drivers.values():
        d.open()
    try:
        rt.executive.run(duration=300.0, open_drivers=False, report=False)
    finally:
        for d in rt.drivers.values():
            d.close()
    path = tmp_path / "load-step.csv"
    _write(path, {k: [r[i] for r in rows] for i, k in enumerate(("t", "d", "y", "op", "mode"))})
    rec = load_disturbance_csv(path)
    r = identify_disturbance(rec["t"], rec["d"], rec["y"], rec["op"])
    assert r.model.gain == pytest.approx(1.0, rel=0.03)
    assert r.model.tau == pytest.approx(10.0, rel=0.03)
    assert r.model.dead_time == pytest.approx(20.0, abs=0.5)
    rc, out, err = run_inprocess(capsys, "tune", "ff", "--gain", "1", "--tau", "10",
                                 "--dead-time", "20", "--disturbance-record", str(path),
                                 "--input", "d1", "--json")
    assert rc == 0, err
    ff = json.loads(out)["ff"]
    assert ff["gain"] == pytest.approx(-1.0, rel=0.03)
    assert ff["lag"] == pytest.approx(ff["lead"], rel=0.03)
    assert ff["dead_time"] == pytest.approx(0.0, abs=0.5)


def test_a_record_with_the_output_moving_is_refused(capsys, tmp_path):
    rec = _record(tmp_path, op=[42.0] * 300 + [45.0] * 300)
    rc, _, err = run_inprocess(capsys, "tune", "ff", "--gain", "2", "--tau", "30",
                               "--dead-time", "45", "--disturbance-record", rec)
    assert rc == 2 and "the output moved by 3 during the record" in err and "MANUAL" in err


def test_a_record_in_auto_is_refused_at_its_line(tmp_path):
    rec = _record(tmp_path, mode=["manual"] * 200 + ["auto"] * 400)
    with pytest.raises(ValueError, match=r"line 202: the loop is in auto: record the "
                                         r"disturbance step with the loop in MANUAL"):
        load_disturbance_csv(rec)


@pytest.mark.parametrize("cols, message", [
    ({"d": [10.0] * 600}, "no step in d: the disturbance changes by 0"),
    ({"d": None}, "missing column 'd'"),
])
def test_a_record_without_a_step_or_a_column_is_refused(capsys, tmp_path, cols, message):
    rec = _record(tmp_path, **{k: v for k, v in cols.items() if v is not None})
    if None in cols.values():
        text = open(rec).read().replace("t,d,y", "t,dist,y", 1)
        open(rec, "w").write(text)
    rc, _, err = run_inprocess(capsys, "tune", "ff", "--gain", "2", "--tau", "30",
                               "--dead-time", "45", "--disturbance-record", rec)
    assert rc == 2 and message in err, err


def test_both_a_model_and_a_record_is_refused(capsys, tmp_path):
    rc, _, err = run_inprocess(capsys, "tune", "ff", "--gain", "2", "--tau", "30",
                               "--dead-time", "45", "--disturbance", "1,2,3",
                               "--disturbance-record", _record(tmp_path))
    assert rc == 2 and "not both" in err
