"""Anti-windup with a control gap (issue 18, "anti-windup of the saturated path" for the gap):
a loop held at its output limit by an SP it cannot reach, then given a reachable SP, leaves
the limit at once, enters the gap and holds there; the laws on a self-regulating model (an
integrating plant has no unreachable SP: its own tests are tests/test_override_handback_smc.py
and tests/test_ratio.py)."""

from __future__ import annotations

import pytest

from runtime.laws import known_kinds
from tests.test_functions_every_law import LAWS, Plant, _block, _closed

SELF_REGULATING = [k for k in known_kinds() if LAWS[k].kind == "foptd"]


@pytest.mark.parametrize("law", SELF_REGULATING)
def test_no_windup_at_the_limit_with_a_gap(law):
    """Gap 0.5, SP 90 (OP 100 gives PV 60 at most) for 400 s: the output ends at 100 (TDSMC
    gets there slowest, after about 300 s). SP 25
    then: the output leaves the limit within 5 s (the law tracked the applied output), the
    PV gets into the gap and the output is held there."""
    b, plant = _block(law, gap=0.5), Plant(LAWS[law])
    _closed(b, plant, 40)
    assert b.set_sp(90.0)[0]
    sat, _ = _closed(b, plant, 800)
    assert set(sat[-100:]) == {100.0} and b.limited
    assert b.set_sp(25.0)[0]
    ops, pvs = _closed(b, plant, 1200)
    assert min(ops[:10]) < 99.0, ops[:10]
    assert abs(pvs[-1] - 25.0) <= 0.5 and b.in_gap
    assert set(ops[-100:]) == {ops[-1]}
