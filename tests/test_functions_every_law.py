"""Every law (``runtime.laws.known_kinds()``) behind the loop functions that the function
tests cover for the FOPTD laws only (issue 18, "every law works behind each function"):
feedforward cancelling a measured load, the control gap holding the output and releasing it,
and a gain-schedule switch back down. Each law runs on its own model as the plant (the IFOPTD
laws SPSMC and MM99 on the integrating model of tests/test_ratio.py), in lockstep."""

from __future__ import annotations

import pytest

from drivers.quality import Quality
from runtime.block import LawSpec, LoopBlock, LoopConfig, Mode
from runtime.feedforward import FeedforwardConfig
from runtime.laws import known_kinds
from runtime.tuning import tune
from tests.test_gain_schedule import _block as scheduled_block
from tests.test_gain_schedule import _run as run_scheduled
from tests.test_ratio import LAWS, TS, Plant

GOOD = Quality.GOOD
KINDS = known_kinds()


def test_the_models_cover_every_known_kind():
    assert sorted(LAWS) == sorted(KINDS)


def _block(law: str, ff: FeedforwardConfig | None = None, gap: float = 0.0) -> LoopBlock:
    model = LAWS[law]
    cfg = LoopConfig("TIC1", op_low=0.0, op_high=100.0, initial_mode=Mode.AUTO,
                     initial_sp=20.0, initial_output=50.0, ff=ff, gap=gap)
    return LoopBlock(cfg, LawSpec(law, model, dict(tune(law, model).params)), TS)


def _closed(block: LoopBlock, plant: Plant, n: int, load: float = 0.0,
            pv: float | None = None) -> tuple[list[float], list[float]]:
    """``n`` executions: the disturbance input ``load`` (measured, and added to the plant's
    input, %) sampled by the block; the PV the plant's (or ``pv``); outputs and PVs."""
    ops, pvs = [], []
    for _ in range(n):
        block.ff_sample = (load, GOOD)
        y = plant.y if pv is None else pv
        op = block.execute(block.executions * TS, y, GOOD)
        plant.step(op + load)
        ops.append(op)
        pvs.append(y)
    return ops, pvs


# --------------------------------------------------------------------------- feedforward
def _load_iae(law: str, ff: FeedforwardConfig | None) -> tuple[float, list[float]]:
    b, plant = _block(law, ff=ff), Plant(LAWS[law])
    _closed(b, plant, 100)                                   # at rest: SP 20, OP 50
    ops, pvs = _closed(b, plant, 600, load=10.0)             # +10 % at the valve, 300 s
    return sum(abs(20.0 - y) for y in pvs) * TS, ops


@pytest.mark.parametrize("law", KINDS)
def test_every_law_cancels_a_measured_load_with_feedforward(law):
    """A load of +10 % entering at the valve, measured: with the ideal feedforward (gain -1,
    no dynamics) the term takes it off the output and the law's share stays put (it tracks
    the applied total minus the term), so the load IAE is at most half the loop's without
    feedforward, and the output settles at 40."""
    without, _ = _load_iae(law, None)
    with_ff, ops = _load_iae(law, FeedforwardConfig("d", gain=-1.0))
    assert without > 1.0, without
    assert with_ff <= 0.5 * without, (without, with_ff)
    assert ops[-1] == pytest.approx(40.0, abs=0.05)


# ----------------------------------------------------------------------------- the gap
@pytest.mark.parametrize("law", KINDS)
def test_every_law_holds_its_output_inside_the_gap(law):
    """A constant error of 0.8 inside a gap of 1 for 100 s: the output does not move; the
    same error without a gap moves it."""
    held, _ = _closed(_block(law, gap=1.0), Plant(LAWS[law]), 200, pv=19.2)
    assert set(held) == {50.0}
    moved, _ = _closed(_block(law), Plant(LAWS[law]), 200, pv=19.2)
    assert max(moved) - min(moved) > 1e-3


@pytest.mark.parametrize("law", KINDS)
def test_every_law_enters_and_leaves_the_gap_without_a_bump_and_settles(law):
    """SP step 20 -> 23 with a gap of 0.5 on the law's own plant: the loop leaves the gap
    (its first output within 2 % of the held one), brings the PV into the gap, holds the
    output there from the first execution inside (no step) and stays inside."""
    b, plant = _block(law, gap=0.5), Plant(LAWS[law])
    held, _ = _closed(b, plant, 40)
    assert b.in_gap and set(held) == {50.0}
    assert b.set_sp(23.0)[0]
    ops, pvs = _closed(b, plant, 1600)
    assert abs(ops[0] - held[-1]) < 2.0
    assert abs(pvs[-1] - 23.0) <= 0.5 and b.in_gap
    entered = max(k for k, y in enumerate(pvs) if abs(23.0 - y) > 0.5) + 1
    assert set(ops[entered + 1:]) == {ops[entered]}           # held from the entry on


# ----------------------------------------------------------------------- gain schedule
@pytest.mark.parametrize("law", KINDS)
def test_every_law_switches_back_down_without_a_bump(law):
    """At a steady state the scheduling signal goes into the high range and back: each switch
    leaves the output where it was (the previous set's output, 1e-6), the first set is
    in service again, and an SP step after it is answered as by a loop that never left the
    first set (its PV within 0.01 of that loop's at the end: the law's state re-initialized
    at the switch is its steady state; set 0's gain is 1.5 x the plant's, hence not the SP
    for every law)."""
    b, plant = scheduled_block(law), Plant(LAWS[law])
    before = run_scheduled(b, plant, 40, s=5.0)
    up = run_scheduled(b, plant, 40, s=12.0)
    assert b.schedule.active == 1
    down = run_scheduled(b, plant, 5, s=5.0)
    assert b.schedule.active == 0 and b.law is b.schedule.laws[0] and b.schedule.switches == 2
    assert max(abs(x - before[-1]) for x in up + down) < 1e-6
    ref, ref_plant = scheduled_block(law), Plant(LAWS[law])
    run_scheduled(ref, ref_plant, 85, s=5.0)
    assert ref.schedule.switches == 0
    for blk in (b, ref):
        assert blk.set_sp(22.0)[0]
    run_scheduled(b, plant, 1200, s=5.0)
    run_scheduled(ref, ref_plant, 1200, s=5.0)
    assert abs(plant.y - 20.0) > 1.0
    assert plant.y == pytest.approx(ref_plant.y, abs=0.01)
