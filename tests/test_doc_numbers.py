"""Every measured number the docs quote is read from a committed output file.

A number in a page is followed by a marker naming the file it comes from and where in it,
as an HTML comment the site does not show::

    the layer's radius is 0.5688<!--@ analysis/psmc/analysis.json spectral_radius -->

- The path is relative to the page's folder; the file is committed, and
  ``docs/numbers.toml`` names the command that writes it.
- In a JSON file the key is a path of names and list indices joined by ``/``
  (``methods/layer/iterations``, ``feedback/1/reaching/value``).
- In a CSV file it is ``FILTER/COLUMN[/INDEX]``: the first row whose columns match every
  ``name=value`` of FILTER (joined by ``&``; ``*`` for the first row), the column's cell,
  and the INDEX-th number in the cell (0 by default: cells may hold ``0.75 [0.70, 0.80]``).
- An optional last word ``*FACTOR`` scales the file's value (``*1000`` for s to ms).

The printed number must be the file's value rounded to the digits printed (a ``%`` after
it: the file holds the fraction). On the pages this test covers, a decimal number, a
number in scientific notation or a percentage that is not marked must be one of the
page's declared inputs, ``<!-- inputs: 0.01 0.5 10 % -->`` (the parameters the page
sets, not what it measured).
"""

from __future__ import annotations

import csv
import json
import math
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
#: The pages whose every measured number must be marked: every hand-written page (the
#: top level, the study pages and the API pages); the folders below hold the committed
#: outputs the pages quote, as their commands write them.
COVERED = sorted([*DOCS.glob("*.md"), *(DOCS / "studies").glob("*.md"), *(DOCS / "api").glob("*.md")])
NUMBER = r"[-+]?(?:\d+\.\d+|\d+)(?:[eE][-+]?\d+)?"
MARKER = re.compile(rf"({NUMBER})(\s?%)?<!--@\s+(\S+)\s+(.+?)\s*-->")
INPUTS = re.compile(r"<!--\s*inputs:(.*?)-->", re.S)
MEASURED = re.compile(
    r"(?<![\w.\-/=#])(?:\d+\.\d+(?:[eE][-+]?\d+)?|\d+[eE][-+]?\d+|\d+(?:\.\d+)?\s?%)(?![\w.]*\w)"
)


def _pages_with_markers() -> list[Path]:
    return [p for p in sorted(DOCS.rglob("*.md")) if "generated" not in p.parts and "<!--@" in p.read_text()]


def _resolve_json(data: object, key: str) -> object:
    for part in key.split("/"):
        if isinstance(data, list):
            data = data[int(part)]
        elif isinstance(data, dict):
            data = data[part]
        else:
            raise KeyError(f"{part!r}: {type(data).__name__} has no parts")
    return data


