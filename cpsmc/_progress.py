"""Progress of the long commands on standard error: a tqdm bar where it is a terminal,
nothing otherwise or inside :func:`quiet` (``--quiet``, and ``--json`` into a pipe).

:func:`progress` counts items; :func:`working` is a step without a count (a compilation,
an ns-3 run, an exact analysis): its start is said in one line (on a terminal, with the
time it has taken so far), and its end with its duration.
"""

from __future__ import annotations

import contextlib
import contextvars
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

__all__ = ["progress", "quiet", "working", "shown"]

T = TypeVar("T")
_QUIET: contextvars.ContextVar[bool] = contextvars.ContextVar("cpsmc_quiet", default=False)

#: Seconds between two updates of a step's elapsed time on a terminal.
TICK = 0.5


@contextlib.contextmanager
def quiet(enabled: bool = True) -> Iterator[None]:
    """Within the block, no progress is shown (``--quiet``)."""
    token = _QUIET.set(bool(enabled) or _QUIET.get())
    try:
        yield
    finally:
        _QUIET.reset(token)


def shown() -> bool:
    """Whether progress is shown here: not within :func:`quiet`."""
    return not _QUIET.get()


def _terminal() -> bool:
    return bool(getattr(sys.stderr, "isatty", lambda: False)())


def progress(items: Iterable[T], total: int | None = None, what: str = "") -> Iterable[T]:
    """``items``, with a bar while they are consumed when standard error is a terminal
    and :func:`quiet` is not in force (logs and pipes get nothing)."""
    if _QUIET.get() or not _terminal():
        return items
    from tqdm import tqdm

    return tqdm(items, total=total, desc=what or None, file=sys.stderr, leave=False)


@contextlib.contextmanager
def working(what: str) -> Iterator[None]:
    """A step that cannot be counted: ``cpsmc: WHAT ...`` on standard error when it
    starts (with the elapsed time ticking on a terminal) and ``cpsmc: WHAT: done in T s``
    when it ends; nothing within :func:`quiet`. A step that fails says nothing more (its
    error does)."""
    if _QUIET.get():
        yield
        return
    start = time.perf_counter()
    stop = threading.Event()
    ticker = None
    if _terminal():
        from tqdm import tqdm

        bar = tqdm(
            total=None, desc=f"cpsmc: {what}", bar_format="{desc} ... {elapsed}", file=sys.stderr, leave=False
        )

        def tick() -> None:
            while not stop.wait(TICK):
                bar.refresh()

        ticker = threading.Thread(target=tick, daemon=True)
        ticker.start()
    else:
        print(f"cpsmc: {what} ...", file=sys.stderr, flush=True)
    try:
        yield
    finally:
        stop.set()
        if ticker is not None:
            ticker.join()
            bar.close()
    print(f"cpsmc: {what}: done in {time.perf_counter() - start:.1f} s", file=sys.stderr, flush=True)
