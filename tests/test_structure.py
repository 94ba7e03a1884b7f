"""The package's layers: every import of every module points down the declared table.

The table is the one docs/architecture.md shows. A function-level import counts as
much as a module-level one: an import moved into a function to dodge a cycle still
breaks the layering.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "cpsmc"

#: Private helpers every layer may import (they import nothing above them).
PRIVATE = {
    "errors",
    "_validation",
    "_files",
    "_version",
    "_typing",
    "_progress",
    "_process",
    "_records",
    "_threads",
    "_seeds",
}

#: Each subpackage, bottom up, with the subpackages it may import (besides itself).
LAYERS: dict[str, set[str]] = {
    "model": set(),
    "network": set(),
    "qp": {"model"},
    "control": {"model", "qp"},
    "codegen": {"model", "network", "qp", "control"},
    "sim": {"model", "network", "qp", "control", "codegen"},
    "io": {"model", "network", "qp", "control", "codegen", "sim"},
    "realloop": {"model", "network", "qp", "control", "codegen", "sim", "io"},
    "analysis": {"model", "network", "qp", "control", "codegen", "sim", "io"},
    "studies": {"model", "network", "qp", "control", "codegen", "sim", "io", "realloop", "analysis"},
    "cli": {"model", "network", "qp", "control", "codegen", "sim", "io", "realloop", "analysis", "studies"},
}

#: Old names kept for one release: a package holding only an ``__init__`` that imports its new name.
ALIASES = {"net": "realloop"}


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        yield path, parts


def _imports(path: Path, parts: tuple[str, ...]):
    """Absolute names of the cpsmc modules ``path`` imports, with their line numbers."""
    package = parts[:-1]  # the package a relative import starts from (for __init__ too)
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(package[: len(package) - (node.level - 1)])
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            if name == "cpsmc" or name.startswith("cpsmc."):
                yield name, node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == "cpsmc" or alias.name.startswith("cpsmc."):
                    yield alias.name, node.lineno


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def test_the_top_level_holds_only_the_entry_points_errors_and_private_helpers():
    files = {p.name for p in PACKAGE.glob("*.py")}
    allowed = {"__init__.py", "__main__.py", "errors.py"}
    assert {f for f in files if f not in allowed and not f.startswith("_")} == set()
    folders = {p.name for p in PACKAGE.iterdir() if p.is_dir() and p.name != "__pycache__"}
    assert folders == set(LAYERS) | set(ALIASES)


@pytest.mark.parametrize("old, new", sorted(ALIASES.items()))
def test_an_old_name_is_only_an_alias_of_its_new_one(old, new):
    import importlib
    import warnings

    assert [p.name for p in (PACKAGE / old).glob("*.py")] == ["__init__.py"]
    imported = {name for name, _ in _imports(PACKAGE / old / "__init__.py", ("cpsmc", old, "__init__"))}
    assert imported == {f"cpsmc.{new}"}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        alias = importlib.reload(importlib.import_module(f"cpsmc.{old}"))
        sub = importlib.import_module(f"cpsmc.{old}.loop")
    assert any(
        issubclass(w.category, DeprecationWarning) and f"cpsmc.{new}" in str(w.message) for w in caught
    )
    assert sub is importlib.import_module(f"cpsmc.{new}.loop")  # the same module, not a copy
    assert set(alias.__all__) == set(importlib.import_module(f"cpsmc.{new}").__all__)


@pytest.mark.parametrize("layer", sorted(LAYERS | {a: set() for a in ALIASES}))
def test_every_subpackage_says_what_it_holds_and_may_import(layer):
    doc = ast.get_docstring(ast.parse((PACKAGE / layer / "__init__.py").read_text()))
    assert doc, f"cpsmc.{layer} has no module docstring"
    assert "import" in doc.lower(), f"cpsmc.{layer}'s docstring does not say what it may import"


def test_every_import_points_down_the_layers():
    wrong = []
    for path, parts in _modules():
        own = parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in LAYERS) else None
        if own in ALIASES:
            continue  # held by test_an_old_name_is_only_an_alias_of_its_new_one
        if len(parts) == 2 and parts[1] in ("__init__", "__main__"):
            continue  # the package root re-exports the public API; __main__ calls the CLI
        for name, line in _imports(path, parts):
            target = _layer(name)
            if name == "cpsmc":
                wrong.append(f"{'/'.join(parts)}.py:{line} imports the package root")
                continue
            if target in PRIVATE:
                continue
            if own is None:  # a private helper: imports nothing from the layers
                wrong.append(f"{'/'.join(parts)}.py:{line} (a private helper) imports {name}")
                continue
            if target != own and target not in LAYERS[own]:
                wrong.append(f"{'/'.join(parts)}.py:{line}: cpsmc.{own} may not import {name}")
    assert wrong == []


def test_the_layer_table_is_a_strict_order():
    # a layer's allowed imports never include a layer that may import it back
    for layer, allowed in LAYERS.items():
        for other in allowed:
            assert layer not in LAYERS[other], f"{layer} and {other} may import each other"


def test_import_cpsmc_loads_no_optional_or_heavy_package():
    import subprocess
    import sys

    code = (
        "import sys, cpsmc; print(sorted({m.split('.')[0] for m in sys.modules} & "
        "{'matplotlib', 'pyarrow', 'tqdm', 'osqp', 'daqp', 'qpsolvers', 'casadi', 'control', 'distributed'}))"
    )
    loaded = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert loaded.stdout.strip() == "[]"


def test_the_package_ships_its_type_marker():
    assert (PACKAGE / "py.typed").exists()


def test_the_repository_root_holds_only_documented_entries():
    """Every tracked top-level entry is listed under "The repository" in
    docs/architecture.md (scratch outputs committed by mistake fail here)."""
    import re
    import shutil
    import subprocess

    root = PACKAGE.parent
    if shutil.which("git") is None or not (root / ".git").exists():
        pytest.skip("not a git checkout: the tracked files are unknown")
    tracked = subprocess.run(
        ["git", "ls-files"], cwd=root, capture_output=True, text=True, timeout=60, check=True
    ).stdout.split()
    entries = {path.split("/")[0] for path in tracked}
    page = (root / "docs" / "architecture.md").read_text()
    section = page.split("## The repository", 1)[1].split("\n## ", 1)[0]
    documented = {name.rstrip("/") for name in re.findall(r"^\| `([^`]+)` \|", section, flags=re.M)}
    assert entries - documented == set(), "undocumented entries at the repository root"
    assert documented - entries == set(), "docs/architecture.md lists entries the repository lacks"
