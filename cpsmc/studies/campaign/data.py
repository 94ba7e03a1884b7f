"""The dataset of a campaign on disk: chunk files, their checks, and the fingerprint.

A campaign folder holds ``campaign.json`` (spec, versions and the fingerprint of
everything that determines the rows), ``points/point_NNN.toml`` and ``results/*.parquet``,
one file per finished chunk, each written to a temporary name and renamed, so that a
chunk file is complete or absent.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import ScenarioError

__all__ = [
    "CampaignError",
    "METRIC_COLUMNS",
    "KEY_COLUMNS",
    "load_table",
    "chunk_path",
    "write_chunk",
    "check_chunk",
    "digest",
    "fingerprint_changes",
]

METRIC_COLUMNS = (
    "reach_time",
    "settling_time",
    "iae_x",
    "tv_u",
    "s_band_amplitude",
    "s_tail_amplitude",
    "max_abs_u",
    "final_x_norm",
    "delay_invariance",
)
#: The columns that say which run a row is.
KEY_COLUMNS = ("point", "controller", "backend", "run", "seed")


class CampaignError(ScenarioError):
    """A campaign spec or dataset is invalid (raised before any run starts)."""


def digest(data: Any) -> str:
    """SHA-256 of ``data`` as canonical JSON (sorted keys): equal data, equal digest.

    Parameters
    ----------
    data : object
        JSON-able data.
    """
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=repr)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def fingerprint_changes(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """What differs between two fingerprints, one phrase per entry (empty: the same).

    Parameters
    ----------
    old, new : dict
        Two fingerprints.
    """
    changes = []
    for key in sorted(set(old) | set(new)):
        before, after = old.get(key, "<absent>"), new.get(key, "<absent>")
        if before == after:
            continue
        if key == "base_scenario":
            changes.append(f"the base scenario's content (digest {str(before)[:12]} -> {str(after)[:12]})")
        else:
            changes.append(f"{key} {_short(before)} -> {_short(after)}")
    return changes


def _short(value: Any) -> str:
    text = json.dumps(value, sort_keys=True, default=repr)
    return text if len(text) <= 80 else text[:77] + "..."


def chunk_path(out: Path, key: tuple[int, str, str, int]) -> Path:
    """``results/pPPP-CONTROLLER-BACKEND-IIII.parquet`` of one chunk.

    Parameters
    ----------
    out : pathlib.Path
        The campaign folder.
    key : (int, str, str, int)
        ``(point, controller, backend, index)``.
    """
    point, controller, backend, index = key
    slug = controller.replace("#", "c")
    return out / "results" / f"p{point:03d}-{slug}-{backend.replace(':', '_')}-{index:04d}.parquet"


def write_chunk(path: Path, table: dict[str, np.ndarray]) -> None:
    """Write one chunk atomically: a temporary file, flushed, then renamed.

    Parameters
    ----------
    path : pathlib.Path
        The chunk file.
    table : dict
        Its columns.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(path.name + ".tmp")
    pq.write_table(pa.table(table), temporary)
    with open(temporary, "rb") as handle:
        os.fsync(handle.fileno())
    temporary.replace(path)


def check_chunk(path: Path, expected: dict[str, np.ndarray]) -> str | None:
    """None if the chunk file holds exactly the expected rows (key columns equal to
    ``expected``), else why not.

    Parameters
    ----------
    path : pathlib.Path
        A chunk file.
    expected : dict
        The key columns it must hold.
    """
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path, columns=list(expected))
    except Exception as exc:  # pyarrow raises several types for a cut or foreign file
        return f"unreadable ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
    rows = len(next(iter(expected.values())))
    if table.num_rows != rows:
        return f"holds {table.num_rows} rows but the chunk has {rows}"
    for name, values in expected.items():
        got = table.column(name).to_numpy(zero_copy_only=False)
        if not np.array_equal(got.astype(values.dtype), values):
            return f"its {name} column differs from the spec's"
    return None


def load_table(out: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """The whole dataset as columns, sorted by point, controller, backend and run.

    Parameters
    ----------
    out : path-like
        The campaign folder.

    Raises
    ------
    CampaignError
        If the folder holds no results, or a chunk file cannot be read (naming it, and
        how to repair it: ``--resume`` recomputes bad chunks).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out)
    files = sorted((out / "results").glob("*.parquet"))
    if not files:
        raise CampaignError(f"{out} holds no results (results/*.parquet)")
    tables = []
    for file in files:
        try:
            tables.append(pq.read_table(file))
        except Exception as exc:
            raise CampaignError(
                f"{file} cannot be read ({type(exc).__name__}); run the campaign again "
                "with resume=True to recompute it",
                parameter="resume",
            ) from exc
    table = pa.concat_tables(tables, promote_options="default")
    columns = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    order = np.lexsort((columns["run"], columns["backend"], columns["controller"], columns["point"]))
    return {name: values[order] for name, values in columns.items()}
