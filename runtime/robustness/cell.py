"""One cell of a robustness sweep: a pure function of plain data, figures out.

:func:`run_cell` builds the real :class:`~runtime.block.LoopBlock` (the loop's limits, rate
limit, set-point ramp, PV filter and anti-windup as configured, in AUTO) with the law, and the
exact ZOH simulation of the true plant (:class:`sim_plant.plants.LTIPlant`) at the loop's
period, and runs them in lockstep; per sample ``k`` (``t_k = k Ts``)::

    y_k  = y0 + plant.y                    (true output, PV units)
    pv_k = y_k + noise_k                   (noise: N(0, sd), seeded from (seed, cell index))
    u_k  = block.execute(t_k, pv_k, GOOD)  (held over [t_k, t_k + Ts), OP units)
    plant.step(u_k - u0, load_k)           (load at the plant input, OP units)

The set point becomes ``sp`` at the first sample after ``sp_time`` (``block.set_sp`` before
that sample's execution: an operator's command, applied at the start of the next scan, as
``smcrt sim`` applies a scenario's; the first execution initialises the law at the initial
set point); the load steps to ``load`` at the first sample at or after ``load_time`` (a
device event). A run whose
``|y_k - y0|`` exceeds :data:`DIVERGENCE_FACTOR` times the set-point step stops there
(verdict ``growing``, ``diverged`` true, no other figures).

No clock, no I/O, no global state: the same spec gives the same figures bit for bit in any
process, which is what lets a process pool or a Dask cluster run it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from drivers.quality import Quality
from runtime.block import LawSpec, LoopBlock, LoopConfig, Mode
from runtime.metrics import loop_metrics
from runtime.models import ProcessModel
from runtime.robustness.verdict import band_for, diverged, verdict
from sim_plant.plants import LTIPlant, TransferFunction

DIVERGENCE_FACTOR = 1000.0
"""``|y - y0|`` above this many set-point steps stops a run as diverged."""


@dataclass(frozen=True)
class Scenario:
    """A set-point step then an optional load step (absolute values: PV units for ``sp``, OP
    units for ``load`` at the plant input); times in s from the start of the run."""

    sp_time: float
    sp: float
    load_time: float | None
    load: float
    duration: float

    def to_dict(self) -> dict:
        return {"sp_time": self.sp_time, "sp": self.sp, "load_time": self.load_time,
                "load": self.load, "duration": self.duration}


@dataclass(frozen=True)
class CellSpec:
    """Everything one cell needs, as plain picklable data.

    ``index``: position in the sweep (results are ordered by it; the noise is seeded from
    ``(seed, index)``); ``law``: the label of the law variant; ``kind``, ``model``,
    ``tuning``: the law as built (tuned on the configured model); ``loop``: the loop's
    configuration; ``period``: the loop's period (s); ``plant``: the true plant (already
    scaled); ``u0``, ``y0``: its operating point; ``factors``: ``(gain, tau, dead_time)``;
    ``grid``: False for a nominal cell added outside the grid.
    """

    index: int
    law: str
    kind: str
    model: ProcessModel
    tuning: dict
    loop: LoopConfig
    period: float
    plant: TransferFunction
    u0: float
    y0: float
    scenario: Scenario
    factors: tuple[float, float, float]
    noise_sd: float = 0.0
    seed: int = 0
    grid: bool = True


def sp_sample(sp_time: float, ts: float) -> int:
    """The sample at which a set-point command given at ``sp_time`` (s) is applied: the first
    after it."""
    return int(math.floor(sp_time / ts + 1e-9)) + 1


def _finite_or_none(x):
    return None if x is None or not math.isfinite(x) else float(x)


def simulate(spec: CellSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """The cell's trend ``(t, r, y, u)`` (s, PV, PV, OP; ``r`` the set-point target, ``y`` the
    true output) and whether it diverged (the arrays then end at the last sample run)."""
    ts = spec.period
    sc = spec.scenario
    n = int(math.floor(sc.duration / ts + 1e-9))
    block = LoopBlock(replace(spec.loop, initial_mode=Mode.AUTO),
                      LawSpec(spec.kind, spec.model, dict(spec.tuning)), ts)
    plant = LTIPlant(spec.plant, ts)
    k_sp = sp_sample(sc.sp_time, ts)
    k_load = n if sc.load_time is None else int(math.ceil(sc.load_time / ts - 1e-9))
    if spec.noise_sd > 0:
        noise = np.random.default_rng([spec.seed, spec.index]).normal(0.0, spec.noise_sd, n).tolist()
    else:
        noise = None
    y0, u0 = spec.y0, spec.u0
    limit = DIVERGENCE_FACTOR * max(abs(sc.sp - spec.loop.initial_sp), 1e-300)
    ys = [0.0] * n
    us = [0.0] * n
    rs = [0.0] * n
    good = Quality.GOOD
    execute, step = block.execute, plant.step
    load = sc.load
    r = block.sp_target
    for k in range(n):
        if k == k_sp:
            ok, msg = block.set_sp(sc.sp)
            if not ok:
                raise ValueError(f"loop {spec.loop.name}: scenario set point refused: {msg}")
            r = block.sp_target
        y = y0 + plant.y
        u = execute(k * ts, y + noise[k] if noise is not None else y, good)
        ys[k] = y
        us[k] = u
        rs[k] = r
        if not abs(y - y0) < limit:
            n = k + 1
            return (np.arange(n) * ts, np.asarray(rs[:n]), np.asarray(ys[:n]),
                    np.asarray(us[:n]), True)
        step(u - u0, load if k >= k_load else 0.0)
    return np.arange(n) * ts, np.asarray(rs), np.asarray(ys), np.asarray(us), False


def run_cell(spec: CellSpec) -> dict:
    """The figures of one cell (plain data, JSON-ready; units in :mod:`.report`)."""
    t, r, y, u, gone = simulate(spec)
    sc = spec.scenario
    sp_step = sc.sp - spec.loop.initial_sp
    band = band_for(sp_step, spec.noise_sd)
    out = {"index": spec.index, "law": spec.law, "gain": spec.factors[0],
           "tau": spec.factors[1], "dead_time": spec.factors[2], "grid": spec.grid}
    if gone:
        v = diverged(band)
        out.update({"diverged": True, "diverged_at": float(t[-1]), "iae_sp": None,
                    "iae_load": None, "iae_total": None, "overshoot_pct": None,
                    "settling_sp": None, "settling_load": None, "tv_u": None,
                    "peak_output": _finite_or_none(float(np.max(np.abs(u - spec.loop.initial_output)))),
                    "limited_fraction": None})
        out.update(v.to_dict())
        return out
    ts = spec.period
    t_end = t.size * ts
    k_sp = sp_sample(sc.sp_time, ts)
    has_load = sc.load_time is not None and sc.load_time < t_end
    k_load = int(math.ceil(sc.load_time / ts - 1e-9)) if has_load else None
    lm = loop_metrics(t, r, y, u, sp_time=k_sp * ts, sp_step=sp_step,
                      load_time=None if k_load is None else k_load * ts, t_end=t_end,
                      u_initial=spec.loop.initial_output)
    last = lm.load if lm.load is not None else lm.setpoint
    i0 = int(round(last.t_start / ts))
    v = verdict(r[i0:] - y[i0:], band)
    op_lo, op_hi = spec.loop.op_low, spec.loop.op_high
    limited = float(np.mean((u <= op_lo) | (u >= op_hi)))
    tv = lm.setpoint.total_variation_u + (lm.load.total_variation_u if lm.load else 0.0)
    iae_load = lm.load.iae if lm.load else None
    out.update({
        "diverged": False, "diverged_at": None,
        "iae_sp": lm.setpoint.iae, "iae_load": iae_load,
        "iae_total": lm.setpoint.iae + (iae_load or 0.0),
        "overshoot_pct": lm.setpoint.overshoot_pct,
        "settling_sp": lm.setpoint.settling_time,
        "settling_load": lm.load.settling_time if lm.load else None,
        "tv_u": tv,
        "peak_output": float(np.max(np.abs(u - spec.loop.initial_output))),
        "limited_fraction": limited,
    })
    out.update(v.to_dict())
    return out


def run_chunk(specs: list[CellSpec]) -> list[dict]:
    """:func:`run_cell` on each spec, in order (the unit of work sent to a worker)."""
    return [run_cell(s) for s in specs]


__all__ = ["CellSpec", "DIVERGENCE_FACTOR", "Scenario", "run_cell", "run_chunk", "simulate"]
