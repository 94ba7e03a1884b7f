"""Where a campaign's chunks run: in this process, a pool of worker processes, or a Dask
cluster; and what keeps a run safe while they do (the folder lock, SIGTERM as an
interrupt, the parent watchdog of the workers, the progress line).

Workers return their rows to this process, which alone writes the dataset, so no
worker needs the output folder (nor the same working directory).
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
from collections.abc import Generator, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ..._progress import shown
from ...errors import BackendNotFound
from .chunks import run_chunk
from .data import (
    CampaignError,
)
from .spec import CampaignSpec

__all__ = ["execute", "Progress", "locked", "dask_client"]


def _job(
    args: tuple[CampaignSpec, tuple[int, str, str, int]],
) -> tuple[tuple[int, str, str, int], dict[str, np.ndarray]]:
    """One chunk in a worker: its rows go back to the process that writes the dataset,
    so no worker needs the output folder (nor the same working directory)."""
    spec, key = args
    return key, run_chunk(spec, *key)


#: The spec of this pool worker, sent once when the worker starts (see :func:`_pool`).
_WORKER_SPEC: CampaignSpec | None = None


def _worker_init(parent: int, spec: CampaignSpec) -> None:
    """In a pool worker: keep the spec, leave Ctrl-C to the parent, die at once on SIGTERM
    (the parent's handler, inherited through fork, would turn it into an exception the
    pool catches and the worker would go on to its next chunk), and exit when the parent
    is gone (a SIGKILLed parent cannot stop its workers itself)."""
    global _WORKER_SPEC
    _WORKER_SPEC = spec
    os.environ["CPSMC_THREADS"] = "1"  # the workers share the processors: no threads of their own
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.2)
        os._exit(1)

    threading.Thread(target=watch, name="cpsmc-parent-watch", daemon=True).start()


def _worker_job(key: tuple[int, str, str, int]) -> tuple[tuple[int, str, str, int], dict[str, np.ndarray]]:
    if _WORKER_SPEC is None:  # pragma: no cover - only if the initializer did not run
        raise CampaignError("a campaign worker has no spec")
    return key, run_chunk(_WORKER_SPEC, *key)


class Progress:
    """A tqdm bar on a terminal, plain periodic lines otherwise. The rate counts only the
    chunks computed in this session (not those found on disk when resuming).

    Parameters
    ----------
    total : int
        Chunks in the campaign.
    done : int
        Chunks already on disk.
    stream : file-like, optional
        Where to write (standard error by default).
    """

    def __init__(self, total: int, done: int, stream: Any = None) -> None:
        self.total, self.done, self.initial = total, done, done
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.last = 0.0
        self.bar = None
        self.silent = not shown()  # --quiet: neither a bar nor lines
        if not self.silent and getattr(self.stream, "isatty", lambda: False)():
            from tqdm import tqdm

            # tqdm's rate is (n - initial) / elapsed: the chunks found on disk do not count
            self.bar = tqdm(total=total, initial=done, unit="chunk", file=self.stream)

    def step(self) -> None:
        self.done += 1
        if self.silent:
            return
        if self.bar is not None:
            self.bar.update(1)
            return
        now = time.perf_counter()
        if now - self.last > 5.0 or self.done == self.total:
            self.last = now
            rate = (self.done - self.initial) / max(now - self.start, 1e-9)
            eta = (self.total - self.done) / rate if rate > 0 else math.inf
            print(
                f"campaign: {self.done}/{self.total} chunks, {rate:.2f} chunks/s, eta {eta:.0f} s",
                file=self.stream,
                flush=True,
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@contextmanager
def locked(out: Path) -> Iterator[None]:
    """Hold ``out/.lock`` so that two campaigns never write into one folder.

    Parameters
    ----------
    out : pathlib.Path
        The campaign folder.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - no flock on Windows: no lock
        yield
        return
    handle = open(out / ".lock", "a+")  # noqa: SIM115 - held for the whole run
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise CampaignError(
                f"another cpsmc campaign is writing into {out}; wait for it to finish, or choose another out",
                parameter="out",
            ) from None
        yield
    finally:
        handle.close()


