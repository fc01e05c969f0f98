"""The loop block (:class:`runtime.block.LoopBlock`) under any input: random sequences of PV
values (finite, NaN, infinities, huge) and qualities, cascade set points and qualities,
output tracking, watchdog trips, and operator commands with values of any type, for every law
of the registry.

Properties, checked after every step:

* the output is finite and inside ``[op_low, op_high]``; while a ``safe`` fallback holds in
  AUTO/CASCADE (no tracking, no watchdog trip) it is ``safe_output``;
* a command returns ``(ok, message)`` with a non-empty message and never raises; a refused
  command changes nothing the operator set (set point target, manual output, mode, law);
* the mode is a :class:`~runtime.block.Mode`, the set point target inside the set-point limits;
* ``status()`` and ``retained()`` can be taken at any time.
"""

from __future__ import annotations

import logging
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.quality import Quality
from runtime.block import BadPVAction, LawSpec, LoopBlock, LoopConfig, Mode
from runtime.laws import LAWS, law_class
from runtime.models import FOPTD, IFOPTD
from runtime.tuning import tune
from tests.properties import bounded
from tests.properties.strategies import ANY_FLOAT, weighted


def law_specs() -> dict[str, LawSpec]:
    """Every registered law with a tuning rule on a model it accepts (the paper's cases 4.1
    and 4.3, also reverse acting), tuned by its own rule (:func:`runtime.tuning.tune`); a law
    without a rule has no tuning to start from and is left out."""
    out = {}
    for kind in LAWS:
        cls = law_class(kind)
        if cls.tuner is None:
            continue
        kinds = cls.model_kinds
        for sign in (1.0, -1.0):
            model = FOPTD(sign, 1.3, 5.68) if "foptd" in kinds else IFOPTD(sign, 1.28, 20.64)
            out[f"{kind}{'+' if sign > 0 else '-'}"] = LawSpec(kind, model,
                                                              dict(tune(kind, model).params))
    return out


LAW_SPECS = law_specs()


@pytest.fixture(autouse=True, scope="module")
def quiet_alarms():
    """Alarm transitions are logged as warnings; thousands of them here say nothing."""
    log = logging.getLogger("runtime.alarms")
    level = log.level
    log.setLevel(logging.ERROR)
    yield
    log.setLevel(level)


PLAUSIBLE = st.floats(-5.0, 5.0)
EXTREME = st.sampled_from([math.nan, math.inf, -math.inf, 10**400, -10**400, 1e308, -1e308,
                           5e-324, 0, 0.0, -1.0])
"""Numbers at and beyond the edges (NaN, infinities, integers no float holds, the float
extremes, zero, negative)."""
PV = weighted((2, PLAUSIBLE), (1, ANY_FLOAT),
              (1, st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324])))
QUALITY = st.sampled_from(list(Quality))
ANY_VALUE = st.one_of(
    ANY_FLOAT, PLAUSIBLE, st.integers(-2**80, 2**80), EXTREME, st.booleans(), st.none(),
    st.text(max_size=6), st.sampled_from(["1.5", "nan", "inf", "-1e400", "", "auto"]),
    st.lists(PLAUSIBLE, max_size=2), st.dictionaries(st.text(max_size=3), PLAUSIBLE, max_size=2),
)
"""Any command value: numbers of every kind, and what is not a number."""
MODE_VALUE = weighted((2, st.sampled_from(["manual", "auto", "cascade", Mode.AUTO,
                                           Mode.MANUAL, Mode.CASCADE])),
                      (1, st.sampled_from(["AUTO", "Manual", "", "auto "])), (1, ANY_VALUE))
COMMAND_VALUE = weighted((1, PLAUSIBLE), (1, EXTREME), (1, ANY_VALUE))


def tuning_values(spec: LawSpec):
    """Tuning changes: the law's own keys (and an unknown one) with plausible, extreme or any
    values; and values that are not a mapping."""
    keys = st.sampled_from([*spec.tuning, "zz_unknown"])
    values = weighted((1, st.floats(0.01, 10.0)), (1, EXTREME), (1, ANY_VALUE))
    return weighted((3, st.dictionaries(keys, values, min_size=1, max_size=3)), (1, ANY_VALUE))


def model_values(spec: LawSpec):
    """Models for ``set_model``: plausible ones of the law's model kind (which the law may
    still refuse), and any."""
    plausible = st.fixed_dictionaries({"kind": st.just(spec.model.kind),
                                       "gain": st.sampled_from([1.0, -0.5, 2.0]),
                                       "tau": st.floats(0.5, 5.0),
                                       "dead_time": st.floats(0.0, 20.0)})
    number = weighted((1, PLAUSIBLE), (1, EXTREME), (1, ANY_VALUE))
    anything = st.fixed_dictionaries({"kind": st.sampled_from(["foptd", "ifoptd", "x"]),
                                      "gain": number, "tau": number, "dead_time": number})
    return weighted((2, plausible), (2, anything), (1, ANY_VALUE))


