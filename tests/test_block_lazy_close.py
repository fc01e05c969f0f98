"""The loop block closes a law's sample with ``track`` only when it must (issue 17).

An unlimited sample stays open and the next ``update`` closes it with the requested output;
a limited sample, a sample without ``update`` (MANUAL, hold, gap, tracking) and a law put out
of service are closed at once. Asserted through the laws' states, bit for bit (``float.hex``),
against laws driven by hand with the eager protocol (``update`` then ``track`` every sample).
"""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import pytest

from drivers.quality import Quality
from runtime.block import LawSpec, LoopBlock, LoopConfig, Mode
from runtime.laws import LAWS, law_class
from runtime.models import FOPTD, IFOPTD
from runtime.tuning import tune

TS = 0.1


def _spec(kind: str) -> LawSpec:
    model = FOPTD(1.0, 1.3, 5.68) if "foptd" in law_class(kind).model_kinds \
        else IFOPTD(1.0, 1.28, 20.64)
    return LawSpec(kind, model, dict(tune(kind, model).params))


def _state(obj, seen=None):
    """Every number reachable from ``obj`` (attributes, slots, containers) as plain data,
    floats as ``float.hex``: two equal results mean bit-identical states."""
    seen = set() if seen is None else seen
    if isinstance(obj, float):
        return obj.hex()
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    if isinstance(obj, (list, tuple)):
        return [_state(x, seen) for x in obj]
    if isinstance(obj, dict):
        return {k: _state(v, seen) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if callable(obj) or id(obj) in seen:
        return type(obj).__name__
    seen.add(id(obj))
    attrs = dict(getattr(obj, "__dict__", {}))
    for cls in type(obj).__mro__:
        for name in getattr(cls, "__slots__", ()):
            if name not in ("__dict__", "__weakref__") and hasattr(obj, name):
                attrs[name] = getattr(obj, name)
    if not attrs:
        return repr(obj)
    return {k: _state(v, seen) for k, v in sorted(attrs.items())}


def _closed_state(law):
    """The state of ``law`` once a sample it left open is closed (on a copy: the law itself is
    left as it is, its sample closed later by the block)."""
    twin = copy.deepcopy(law)
    twin.close()
    return _state(twin)


class _Plant:
    """First-order lag, gain 1, time constant 1.3 s (an integrator for IFOPTD laws)."""

    def __init__(self, integrating: bool):
        self.y = 0.0
        self.integrating = integrating

    def step(self, u: float) -> float:
        if self.integrating:
            self.y += TS * u
        else:
            self.y += (u - self.y) * (TS / 1.3)
        return self.y


def _block(spec: LawSpec, **kw) -> LoopBlock:
    c = dict(name="lic1", initial_mode="auto", initial_sp=1.0, op_low=-5.0, op_high=5.0)
    c.update(kw)
    return LoopBlock(LoopConfig(**c), spec, TS)


KINDS = sorted(LAWS)


@pytest.mark.parametrize("kind", KINDS)
def test_an_unlimited_sample_is_closed_as_the_law_alone_closes_it(kind):
    """No limit reached: the block's law goes through the same states, bit for bit, as the
    same law used on its own with ``update`` alone (and as one tracked with each request)."""
    spec = _spec(kind)
    b = _block(spec, op_low=-1e9, op_high=1e9)
    alone, tracked = spec.build(TS), spec.build(TS)
    plant = _Plant(spec.model.integrating)
    pv = 0.0
    for k in range(300):
        op = b.execute(k * TS, pv, Quality.GOOD)
        if k == 0:                       # the block starts the law from its initial output
            alone.initialize(1.0, pv, 0.0)
            tracked.initialize(1.0, pv, 0.0)
        u = alone.update(1.0, pv)
        tracked.track(tracked.update(1.0, pv))
        assert op.hex() == u.hex() and not b.limited
        assert _closed_state(b.law) == _closed_state(alone) == _state(tracked)
        pv = plant.step(op)


def _limited_run(spec: LawSpec, op_high: float):
    """A block whose output is held at ``op_high`` at times, and a law driven by hand with the
    eager protocol and the same limit; yields after each execution."""
    b = _block(spec, op_high=op_high, initial_sp=0.0)
    law = spec.build(TS)
    plant = _Plant(spec.model.integrating)
    pv = 0.0
    for k in range(400):
        sp = 0.0 if k < 20 else 1.0
        b.set_sp(sp)
        op = b.execute(k * TS, pv, Quality.GOOD)
        if k == 0:
            law.initialize(sp, pv, 0.0)
        pre = copy.deepcopy(law)
        applied = min(op_high, max(-5.0, law.update(sp, pv)))
        law.track(applied)
        assert op.hex() == applied.hex()
        yield b, law, pre, sp, pv
        pv = plant.step(op)


@pytest.mark.parametrize("kind", KINDS)
def test_a_limited_sample_is_tracked_with_the_applied_output(kind):
    """Held at the output limit: the block's law is re-balanced with the applied output, as
    ``track(applied)`` does; closing with the request instead would leave another state."""
    spec = _spec(kind)
    limited = 0
    unlimited = 0
    for b, law, _pre, _sp, _pv in _limited_run(spec, 0.05 if spec.model.integrating else 0.6):
        assert _closed_state(b.law) == _state(law)
        limited += b.limited
        unlimited += not b.limited
    assert limited > 10 and unlimited > 10


def test_a_limited_sample_differs_from_one_closed_with_its_request():
    """What the test above tells apart: for a law with an integrator, tracking the limited
    output and closing the sample with its request leave different states."""
    spec = _spec("spsmc")
    for b, law, pre, sp, pv in _limited_run(spec, op_high=0.05):
        if b.limited:
            break
    closed_as_requested = pre
    closed_as_requested.update(sp, pv)
    closed_as_requested.close()
    assert _closed_state(b.law) == _state(law) != _state(closed_as_requested)


@pytest.mark.parametrize("kind", ["spsmc", "imsmc", "pid", "mm99"])
def test_samples_without_update_close_the_open_one_first(kind):
    """AUTO (an unlimited sample left open) -> MANUAL -> AUTO, a bad PV held (then the auto
    return), a tuning change, new OP limits that clamp the output: after every execution the
    law's state equals that of the same block whose law's sample is closed at once each
    execution (the eager protocol); so does the state of the law taken out of service."""
    spec = _spec(kind)
    b = _block(spec, op_low=-1e9, op_high=1e9, bad_pv_action="hold", auto_return=0.5)
    eager = _block(spec, op_low=-1e9, op_high=1e9, bad_pv_action="hold", auto_return=0.5)
    plant = _Plant(spec.model.integrating)
    pv = 0.0
    limited = 0
    tuned = {k: v * 1.1 if isinstance(v, float) and k not in ("error_reading",) else v
             for k, v in spec.tuning.items()}
    for k in range(400):
        if k == 250:
            out_of_service = b.law, eager.law
        high = b.op - 0.01 * abs(b.op) - 1e-3
        for blk in (b, eager):
            if k == 100:
                assert blk.set_mode(Mode.MANUAL)[0]
                assert blk.set_output(0.2)[0]
            if k == 130:
                assert blk.set_mode(Mode.AUTO)[0]
            if k == 250:
                assert blk.set_tuning(tuned)[0]
            if k == 300:        # new OP limits clamp the output: the law re-initialized
                assert blk.reconfigure(replace(blk.config, op_high=high,
                                               initial_output=high - 1.0))
        if k == 250:            # the law taken out of service has its last sample closed
            assert _state(out_of_service[0]) == _state(out_of_service[1])
        bad = 200 <= k < 205
        q = Quality.BAD if bad else Quality.GOOD
        op = b.execute(k * TS, math.nan if bad else pv, q)
        assert eager.execute(k * TS, math.nan if bad else pv, q).hex() == op.hex()
        eager.law.close()                 # what the block did before: every sample closed
        assert _closed_state(b.law) == _state(eager.law), k
        pv = plant.step(op)
        limited += b.limited
    assert b.mode is Mode.AUTO and b.law_spec.tuning == tuned and limited > 0
