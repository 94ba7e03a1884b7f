"""The dataset of a campaign on disk: chunk files, their checks, and the fingerprint.

A campaign folder holds ``campaign.json`` (spec, versions and the fingerprint of
everything that determines the rows), ``points/point_NNN.toml`` and ``results/*.parquet``,
one file per finished chunk, each written to a temporary name and renamed, so that a
chunk file is complete or absent.

Each chunk file says what it is in its Parquet metadata (key ``cpsmc``): the digests of
the spec's fingerprint and of its point's scenario, its coordinates, the digest of its
key columns and a SHA-256 of its content; it is written with Parquet page checksums.
:func:`read_chunk` verifies all of it (page checksums included) and never raises on a
bad file: it says what is wrong. ``campaign.json`` records what every chunk must say,
so a report can check a dataset without the spec's files.
"""

from __future__ import annotations

import hashlib
import json
import os
import stat
from pathlib import Path
from typing import Any

import numpy as np

from ..._validation import read_text
from ...errors import ScenarioError

__all__ = [
    "CampaignError",
    "METRIC_COLUMNS",
    "KEY_COLUMNS",
    "load_table",
    "chunk_path",
    "write_chunk",
    "check_chunk",
    "read_chunk",
    "content_checksum",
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
        elif isinstance(before, dict) and isinstance(after, dict):  # name the entries that differ
            changes += [f"{key}.{change}" for change in fingerprint_changes(before, after)]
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


#: The Parquet metadata key of a chunk's record.
METADATA_KEY = b"cpsmc"


def content_checksum(table: Any) -> str:
    """SHA-256 of a chunk's columns: names, Arrow types and values, in name order.

    Parameters
    ----------
    table : pyarrow.Table
        The columns.
    """
    hasher = hashlib.sha256()
    for name in sorted(table.column_names):
        field = table.schema.field(name)
        values = table.column(name).to_numpy(zero_copy_only=False)
        hasher.update(f"{name}\0{field.type}\0{field.nullable}\0".encode())
        if values.dtype.kind in "OUS":  # text: its UTF-8, each value ended by a NUL
            hasher.update(b"text\0" + b"".join(str(v).encode("utf-8") + b"\0" for v in values.tolist()))
        else:
            hasher.update(values.dtype.str.encode() + b"\0" + np.ascontiguousarray(values).tobytes())
    return hasher.hexdigest()


def write_chunk(path: Path, table: dict[str, np.ndarray], record: dict[str, str]) -> None:
    """Write one chunk atomically (a temporary file, flushed, then renamed), with its
    record and content checksum in the metadata and Parquet page checksums.

    Parameters
    ----------
    path : pathlib.Path
        The chunk file.
    table : dict
        Its columns.
    record : dict
        What the chunk must say of itself (:meth:`CampaignSpec.chunk_record`).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(path.name + ".tmp")
    arrow = pa.table(table)
    metadata = {METADATA_KEY: json.dumps({**record, "content": content_checksum(arrow)}).encode("utf-8")}
    pq.write_table(arrow.replace_schema_metadata(metadata), temporary, write_page_checksum=True)
    with open(temporary, "rb") as handle:
        os.fsync(handle.fileno())
    temporary.replace(path)


def read_chunk(path: Path, record: dict[str, str]) -> tuple[Any, str | None]:
    """A chunk file's table if it is the chunk ``record`` describes, intact; else
    ``(None, why not)``. Never raises on a bad file.

    Checked: the Parquet page checksums, the record in the metadata (spec, point,
    coordinates, key columns) and the content checksum.

    Parameters
    ----------
    path : pathlib.Path
        A chunk file.
    record : dict
        What it must say (:meth:`CampaignSpec.chunk_record`, or ``campaign.json``).
    """
    import pyarrow.parquet as pq

    try:
        if not stat.S_ISREG(os.stat(path).st_mode):  # a folder or a pipe in a chunk's place: never read
            return None, "is not a regular file"
        table = pq.read_table(path, page_checksum_verification=True)
        stored = json.loads((table.schema.metadata or {}).get(METADATA_KEY, b"{}").decode("utf-8"))
        if not isinstance(stored, dict) or "content" not in stored:
            return None, "carries no cpsmc record (not written by this version of cpsmc)"
        for field, what in (
            ("spec", "another spec"),
            ("point", "another point's scenario"),
            ("chunk", "another chunk"),
            ("keys", "other runs or seeds"),
        ):
            if stored.get(field) != record.get(field):
                return None, f"was written for {what}"
        if content_checksum(table) != stored["content"]:
            return None, "does not match its content checksum (the file was changed)"
    except Exception as exc:  # pyarrow, JSON and UTF-8 raise many types for a damaged file
        first = str(exc).splitlines()[0] if str(exc) else ""
        return None, f"is unreadable ({type(exc).__name__}: {first[:120]})"
    return table, None


def check_chunk(path: Path, record: dict[str, str]) -> str | None:
    """None if the chunk file is the chunk ``record`` describes, intact, else why not
    (:func:`read_chunk`).

    Parameters
    ----------
    path : pathlib.Path
        A chunk file.
    record : dict
        What it must say.
    """
    return read_chunk(path, record)[1]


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

    out = Path(out)
    files = sorted((out / "results").glob("*.parquet"))
    if not files:
        raise CampaignError(f"{out} holds no results (results/*.parquet)")
    try:
        text = read_text(out / "campaign.json", "the campaign's record", CampaignError)
    except CampaignError:
        if (out / "campaign.json").exists():  # there but unreadable (a pipe, a folder): say so
            raise
        text = ""
    try:
        records = json.loads(text)["chunks"]
        if not isinstance(records, dict):
            raise TypeError("chunks is not a table")
    except (ValueError, KeyError, TypeError):
        raise CampaignError(
            f"{out}/campaign.json is missing, damaged or from an older cpsmc: it does not say what "
            "each chunk must hold; run the campaign again into a new folder"
        ) from None
    tables = []
    for file in files:
        record = records.get(file.name)
        if record is None:
            raise CampaignError(
                f"{file} is not a chunk of this campaign (its name is not in campaign.json); remove it",
            )
        table, problem = read_chunk(file, record)
        if problem is not None:
            raise CampaignError(
                f"{file} {problem}; run the campaign again with resume=True to recompute it",
                parameter="resume",
            )
        tables.append(table.replace_schema_metadata(None))
    missing = sorted(set(records) - {file.name for file in files})
    if missing:  # the report is of every chunk the spec defines, or of none
        raise CampaignError(
            f"{out} lacks {len(missing)} of its {len(records)} chunks (first: results/{missing[0]}); "
            "run the campaign again with resume=True to compute them",
            parameter="resume",
        )
    table = pa.concat_tables(tables, promote_options="default")
    columns = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    order = np.lexsort((columns["run"], columns["backend"], columns["controller"], columns["point"]))
    return {name: values[order] for name, values in columns.items()}
