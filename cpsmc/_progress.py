"""Progress bars of the long commands: a tqdm bar on standard error when it is a terminal,
nothing otherwise or inside :func:`quiet` (``--quiet``)."""

from __future__ import annotations

import contextlib
import contextvars
import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

__all__ = ["progress", "quiet"]

T = TypeVar("T")
_QUIET: contextvars.ContextVar[bool] = contextvars.ContextVar("cpsmc_quiet", default=False)


@contextlib.contextmanager
def quiet(enabled: bool = True) -> Iterator[None]:
    """Within the block, no progress bar is drawn (``--quiet``)."""
    token = _QUIET.set(bool(enabled) or _QUIET.get())
    try:
        yield
    finally:
        _QUIET.reset(token)


def progress(items: Iterable[T], total: int | None = None, what: str = "") -> Iterable[T]:
    """``items``, with a bar while they are consumed when standard error is a terminal
    and :func:`quiet` is not in force (logs and pipes get nothing)."""
    if _QUIET.get() or not getattr(sys.stderr, "isatty", lambda: False)():
        return items
    from tqdm import tqdm

    return tqdm(items, total=total, desc=what or None, file=sys.stderr, leave=False)