def _resolve_csv(path: Path, key: str) -> float:
    parts = key.split("/")
    filters, column = parts[0], parts[1]
    index = int(parts[2]) if len(parts) > 2 else 0
    with path.open(newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    wanted = {} if filters == "*" else dict(item.split("=", 1) for item in filters.split("&"))

    def matches(row: dict[str, str]) -> bool:
        for name, value in wanted.items():
            cell = row[name].strip()
            try:  # grid values written by a float sweep: 0.049999999999999996 is 0.05
                if not math.isclose(float(cell), float(value), rel_tol=1e-9, abs_tol=1e-12):
                    return False
            except ValueError:
                if cell != value:
                    return False
        return True

    row = next(row for row in rows if matches(row))
    numbers = re.findall(NUMBER, row[column])
    return float(numbers[index])


def value_of(page: Path, file: str, key: str) -> float:
    """The number a marker names (the factor applied)."""
    factor = 1.0
    words = key.split()
    if len(words) > 1 and words[-1].startswith("*"):
        factor, key = float(words[-1][1:]), " ".join(words[:-1])
    path = (page.parent / file).resolve()
    if path.suffix == ".json":
        value = _resolve_json(json.loads(path.read_text(encoding="utf-8")), key)
    elif path.suffix == ".csv":
        value = _resolve_csv(path, key)
    else:
        raise ValueError(f"{file}: a marker reads JSON or CSV files")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{file} {key} is {value!r}, not a number")
    return float(value) * factor


def agrees(printed: str, value: float) -> bool:
    """Whether ``printed`` is ``value`` rounded to the digits it shows."""
    mantissa, _, exponent = printed.lower().partition("e")
    decimals = len(mantissa.split(".")[1]) if "." in mantissa else 0
    step = 10.0 ** (-decimals + (int(exponent) if exponent else 0))
    return abs(float(printed) - value) <= 0.5 * step * (1 + 1e-9) + 1e-300


def _markers(page: Path) -> list[tuple[str, str, str, str, int]]:
    text = page.read_text(encoding="utf-8")
    return [
        (m.group(1), m.group(2) or "", m.group(3), m.group(4), text[: m.start()].count("\n") + 1)
        for m in MARKER.finditer(text)
    ]


@pytest.mark.parametrize("page", _pages_with_markers(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_marked_number_is_the_files(page):
    wrong = []
    for printed, percent, file, key, line in _markers(page):
        try:
            value = value_of(page, file, key)
        except (KeyError, IndexError, StopIteration, ValueError, TypeError, FileNotFoundError) as exc:
            wrong.append(f"line {line}: {printed} <- {file} {key}: {type(exc).__name__}: {exc}")
            continue
        if percent:
            value *= 100.0
        if not agrees(printed, value):
            wrong.append(
                f"line {line}: the page says {printed}{percent.strip()}, {file} {key} holds {value!r}"
            )
    assert not wrong, "\n".join(wrong)


def _registry() -> dict[str, str]:
    from cpsmc._validation import parse_toml

    return parse_toml((DOCS / "numbers.toml").read_text(encoding="utf-8"), "docs/numbers.toml")["outputs"]


def test_every_marked_file_is_committed_and_has_its_command():
    registry = _registry()
    tracked = set(
        subprocess.run(["git", "ls-files", "docs"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    )
    missing = []
    for page in _pages_with_markers():
        for _, _, file, _, line in _markers(page):
            relative = (page.parent / file).resolve().relative_to(DOCS).as_posix()
            owner = next(
                (
                    folder
                    for folder in registry
                    if relative == folder or relative.startswith(folder.rstrip("/") + "/")
                ),
                None,
            )
            if owner is None:
                missing.append(
                    f"{page.relative_to(ROOT)}:{line}: docs/numbers.toml names no command for {relative}"
                )
            if tracked and f"docs/{relative}" not in tracked:
                missing.append(f"{page.relative_to(ROOT)}:{line}: docs/{relative} is not committed")
    assert not missing, "\n".join(sorted(set(missing)))


def test_every_command_of_the_registry_names_a_script_or_command_that_exists():
    for folder, command in _registry().items():
        words = command.split()
        assert words[0] in ("cpsmc", "python"), (folder, command)
        if words[0] == "python":
            assert (ROOT / words[1]).exists(), (folder, command)
        assert f"docs/{folder}".rstrip("/") in command or folder.split("/")[0] in command, (folder, command)


def _prose(text: str) -> str:
    """The text without code blocks, inline code, HTML comments, links' targets and the
    ``<!-- file: PATH -->`` blocks (a committed output shown as written, compared with its
    file by :func:`test_every_table_a_page_shows_from_a_file_is_the_files`). A table row typed in the page is
    prose: its numbers must be marked."""
    text = re.sub(r"<!-- file: .*?<!-- /file -->", "", text, flags=re.S)
    # a benchmark's rendering of its committed JSON (tested equal to it below)
    text = re.sub(r"<!-- bench: .*?<!-- /bench -->", "", text, flags=re.S)
    text = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
    text = re.sub(r"`[^`]*`", "", text)  # inline code, also when it wraps a line
    text = re.sub(r"<!--.*?-->", "", text, flags=re.S)
    text = re.sub(r"\]\([^)]*\)", "]", text)
    return text


@pytest.mark.parametrize("page", COVERED, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_measured_number_is_left_unmarked(page):
    text = page.read_text(encoding="utf-8")
    declared = set()
    for block in INPUTS.findall(text):
        declared.update(
            word.strip() for word in re.split(r"[;\s]+", block.replace(" %", "%")) if word.strip()
        )
    marked = MARKER.sub("", text)  # the marked numbers go, with their markers
    loose = []
    for number, line in (
        (m.group(0).replace(" ", ""), _prose(marked)[: m.start()].count("\n") + 1)
        for m in MEASURED.finditer(_prose(marked))
    ):
        if number not in declared:
            loose.append(f"{number} (near line {line} of the page without code)")
    assert not loose, (
        f"{page.relative_to(ROOT)}: unmarked numbers (mark them or declare them as inputs): {loose}"
    )


def test_the_rule_that_compares():
    assert agrees("0.569", 0.5688) and not agrees("0.569", 0.5684)
    assert agrees("9.2e-29", 9.21e-29) and not agrees("9.2e-29", 9.3e-29)
    assert agrees("195", 194.6) and not agrees("195", 194.4)
    assert math.isfinite(float("1.2e6")) and agrees("1.2e6", 1.23e6)


def test_the_generated_c_speed_table_is_the_committed_runs():
    """The table in docs/codegen.md is benchmarks/bench_codegen.py's rendering of the
    committed docs/bench/codegen.json (the script writes both; a hand edit fails here)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_codegen", ROOT / "benchmarks" / "bench_codegen.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    results = json.loads((DOCS / "bench" / "codegen.json").read_text(encoding="utf-8"))
    page = (DOCS / "codegen.md").read_text(encoding="utf-8")
    block = re.search(r"<!-- bench: codegen -->\n(.*?)<!-- /bench -->", page, re.S)
    assert block and block.group(1) == bench.render_table(results)
    assert bench.render_table(results) in (DOCS / "bench" / "codegen.md").read_text(encoding="utf-8")


def test_the_real_loop_tables_are_the_committed_runs():
    """docs/real-loop.md's tables are benchmarks/real_loop.py's renderings of the committed
    docs/real-loop/results.json (the script writes both; a hand edit fails here), and
    results.md is the same rendering."""
    import importlib.util

    from cpsmc._records import generated_blocks

    spec = importlib.util.spec_from_file_location("real_loop", ROOT / "benchmarks" / "real_loop.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    report = json.loads((DOCS / "real-loop" / "results.json").read_text(encoding="utf-8"))
    page = (DOCS / "real-loop.md").read_text(encoding="utf-8")
    blocks = {m.group("name"): m.group("body") for m in generated_blocks("bench").finditer(page)}
    assert set(blocks) == set(bench.PAGE_TABLES)
    results = (DOCS / "real-loop" / "results.md").read_text(encoding="utf-8")
    for name, render in bench.PAGE_TABLES.items():
        assert blocks[name] == render(report), name
        assert render(report) in results, name


def test_the_benchmark_tables_are_the_committed_runs():
    """docs/benchmarks.md's tables are benchmarks/bench_tables.py's renderings of the
    committed outputs, and docs/bench/results_summary.json is its summary of
    results.json (a hand edit of either fails here)."""
    import importlib.util

    from cpsmc._records import generated_blocks

    spec = importlib.util.spec_from_file_location("bench_tables", ROOT / "benchmarks" / "bench_tables.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    page = (DOCS / "benchmarks.md").read_text(encoding="utf-8")
    blocks = {m.group("name"): m.group("body") for m in generated_blocks("bench").finditer(page)}
    assert set(blocks) == set(bench.TABLES)
    for name in bench.TABLES:
        assert blocks[name] == bench.render(name), name
    results = json.loads((DOCS / "bench" / "results.json").read_text(encoding="utf-8"))
    committed = json.loads((DOCS / "bench" / "results_summary.json").read_text(encoding="utf-8"))
    assert not _close(committed, json.loads(json.dumps(bench.summary(results))))


def test_every_table_a_page_shows_from_a_file_is_the_files():
    """A ``<!-- file: PATH -->`` block of a page holds that committed output as written
    (refresh: ``cpsmc._records.update_file_blocks``); docs/reproduction.md's tables are."""
    from cpsmc._records import generated_blocks, update_file_blocks

    pages = [p for p in sorted(DOCS.rglob("*.md")) if "<!-- file: " in p.read_text(encoding="utf-8")]
    assert DOCS / "reproduction.md" in pages
    for page in pages:
        text = page.read_text(encoding="utf-8")
        for block in generated_blocks("file").finditer(text):
            assert (page.parent / block.group("name")).is_file(), block.group("name")
        assert update_file_blocks(text, page.parent) == text, page


def _close(committed: object, now: object, path: str = "") -> list[str]:
    """Where two JSON values differ beyond rounding: relative 1e-6, and values within 1e-9
    of each other are equal (another BLAS or CPU may reorder a sum, and a value at the
    rounding level, such as a residual of 1e-13, is then another rounding)."""
    if isinstance(committed, dict) and isinstance(now, dict):
        if committed.keys() != now.keys():
            return [f"{path}: keys {sorted(committed)} != {sorted(now)}"]
        return [d for key in committed for d in _close(committed[key], now[key], f"{path}/{key}")]
    if isinstance(committed, list) and isinstance(now, list):
        if len(committed) != len(now):
            return [f"{path}: {len(committed)} entries != {len(now)}"]
        return [
            d
            for i, (a, b) in enumerate(zip(committed, now, strict=True))
            for d in _close(a, b, f"{path}/{i}")
        ]
    if isinstance(committed, float) or isinstance(now, float):
        ok = math.isclose(float(committed), float(now), rel_tol=1e-6, abs_tol=1e-9)  # type: ignore[arg-type]
        return [] if ok else [f"{path}: committed {committed!r}, now {now!r}"]
    return [] if committed == now else [f"{path}: committed {committed!r}, now {now!r}"]


def test_the_outputs_that_take_seconds_are_what_their_commands_write_now():
    """docs/reference/offset.json and docs/analysis/check.json rerun here (seconds each):
    a change of the code that moves a number the pages quote fails, not only a hand edit."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("offset_numbers", ROOT / "benchmarks" / "offset_numbers.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    committed = json.loads((DOCS / "reference" / "offset.json").read_text(encoding="utf-8"))
    committed.pop("versions")
    assert not _close(committed, script.offsets())

    check = subprocess.run(
        [sys.executable, "-m", "cpsmc", "check", "cpsmc/model/systems/paper_example.toml", "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    committed = json.loads((DOCS / "analysis" / "check.json").read_text(encoding="utf-8"))
    assert not _close(committed, json.loads(check.stdout))
