"""The disturbance path's model from a recorded step in a measured disturbance.

A feedforward (:mod:`runtime.feedforward`) needs the model of the path from the measured
disturbance ``d`` to the PV, ``Gd = Kd e^(-Ld s)/(Td s + 1)`` (PV units per disturbance
unit, s). It is identified from a record of a step in ``d`` taken with the loop in MANUAL
at a constant output: then the PV moves only through ``Gd``, and the step test of
:func:`runtime.identify.identify_fopdt` applies with ``d`` in the place of the output
(Smith's two points, refined by least squares by default). In AUTO the loop's feedback
would answer the disturbance and hide its path: a record whose output (column ``op``)
moves, or whose ``mode`` column says another mode than MANUAL, is refused.

Record (CSV with a header): ``t`` (s), ``d`` (the disturbance, as measured), ``y`` (the
PV); optional ``op`` (the loop's output) and ``mode``. The convention is the step test's: row
``k`` holds ``d[k]`` from ``t[k]`` and ``y[k]`` measured at ``t[k]``.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from runtime.identify import IdentificationResult, identify_fopdt, load_csv_columns

__all__ = ["identify_disturbance", "load_disturbance_csv"]

#: the output may move by at most this fraction of its size (or 1e-9) during the record
OP_STILL = 1e-6


def load_disturbance_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Columns ``t``, ``d``, ``y`` (required) and ``op`` (optional) of a disturbance record;
    a ``mode`` column, if present, must say MANUAL on every row (``ValueError`` otherwise)."""
    cols = load_csv_columns(path, ("t", "d", "y"), ("op",))
    with Path(path).open(newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        names = [h.strip().lower() for h in next(reader)]
        if "mode" in names:
            i = names.index("mode")
            for lineno, row in enumerate(reader, start=2):
                if row and i < len(row) and row[i].strip().lower() not in ("manual", ""):
                    raise ValueError(f"{path}, line {lineno}: the loop is in {row[i].strip()}: "
                                     "record the disturbance step with the loop in MANUAL (its "
                                     "feedback would hide the disturbance's path)")
    return cols


def identify_disturbance(t, d, y, op=None, *, refine: bool = True,
                         smoothing: int | None = None) -> IdentificationResult:
    """FOPTD model of the disturbance path from a step in ``d`` with the output ``op`` held
    (``None``: not recorded; then the caller vouches for MANUAL). ``gain`` is ``Kd`` (PV
    units per disturbance unit); ``ValueError`` for a moving output or a bad record."""
    if op is not None:
        op = np.asarray(op, dtype=float).reshape(-1)
        if op.size and np.all(np.isfinite(op)):
            moved = float(op.max() - op.min())
            if moved > max(OP_STILL * float(np.abs(op).max()), 1e-9):
                raise ValueError(f"the output moved by {moved:.6g} during the record: hold it "
                                 "(loop in MANUAL) while the disturbance steps, or the "
                                 "feedback hides the disturbance's path")
        else:
            raise ValueError("column 'op' has a non-finite value: the output must be recorded "
                             "held")
    try:
        result = identify_fopdt(t, d, y, refine=refine, smoothing=smoothing)
    except ValueError as exc:
        raise ValueError(str(exc).replace("column 'u'", "column 'd'").replace(
            "step in u", "step in d").replace(
            "no step in u", "no step in d").replace("the output changes", "the disturbance "
                                                    "changes")) from None
    result.method = "disturbance step: " + result.method
    return result
