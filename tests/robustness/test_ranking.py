"""The ranking on constructed cells: the orderings and the stable ranges can fail."""

import pytest

from runtime.robustness.ranking import rank, stable_range


def cell(law, d, iae, stable=True, g=1.0, grid=True):
    return {"law": law, "gain": g, "tau": 1.0, "dead_time": d, "grid": grid, "stable": stable,
            "verdict": "converged" if stable else "growing", "iae_sp": iae, "iae_load": 0.0,
            "iae_total": iae, "overshoot_pct": 0.0, "settling_sp": 1.0, "settling_load": None,
            "tv_u": 1.0, "peak_output": 1.0}


CELLS = (
    # fast at nominal, unstable beyond +20 % dead time
    [cell("fast", 0.8, 12.0), cell("fast", 1.0, 10.0), cell("fast", 1.2, 15.0),
     cell("fast", 1.4, 99.0, stable=False), cell("fast", 1.6, 99.0, stable=False)]
    # slower, stable everywhere, within 2 x 10 up to 1.4
    + [cell("safe", 0.8, 14.0), cell("safe", 1.0, 14.0), cell("safe", 1.2, 16.0),
       cell("safe", 1.4, 19.0), cell("safe", 1.6, 25.0)]
    # stable everywhere but never within the bound
    + [cell("slow", d, 30.0) for d in (0.8, 1.0, 1.2, 1.4, 1.6)]
)


def test_orders_and_counts():
    r = rank(CELLS, ["fast", "safe", "slow"])
    assert r["reference_iae_total"] == 10.0 and r["acceptable_iae_total"] == 20.0
    assert r["nominal"] == ["fast", "safe", "slow"]
    assert r["robust"] == ["safe", "fast", "slow"]
    rows = {x["law"]: x for x in r["laws"]}
    assert (rows["safe"]["acceptable"], rows["safe"]["stable"]) == (4, 5)
    assert (rows["fast"]["acceptable"], rows["fast"]["stable"]) == (3, 3)
    assert (rows["slow"]["acceptable"], rows["slow"]["stable"]) == (0, 5)


def test_stable_range_along_an_axis():
    fast = [c for c in CELLS if c["law"] == "fast"]
    assert stable_range(fast, "dead_time") == {"low": 0.8, "high": 1.2, "unstable_below": None,
                                               "unstable_above": 1.4, "nominal_stable": True}
    assert stable_range(fast, "gain") is None          # no line through nominal on that axis


def test_an_unstable_nominal_ranks_last_and_the_bound_is_checked():
    cells = CELLS + [cell("bad", 1.0, 1.0, stable=False), cell("bad", 1.2, 1.0)]
    r = rank(cells, ["fast", "safe", "slow", "bad"])
    assert r["nominal"][-1] == "bad" and r["reference_iae_total"] == 10.0
    with pytest.raises(ValueError, match="bound must be >= 1"):
        rank(CELLS, ["fast"], bound=0.5)
