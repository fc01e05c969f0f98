"""The sweep's outputs: the JSON document, the one-screen summary table, the PNG heat maps.

Figures of a cell (``cells[i]`` of the JSON), in the loop's units: ``iae_sp``, ``iae_load``,
``iae_total`` (PV x s; the set-point window, the load window, their sum); ``overshoot_pct``
(% of the set-point step); ``settling_sp``, ``settling_load`` (s, ``None``: not settled in
the window, :mod:`runtime.metrics`); ``tv_u`` (OP units, total variation of the output over
both windows); ``peak_output`` (OP units, the largest ``|u - initial_output|``);
``limited_fraction`` (share of samples with the output at a limit); the verdict's fields
(:mod:`.verdict`). The JSON holds no time stamp or timing: the same input gives the same file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from runtime.robustness import verdict as vd
from runtime.robustness.grid import AXES

MAP_METRICS = ("iae_sp", "iae_load", "overshoot_pct", "settling_sp", "tv_u", "peak_output",
               "verdict")
"""Metrics drawn as heat maps, one PNG per law and metric (``verdict``: the stability map)."""

UNITS = {"iae_sp": "PV s", "iae_load": "PV s", "iae_total": "PV s", "overshoot_pct": "%",
         "settling_sp": "s", "settling_load": "s", "tv_u": "OP", "peak_output": "OP"}

_VERDICT_COLOURS = {"converged": "#1a9850", "decaying": "#a6d96a", "limit_cycle": "#fdae61",
                    "growing": "#d73027"}


def criterion() -> dict:
    """The verdict's criterion and constants, as the JSON documents them."""
    return {"text": " ".join(vd.__doc__.split()), "envelope_tolerance": vd.ENVELOPE_TOLERANCE,
            "band_fraction": vd.BAND_FRACTION, "drift_swing": vd.DRIFT_SWING, "noise_bands": vd.NOISE_BANDS}


def document(study, cells: list[dict], ranking: dict) -> dict:
    return {**study.describe(), "criterion": criterion(), "cells": cells, "ranking": ranking}


def dumps(doc: dict) -> str:
    """Deterministic JSON (no NaN: non-finite values are written as null by the cells)."""
    return json.dumps(doc, indent=1, allow_nan=False)


def _fmt(v, spec: str = ".4g") -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "-"
    return format(v, spec) if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v)


def _range(r: dict | None) -> str:
    if r is None:
        return "n/a"
    if not r["nominal_stable"]:
        return "unstable"
    lo = f"{r['low']:g}" + ("" if r["unstable_below"] is None else "")
    hi = f"{r['high']:g}"
    left = "<=" if r["unstable_below"] is None else ""
    right = "+" if r["unstable_above"] is None else ""
    return f"{left}{lo}..{hi}{right}"


def table(study, ranking: dict) -> str:
    """The summary: one row per law in robust order, nominal figures and the region sizes."""
    rows = [("law", "IAE sp", "IAE load", "overshoot %", "settle sp s", "TV u", "nominal",
             "stable", "acceptable", "gain range", "tau range", "dead-time range")]
    laws = {r["law"]: r for r in ranking["laws"]}
    for law in ranking["robust"]:
        r = laws[law]
        n = r["nominal"] or {}
        rows.append((law, _fmt(n.get("iae_sp")), _fmt(n.get("iae_load")),
                     _fmt(n.get("overshoot_pct"), ".3g"), _fmt(n.get("settling_sp"), ".4g"),
                     _fmt(n.get("tv_u")), n.get("verdict", "-"),
                     f"{r['stable']}/{r['cells']}", f"{r['acceptable']}/{r['cells']}",
                     _range(r["stable_range"]["gain"]), _range(r["stable_range"]["tau"]),
                     _range(r["stable_range"]["dead_time"])))
    w = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    g = study.grid
    head = (f"loop {study.loop}: {study.model.kind.upper()} model K {study.model.gain:g}, "
            f"tau {study.model.tau:g} s, theta {study.model.dead_time:g} s; true plant: "
            f"{study.plant_source}\n"
            f"grid: gain {len(g['gain'])} x tau {len(g['tau'])} x dead time "
            f"{len(g['dead_time'])} factors; acceptable: stable and IAE total <= "
            f"{ranking['bound']:g} x {_fmt(ranking['reference_iae_total'])} (best nominal)\n")
    lines = ["  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(row))
             for row in rows]
    foot = (f"\nranking, nominal: {', '.join(ranking['nominal'])}\n"
            f"ranking, robust:  {', '.join(ranking['robust'])}\n"
            "ranges: the factors stable along each axis through nominal ('+'/'<=': to the "
            "grid's end)")
    notes = "".join(f"\nnote: {n}" for n in study.notes)
    return head + "\n".join(lines) + foot + notes


