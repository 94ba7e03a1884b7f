"""Run a campaign into a folder: check the folder against the spec (fingerprint, chunks on
disk), compute only what is missing, write each finished chunk at once, and keep every
finished chunk when interrupted (``resume`` finishes the run).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import warnings
from pathlib import Path
from typing import Any

from ..._files import atomic_write_text
from ..._process import NS3_SCRATCH, Terminated, remove_orphaned_scratch, sigterm_raises
from ..._validation import read_text
from ...errors import CPSMCWarning
from ...io.output import SOLVER_PACKAGES, versions, write_json
from ...io.plotting import check_format
from ...io.scenario import to_toml
from .data import (
    CampaignError,
    check_chunk,
    chunk_path,
    fingerprint_changes,
    write_chunk,
)
from .executors import Progress, dask_client, execute, locked
from .report import write_analysis_table, write_report
from .spec import CampaignSpec, cell

__all__ = ["run_campaign", "CampaignInterrupted"]


class CampaignInterrupted(KeyboardInterrupt):
    """A campaign stopped by SIGINT (Ctrl-C) or SIGTERM; every finished chunk is on disk.

    Attributes
    ----------
    out : pathlib.Path
        The campaign folder.
    done, total : int
        Chunks on disk and chunks in the campaign.
    signal_number : int
        The signal that stopped it (the exit status is ``128 + signal_number``).
    """

    def __init__(self, out: Path, done: int, total: int, signal_number: int) -> None:
        super().__init__(f"campaign interrupted with {done} of {total} chunks done in {out}")
        self.out, self.done, self.total, self.signal_number = out, done, total, signal_number


def _prepare(spec: CampaignSpec, out: Path, resume: bool) -> list[tuple[int, str, str, int]]:
    """Check the folder against the spec, repair it, and return the chunks to compute.
    Nothing is written before every check has passed."""
    results = out / "results"
    existing = sorted(results.glob("*.parquet")) if results.exists() else []
    if existing and not resume:
        raise CampaignError(
            f"{out} already holds {len(existing)} chunk files; pass resume=True to finish it, "
            "or choose another out",
            parameter="resume",
        )
    fingerprint = spec.fingerprint()
    if existing:
        try:  # a regular file only: a pipe put in its place must not hang the resume
            recorded = json.loads(read_text(out / "campaign.json", "campaign.json", CampaignError)).get(
                "fingerprint"
            )
        except (CampaignError, ValueError, AttributeError):
            recorded = None
        if not isinstance(recorded, dict):
            raise CampaignError(
                f"resume: {out}/campaign.json is missing or holds no fingerprint, so the "
                "chunks on disk cannot be matched to this spec; run it into another out",
                parameter="resume",
            )
        changes = fingerprint_changes(recorded, fingerprint)
        if changes:
            raise CampaignError(
                f"resume: {out} was made with another spec: {'; '.join(changes)}. "
                "Nothing was written; resume with the spec it was made with, or choose "
                "another out",
                parameter="resume",
            )
    for stray in results.glob("*.tmp") if results.exists() else []:
        stray.unlink()  # a chunk cut mid-write by a kill: never renamed, never counted
    every = spec.chunks()
    wanted = {chunk_path(out, key): key for key in every}
    for path in existing:
        key = wanted.get(path)
        problem = "is not a chunk of this spec" if key is None else check_chunk(path, spec.chunk_record(key))
        if problem is not None:
            warnings.warn(
                f"{path.name} {problem}: removed{'' if key is None else ', recomputing it'}",
                CPSMCWarning,
                stacklevel=3,
            )
            if path.is_dir() and not path.is_symlink():  # a folder in a chunk's place
                shutil.rmtree(path)
            else:
                path.unlink()
    return [key for key in every if not chunk_path(out, key).exists()]


def run_campaign(
    spec: CampaignSpec,
    out: str | os.PathLike[str],
    *,
    workers: int = 1,
    dask: str | Any | None = None,
    resume: bool = False,
    report: bool = True,
    stop_after: int | None = None,
    fmt: str = "png",
) -> Path:
    """Run every chunk of a campaign and write the dataset into ``out``.

    Parameters
    ----------
    spec : CampaignSpec
    out : path-like
        ``campaign.json`` (spec, versions, fingerprint), ``points/point_NNN.toml`` and
        ``results/*.parquet`` (one file per finished chunk).
    workers : int
        Processes (1: in this process). They stop when this process stops, however it
        stops.
    dask : str or distributed.Client, optional
        A Dask scheduler address (or a client) to run the chunks on instead; connected
        before anything is written.
    resume : bool
        Keep the chunks already written and compute only the missing ones; without it
        an existing dataset is an error (nothing is overwritten by accident). The spec
        must have the fingerprint recorded in the dataset; a chunk file that is cut,
        empty or foreign is removed and recomputed (with a :class:`CPSMCWarning`).
    report : bool
        Write the report (:func:`cpsmc.studies.campaign.report.write_report`) at the end.
    stop_after : int, optional
        Stop after this many chunks (to test interruption and resume).
    fmt : {"png", "pdf", "svg"}
        Format of the report's figures.

    Returns
    -------
    pathlib.Path
        ``out``, made absolute.

    Raises
    ------
    CampaignError
        Before anything is written: an existing dataset without ``resume``, a spec that
        differs from the dataset's, a folder another campaign is writing into, an
        unreachable Dask scheduler.
    CampaignInterrupted
        On SIGINT or SIGTERM: in-flight chunks are dropped, finished ones are on disk.
    """
    check_format(fmt)
    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise CampaignError(f"out {out} is an existing file; give a folder", parameter="out")
    client, own_client = dask_client(dask) if dask is not None else (None, False)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with locked(out):
            todo = _prepare(spec, out, resume)
            write_json(
                out / "campaign.json",
                {
                    "spec": spec.raw,
                    "source": Path(spec.source).name,
                    "axes": list(spec.axes),
                    "points": [list(map(cell, p)) for p in spec.points],
                    "fingerprint": spec.fingerprint(),
                    "versions": versions(SOLVER_PACKAGES),
                    # what each chunk file must say of itself (campaign report checks it)
                    "chunks": {chunk_path(out, key).name: spec.chunk_record(key) for key in spec.chunks()},
                },
            )
            (out / "points").mkdir(exist_ok=True)
            for point in range(len(spec.points)):
                atomic_write_text(out / "points" / f"point_{point:03d}.toml", to_toml(spec.resolved[point]))
            total = len(spec.chunks())
            progress = Progress(total, total - len(todo))
            if stop_after is not None:
                todo = todo[:stop_after]
            results = execute(spec, todo, workers, client)
            try:
                with sigterm_raises():  # SIGTERM stops it as Ctrl-C does
                    for key, table in results:
                        write_chunk(chunk_path(out, key), table, spec.chunk_record(key))
                        progress.step()
            except KeyboardInterrupt as exc:
                results.close()  # stops the workers now, wherever the interrupt came
                done = sum(chunk_path(out, key).exists() for key in spec.chunks())
                signum = exc.signum if isinstance(exc, Terminated) else signal.SIGINT
                raise CampaignInterrupted(out, done, total, int(signum)) from None
            finally:
                progress.close()
                # a worker stopped mid-chunk ran no clean-up: remove its ns-3 scratch folder
                remove_orphaned_scratch(NS3_SCRATCH)
    finally:
        if own_client and client is not None:
            client.close()
    if report and stop_after is None:
        write_report(out, fmt)
        if spec.analysis:
            write_analysis_table(spec, out)
    return out
