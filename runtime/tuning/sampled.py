"""Sample-period bounds of the continuous-time tuning rules (applied when ``ts`` is known).

The rules of :mod:`runtime.tuning.paper` and :mod:`runtime.tuning.classic` are derived in
continuous time. Two of them give settings that a sampled law cannot follow when the sample
period ``Ts`` is a large fraction of the model's time constant, and the loop then chatters in
a period-2 limit cycle even with a perfect model (docs/choosing-a-law.md: TDSMC and the Smith
PID at ``Ts = theta/4``; docs/control-laws.md, "Override selection"). When the loop's sample
period is known (a loop's ``tuning: auto``, :func:`runtime.tuning.tune` with ``ts``) the rule
lowers the one setting at fault to the bound below; the result's ``sources`` say so. Without
``ts`` nothing changes.

* **TDSMC** (eq 21): with a perfect model the delay-free model output moves, per sample, by
  ``|K| (1 - exp(-Ts/tau)) KD sat(Ks e, delta)`` towards the set point, ``e = r - y_m^-``.
  That move never overshoots the surface ``e = 0`` for any ``e`` exactly when the boundary
  layer's gain per sample ``G = Ks KD |K| (1 - exp(-Ts/tau)) / delta <= 1`` (the map
  ``e -> e - c e/(|e| + delta/Ks)``, ``c = |K|(1 - exp(-Ts/tau)) KD``, stays >= 0 for ``e >= 0``
  iff ``delta/Ks >= c``). Beyond ``G = 2`` the sliding term alternates sign every sample.
  :func:`tdsmc_ks_bound` is the largest ``Ks`` with ``G <= 1``.
* **PID derivative filter** (the Smith PID's primary controller): ``Tf = Td/N`` shorter than
  the sample makes the derivative's first move about ``N Kc`` per PV unit, and the Smith
  predictor's delay-free model answers within the same sample: the loop gain at the Nyquist
  frequency exceeds 1 (the override example's flow loop, ``Ts = theta/4``: 1.17).
  :func:`derivative_filter_bound` is the largest ``N`` with ``Tf >= Ts``.

Units: ``ts``, ``tau``, ``td`` in s; ``ks`` in the surface's 1/PV-unit scaling; ``kd`` in OP
units; ``delta`` in the units of ``S``.
"""

from __future__ import annotations

import math

from runtime.models import ProcessModel, check_sample_period


def tdsmc_layer_gain(model: ProcessModel, ks: float, kd: float, delta: float, ts: float) -> float:
    """``G = Ks KD |K| (1 - exp(-Ts/tau)) / delta``: TDSMC's boundary-layer gain per sample."""
    ts = check_sample_period(ts)
    return ks * kd * abs(model.gain) * -math.expm1(-ts / model.tau) / delta


def tdsmc_ks_bound(model: ProcessModel, kd: float, delta: float, ts: float) -> float:
    """The largest ``Ks`` for which :func:`tdsmc_layer_gain` is at most 1 (``inf`` for
    ``KD = 0``: no sliding term, no bound)."""
    g_per_ks = tdsmc_layer_gain(model, 1.0, kd, delta, ts)
    return math.inf if g_per_ks == 0.0 else 1.0 / g_per_ks


def derivative_filter_bound(td: float, ts: float) -> float:
    """The largest filter factor ``N`` with ``Tf = Td/N >= Ts`` (``inf`` for ``Td = 0``)."""
    ts = check_sample_period(ts)
    return math.inf if td <= 0.0 else td / ts


__all__ = ["derivative_filter_bound", "tdsmc_ks_bound", "tdsmc_layer_gain"]
