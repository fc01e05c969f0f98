"""Running the cells: in this process, on a local process pool, or on a Dask cluster.

Every executor runs the same function (:func:`runtime.robustness.cell.run_chunk`) on the same
chunks of cell specs and returns the figures ordered by cell index, so the results are the
same bits whatever runs them (each cell is a pure function of its spec; its noise is seeded
from ``(seed, index)``, not from a worker's state).

* ``workers=1``: in this process, no pool;
* ``workers=N`` (default: every CPU this process may use): a
  :class:`concurrent.futures.ProcessPoolExecutor` of fresh (``spawn``) processes with one
  BLAS/OpenMP thread each (:data:`WORKER_ENV`), shut down before returning. As with any
  ``spawn`` pool, a script calling this guards its top level with
  ``if __name__ == "__main__":``;
* ``dask="HOST:PORT"``: an existing ``distributed`` scheduler (optional extra ``dask``); the
  workers must have this project installed. Only a client is opened, and closed on return.

``progress(done, total)`` is called as chunks complete (cells done so far, of all).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed

from runtime.robustness.cell import CellSpec, run_chunk

Progress = Callable[[int, int], None]

WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""The environment of a local worker (what a Dask nanny sets too): a cell's only BLAS call,
the plant's matrix exponential, is tiny, and waking a sleeping BLAS thread pool for it cost
about 4 ms per cell on this 2-core machine under load (the cell itself: about 8 ms)."""


class ExecutorError(RuntimeError):
    """A cluster that cannot be reached or used; the message says which and why."""


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def chunks(specs: Sequence[CellSpec], workers: int) -> list[list[CellSpec]]:
    """Consecutive chunks, about 4 per worker (fewer round trips, still balanced)."""
    n = len(specs)
    size = max(1, -(-n // (4 * max(1, workers))))
    return [list(specs[i:i + size]) for i in range(0, n, size)]


def _ordered(results: list[dict], n: int) -> list[dict]:
    out = sorted(results, key=lambda r: r["index"])
    if [r["index"] for r in out] != list(range(n)):
        raise ExecutorError("the executor returned an incomplete set of cells")
    return out


def run_local(specs: Sequence[CellSpec], workers: int | None = None,
              progress: Progress | None = None) -> list[dict]:
    """The cells on ``workers`` local processes (1: in this process)."""
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    n = len(specs)
    results: list[dict] = []
    if workers == 1 or n <= 1:
        for part in chunks(specs, 1):
            results += run_chunk(part)
            if progress:
                progress(len(results), n)
        return _ordered(results, n)
    ctx = multiprocessing.get_context("spawn")
    saved = {k: os.environ.get(k) for k in WORKER_ENV}
    os.environ.update(WORKER_ENV)       # inherited by the workers spawned now
    try:
        pool = ProcessPoolExecutor(max_workers=min(workers, n), mp_context=ctx)
        futures = [pool.submit(run_chunk, part) for part in chunks(specs, workers)]
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    with pool:
        for f in as_completed(futures):
            results += f.result()
            if progress:
                progress(len(results), n)
    return _ordered(results, n)


def run_dask(specs: Sequence[CellSpec], address: str, progress: Progress | None = None,
             timeout: float = 30.0) -> list[dict]:
    """The cells on the Dask cluster whose scheduler is at ``address``."""
    try:
        from distributed import Client, as_completed as dask_completed
    except ImportError:
        raise ExecutorError("--dask needs the optional extra 'dask' (the distributed "
                            "package): pip install 'smc-runtime[dask]'") from None
    try:
        client = Client(address, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        raise ExecutorError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    try:
        n_workers = max(1, len(client.scheduler_info().get("workers", {})))
        futures = client.map(run_chunk, chunks(specs, n_workers), pure=False)
        n = len(specs)
        results: list[dict] = []
        for f in dask_completed(futures):
            results += f.result()
            if progress:
                progress(len(results), n)
        return _ordered(results, n)
    finally:
        client.close()


def run_cells(specs: Sequence[CellSpec], *, workers: int | None = None, dask: str | None = None,
              progress: Progress | None = None) -> list[dict]:
    """:func:`run_dask` when ``dask`` is given, else :func:`run_local`."""
    if dask is not None:
        return run_dask(specs, dask, progress)
    return run_local(specs, workers, progress)


__all__ = ["ExecutorError", "chunks", "default_workers", "run_cells", "run_dask", "run_local"]
