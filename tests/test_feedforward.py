"""Feedforward (runtime/feedforward.py, issue 18): the lead-lag filter against its exact
sampled response; in the block, bumpless engagement, a bad disturbance input held with an
alarm, no windup of the law behind a saturating total, MANUAL -> AUTO without a bump; every
FOPTD law cancels a measured load with it; the shipped example; the configuration."""

from __future__ import annotations

import math

import pytest

from drivers.quality import Quality
from runtime.block import LawSpec, LoopBlock, LoopConfig, Mode
from runtime.feedforward import FeedforwardConfig, LeadLag
from runtime.models import FOPTD
from runtime.tuning import tune
from tests.config.cli import EXAMPLES, run_inprocess

TS = 0.5
MODEL = FOPTD(gain=1.0, tau=10.0, dead_time=20.0)
GOOD, BAD = Quality.GOOD, Quality.BAD


# ------------------------------------------------------------------------------ the filter
def test_static_gain_and_dead_time():
    f = LeadLag(FeedforwardConfig("d", gain=-2.0, dead_time=1.0), TS)    # 2 samples
    assert f.reset(3.0) == -6.0
    assert [f.update(d) for d in (5.0, 5.0, 5.0, 7.0, 7.0, 7.0)] == \
        [-6.0, -6.0, -10.0, -10.0, -10.0, -14.0]


def test_lag_is_the_exact_sampled_first_order_lag():
    """lead 0, lag T: a unit step at k = 0 gives y[k] = K (1 - a^k), a = exp(-Ts/T) (the
    zero-order-hold response at the sampling instants)."""
    f = LeadLag(FeedforwardConfig("d", gain=1.5, lag=4.0), TS)
    f.reset(0.0)
    a = math.exp(-TS / 4.0)
    got = [f.update(1.0) for _ in range(20)]
    assert got == pytest.approx([1.5 * (1 - a ** k) for k in range(20)], rel=1e-12, abs=1e-15)


def test_lead_lag_jumps_by_lead_over_lag_then_settles_at_the_gain():
    f = LeadLag(FeedforwardConfig("d", gain=1.0, lead=6.0, lag=2.0), TS)
    f.reset(0.0)
    y = [f.update(1.0) for _ in range(80)]
    a = math.exp(-TS / 2.0)
    assert y[0] == pytest.approx(3.0)                        # lead/lag at once
    assert y[5] == pytest.approx(3.0 + (1 - 3.0) * (1 - a ** 5))
    assert y[-1] == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("kw, message", [
    ({"lead": 1.0}, "lead needs a lag > 0"), ({"lag": -1.0}, "lag must be >= 0 s"),
    ({"dead_time": math.inf}, "dead_time must be >= 0 s"), ({"gain": math.nan}, "gain must be finite")])
def test_bad_filter_settings_are_refused(kw, message):
    with pytest.raises(ValueError, match=message):
        FeedforwardConfig("d", **{"gain": 1.0, **kw})


# ------------------------------------------------------------------------------- the block
def _block(law="imsmc", ff: FeedforwardConfig | None = FeedforwardConfig("d", gain=-1.0),
           **kw) -> LoopBlock:
    cfg = LoopConfig("tic1", op_low=0.0, op_high=100.0, initial_mode=Mode.AUTO, initial_sp=50.0,
                     initial_output=50.0, ff=ff, **kw)
    return LoopBlock(cfg, LawSpec(law, MODEL, dict(tune(law, MODEL).params)), TS)


def _run(block: LoopBlock, n: int, pv: float = 50.0, d: float | None = 0.0,
         q: Quality = GOOD) -> list[float]:
    out = []
    for _ in range(n):
        block.ff_sample = (math.nan if d is None else d, q)
        out.append(block.execute(block.executions * TS, pv, GOOD))
    return out


def test_first_disturbance_sample_engages_without_a_bump():
    """The first good disturbance value (far from 0: a term of -40) starts the filter at its
    steady state and re-initializes the law with the output minus the term."""
    b = _block()
    before = _run(b, 20, d=None, q=BAD)
    assert "ff_bad" in b.alarms.active and b.ff_term == 0.0
    after = _run(b, 20, d=40.0)
    assert after[0] == pytest.approx(before[-1], abs=1e-9)
    assert b.ff_term == -40.0 and "ff_bad" not in b.alarms.active


