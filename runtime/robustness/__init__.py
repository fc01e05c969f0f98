"""Robustness maps: each law, tuned on a loop's model, run against a true plant whose gain,
time constants and dead time are wrong by given factors (``smcrt robustness``,
docs/robustness.md).

Modules, by job:

* :mod:`.grid`: the factor lists (``0.8,1,1.2`` or ``lo:hi:n``) and the cells they span;
* :mod:`.mismatch`: a true plant scaled by (gain, tau, dead time) factors;
* :mod:`.cell`: one cell, a pure function of plain data: the real
  :class:`~runtime.block.LoopBlock` with its law against the exact plant, in lockstep;
* :mod:`.verdict`: the stability verdict (converged, decaying, limit cycle, growing) and its
  documented criterion;
* :mod:`.study`: from a configuration and a loop to the list of cell specs;
* :mod:`.executors`: the cells on one process, a local process pool, or a Dask cluster, with
  results ordered by cell index (the same bits whatever runs them);
* :mod:`.ranking`: laws ordered by nominal performance and by the size of their acceptable
  region;
* :mod:`.report`: JSON, the summary table and the PNG heat maps.
"""
