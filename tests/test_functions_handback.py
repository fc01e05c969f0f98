"""Hand-back of the split-range loop after its bad-PV fallback (issue 18, "bumpless
hand-back" for split range; MANUAL -> AUTO is in tests/test_split_range.py): with
``bad_pv_action: safe`` and ``auto_return``, the loop goes to its safe output (both outputs
shut) while the sensor is bad and, once it is good again, returns to automatic from there:
the first automatic scan writes the safe outputs' values, and the loop then brings the PV
back to the SP over the split (every law but MM99, which swings on this plant after any
upset). The running executive in lockstep, on the heat/cool plant of
tests/test_split_range.py, every law."""

from __future__ import annotations

import pytest

from runtime.clock import VirtualClock
from runtime.config import load_config
from runtime.config.build import build
from runtime.laws import known_kinds
from runtime.scenario_format import ScenarioEvent
from tests.test_split_range import _config


SMC_OFFSET = pytest.mark.xfail(strict=True, reason=(
    "defect found (runtime/laws/smc_classic.py, not fixed): initialize(sp, pv, u) takes the "
    "return point (PV 46.5, OP 50, the plant not at rest) as the operating point, so the "
    "integral must carry the 13 % of output the load needs, more than KD: the PV stays at "
    "36.25 with SP 50 for good, no alarm (the 'load beyond KD' limitation, reached by a "
    "hand-back instead of a load)"))
KINDS = [pytest.param(k, marks=SMC_OFFSET) if k == "smc" else k for k in known_kinds()]


@pytest.mark.parametrize("law", KINDS)
def test_the_split_loop_returns_from_its_safe_output_without_a_bump(tmp_path, law):
    kind = "ifoptd" if law in ("spsmc", "mm99") else "foptd"
    path = _config(tmp_path, law, kind=kind)
    text = open(path).read().replace("    safe_output: 50.0", "    safe_output: 50.0\n"
                                     "    bad_pv_action: safe\n    auto_return: 2.0")
    open(path, "w").write(text)
    rt = build(load_config(path), clock=VirtualClock(), use_retain=False,
               use_config_trend=False, use_journal=False)
    rt.devices["plant"].schedule([ScenarioEvent(0, 30.0, "fault", "t", "nan", domain="sensor",
                                                duration=5.0)])
    ex, block = rt.executive, rt.blocks["TIC"]
    rows = []
    ex.add_housekeeping(lambda ex, t: rows.append((t, block.op, block.fallback_state,
                                                   ex.outputs["cool"], ex.outputs["heat"])))
    ex.run(duration=29.0, report=False)
    assert block.fallback_state == "" and ex.outputs["heat"] > 20.0
    ex.run(duration=5.0, report=False)
    assert block.op == 50.0 and block.fallback_state == "safe"
    assert (ex.outputs["cool"], ex.outputs["heat"]) == (0.0, 0.0)
    ex.run(duration=30.0, report=False)
    assert block.fallback_state == "" and "fallback" not in block.alarms.active
    returned = next(k for k, r in enumerate(rows) if r[0] > 34.0 and r[2] == "")
    t, op, _, cool, heat = rows[returned]
    assert op == pytest.approx(50.0, abs=1e-6), rows[returned - 2:returned + 2]
    assert cool == pytest.approx(0.0, abs=1e-5) and heat == pytest.approx(0.0, abs=1e-5)
    if law == "mm99":
        # MM99 with its default Tr = L/10 swings on this IFOPTD plant after any upset, an SP
        # step as well, with no fallback (its cause: tests/test_override_handback_predictors.py
        # ::test_mm99_on_the_examples_ifoptd_models_is_unstable_alone_with_its_default_tr)
        return
    ex.run(duration=1500.0, report=False)
    assert block.pv == pytest.approx(50.0, abs=0.2)
    assert ex.outputs["heat"] > 20.0 and ex.outputs["cool"] == 0.0