@st.composite
def loop_configs(draw) -> LoopConfig:
    lo = draw(st.one_of(st.just(-math.inf), st.floats(-100.0, 0.0)))
    hi = draw(st.one_of(st.just(math.inf), st.floats(0.5, 100.0)))
    sp_lo = draw(st.one_of(st.just(-math.inf), st.floats(-10.0, 0.0)))
    sp_hi = draw(st.one_of(st.just(math.inf), st.floats(0.0, 10.0)))
    inside = st.floats(max(lo, -50.0), min(hi, 50.0))
    action = draw(st.sampled_from(list(BadPVAction)))
    safe = draw(inside) if action is BadPVAction.SAFE else draw(st.one_of(st.none(), inside))
    return LoopConfig(
        "tic1", op_low=lo, op_high=hi,
        op_rate=draw(st.one_of(st.none(), st.floats(0.01, 10.0))),
        sp_low=sp_lo, sp_high=sp_hi,
        sp_ramp=draw(st.one_of(st.none(), st.floats(0.01, 10.0))),
        pv_filter=draw(st.sampled_from([0.0, 0.5, 5.0])),
        bad_pv_action=action, safe_output=safe,
        auto_return=draw(st.sampled_from([None, 0.0, 1.0])),
        startup_grace=draw(st.sampled_from([0.0, 0.3, 2.0])),
        sp_track_pv_in_manual=draw(st.booleans()),
        initial_mode=draw(st.sampled_from([Mode.AUTO, Mode.AUTO, Mode.MANUAL, Mode.CASCADE])),
        initial_sp=draw(st.floats(max(sp_lo, -10.0), min(sp_hi, 10.0))),
        initial_output=draw(inside),
    )


GOOD_PV = st.tuples(PLAUSIBLE, st.just(Quality.GOOD))
ANY_PV = st.tuples(PV, QUALITY)
#: what a step does, weighted: mostly executions with a plausible GOOD PV, so that the law runs
STEPS = (["execute"] * 8 + ["execute_any"] * 3
         + ["set_mode", "set_mode", "set_sp", "set_output", "set_tuning", "set_model",
            "acknowledge", "trip_watchdog"])


def draw_step(data, spec: LawSpec) -> tuple:
    what = data.draw(STEP)
    if what in ("execute", "execute_any"):
        pv, quality = data.draw(GOOD_PV if what == "execute" else ANY_PV)
        cascade = data.draw(weighted((2, st.tuples(PLAUSIBLE, st.just(Quality.GOOD))),
                                     (1, ANY_PV), (1, st.tuples(st.none(), QUALITY))))
        tracking = data.draw(weighted((3, st.none()), (1, PV)))
        return ("execute", pv, quality, *cascade, tracking)
    if what == "set_mode":
        return what, data.draw(MODE_VALUE), data.draw(st.booleans())
    if what in ("set_sp", "set_output"):
        return what, data.draw(COMMAND_VALUE)
    if what == "set_tuning":
        return what, data.draw(tuning_values(spec))
    if what == "set_model":
        model = data.draw(model_values(spec))
        tuning = data.draw(weighted((1, st.just(spec.tuning)), (1, tuning_values(spec))))
        return what, model, tuning
    if what == "acknowledge":
        return what, data.draw(st.sampled_from([None, "bad_pv", "watchdog", "x"]))
    return (what,)


STEP = st.sampled_from(STEPS)


def operator_state(b: LoopBlock):
    return (b.sp_target, b.manual_op, b.mode, b.law, b.law_spec)


def check(b: LoopBlock, op: float | None = None) -> None:
    c = b.config
    assert isinstance(b.mode, Mode)
    assert c.sp_low <= b.sp_target <= c.sp_high and math.isfinite(b.sp_target)
    assert math.isfinite(b.op) and c.op_low <= b.op <= c.op_high, b.op
    assert math.isfinite(b.manual_op) and c.op_low <= b.manual_op <= c.op_high, b.manual_op
    if op is not None:
        assert op == b.op
        if (b.fallback is BadPVAction.SAFE and b.mode is not Mode.MANUAL
                and not b.watchdog_tripped and b.tracking is None):
            assert op == c.safe_output
    s = b.status()
    assert s["mode"] in {m.value for m in Mode}
    b.retained()


@bounded(100)
@given(name=st.sampled_from(sorted(LAW_SPECS)), config=loop_configs(),
       period=st.sampled_from([0.05, 0.1, 1.0]), data=st.data())
def test_any_input_sequence_keeps_the_output_finite_and_inside_its_limits(name, config, period,
                                                                         data):
    spec = LAW_SPECS[name]
    b = LoopBlock(config, spec, period)
    check(b)
    t = 0.0
    for _ in range(data.draw(st.integers(10, 60))):
        what, *args = draw_step(data, spec)
        if what == "execute":
            pv, quality, csp, cquality, tracking = args
            b.tracking = tracking
            t += period
            check(b, b.execute(t, pv, quality, csp, cquality))
            continue
        if what == "trip_watchdog":
            b.trip_watchdog(t)
            check(b)
            continue
        before = operator_state(b)
        result = getattr(b, what)(*args)
        assert isinstance(result, tuple) and len(result) == 2, result
        ok, message = result
        assert isinstance(ok, bool) and isinstance(message, str) and message, result
        if not ok and what != "acknowledge":
            assert operator_state(b) == before, (what, args, message)
        check(b)