def _map_axes(grid: dict) -> list[str]:
    """Axes that vary, in drawing order: x, y, panels (dead time first, then gain, tau)."""
    return [a for a in ("dead_time", "gain", "tau") if len(grid[a]) > 1]


def heat_maps(study, cells: list[dict], out: str | Path, dpi: int = 90) -> list[Path]:
    """One PNG per law and metric of :data:`MAP_METRICS` in ``out``; the paths written.
    Cells without a value (not settled, diverged) are grey; unstable cells carry an ``x``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.colors import ListedColormap

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    grid = study.grid
    axes = _map_axes(grid)
    if not axes:
        return []
    xa = axes[0]
    ya = axes[1] if len(axes) > 1 else None
    pa = axes[2] if len(axes) > 2 else None
    xs, ys = grid[xa], grid[ya] if ya else (None,)
    panels = grid[pa] if pa else (None,)
    fixed = {a: 1.0 if 1.0 in grid[a] else grid[a][0] for a in AXES if a not in axes}
    written = []
    for law in [lv.label for lv in study.laws]:
        mine = {(c["gain"], c["tau"], c["dead_time"]): c for c in cells
                if c["law"] == law and c["grid"]}

        def at(x, y, p):
            key = {xa: x, **({ya: y} if ya else {}), **({pa: p} if pa else {}), **fixed}
            return mine[(key["gain"], key["tau"], key["dead_time"])]

        for metric in MAP_METRICS:
            cols = min(4, len(panels))
            nrows = -(-len(panels) // cols)
            fig, grid_axs = plt.subplots(nrows, cols, figsize=(3.0 * cols + 1.4, 2.8 * nrows + 0.4),
                                         squeeze=False, constrained_layout=True)
            flat = [a for row in grid_axs for a in row]
            for a in flat[len(panels):]:
                a.set_visible(False)
            verdicts = metric == "verdict"
            if verdicts:
                names = list(vd.VERDICTS)
                cmap = ListedColormap([_VERDICT_COLOURS[v] for v in names])
                vmin, vmax = -0.5, len(names) - 0.5
            else:
                vals = [c[metric] for c in mine.values() if c[metric] is not None]
                cmap = plt.get_cmap("viridis").with_extremes(bad="lightgrey")
                vmin, vmax = (min(vals), max(vals)) if vals else (0.0, 1.0)
                if vmin == vmax:
                    vmax = vmin + 1.0
            im = None
            for j, p in enumerate(panels):
                ax = flat[j]
                z = np.full((len(ys), len(xs)), np.nan)
                bad = []
                for iy, y in enumerate(ys):
                    for ix, x in enumerate(xs):
                        c = at(x, y, p)
                        v = names.index(c["verdict"]) if verdicts else c[metric]
                        z[iy, ix] = np.nan if v is None else v
                        if not c["stable"]:
                            bad.append((ix, iy))
                im = ax.imshow(np.ma.masked_invalid(z), origin="lower", aspect="auto",
                               cmap=cmap, vmin=vmin, vmax=vmax)
                if not verdicts:
                    for ix, iy in bad:
                        ax.text(ix, iy, "x", ha="center", va="center", color="red",
                                fontsize=8)
                ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs], fontsize=7,
                              rotation=90 if len(xs) > 8 else 0)
                ax.set_xlabel(f"{xa} factor", fontsize=8)
                if ya:
                    ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys], fontsize=7)
                    ax.set_ylabel(f"{ya} factor", fontsize=8)
                else:
                    ax.set_yticks([])
                if pa:
                    ax.set_title(f"{pa} x{p:g}", fontsize=8)
            bar = fig.colorbar(im, ax=flat[:len(panels)])
            if verdicts:
                bar.set_ticks(range(len(names)), labels=names)
            else:
                bar.set_label(f"{metric} ({UNITS.get(metric, '')})", fontsize=8)
            fixed_txt = ", ".join(f"{a} x{v:g}" for a, v in fixed.items())
            fig.suptitle(f"{study.loop}: {law}, {metric}" + (f" ({fixed_txt})" if fixed_txt else ""),
                         fontsize=9)
            safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in law)
            path = out / f"map-{safe}-{metric}.png"
            fig.savefig(path, dpi=dpi)
            plt.close(fig)
            written.append(path)
    return written


__all__ = ["MAP_METRICS", "UNITS", "criterion", "document", "dumps", "heat_maps", "table"]
