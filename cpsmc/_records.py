"""Typed results: the base of every record cpsmc returns and writes.

A result (a run's metrics and events, an analysis, a certificate, a design, a summary
file) is a frozen dataclass deriving from :class:`Record`: :meth:`Record.to_dict` gives
it as plain data in the key order of the file it is written to, :meth:`Record.to_json`
as that file's text. The writers use these, so each file has one schema: the record's.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = [
    "Record",
    "jsonable",
    "OMIT_EMPTY",
    "documented_fields",
    "fields_markdown",
    "update_record_blocks",
    "markdown_cell",
    "regenerate_blocks",
    "generated_blocks",
]


class Record:
    """A typed result with its plain-data and JSON forms."""

    __slots__ = ()

    def to_dict(self) -> dict[str, Any]:
        """The record as plain data: its fields in order, records inside converted, and a
        field declared with ``metadata={"omit_empty": True}`` left out when it is None or
        empty."""
        assert dataclasses.is_dataclass(self)
        data: dict[str, Any] = {}
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.metadata.get("omit_empty") and (
                value is None or (isinstance(value, (tuple, list, dict)) and not value)
            ):
                continue
            data[field.name] = _plain(value)
        return data

    def as_dict(self) -> dict[str, Any]:
        """:meth:`to_dict` (its name in earlier releases)."""
        return self.to_dict()

    def to_json(self, indent: int | None = 2) -> str:
        """The record as JSON text (NaN and infinities become null, as in every file)."""
        return json.dumps(jsonable(self.to_dict()), indent=indent)


#: The metadata of a field :meth:`Record.to_dict` leaves out when it is None or empty.
OMIT_EMPTY = {"omit_empty": True}


def _plain(value: Any) -> Any:
    if isinstance(value, Record):
        return value.to_dict()
    if isinstance(value, (tuple, list)) and value and all(isinstance(v, Record) for v in value):
        return [v.to_dict() for v in value]
    if isinstance(value, dict) and value and all(isinstance(v, Record) for v in value.values()):
        return {k: v.to_dict() for k, v in value.items()}
    return value


def jsonable(value: Any) -> Any:
    """``value`` with records, numpy values and non-finite floats made JSON-able (NaN and
    infinities become null: "never reached", "no limit")."""
    if isinstance(value, Record) or (hasattr(value, "to_dict") and callable(value.to_dict)):
        return jsonable(value.to_dict())
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    np = sys.modules.get("numpy")  # a value holds numpy objects only once numpy is imported
    if np is not None and isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if np is not None and isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float) or (np is not None and isinstance(value, np.floating)):
        return None if not math.isfinite(float(value)) else float(value)
    return value


def documented_fields(record: type) -> list[tuple[str, str, str]]:
    """``(name, type, description)`` of each entry of the numpydoc ``Attributes`` (or
    ``Parameters``) section of ``record``'s docstring, in order (``a, b : type`` gives
    two entries)."""
    import inspect
    import re

    doc = inspect.getdoc(record) or ""
    found = re.search(r"^(Attributes|Parameters)\n-+\n(.*)", doc, re.M | re.S)
    entries: list[tuple[list[str], str, list[str]]] = []
    for line in (found.group(2) if found else "").splitlines():
        if not line.strip():
            continue
        if not line.startswith(" "):
            if re.fullmatch(r"-+", line.strip()):  # the underline of the next section
                entries.pop()
                break
            names, _, kind = line.partition(" : ")
            entries.append(([n.strip() for n in names.split(",")], kind.strip(), []))
        elif entries:
            entries[-1][2].append(line.strip())
    return [(name, kind, " ".join(text)) for names, kind, text in entries for name in names]


def fields_markdown(record: type) -> str:
    """The fields of ``record`` (a :class:`Record` dataclass) as a Markdown table, from
    its docstring's ``Attributes``."""
    rows = ["| key | type | meaning |", "|---|---|---|"]
    omitted = {f.name for f in dataclasses.fields(record) if f.metadata.get("omit_empty")}
    for name, kind, text in documented_fields(record):
        note = " (omitted when empty)" if name in omitted and "omitted" not in text else ""
        rows.append(f"| `{name}` | {_markdown(kind)} | {_markdown(text)}{note} |")
    return "\n".join(rows) + "\n"


def markdown_cell(text: str) -> str:
    """Text as a Markdown table cell: a pipe outside a code span escaped (inside one the
    table reads it as text)."""
    import re

    parts = re.split(r"(`[^`]*`)", text)
    return "".join(part if part.startswith("`") else part.replace("|", "&#124;") for part in parts)


def _markdown(text: str) -> str:
    """numpydoc text as a Markdown table cell: roles and ````code```` as code spans."""
    import re

    text = re.sub(
        r":\w+:`~?([^`]+)`",
        lambda m: f"`{m.group(1).split('.')[-1] if '~' in m.group(0) else m.group(1)}`",
        text,
    )
    return markdown_cell(re.sub(r"``([^`]+)``", r"`\1`", text))


def generated_blocks(tag: str) -> re.Pattern[str]:
    """The pattern of a page's generated blocks ``<!-- TAG: NAME -->`` .. ``<!-- /TAG -->``
    (group ``name``)."""
    return re.compile(rf"(<!-- {tag}: (?P<name>[\w./-]+) -->\n)(?P<body>.*?)(<!-- /{tag} -->)", re.S)


def regenerate_blocks(text: str, tag: str, render: Callable[[str], str]) -> str:
    """``text`` with the body of every ``<!-- TAG: NAME -->`` block replaced by
    ``render(NAME)``."""
    return generated_blocks(tag).sub(lambda m: m.group(1) + render(m.group("name")) + m.group(4), text)


def update_file_blocks(text: str, folder: Path) -> str:
    """``text`` with every ``<!-- file: PATH -->`` block holding the file ``folder/PATH``
    (a table a command wrote, shown in a page as written)."""
    return regenerate_blocks(text, "file", lambda name: (folder / name).read_text(encoding="utf-8"))


def update_record_blocks(text: str) -> str:
    """``text`` with every ``<!-- record: module.Class -->`` block regenerated."""
    import importlib

    def table(path: str) -> str:
        module, _, name = path.rpartition(".")
        return fields_markdown(getattr(importlib.import_module(module), name))

    return regenerate_blocks(text, "record", table)
