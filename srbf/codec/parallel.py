"""Forked worker processes for the codec's Python-bound walks.

The coding walk holds the GIL, so threads would not help; planes and maps are coded
independently, so splitting them between processes gives exactly the serial bytes and
maps.  Below ``PROCESS_MIN_PIXELS`` map pixels in all, forking costs more than it saves.
"""
from __future__ import annotations

import multiprocessing as mp
import os
from multiprocessing import shared_memory

import numpy as np

__all__ = ["PROCESS_MIN_PIXELS", "fork_ok", "worker_count", "map_rows_in_processes"]

PROCESS_MIN_PIXELS = 1 << 21


def fork_ok() -> bool:
    """Whether this platform can fork worker processes."""
    return "fork" in mp.get_all_start_methods()


def worker_count(n_jobs: int, pixels: int) -> int:
    """Processes for ``n_jobs`` independent jobs over ``pixels`` in all: one per core (at
    most 8 and ``n_jobs``), or 1 when the work is too small to pay for forking."""
    if pixels < PROCESS_MIN_PIXELS or n_jobs < 4 or not fork_ok():
        return 1
    return max(1, min(os.cpu_count() or 1, 8, n_jobs))


def _rows_job(args):
    fn, name, shape, rows, items = args
    shm = shared_memory.SharedMemory(name=name)
    try:
        arr = np.ndarray(shape, np.float32, buffer=shm.buf)
        for r, item in zip(rows, items):
            arr[r] = fn(item)
    finally:
        del arr
        shm.close()
    return True


def map_rows_in_processes(fn, items, out: np.ndarray, nproc: int) -> None:
    """``out[i] = fn(items[i])`` for every i, in ``nproc`` forked processes writing straight
    into shared memory (``fn`` must be a module-level function; ``out`` float32)."""
    shm = shared_memory.SharedMemory(create=True, size=out.nbytes)
    try:
        n = len(items)
        parts = [list(range(t, n, nproc)) for t in range(nproc)]
        jobs = [(fn, shm.name, out.shape, rows, [items[r] for r in rows]) for rows in parts if rows]
        with mp.get_context("fork").Pool(len(jobs)) as pool:
            pool.map(_rows_job, jobs)
        out[...] = np.ndarray(out.shape, np.float32, buffer=shm.buf)
    finally:
        shm.close()
        shm.unlink()
