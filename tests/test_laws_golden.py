"""Every law's output sequence pinned to the last bit (issue 17: faster updates, same outputs).

Each case runs one law through a fixed scenario that visits every path of the update: set-point
steps, a load, outputs limited (``track`` with a different value: back-calculation), manual
mode (``track`` alone), ``initialize`` with a bias, ``update`` twice without a ``track`` (the
base class closes the sample), and ``reset``. The outputs and transfer biases are compared as
``float.hex`` strings with ``tests/laws_golden.json``, generated from the code before the
hot-path work of issue 17: a change of one ulp in any output fails.

Regenerate (only for an intended change of a law's arithmetic, said in the commit)::

    python -m tests.test_laws_golden --write
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

from runtime.laws import create_law
from runtime.models import FOPTD, IFOPTD

GOLDEN = Path(__file__).with_name("laws_golden.json")
TS = 0.1

F1 = ("foptd", 1.0, 1.3, 5.68)       # Table 1's model: fractional dead time (56.8 samples)
F2 = ("foptd", -2.0, 3.0, 0.5)       # reverse acting, whole samples (5)
F0 = ("foptd", 1.5, 2.0, 0.0)        # no dead time
I1 = ("ifoptd", 1.0, 1.28, 20.64)    # Table 3's model, fractional dead time
I2 = ("ifoptd", -0.5, 2.0, 1.0)      # reverse acting, whole samples

IMSMC = dict(lam=0.10, kd=0.90, delta=0.69)
TDSMC = dict(ks=1.07, kd=0.145, delta=0.695)
SPSMC = dict(lam1=1.172, lam0=0.172, kd=0.09, delta=0.139, ko=0.033, tau_d=8.77)
SMC = dict(lam1=0.9452871072589383, lam0=0.22339192878749287, kd=0.1662885662100198,
           delta=0.6988628525267487)
SMITH = dict(form="series", kc=0.11443661971830987, ti=1.3, td=2.84, n=10.0)
MM99 = dict(kr=0.45620437956204374, ko=0.033024635036496344, td=8.768)

CASES = {
    "pid": ("pid", F1, dict(kc=0.3, ti=1.3, td=0.4)),
    "pid_series_tt": ("pid", F2, dict(kc=0.5, ti=2.0, td=0.7, form="series", b=0.8, c=0.5,
                                      tracking_time=0.6)),
    "pid_p": ("pid", F0, dict(kc=0.8)),
    "pid_pi_ifoptd": ("pid", I1, dict(kc=0.2, ti=15.0)),
    "imsmc": ("imsmc", F1, IMSMC),
    "imsmc_reverse": ("imsmc", F2, IMSMC),
    "imsmc_literal_nodelay": ("imsmc", F0, dict(IMSMC, error_reading="literal")),
    "imsmc_kd0": ("imsmc", F1, dict(IMSMC, kd=0.0)),
    "tdsmc": ("tdsmc", F1, TDSMC),
    "tdsmc_filtered_reverse": ("tdsmc", F2, dict(TDSMC, setpoint_derivative="filtered",
                                                 setpoint_filter=0.8)),
    "tdsmc_nodelay": ("tdsmc", F0, TDSMC),
    "spsmc": ("spsmc", I1, SPSMC),
    "spsmc_reverse_literal": ("spsmc", I2, dict(SPSMC, error_reading="literal")),
    "spsmc_ko0": ("spsmc", I1, dict(SPSMC, ko=0.0)),
    "spsmc_tau_d0": ("spsmc", I2, dict(SPSMC, tau_d=0.0)),
    "smc": ("smc", F1, SMC),
    "smc_reverse": ("smc", F2, dict(SMC, derivative_filter=0.25)),
    "imc": ("imc", F1, dict(tau_f=1.833212117204844)),
    "imc_gain": ("imc", F2, dict(tau_f=3.0)),              # tau_q == tau_f: q is a gain
    "imc_nodelay": ("imc", F0, dict(tau_f=0.7, tau_q=1.5)),
    "smith_pid": ("smith_pid", F1, SMITH),
    "smith_pid_reverse": ("smith_pid", F2, dict(kc=0.4, ti=3.0, tracking_time=1.0)),
    "mm99": ("mm99", I1, MM99),
    "mm99_ifoptd": ("mm99", I1, dict(MM99, predictor="ifoptd")),
    "mm99_reverse_p": ("mm99", I2, dict(kr=0.3, ko=0.1, td=0.0)),
    "mm99_reverse_ifoptd": ("mm99", I2, dict(kr=0.3, ko=0.1, td=1.5, predictor="ifoptd")),
}

LIMIT = 0.8          # |u| applied at most: the steps drive the laws into the limit ...
TIGHT = 0.1          # ... and into this one from the first step to the load


def limit(k: int) -> float:
    """The output limit (a magnitude) at sample ``k``."""
    return TIGHT if 10 <= k < 40 else LIMIT


def _model(spec):
    kind, k, tau, theta = spec
    return (FOPTD if kind == "foptd" else IFOPTD)(k, tau, theta)


def run_case(name: str) -> list[str]:
    """The scenario's outputs as ``float.hex``, the transfer bias after ``initialize`` at
    index 85 and after ``reset`` at the end."""
    kind, spec, tuning = CASES[name]
    model = _model(spec)
    law = create_law(kind, model, TS, **tuning)
    a = math.exp(-TS / 2.0)
    gain = 0.7 * (1.0 if model.gain > 0 else -1.0)
    out: list[str] = []
    y = 0.0
    u_applied = 0.0
    for k in range(160):
        sp = 0.0 if k < 5 else (1.0 if k < 70 else -0.5)
        load = 0.3 if 40 <= k < 120 else 0.0
        pv = y + (0.02 * math.sin(0.7 * k) if k % 3 else 0.0)
        if k == 90:                                   # back to auto from manual, with a bias
            law.initialize(sp, pv, u_applied + 0.25)
            out.append(law.transfer_bias.hex())
        if 85 <= k < 90:                              # manual: track alone, output held
            u_applied = 0.1
            law.track(u_applied)
        elif 130 <= k < 135:                          # update twice, no track in between
            law.update(sp, pv)
            u_applied = law.update(sp, pv + 0.01)
            out.append(u_applied.hex())
        else:
            u = law.update(sp, pv)
            out.append(u.hex())
            u_applied = min(limit(k), max(-limit(k), u))
            law.track(u_applied)
        if k == 150:
            law.reset()
        y = a * y + (1.0 - a) * gain * (u_applied + load)
    out.append(law.transfer_bias.hex())
    return out


def _golden() -> dict:
    return json.loads(GOLDEN.read_text())


@pytest.mark.parametrize("name", sorted(CASES))
def test_outputs_are_bit_identical_to_the_golden_sequence(name):
    want = _golden()[name]
    got = run_case(name)
    assert len(got) == len(want)
    for i, (g, w) in enumerate(zip(got, want)):
        assert g == w, (f"{name}: output {i} is {float.fromhex(g)!r} ({g}), the golden "
                        f"sequence has {float.fromhex(w)!r} ({w})")


def test_every_law_kind_has_a_golden_case():
    from runtime.laws import LAWS

    assert {kind for kind, _spec, _t in CASES.values()} == set(LAWS)
    assert set(_golden()) == set(CASES)


def test_the_scenario_visits_the_limits_and_the_transfer_bias():
    """The scenario is only a pin if it exercises back-calculation and the transfer bias:
    every case requests outputs beyond the limit, and the laws whose states cannot absorb a
    transfer carry a bias after ``initialize``."""
    for name in CASES:
        out = [float.fromhex(h) for h in run_case(name)]
        assert any(abs(u) > limit(k) for k, u in enumerate(out[:85])), name
    biased = {name for name in CASES if float.fromhex(run_case(name)[85]) != 0.0}
    assert {"imc_gain", "spsmc_ko0", "imsmc_kd0"} <= biased, biased


if __name__ == "__main__" and "--write" in sys.argv:
    GOLDEN.write_text(json.dumps({n: run_case(n) for n in sorted(CASES)}, indent=0) + "\n")
    print(f"wrote {GOLDEN}")