def dask_client(address: str | Any) -> tuple[Any, bool]:
    """A Dask client (and whether this function made it), connected before anything is
    written; an unreachable or malformed address is a CampaignError.

    Parameters
    ----------
    address : str or distributed.Client
        A scheduler address, or a client.
    """
    try:
        from distributed import Client
    except ImportError as exc:
        raise BackendNotFound('dask.distributed is not installed: pip install "cpsmc[dask]"') from exc
    if isinstance(address, Client):
        return address, False
    if not isinstance(address, str) or "://" not in address and ":" not in address:
        raise CampaignError(
            f"dask {address!r} is not a scheduler address; give one such as "
            "tcp://127.0.0.1:8786 (printed by `dask scheduler`)",
            parameter="dask",
        )
    _probe_tcp(address)
    try:
        return Client(address, timeout=10), True
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise CampaignError(
            f"dask {address}: cannot connect to a Dask scheduler there "
            f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); start one "
            "with `dask scheduler` and give the address it prints",
            parameter="dask",
        ) from None


def _probe_tcp(address: str) -> None:
    """Fail at once on a TCP address where nothing listens (Dask itself retries for its
    whole timeout before it gives up)."""
    import socket

    rest = address[len("tcp://") :] if address.startswith("tcp://") else address
    if "://" in rest:
        return  # another transport (tls, ws, inproc): Dask checks it
    host, _, port = rest.rpartition(":")
    host = host.strip("[]") or "127.0.0.1"
    if not port.isdigit():
        raise CampaignError(
            f"dask {address}: the port {port!r} is not a number; give e.g. tcp://127.0.0.1:8786",
            parameter="dask",
        )
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as exc:
        raise CampaignError(
            f"dask {address}: no Dask scheduler answers there ({exc.strerror or exc}); start "
            "one with `dask scheduler` and give the address it prints",
            parameter="dask",
        ) from None


def execute(
    spec: CampaignSpec, todo: list[tuple[int, str, str, int]], workers: int, client: Any
) -> Generator[tuple[tuple[int, str, str, int], dict[str, np.ndarray]], None, None]:
    """Compute the chunks, yielding each as it finishes (in any order).

    Parameters
    ----------
    spec : CampaignSpec
        The campaign.
    todo : list of (int, str, str, int)
        The chunks to compute.
    workers : int
        Processes on this machine (1: in this process).
    client : distributed.Client or None
        A Dask client to run on instead.
    """
    jobs = [(spec, key) for key in todo]
    if not jobs:
        return
    if client is not None:
        from distributed import as_completed

        futures = client.map(_job, jobs, pure=False)
        try:
            for future in as_completed(futures):
                yield future.result()
        finally:
            client.cancel(futures)
    elif workers > 1:
        yield from _pool(jobs, workers)
    else:
        for job in jobs:
            yield _job(job)


def _pool(jobs: list[Any], workers: int) -> Iterator[Any]:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    spec = jobs[0][0]
    # the spec goes to each worker once; a job is its 4-tuple key, so the queue to the
    # workers never fills a pipe that a stopped worker no longer reads (which would hang
    # this process at exit)
    pool = ProcessPoolExecutor(
        max_workers=min(workers, len(jobs)), initializer=_worker_init, initargs=(os.getpid(), spec)
    )
    try:
        pending = {pool.submit(_worker_job, key) for _, key in jobs}
        while pending:
            # short waits keep this process responsive to Ctrl-C and SIGTERM
            finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for future in finished:
                yield future.result()
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def _stop_pool(pool: Any) -> None:
    """Cancel what is queued and end the workers now (not after their current chunk)."""
    terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        return
    # before shutdown, which forgets them: the interpreter's exit would then wait for
    # every queued chunk
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    for process in processes:
        process.join(timeout=5)
