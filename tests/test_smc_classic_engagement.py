"""Issue 18: classical SMC re-initialized (engagement, MANUAL->AUTO, a feedforward change) with
an error its boundary layer cannot express. Its first output is the one before, and then it
moves by about 0.25 % of OP a scan while the transfer bias decays. Why no state of the law can
take the difference (docs/baselines-smc-mm99.md, 'Re-initialized with an error').

``U = X/K + u_op + c_dx dX/dt + c_e e + KD S/(|S|+delta)``. At rest ``dX/dt = 0`` (and the
rule's ``lam1`` makes ``c_dx = 0``), so for ``U = u`` the sliding term must carry
``-c_e e``. When ``|c_e e| >= KD`` no integral can (``|KD S/(|S|+delta)| < KD``). The
operating point ``u_op`` could, but it is kept until ``reset``: the error at the transfer
would become a permanent offset. The base's transfer bias carries the rest and ramps out with
``bumpless_time``. The output then moves to what the law asks for that error."""

from __future__ import annotations

import pytest

from runtime.laws import create_law
from runtime.laws.base import sat, tracking_s
from runtime.laws.smc_classic import ClassicSMC
from runtime.models import FOPTD
from runtime.tuning import tune
from sim_plant.plants import lags
from tests.closed_loop import simulate
from tests.online.lockstep import Lockstep, largest_move
from tests.online.plant import edit, write
from tests.online.test_functions_ff import FF, NEW_FF

TS = 0.2
MODEL = FOPTD(1.0, 5.0, 2.0)             # the feedforward example's loop (test_functions_ff)
PLANT = lags(1.0, [5.0], 2.0)
PARAMS = dict(tune("smc", MODEL).params)  # lam1 0.7, lam0 0.1225, KD 1.023, delta 0.766


def _law(cls=ClassicSMC):
    return cls(MODEL, TS, **PARAMS)


class OperatingPointTakesIt(ClassicSMC):
    """The alternative: the operating point absorbs the whole difference, ``S = 0``."""

    def _initialize(self, sp, pv, u):
        e = sp - pv
        self._xf = pv
        self._integral = -self.lam1 * e / self.lam0 - e * self.ts
        self._u_op = u - pv * self._inv_k - self._c_e * e
        return u


class LimitedResetTakesIt(ClassicSMC):
    """The alternative: the sliding variable at ``tracking_s``'s bound on the needed side."""

    def _initialize(self, sp, pv, u):
        e = sp - pv
        self._xf = pv
        self._u_op = u - pv * self._inv_k
        pre = pv * self._inv_k + self._u_op + self._c_e * e
        s = tracking_s((u - pre) / self.kd, self.delta, 0.0)
        self._integral = (self._sgn * s - self.lam1 * e) / self.lam0 - e * self.ts
        return pre + self.kd * sat(s, self.delta)


def test_what_the_boundary_layer_cannot_carry_becomes_the_transfer_bias():
    """At the feedforward example's state before the change (SP 50, PV 53.27, the law's share
    53.27 after it), ``c_e e`` = -4.01 against ``KD`` = 1.02: the bias is ``-c_e e`` exactly,
    the first output is ``u``. With ``|c_e e| < KD`` (PV 50.5) there is no bias."""
    law = _law()
    assert law._c_dx == 0.0                     # the derivative state cannot carry it either
    e = 50.0 - 53.27
    assert abs(law._c_e * e) > law.kd
    law.initialize(50.0, 53.27, 53.27)
    assert law.transfer_bias == pytest.approx(-law._c_e * e, rel=1e-12)
    assert law.update(50.0, 53.27) == pytest.approx(53.27, abs=1e-9)
    law.initialize(50.0, 50.5, 50.5)
    assert abs(law._c_e * 0.5) < law.kd and law.transfer_bias == 0.0
    assert law.update(50.0, 50.5) == pytest.approx(50.5, abs=1e-9)


def test_engaged_at_rest_on_its_set_point_the_output_stays_put():
    """MANUAL->AUTO at PV = SP on a plant at rest: no bias, and the output over the following
    250 scans is the engagement output (to 1e-9), not only the first."""
    law = _law()
    law.initialize(0.0, 0.0, 0.0)
    _, _, u = simulate(law, PLANT, TS, 50.0, lambda t: 0.0)
    assert law.transfer_bias == 0.0 and max(abs(v) for v in u) < 1e-9


def test_a_consistent_initialization_would_hold_the_error_as_an_offset():
    """Engaged on a plant at rest at 0 with SP 5 (``c_e e`` = 6.13, KD 1.02). The law: first
    output 0, steps at most 0.381 % a scan (the bias ramping out plus the sliding term), PV
    at the SP within 0.01 from 100 s. The operating point taking the difference: no bias and
    small steps, but PV held at 0.83 to 300 s (the SP error frozen into ``u_op``). The limited
    reset's bound takes only ``KD/2``: the bias is -5.61 instead of -6.13."""
    t, y, u = {}, {}, {}
    bias = {}
    for cls in (ClassicSMC, OperatingPointTakesIt, LimitedResetTakesIt):
        law = _law(cls)
        law.initialize(5.0, 0.0, 0.0)
        bias[cls] = law.transfer_bias
        t[cls], y[cls], u[cls] = simulate(law, PLANT, TS, 300.0, lambda t: 5.0)
    law = _law()
    assert bias[ClassicSMC] == pytest.approx(-law._c_e * 5.0, rel=1e-12)
    assert u[ClassicSMC][0] == pytest.approx(0.0, abs=1e-9)
    assert max(abs(b - a) for a, b in zip(u[ClassicSMC], u[ClassicSMC][1:])) < 0.4
    assert all(abs(v - 5.0) < 0.01 for tv, v in zip(t[ClassicSMC], y[ClassicSMC]) if tv >= 100.0)
    assert bias[OperatingPointTakesIt] == 0.0
    assert y[OperatingPointTakesIt][-1] == pytest.approx(0.83, abs=0.01)
    assert bias[LimitedResetTakesIt] == pytest.approx(bias[ClassicSMC] + law.kd / 2, rel=1e-9)


def test_after_a_feedforward_change_the_ramp_out_takes_the_loop_to_its_set_point(tmp_path):
    """The feedforward example with classical SMC: the load (10 %) exceeds KD, so before the
    change PV holds 53.27 with SP 50 (the law's documented limitation). The new feedforward
    (gain -1) cancels the load; at the change the first output is the one before, the bias is
    4.01 (it decays as each sample closes: the scan's own sample is still open, as the block
    leaves an unlimited sample), and the output then moves at most 0.254 % a scan
    (measured). It is the law acting on the error its boundary layer could not remove:
    PV at the SP 50 within 0.01 by 150 s after the change."""
    s = Lockstep(write(tmp_path, edit(FF, law="law: smc")))
    try:
        s.run(60.0)
        b = s.rt.blocks["TIC1"]
        assert b.pv == pytest.approx(53.27, abs=0.01)
        ans = s.reload(write(tmp_path, edit(edit(FF, law="law: smc"), ff=NEW_FF), "b.yaml"))
        assert ans["applied"], ans
        assert b.law.transfer_bias == pytest.approx(4.011, abs=0.01)
        s.run(150.0)
        t, op = s.ops("TIC1")
        i = t.index(ans["scan_time"])
        assert abs(op[i] - op[i - 1]) < 1e-3
        assert largest_move(t, op, t[i], t[i] + 20.0) < 0.26
        assert b.pv == pytest.approx(50.0, abs=0.01) and b.law.transfer_bias < 1e-9
    finally:
        s.close()
