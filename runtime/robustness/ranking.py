"""Laws ranked by nominal performance and by the size of their acceptable region.

* **Nominal**: each law's cell at factors ``(1, 1, 1)`` (the true plant as configured);
  laws with a stable nominal cell first, by ``iae_total`` (IAE of the set-point window plus
  the load window, PV x s), then the unstable ones.
* **Acceptable cell**: stable (:mod:`.verdict`) and ``iae_total <= bound x`` the best
  stable nominal ``iae_total`` of all laws (one yardstick for every law: a law that is
  robust only because it is slow everywhere does not count as acceptable).
* **Robust**: laws by the fraction of grid cells that are acceptable, then by the fraction
  that are stable, then by the nominal ``iae_total``.
* **Stable range per axis**: along each axis through the nominal cell (the other two
  factors at 1, when the grid has them), the factors from the nominal one outwards while the
  cells stay stable; ``unstable_below``/``unstable_above``: the first factor where they do
  not (``None``: stable to the grid's end).
"""

from __future__ import annotations

from collections.abc import Sequence

from runtime.robustness.grid import AXES

DEFAULT_BOUND = 2.0
"""Default performance bound: acceptable up to twice the best nominal ``iae_total``."""


def _key(c: dict) -> tuple[float, float, float]:
    return (c["gain"], c["tau"], c["dead_time"])


def stable_range(cells: Sequence[dict], axis: str) -> dict | None:
    """The stable range of one law's grid ``cells`` along ``axis`` (module docstring);
    ``None`` when the grid has no line through the nominal cell on that axis."""
    others = [a for a in AXES if a != axis]
    line = sorted((c for c in cells if c["grid"] and all(c[a] == 1.0 for a in others)),
                  key=lambda c: c[axis])
    factors = [c[axis] for c in line]
    if 1.0 not in factors or len(line) < 2:
        return None
    i0 = factors.index(1.0)
    if not line[i0]["stable"]:
        return {"low": None, "high": None, "unstable_below": None, "unstable_above": None,
                "nominal_stable": False}
    lo = i0
    while lo > 0 and line[lo - 1]["stable"]:
        lo -= 1
    hi = i0
    while hi < len(line) - 1 and line[hi + 1]["stable"]:
        hi += 1
    return {"low": factors[lo], "high": factors[hi],
            "unstable_below": factors[lo - 1] if lo > 0 else None,
            "unstable_above": factors[hi + 1] if hi < len(line) - 1 else None,
            "nominal_stable": True}


def rank(cells: Sequence[dict], laws: Sequence[str], bound: float = DEFAULT_BOUND) -> dict:
    """The ``ranking`` object of the JSON (module docstring)."""
    if not bound >= 1.0:
        raise ValueError(f"the performance bound must be >= 1 (x the best nominal IAE), got {bound!r}")
    by_law = {law: [c for c in cells if c["law"] == law] for law in laws}
    nominal = {}
    for law, cs in by_law.items():
        nom = [c for c in cs if _key(c) == (1.0, 1.0, 1.0)]
        nominal[law] = nom[0] if nom else None
    ref_values = [c["iae_total"] for c in nominal.values()
                  if c is not None and c["stable"] and c["iae_total"] is not None]
    ref = min(ref_values) if ref_values else None
    limit = None if ref is None else bound * ref
    rows = []
    for law, cs in by_law.items():
        grid = [c for c in cs if c["grid"]]
        stable = [c for c in grid if c["stable"]]
        ok = [c for c in stable if limit is not None and c["iae_total"] is not None
              and c["iae_total"] <= limit]
        nom = nominal[law]
        rows.append({
            "law": law,
            "nominal": None if nom is None else {
                k: nom[k] for k in ("iae_sp", "iae_load", "iae_total", "overshoot_pct",
                                    "settling_sp", "settling_load", "tv_u", "peak_output",
                                    "verdict", "stable")},
            "cells": len(grid), "stable": len(stable), "acceptable": len(ok),
            "stable_fraction": len(stable) / len(grid) if grid else None,
            "acceptable_fraction": len(ok) / len(grid) if grid else None,
            "stable_range": {a: stable_range(cs, a) for a in AXES},
        })

    def nominal_key(r):
        n = r["nominal"]
        good = n is not None and n["stable"] and n["iae_total"] is not None
        return (0 if good else 1, n["iae_total"] if good else 0.0, r["law"])

    def robust_key(r):
        return (-(r["acceptable_fraction"] or 0.0), -(r["stable_fraction"] or 0.0)) + nominal_key(r)

    return {
        "bound": bound, "reference_iae_total": ref, "acceptable_iae_total": limit,
        "nominal": [r["law"] for r in sorted(rows, key=nominal_key)],
        "robust": [r["law"] for r in sorted(rows, key=robust_key)],
        "laws": rows,
    }


__all__ = ["DEFAULT_BOUND", "rank", "stable_range"]
