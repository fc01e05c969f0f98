"""The control gap (``loops.NAME.gap``, issue 18): inside ``|SP - PV| <= gap`` the law's share
is held and nothing integrates; leaving the gap resumes bumplessly; a feedforward term still
acts inside it; the configuration refuses a negative gap at its line and changes it online."""

from __future__ import annotations

import math

import pytest

from drivers.quality import Quality
from runtime.block import LawSpec, LoopBlock, LoopConfig, Mode
from runtime.feedforward import FeedforwardConfig
from runtime.models import FOPTD
from runtime.tuning import tune

TS = 0.5
MODEL = FOPTD(gain=1.0, tau=10.0, dead_time=5.0)
LAWS = ["imsmc", "tdsmc", "smc", "imc", "smith_pid", "pid"]


def _block(law="pid", gap=1.0, ff=None) -> LoopBlock:
    cfg = LoopConfig("tic1", op_low=0.0, op_high=100.0, initial_mode=Mode.AUTO, initial_sp=50.0,
                     initial_output=40.0, gap=gap, ff=ff)
    return LoopBlock(cfg, LawSpec(law, MODEL, dict(tune(law, MODEL).params)), TS)


def _run(b: LoopBlock, pvs, d: float = 0.0) -> list[float]:
    out = []
    for pv in pvs:
        b.ff_sample = (d, Quality.GOOD)
        out.append(b.execute(b.executions * TS, pv, Quality.GOOD))
    return out


@pytest.mark.parametrize("law", LAWS)
def test_inside_the_gap_the_output_does_not_creep(law):
    """A constant error of 0.8 inside a gap of 1: the output stays where it was for 100 s,
    with every law; the same error without a gap moves it."""
    held = _run(_block(law), [49.2] * 200)
    assert set(held) == {40.0}
    moved = _run(_block(law, gap=0.0), [49.2] * 200)
    assert max(moved) - min(moved) > 0.1


@pytest.mark.parametrize("law", LAWS)
def test_leaving_the_gap_resumes_without_a_bump(law):
    b = _block(law)
    inside = _run(b, [49.5] * 40)
    assert b.in_gap and b.status()["in_gap"]
    out = _run(b, [47.0] * 40)               # 3 below SP: control again
    assert not b.in_gap
    assert abs(out[0] - inside[-1]) < 2.0    # the law starts from the held output
    assert out[-1] > inside[-1] + 0.5        # and acts on the error


def test_a_feedforward_term_still_acts_inside_the_gap():
    b = _block(ff=FeedforwardConfig("d", gain=-1.0))
    base = _run(b, [49.5] * 20, d=0.0)
    after = _run(b, [49.5] * 5, d=6.0)
    assert b.in_gap and after[0] == pytest.approx(base[-1] - 6.0)
    assert set(after) == {after[0]}


def test_a_negative_gap_is_refused():
    with pytest.raises(ValueError, match="gap must be >= 0"):
        LoopConfig("x", gap=-1.0)
    with pytest.raises(ValueError, match="gap must be >= 0"):
        LoopConfig("x", gap=math.inf)


def test_the_gap_in_the_configuration(tmp_path, capsys):
    from runtime.online_change import classify
    from tests.config.cli import EXAMPLES, run_inprocess

    text = (EXAMPLES / "paper-4.1-imsmc.yaml").read_text().replace(
        "    pv: y\n", "    pv: y\n    gap: -0.5\n", 1)
    cfg = tmp_path / "gap.yaml"
    cfg.write_text(text)
    rc, out, err = run_inprocess(capsys, "validate", str(cfg))
    assert rc == 2 and "loops.tic1.gap: must be >= 0" in err
    assert classify(("loops", "tic1", "gap")) == (True, "loop")
