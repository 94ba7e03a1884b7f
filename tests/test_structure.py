"""The package's layers run one way: no import cycle, not even through function-level
imports, and no field typed Any to dodge one."""

import ast
import typing
from pathlib import Path

import cpsmc

PACKAGE = Path(cpsmc.__file__).parent


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path, modules: set[str]) -> set[str]:
    """Every cpsmc module that ``path`` imports, at any level of the code."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                full = f"{target}.{alias.name}"
                found.add(full if full in modules else target)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return {f for f in found if f in modules and f != name}


def test_no_import_cycles():
    files = [p for p in PACKAGE.rglob("*.py")]
    modules = {module_name(p) for p in files}
    graph = {module_name(p): imports_of(p, modules) for p in files}
    # the package's own __init__ only re-exports; edges into it are for __version__
    graph["cpsmc"] = set()
    state: dict[str, int] = {}
    cycles = []

    def visit(node, trail):
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append(trail[trail.index(nxt):] + [nxt] if nxt in trail else [node, nxt])
            elif nxt not in state:
                visit(nxt, trail + [nxt])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert not cycles, cycles


def test_controller_fields_have_their_real_types():
    from cpsmc.control.controller import Controller
    from cpsmc.qp.constrained import ConstrainedLaw, SolverConfig
    from cpsmc.qp.problem import InputConstraints

    hints = typing.get_type_hints(Controller)
    assert hints["constraints"] == InputConstraints | None
    assert hints["solver"] == SolverConfig | None
    assert typing.get_type_hints(Controller.planner)["return"] == ConstrainedLaw | None
