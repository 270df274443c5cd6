"""Threads for the compiled loops (codec, fit).

The compiled walk (:mod:`srbf.codec.walk`) and lifting (:mod:`srbf.codec.lifting`) release the GIL, and
planes are coded and transformed independently, so threads that share the caller's
arrays give exactly the serial bytes without copying anything per worker.  Below
``THREAD_MIN_COEFFICIENTS`` coefficients in all the work stays in the calling thread.
"""
from __future__ import annotations

import collections
import itertools
import os
from concurrent.futures import ThreadPoolExecutor

__all__ = ["THREAD_MIN_COEFFICIENTS", "plane_threads", "map_threads", "read_ahead"]

THREAD_MIN_COEFFICIENTS = 1 << 16


def plane_threads(n_planes: int, coefficients: int) -> int:
    """Threads for ``n_planes`` independent planes of ``coefficients`` in all: one per core
    (at most 16 and ``n_planes``), or 1 for small work."""
    if coefficients < THREAD_MIN_COEFFICIENTS or n_planes < 2:
        return 1
    return max(1, min(os.cpu_count() or 1, n_planes, 16))


def map_threads(fn, n: int, threads: int) -> list:
    """``[fn(i) for i in range(n)]``, in ``threads`` threads (in order)."""
    if threads <= 1 or n < 2:
        return [fn(i) for i in range(n)]
    with ThreadPoolExecutor(min(threads, n)) as ex:
        return list(ex.map(fn, range(n)))


def read_ahead(jobs, depth: int, start_next: str = "before"):
    """Run ``jobs`` — zero-argument functions that each start some reads on a pool and
    return their futures — at most ``depth`` jobs ahead, and yield each job's results (a
    list, in order of its futures), in job order.  ``start_next='before'`` starts the next
    job before yielding (reading continues while the consumer works); ``'after'`` only when
    the consumer asks for the next result (when a job writes into a buffer the consumer
    holds until then).  If a read fails or the consumer stops, what is pending is cancelled."""
    it = iter(jobs)
    pending = collections.deque(job() for job in itertools.islice(it, depth))
    try:
        while pending:
            futs = pending.popleft()
            res = [f.result() for f in futs]
            if start_next == "before":
                job = next(it, None)
                if job is not None:
                    pending.append(job())
            yield res
            if start_next == "after":
                job = next(it, None)
                if job is not None:
                    pending.append(job())
    finally:
        for futs in pending:
            for f in futs:
                f.cancel()