def test_a_bad_disturbance_input_holds_the_term_and_alarms_then_returns_bumplessly():
    b = _block()
    _run(b, 40, d=10.0)
    held = b.ff_term
    out_bad = _run(b, 10, d=25.0, q=BAD)
    assert b.ff_term == held == -10.0
    st = b.alarms.alarms["ff_bad"]
    assert st.active and st.priority.value == "medium"
    assert "feedforward input d is bad" in st.message and "term held at -10" in st.message
    out_back = _run(b, 10, d=25.0)                           # the new value, 15 above
    assert out_back[0] == pytest.approx(out_bad[-1], abs=1e-9)   # no jump on return
    assert b.ff_term == -25.0 and "ff_bad" not in b.alarms.active


def test_the_term_moves_the_output_at_once():
    """A step in the disturbance reaches the output in the same execution, whole (gain -1,
    no lag): the law's share did not change."""
    b = _block()
    out = _run(b, 40, d=0.0)
    step = _run(b, 1, d=10.0)
    assert step[0] == pytest.approx(out[-1] - 10.0, abs=1e-6)


def test_no_windup_behind_a_saturating_total():
    """PI behind a feedforward term of +80 with the PV 5 below SP for 50 s: the total sits at
    the limit 100; the law is told the applied output minus the term (20), so its share stays
    there instead of integrating up. When the term goes back to 0 the output is that share
    (about 20), not the wound-up 100 and more that tracking the total would leave."""
    b = _block("pid", ff=FeedforwardConfig("d", gain=1.0))
    _run(b, 80, d=0.0)
    sat = _run(b, 100, pv=45.0, d=80.0)
    assert set(sat[5:]) == {100.0}
    back = _run(b, 1, pv=45.0, d=0.0)
    assert 15.0 < back[0] < 30.0


def test_manual_to_auto_with_feedforward_is_bumpless():
    b = _block()
    _run(b, 20, d=5.0)
    assert b.set_mode(Mode.MANUAL)[0]
    assert b.set_output(62.0)[0]
    manual = _run(b, 20, d=12.0)
    assert set(manual) == {62.0}
    assert b.set_mode(Mode.AUTO)[0]
    auto = _run(b, 5, d=12.0)
    assert auto[0] == pytest.approx(62.0, abs=1e-6)


def test_without_feedforward_the_block_is_unchanged():
    """No ff: the law sees exactly what it saw before feedforward existed (same floats)."""
    a, b = _block(ff=None), _block(ff=None)
    assert _run(a, 50, pv=48.0) == _run(b, 50, pv=48.0)
    assert "ff_bad" not in a.alarms.alarms


# ---------------------------------------------------------------------- every law, example
LAW_KINDS = ["imsmc", "tdsmc", "smc", "imc", "smith_pid", "pid"]


def _load_iae(capsys, tmp_path, law: str) -> tuple[float, float]:
    text = (EXAMPLES / "feedforward.yaml").read_text().replace("law: imsmc", f"law: {law}")
    text = text.replace("scenario: feedforward.scenario.yaml",
                        f"scenario: {EXAMPLES / 'feedforward.scenario.yaml'}")
    cfg = tmp_path / f"ff-{law}.yaml"
    cfg.write_text(text)
    import json
    rc, out, err = run_inprocess(capsys, "sim", str(cfg), "--json")
    assert rc == 0, err
    loops = json.loads(out)["loops"]
    iae = {n: next(p["iae"] for p in loops[n]["phases"] if p["t_start"] == 200.0)
           for n in ("TIC1", "TIC1FF")}
    return iae["TIC1"], iae["TIC1FF"]


@pytest.mark.parametrize("law", LAW_KINDS)
def test_every_law_cancels_a_measured_load_with_feedforward(capsys, tmp_path, law):
    without, with_ff = _load_iae(capsys, tmp_path, law)
    assert with_ff <= 0.5 * without, (without, with_ff)


