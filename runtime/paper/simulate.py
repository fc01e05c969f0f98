"""Closed-loop simulation of one law on one of the paper's true plants (design-time tool).

Per sample ``k`` (``t_k = k Ts``)::

    y_k = plant output at t_k          (measured before the update)
    u_k = law.update(r_k, y_k)         (held over [t_k, t_k + Ts))
    plant.step(u_k, load_k)            (exact ZOH step of the high-order plant with dead time)

with ``r_k = sp_step`` for ``t_k >= 0`` and ``load_k = load_step`` from the first sample at or
after ``load_time``. No output limits are applied: the paper's runs are unconstrained, in
deviation variables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from runtime.laws.base import ControlLaw
from runtime.metrics import LoopMetrics, loop_metrics
from runtime.paper.cases import CaseProfile
from sim_plant.plants import LTIPlant


@dataclass(frozen=True)
class Trend:
    """Sampled closed-loop signals: time (s), set point, output (PV), controller output (OP)."""

    t: np.ndarray
    r: np.ndarray
    y: np.ndarray
    u: np.ndarray

    @property
    def finite(self) -> bool:
        return bool(np.all(np.isfinite(self.y)) and np.all(np.isfinite(self.u)))


DIVERGENCE_LIMIT = 1e6
"""``|y|`` or ``|u|`` above this stops the run (an unstable loop), in PV/OP units."""


def samples(t_end: float, ts: float) -> int:
    return int(math.floor(t_end / ts + 1e-9))


def simulate(law: ControlLaw, scenario: CaseProfile, ts: float) -> Trend:
    """Run ``law`` on ``scenario``'s true plant at sample period ``ts`` (s); see module doc."""
    plant = LTIPlant(scenario.plant, ts)
    n = samples(scenario.t_end, ts)
    k_load = int(math.ceil(scenario.load_time / ts - 1e-9))
    r = float(scenario.sp_step)
    load = float(scenario.load_step)
    ys = [0.0] * n
    us = [0.0] * n
    for k in range(n):
        yk = plant.y
        uk = law.update(r, yk)
        ys[k] = yk
        us[k] = uk
        if not (abs(yk) < DIVERGENCE_LIMIT and abs(uk) < DIVERGENCE_LIMIT):
            ys[k + 1:] = [math.nan] * (n - k - 1)
            us[k + 1:] = [math.nan] * (n - k - 1)
            break
        plant.step(uk, load if k >= k_load else 0.0)
    t = np.arange(n) * ts
    return Trend(t, np.full(n, r), np.asarray(ys), np.asarray(us))


def trend_metrics(trend: Trend, scenario: CaseProfile) -> LoopMetrics:
    """Set-point window ``[0, load_time)`` and load window ``[load_time, t_end)`` metrics."""
    return loop_metrics(trend.t, trend.r, trend.y, trend.u, sp_time=0.0,
                        sp_step=scenario.sp_step, load_time=scenario.load_time,
                        t_end=scenario.t_end, u_initial=0.0)


__all__ = ["DIVERGENCE_LIMIT", "Trend", "simulate", "trend_metrics"]
