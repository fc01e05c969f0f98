"""Bad input at the control gap (issue 18, "bad-input behaviour" for the gap; the other
functions' cases are in their own test files): a bad PV inside the gap takes the loop's
bad-PV action with its alarms, and its return inside the gap holds the output without a bump;
a gap of NaN is refused with the loop's name."""

from __future__ import annotations

import math

import pytest

from drivers.quality import Quality
from runtime.block import BadPVAction, LawSpec, LoopBlock, LoopConfig, Mode
from runtime.laws import known_kinds
from runtime.tuning import tune
from tests.test_ratio import LAWS, TS

GOOD, BAD = Quality.GOOD, Quality.BAD


def _block(law: str, **kw) -> LoopBlock:
    model = LAWS[law]
    cfg = LoopConfig("TIC1", op_low=0.0, op_high=100.0, initial_mode=Mode.AUTO,
                     initial_sp=20.0, initial_output=50.0, gap=1.0, **kw)
    return LoopBlock(cfg, LawSpec(law, model, dict(tune(law, model).params)), TS)


def _run(b: LoopBlock, n: int, pv: float, q: Quality = GOOD) -> list[float]:
    return [b.execute(b.executions * TS, pv, q) for _ in range(n)]


@pytest.mark.parametrize("law", known_kinds())
def test_a_bad_pv_inside_the_gap_holds_with_alarms_and_its_return_does_not_bump(law):
    """bad_pv_action hold, auto_return 2 s: inside the gap (PV 19.5), then the PV NaN/BAD for
    5 s: the output is held with bad_pv and fallback active and the gap flag off (not a
    gap hold); the PV back inside the gap: after auto_return the loop is in the gap again at
    the same output, and a PV leaving the gap is answered from there."""
    b = _block(law, bad_pv_action=BadPVAction.HOLD, auto_return=2.0)
    inside = _run(b, 20, 19.5)
    assert b.in_gap and set(inside) == {50.0}
    bad = _run(b, 10, math.nan, BAD)
    assert set(bad) == {50.0} and not b.in_gap
    assert {"bad_pv", "fallback"} <= set(b.alarms.active)
    back = _run(b, 20, 19.5)
    assert set(back) == {50.0}
    assert b.fallback is None and b.in_gap and "fallback" not in b.alarms.active
    out = _run(b, 40, 17.0)                                  # 3 below SP: control again
    assert not b.in_gap and abs(out[0] - 50.0) < 2.0 and out[-1] > 50.0 + 1e-3


def test_a_bad_pv_inside_the_gap_with_the_safe_action_goes_to_the_safe_output():
    b = _block("pid", bad_pv_action=BadPVAction.SAFE, safe_output=10.0)
    _run(b, 20, 19.5)
    assert _run(b, 3, math.nan, BAD) == [10.0] * 3 and not b.in_gap
    assert "fallback" in b.alarms.active


def test_a_gap_that_is_not_a_number_is_refused():
    with pytest.raises(ValueError, match="loop x: gap must be >= 0, got nan"):
        LoopConfig("x", gap=math.nan)
