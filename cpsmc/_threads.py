"""Runs of a batch split over threads: the compiled loops (ctypes releases the GIL) and
the numpy work on their results (large ufuncs and einsum release it too). Every run is
computed by the same code on its own rows whatever the split, so no number depends on
the number of threads.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from typing import TypeVar

from .errors import ProblemError

__all__ = ["RUNS_PER_THREAD", "run_threads", "over_runs"]

T = TypeVar("T")

#: Fewest runs a thread takes (fewer runs: fewer threads).
RUNS_PER_THREAD = 32


def run_threads(threads: int | None, runs: int) -> int:
    """How many threads ``runs`` are split over: ``threads``, else ``$CPSMC_THREADS``,
    else the processors this process may use; at most one per :data:`RUNS_PER_THREAD`.

    Parameters
    ----------
    threads : int, optional
        Threads asked for (>= 1).
    runs : int
        Runs in the batch.
    """
    if threads is None:
        text = os.environ.get("CPSMC_THREADS", "")
        if text:
            if not text.isdigit() or int(text) < 1:
                raise ProblemError(f"CPSMC_THREADS = {text!r} but must be an integer >= 1")
            threads = int(text)
        else:
            threads = (
                len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
            )
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ProblemError(f"threads = {threads!r} but must be an integer >= 1", parameter="threads")
    return max(1, min(threads, runs // RUNS_PER_THREAD))


def over_runs(part: Callable[[int, int], T], runs: int, threads: int | None = None) -> list[T]:
    """``[part(a, b), ...]`` over consecutive slices ``[a, b)`` of the runs, in order,
    each slice in its own thread (this one takes the first)."""
    count = run_threads(threads, runs)
    edges = [runs * i // count for i in range(count + 1)]
    if count == 1:
        return [part(0, runs)]
    results: list[T | None] = [None] * count
    failures: list[BaseException] = []

    def work(i: int) -> None:
        try:
            results[i] = part(edges[i], edges[i + 1])
        except BaseException as exc:  # raised again in the calling thread
            failures.append(exc)

    workers = [threading.Thread(target=work, args=(i,)) for i in range(1, count)]
    for worker in workers:
        worker.start()
    try:
        work(0)
    finally:
        for worker in workers:
            worker.join()
    if failures:
        raise failures[0]
    return results  # type: ignore[return-value]
