"""Reaction-curve identification of the paper's true plants (eqs 36, 38, 40 -> 37, 39, 41).

The "reaction curve" of Section 2.1 is an open-loop step of the controller output with the
transmitter output recorded. Here the record is the *exact* step response of the true plant
(:class:`sim_plant.plants.LTIPlant`, no noise), so the identified model differs from the
paper's printed one only through the method itself. The methods are those of
:mod:`runtime.identify`: Smith's two-point method (28.3 % / 63.2 %) for eqs 36 and 38, and the
methods for the integrating eq 40 (Smith's two points on the slope ``dy/dt``, the asymptote
graphical method, and its least-squares refinement).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from runtime.identify import identify
from runtime.models import ProcessModel
from runtime.paper.cases import EQ37, EQ39, EQ41
from sim_plant.plants import PAPER_PLANTS, LTIPlant

STEP_TS = 0.01
"""Sample period of the recorded step response, s (UT)."""

STEP_TIME = 5.0
"""Time of the unit step in the record, s; the record starts at rest (a baseline of 5 UT)."""


@dataclass(frozen=True)
class IdentificationTarget:
    plant_key: str
    plant_equation: str
    paper_model: ProcessModel
    paper_equation: str
    kind: str
    method: str | None
    t_end: float


TARGETS = (
    IdentificationTarget("eq36", "eq 36", EQ37, "eq 37", "foptd", None, 45.0),
    IdentificationTarget("eq38", "eq 38", EQ39, "eq 39", "foptd", None, 50.0),
    IdentificationTarget("eq40", "eq 40", EQ41, "eq 41", "ifoptd", "derivative", 100.0),
    IdentificationTarget("eq40", "eq 40", EQ41, "eq 41", "ifoptd", "graphical", 100.0),
    IdentificationTarget("eq40", "eq 40", EQ41, "eq 41", "ifoptd", "least_squares", 100.0),
)


def step_record(plant_key: str, t_end: float, ts: float = STEP_TS):
    """``(t, u, y)`` of a unit step in the controller output at :data:`STEP_TIME`."""
    plant = LTIPlant(PAPER_PLANTS[plant_key], ts)
    n = int(round(t_end / ts))
    t = np.arange(n) * ts
    u = np.where(t >= STEP_TIME - 1e-9, 1.0, 0.0)
    y = np.empty(n)
    for k in range(n):
        y[k] = plant.y
        plant.step(float(u[k]))
    return t, u, y


def identify_paper_plants() -> list[dict]:
    """Identified vs printed model for each target."""
    rows = []
    for target in TARGETS:
        t, u, y = step_record(target.plant_key, target.t_end)
        options = {} if target.method is None else {"method": target.method}
        res = identify(t, u, y, target.kind, **options)
        m, p = res.model, target.paper_model
        rows.append({
            "plant": target.plant_equation,
            "paper_model_equation": target.paper_equation,
            "method": res.method,
            "identified": m.to_dict(),
            "paper": p.to_dict(),
            "difference": {"gain": m.gain - p.gain, "tau": m.tau - p.tau,
                           "dead_time": m.dead_time - p.dead_time},
            "nrmse": res.nrmse,
            "warnings": list(res.warnings),
        })
    return rows


__all__ = ["STEP_TIME", "STEP_TS", "TARGETS", "identify_paper_plants", "step_record"]
