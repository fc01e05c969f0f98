"""Turning a :class:`runtime.paper.cases.Comparison` into a law's constructor arguments.

Two sources of tuning:

* ``"table"``: the values printed in Tables 1-3. The paper's own laws take them from
  :data:`runtime.tuning.paper.PAPER_TABLES` (already in the laws' keywords); the baselines'
  printed symbols are mapped to their laws' keywords here, one function per law.
* ``"equations"``: :func:`runtime.tuning.tune` on the comparison's model.

A law kind that is not registered is the registry's ``ValueError``: an error in the case table,
not a result.
"""

from __future__ import annotations

import inspect

from runtime.laws import law_class
from runtime.paper.cases import Comparison
from runtime.tuning import tune


def _accepts(cls, name: str) -> bool:
    return name in inspect.signature(cls.__init__).parameters


def _imc_table(printed: dict, cls) -> dict:
    # Table 1: tau_m and Km are the model's (built into the comparison's model); tau_f is the
    # IMC filter time constant.
    return {"tau_f": printed["tau_f"]}


def _smc_table(printed: dict, cls) -> dict:
    return {"lam1": printed["lambda1"], "lam0": printed["lambda0"], "kd": printed["KD"],
            "delta": printed["delta"]}


def _smith_pid_table(printed: dict, cls) -> dict:
    # Table 2's settings are Dahlin's series-form PID (docs/paper-notes.md, 'Smith predictor +
    # Dahlin PID'); tell the law so when it can take the form as an option.
    params = {"kc": printed["Kc"], "ti": printed["Ti"], "td": printed["Td"]}
    if _accepts(cls, "form"):
        params["form"] = "series"
    return params


def _mm99_table(printed: dict, cls) -> dict:
    # Tr is not a parameter of the law: it fixes Kr = 1/(|Kv| Tr) (0.417 for Tr = 2.4).
    return {"kr": printed["Kr"], "ko": printed["Ko"], "td": printed["Td"]}


_BASELINE_TABLES = {"imc": _imc_table, "smc": _smc_table, "smith_pid": _smith_pid_table,
                    "mm99": _mm99_table}


def resolve(comp: Comparison) -> tuple[dict, dict, list[str]]:
    """``(params, sources, notes)`` for ``comp``: the law's keywords and where they come from.

    ``ValueError`` for a law kind that is not registered (:func:`runtime.laws.law_class`).
    """
    cls = law_class(comp.law)
    if comp.tuning == "table":
        if comp.law in ("imsmc", "tdsmc", "spsmc"):
            from runtime.tuning.paper import paper_table

            t = paper_table(comp.law)
            params = {k: t.value(k) for k in t.printed}
            sources = {k: f"{t.table} (printed {v})" for k, v in t.printed.items()}
        else:
            params = _BASELINE_TABLES[comp.law](comp.printed, cls)
            sources = {k: f"{comp.table} (printed)" for k in params}
        notes = [comp.note] if comp.note else []
    elif comp.tuning == "equations":
        result = tune(comp.law, comp.model)
        params, sources, notes = dict(result.params), dict(result.sources), list(result.notes)
        if comp.note:
            notes.insert(0, comp.note)
    else:
        raise ValueError(f"tuning must be 'table' or 'equations', got {comp.tuning!r}")
    if comp.error_reading is not None:
        params["error_reading"] = comp.error_reading
    return params, sources, notes


def build(comp: Comparison, ts: float, params: dict):
    """The law of ``comp`` at sample period ``ts`` (s) with ``params``."""
    return law_class(comp.law)(comp.model, ts, **params)


__all__ = ["build", "resolve"]
