"""The robustness ranking a bump-test proposal carries: every law that applies, tuned on the
identified model, over a small mismatch grid (:mod:`runtime.robustness`), so the engineer
chooses the law with the map beside it.

The true plant is the identified model itself (``plant="model"``: the map says how far the
real process may differ from the model before each law fails), the scenario the generated
one (a set-point step of 10 % of the set-point range, then a load), run in this process.
"""

from __future__ import annotations

GRID = {"gain": (0.8, 1.0, 1.25), "tau": (1.0,), "dead_time": (0.8, 1.0, 1.2, 1.4)}
"""The bump test's grid: the gain and dead time, the errors an identification makes most."""


def rank_loop(config, loop: str) -> tuple[dict, list[str]]:
    """``(ranking, comment lines)`` for ``loop`` of the validated ``config`` (the proposal,
    which holds the identified model); :class:`runtime.robustness.study.StudyError` when
    the sweep cannot be set up."""
    from runtime.robustness.executors import run_cells
    from runtime.robustness.ranking import rank
    from runtime.robustness.study import build_study

    study = build_study(config, loop, plant="model", config_scenario=False, **GRID)
    cells = run_cells(study.specs, workers=1)
    laws = [lv.label for lv in study.laws]
    ranking = rank(cells, laws)
    rows = {r["law"]: r for r in ranking["laws"]}

    def nominal(law: str) -> str:
        n = rows[law]["nominal"]
        if n is None or not n["stable"]:
            return f"nominal {n['verdict'] if n else 'not run'}"
        return f"nominal IAE {n['iae_total']:.4g}"

    g = ", ".join(f"{a} x{'/'.join(f'{f:g}' for f in v)}" for a, v in GRID.items() if len(v) > 1)
    lines = [f"robustness of the laws on this model (smcrt robustness; true plant = the model "
             f"with {g}; acceptable = stable and IAE <= {ranking['bound']:g} x the best "
             f"nominal), most robust first:"]
    lines += [f"  {i}. {x}: {rows[x]['acceptable']}/{rows[x]['cells']} acceptable, "
              f"{rows[x]['stable']}/{rows[x]['cells']} stable, {nominal(x)}"
              for i, x in enumerate(ranking["robust"], 1)]
    lines += ["  by nominal IAE: " + ", ".join(ranking["nominal"]),
              f"  map: smcrt robustness PROPOSAL --loop {loop} --plant model --scenario default "
              + " ".join(f"--{a.replace('_', '-')}-error {','.join(f'{f:g}' for f in v)}"
                         for a, v in GRID.items()) + " --out DIR"]
    return ranking, lines


__all__ = ["GRID", "rank_loop"]
