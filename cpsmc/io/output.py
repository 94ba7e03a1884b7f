"""Result files: ``trajectory.npz``, ``trajectory.csv``, ``summary.json``, tables."""

from __future__ import annotations

import csv
import io
import json
import math
import platform
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from .._files import atomic_write_bytes, atomic_write_text
from .._records import jsonable
from ..sim.simulate import SimulationResult
from .names import SignalNames

__all__ = ["write_trajectory", "write_json", "write_table", "versions", "trajectory_arrays"]


#: The QP solver and peer packages whose versions benchmark results record.
SOLVER_PACKAGES = (
    "osqp",
    "daqp",
    "qpsolvers",
    "casadi",
    "quadprog",
    "proxsuite",
    "clarabel",
    "piqp",
    "highspy",
    "do-mpc",
)


def versions(extra: tuple[str, ...] = ()) -> dict[str, str]:
    """Versions of Python, cpsmc and the packages results depend on (plus ``extra``).

    Parameters
    ----------
    extra : tuple of str
        Further packages to record.
    """
    out = {"python": platform.python_version()}
    for package in ("cpsmc", "numpy", "scipy", "matplotlib", *extra):
        try:
            out[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            out[package] = "not installed"
    return out


def trajectory_arrays(result: SimulationResult) -> dict[str, np.ndarray]:
    """The arrays of ``trajectory.npz``; shapes as in :class:`SimulationResult`.

    Parameters
    ----------
    result : SimulationResult
        One run.
    """
    arrays = {
        "t": result.t,
        "x": result.x,
        "u": result.u,
        "s": result.s,
        "delay_lumped": result.delay_lumped,
        "delay_applied": result.delay_applied,
    }
    if result.delay_ca is not None and result.delay_sc is not None:
        arrays["delay_ca"] = result.delay_ca
        arrays["delay_sc"] = result.delay_sc
    if result.u_delay_free is not None:
        arrays["u_delay_free"] = result.u_delay_free
    if result.r is not None:
        arrays["r"] = result.r
    if result.solver_log is not None:  # statuses by name (Status.value), not by position
        for key, value in result.solver_log.arrays().items():
            arrays[f"qp_{key}"] = value
    return arrays


def write_trajectory(
    result: SimulationResult, directory: Path, stem: str = "trajectory", names: SignalNames | None = None
) -> list[Path]:
    """Write ``{stem}.npz`` and ``{stem}.csv`` (one row per sample ``k = 0..steps``;
    the last row has no input or delay). With a reference, ``s`` is ``C (x - x_s)`` and
    the last columns ``r1 ..`` are the reference in force at each step.

    Parameters
    ----------
    result : SimulationResult
        One run.
    directory : pathlib.Path
        The folder.
    stem : str
        The files' name without suffix.
    names : SignalNames, optional
        The states' and inputs' names for the CSV header (``x1 ..``, ``u1 ..`` by default).
    """
    directory.mkdir(parents=True, exist_ok=True)
    npz = directory / f"{stem}.npz"
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **trajectory_arrays(result))  # type: ignore[arg-type]
    atomic_write_bytes(npz, buffer.getvalue())
    n, m = result.x.shape[1], result.u.shape[1]
    names = names or SignalNames.default(n, m)
    header = (
        ["k", "t"]
        + list(names.states)
        + [f"s{i + 1}" for i in range(m)]
        + list(names.inputs)
        + ["delay_lumped", "delay_applied"]
        + ([] if result.r is None else [f"r{i + 1}" for i in range(result.r.shape[1])])
    )
    path = directory / f"{stem}.csv"
    with io.StringIO(newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for k in range(result.steps + 1):
            row: list[Any] = [k, f"{result.t[k]:.10g}"]
            row += [f"{v:.17g}" for v in result.x[k]] + [f"{v:.17g}" for v in result.s[k]]
            if k < result.steps:
                row += [f"{v:.17g}" for v in result.u[k]]
                row += [int(result.delay_lumped[k]), int(result.delay_applied[k])]
            else:
                row += [""] * (m + 2)
            if result.r is not None:
                row += [f"{v:.17g}" for v in result.r[k]]
            writer.writerow(row)
        atomic_write_text(path, handle.getvalue())
    return [npz, path]


def write_json(path: Path, data: dict[str, Any]) -> Path:
    """Write ``data`` as indented JSON (NaN and inf become null).

    Parameters
    ----------
    path : pathlib.Path
        The file.
    data : dict
        JSON-able data (numpy values and typed records, :class:`~cpsmc._records.Record`, are converted).
    """
    return atomic_write_text(path, json.dumps(jsonable(data), indent=2) + "\n")


def _format(value: Any) -> str:
    if isinstance(value, (float, np.floating)):
        if not math.isfinite(value):
            return "n/a"
        return f"{value:.4g}"
    return str(value).replace("|", "\\|")  # a bare pipe would split the Markdown cell


def write_table(
    directory: Path, stem: str, header: Sequence[str], rows: Sequence[Sequence[Any]]
) -> list[Path]:
    """Write ``{stem}.csv`` (full precision) and ``{stem}.md`` (4 significant digits).

    Parameters
    ----------
    directory : pathlib.Path
        The folder.
    stem : str
        The files' name without suffix.
    header : sequence of str
        Column names.
    rows : sequence of sequence
        The rows.
    """
    directory.mkdir(parents=True, exist_ok=True)
    csv_path = directory / f"{stem}.csv"
    with io.StringIO(newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for row in rows:
            writer.writerow([repr(float(v)) if isinstance(v, (float, np.floating)) else v for v in row])
        atomic_write_text(csv_path, handle.getvalue())
    md_path = directory / f"{stem}.md"
    from ..sim.metrics import NEVER, TIME_METRICS

    times = [str(h) in TIME_METRICS for h in header]

    def cell(value: Any, is_time: bool) -> str:
        if is_time and isinstance(value, (float, np.floating)) and not math.isfinite(value):
            return NEVER  # a time that never came, as every other output says it
        return _format(value)

    lines = ["| " + " | ".join(_format(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v, t) for v, t in zip(row, times, strict=False)) + " |" for row in rows]
    atomic_write_text(md_path, "\n".join(lines) + "\n")
    return [csv_path, md_path]