def test_the_shipped_example_halves_the_load_iae_and_more(capsys, tmp_path):
    without, with_ff = _load_iae(capsys, tmp_path, "imsmc")
    assert with_ff <= 0.01 * without


# ----------------------------------------------------------------------------- the config
def test_a_feedforward_input_that_is_no_input_is_refused_at_its_line(capsys, tmp_path):
    text = (EXAMPLES / "feedforward.yaml").read_text().replace("ff: {input: d2,", "ff: {input: u2,")
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text)
    rc, out, err = run_inprocess(capsys, "validate", str(cfg))
    assert rc == 2
    assert "loops.TIC1FF.ff.input: 'u2' is an output of driver 'plant'; it must be an input" in err


def test_a_feedforward_gain_changes_online_its_input_needs_a_restart():
    """(The online change itself: tests/online/test_functions_ff.py.)"""
    from runtime.online_change import classify

    assert classify(("loops", "TIC1FF", "ff", "gain")) == (True, "function")
    online, why = classify(("loops", "TIC1FF", "ff", "input"))
    assert not online and "wired into the scan plan when the loop is built" in why


# ---------------------------------------------------------------- design from two models
def test_ideal_feedforward_from_the_process_and_the_disturbance_models():
    from runtime.feedforward import ideal_feedforward

    cfg, notes = ideal_feedforward(FOPTD(2.0, 30.0, 45.0), FOPTD(1.5, 20.0, 60.0), "FT2")
    assert cfg == FeedforwardConfig("FT2", gain=-0.75, lead=30.0, lag=20.0, dead_time=15.0)
    assert notes == []
    cfg, notes = ideal_feedforward(FOPTD(2.0, 30.0, 45.0), FOPTD(1.5, 20.0, 30.0))
    assert cfg.dead_time == 0.0 and "15 s before the output does" in notes[0]
    with pytest.raises(ValueError, match="must be FOPTD"):
        from runtime.models import IFOPTD
        ideal_feedforward(IFOPTD(0.1, 30.0, 45.0), FOPTD(1.5, 20.0, 30.0))


def test_the_ideal_feedforward_cancels_its_disturbance_path_exactly():
    """Gp * Gff + Gd = 0: the sampled responses of the process driven by the feedforward of a
    disturbance step and of the disturbance path cancel (both exact ZOH FOPTD, dead times on
    the sample grid)."""
    from runtime.feedforward import ideal_feedforward

    ts = 0.5
    gp, gd = FOPTD(2.0, 6.0, 2.0), FOPTD(1.5, 4.0, 5.0)
    cfg, _ = ideal_feedforward(gp, gd)
    f = LeadLag(cfg, ts)
    f.reset(0.0)

    def foptd_response(m, u):
        a, n = math.exp(-ts / m.tau), int(round(m.dead_time / ts))
        y, out = 0.0, []
        for k in range(len(u)):
            out.append(y)
            y = a * y + (1 - a) * m.gain * (u[k - n] if k >= n else 0.0)
        return out

    d = [1.0] * 200
    u = [f.update(x) for x in d]
    total = [p + q for p, q in zip(foptd_response(gp, u), foptd_response(gd, d))]
    worst = max(abs(x) for x in total)
    assert worst < 0.1 * gd.gain, worst                      # without: up to 1.5
    assert abs(total[-1]) < 1e-6


def test_tune_ff_prints_the_loops_ff_section(capsys):
    rc, out, err = run_inprocess(capsys, "tune", "ff", "--gain", "2", "--tau", "30",
                                 "--dead-time", "45", "--disturbance", "1.5,20,60",
                                 "--input", "FT2")
    assert rc == 0, err
    assert "ff: {input: FT2, gain: -0.75, lead: 30, lag: 20, dead_time: 15}" in out
    rc, out, err = run_inprocess(capsys, "tune", "ff", "--gain", "2", "--tau", "30",
                                 "--dead-time", "45")
    assert rc == 2 and "ff needs --disturbance KD,TD,LD" in err
