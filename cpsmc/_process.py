"""Child processes and scratch folders that never outlive the cpsmc process that made them.

- :func:`die_with_parent`, a ``preexec_fn``: the child gets SIGKILL when its parent dies
  (Linux ``PR_SET_PDEATHSIG``), so a ``kill -9`` of cpsmc leaves no ns-3 program running.
- :func:`sigterm_raises`: SIGTERM raises :class:`Terminated` (a ``KeyboardInterrupt``), so
  ``finally`` blocks and context managers run as on Ctrl-C: ``subprocess.run`` kills its
  child and a ``TemporaryDirectory`` is removed.
- :func:`scratch_folder` names a scratch folder after the process that owns it, and
  removes the folders of owners that are gone (a ``kill -9`` runs no clean-up), so they
  do not pile up.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import signal
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "Terminated",
    "die_with_parent",
    "sigterm_raises",
    "scratch_folder",
    "remove_orphaned_scratch",
    "NS3_SCRATCH",
]

#: The prefix of the ns-3 runs' scratch folders (:func:`cpsmc.realloop.ns3.simulate_network`).
NS3_SCRATCH = "cpsmc-ns3-"

#: ``PR_SET_PDEATHSIG`` of ``<linux/prctl.h>``.
_PR_SET_PDEATHSIG = 1


class Terminated(KeyboardInterrupt):
    """SIGTERM (or another signal) stopped the command.

    Attributes
    ----------
    signum : int
        The signal (the exit status is ``128 + signum``).
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def die_with_parent(parent: int | None = None) -> Any:
    """A ``preexec_fn`` for :mod:`subprocess` that makes the child die with its parent.

    Parameters
    ----------
    parent : int, optional
        The parent's pid (``os.getpid()`` of the caller by default): if it is already gone
        when the child starts, the child exits at once.
    """
    parent = os.getpid() if parent is None else parent

    def preexec() -> None:
        if sys.platform.startswith("linux"):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the signal was armed
            os._exit(1)

    return preexec


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`Terminated` in the main thread (elsewhere
    this does nothing: only the main thread may set handlers)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise Terminated(signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


def remove_orphaned_scratch(prefix: str) -> int:
    """Remove the ``{prefix}{pid}-*`` folders in the temp folder whose process is gone;
    the number removed.

    Parameters
    ----------
    prefix : str
        The folders' name prefix, e.g. :data:`NS3_SCRATCH`.
    """
    removed = 0
    root = Path(tempfile.gettempdir())
    for folder in root.glob(f"{prefix}*-*"):
        pid_text = folder.name[len(prefix) :].split("-", 1)[0]
        if not (pid_text.isascii() and pid_text.isdigit()) or not folder.is_dir() or folder.is_symlink():
            continue
        if int(pid_text) != os.getpid() and not _alive(int(pid_text)):
            shutil.rmtree(folder, ignore_errors=True)
            removed += 1
    return removed


@contextlib.contextmanager
def scratch_folder(prefix: str) -> Iterator[Path]:
    """A scratch folder ``{prefix}{pid}-XXXX`` in the temp folder, removed at the end; the
    folders of the same prefix left by processes that no longer run are removed first.

    Parameters
    ----------
    prefix : str
        The folder's name prefix, e.g. ``"cpsmc-ns3-"``.
    """
    remove_orphaned_scratch(prefix)
    with tempfile.TemporaryDirectory(prefix=f"{prefix}{os.getpid()}-") as scratch:
        yield Path(scratch)
