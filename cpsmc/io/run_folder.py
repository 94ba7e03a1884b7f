"""The run-folder protocol: how a result folder is written so that it is complete or
says it is not. ``cpsmc simulate`` writes through :class:`RunFolder`; every command checks
its folder with :func:`check_out_dir` before any work.

1. The folder is checked before any work (an existing file, or a path below a file, is
   refused), so a bad ``out`` costs nothing.
2. An old ``summary.json`` is removed before the first new file: a folder holding a
   ``summary.json`` always means a complete run.
3. Every file is written through a temporary file and a rename (:mod:`cpsmc._files`):
   a kill leaves the old file or the new one, never a cut one.
4. ``summary.json`` is written last.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ..errors import CPSMCError

__all__ = ["RunFolder", "check_out_dir", "SUMMARY"]

#: The file whose presence says that a run's folder is complete.
SUMMARY = "summary.json"


def check_out_dir(out: Path, parameter: str = "out") -> Path:
    """Refuse an output folder that is an existing file, before any work is done.

    Parameters
    ----------
    out : pathlib.Path
        The folder (created later if missing).
    parameter : str
        The name given to ``out`` in error messages (the command line passes its flag).

    Returns
    -------
    pathlib.Path
        ``out`` as a path.

    Raises
    ------
    CPSMCError
        If ``out`` is a file, or a path below a file.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CPSMCError(
            f"{parameter} {out} is an existing file; give a folder (it is created if missing)",
            parameter="out",
        )
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise CPSMCError(
                    f"{parameter} {out}: {parent} is a file, so the folder cannot be created", parameter="out"
                )
            break
    _probe(out, parameter)
    return out


def _probe(out: Path, parameter: str) -> None:
    """Create ``out`` and a file in it, then remove what was created: a folder that cannot
    be written (read-only, under /proc, a full disk) is refused before any work."""
    created = []
    try:
        for folder in [*reversed(out.parents), out]:
            if not folder.exists():
                folder.mkdir()
                created.append(folder)
        probe = out / f".cpsmc-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise CPSMCError(
            f"{parameter} {out} cannot be written ({exc.strerror}); give a folder you can write to",
            parameter="out",
        ) from None
    finally:
        for folder in reversed(created):
            try:
                folder.rmdir()
            except OSError:
                pass


class RunFolder:
    """A result folder written by the protocol of this module.

    Parameters
    ----------
    out : str or pathlib.Path
        The folder; checked at once.
    parameter : str
        Its name in error messages.

    Attributes
    ----------
    path : pathlib.Path
        The folder.
    written : list of pathlib.Path
        The files written so far, in order.
    """

    def __init__(self, out: str | Path, parameter: str = "out") -> None:
        self.path = check_out_dir(Path(out), parameter)
        self.written: list[Path] = []
        self._started = False

    def start(self) -> Path:
        """Create the folder and remove an old summary (step 2); idempotent.

        Returns
        -------
        pathlib.Path
            The folder.
        """
        if not self._started:
            self.path.mkdir(parents=True, exist_ok=True)
            (self.path / SUMMARY).unlink(missing_ok=True)
            self._started = True
        return self.path

    def add(self, paths: Path | list[Path]) -> None:
        """Record files written into the folder by another writer.

        Parameters
        ----------
        paths : pathlib.Path or list of pathlib.Path
            What was written.
        """
        self.written.extend([paths] if isinstance(paths, Path) else paths)

    def finish(self, summary: dict[str, Any]) -> Path:
        """Write ``summary.json`` last (step 4).

        Parameters
        ----------
        summary : dict
            Its content (made JSON-safe by :func:`~cpsmc.io.output.write_json`).

        Returns
        -------
        pathlib.Path
            The summary's path.
        """
        self.start()
        from .output import write_json  # numpy: only when a summary is written

        path = write_json(self.path / SUMMARY, summary)
        self.written.append(path)
        return path
