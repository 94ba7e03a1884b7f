"""A Griffe extension for the API pages: the docstrings' Sphinx roles as cross-references.

cpsmc's docstrings are numpydoc, whose cross-references are Sphinx roles
(``:class:`~cpsmc.sim.BatchResult```); mkdocstrings reads Markdown, where a reference is
``[text][identifier]``. Each role becomes one: ``~a.b.C`` shows ``C`` and links to
``a.b.C``, a full path shows itself, and a bare name (``:func:`simulate```) is resolved
in the docstring's scope (``scoped_crossrefs`` in mkdocs.yml), as Sphinx resolves it.

The API pages show each object where its subpackage exports it (``cpsmc.sim.simulate``),
while a docstring may name it where it is defined (``cpsmc.sim.simulate.simulate``): such
a path is rewritten to the exported one. A name outside cpsmc (scipy, numpy, the
standard library) has no page here and is shown as code. A target that still does not
resolve fails ``mkdocs build --strict``.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(?:mod|class|func|meth|data|attr|exc|obj|const):`(~?)([^`<>]+?)`")

#: Top-level packages whose objects have no page on this site.
EXTERNAL = (
    "scipy",
    "numpy",
    "matplotlib",
    "pyarrow",
    "osqp",
    "qpsolvers",
    "casadi",
    "control",
    "dask",
    "flint",
    "tqdm",
    "argparse",
    "string",
    "dataclasses",
    "importlib",
    "pathlib",
    "ctypes",
    "typing",
    "collections",
    "contextlib",
    "signal",
    "subprocess",
    "warnings",
    "json",
)


def anchor(pkg: griffe.Module, target: str, exported: dict[str, str]) -> str:
    """The identifier the API pages show ``target`` under: through re-exports to its
    definition, then to where a subpackage exports it; an attribute without a docstring
    of its own (a dataclass field, an enum member, a constant with a ``#:`` comment, an
    abstract method) is documented by its class or module, so the link goes there."""
    try:
        obj = pkg[target[len(pkg.path) + 1 :]] if target.startswith(pkg.path + ".") else None
    except (KeyError, griffe.AliasResolutionError):
        obj = None
    if obj is None and target.startswith(pkg.path + ".") and "." in target[len(pkg.path) + 1 :]:
        return anchor(pkg, target.rsplit(".", 1)[0], exported)  # documented by its parent
    if obj is None:
        return target  # a bare name: resolved in the docstring's scope
    try:
        obj = obj.final_target if obj.is_alias else obj
    except griffe.AliasResolutionError:
        return target
    if not obj.is_module and obj.docstring is None and obj.parent is not None:
        obj = obj.parent  # not shown on its own: its class or module documents it
    path = obj.path
    parts = path.split(".")
    for cut in range(len(parts), 1, -1):  # the longest defined prefix that is exported
        head = ".".join(parts[:cut])
        if head in exported:
            return ".".join([exported[head], *parts[cut:]])
    return path


def in_scope(obj: griffe.Object, name: str) -> str | None:
    """The path of ``name`` (``X`` or ``X.y``) as Python would find it from ``obj``'s
    docstring: a member of the object, of its class, of its module (imports included)."""
    first = name.split(".")[0]
    scope: griffe.Object | None = obj
    while scope is not None:
        if first in scope.members:
            return f"{scope.path}.{name}"
        scope = scope.parent
    return None


def convert(text: str, obj: griffe.Object, pkg: griffe.Module, exported: dict[str, str]) -> str:
    """Every Sphinx role of ``obj``'s docstring ``text`` as a cross-reference
    (``exported``: defined path -> the path the API pages show it under)."""

    def crossref(match: re.Match[str]) -> str:
        short, target = match.group(1) == "~", match.group(2).strip().rstrip("()")
        if target.split(".")[0] in EXTERNAL:
            return f"`{target}`"
        shown = target.rsplit(".", 1)[-1] if short else target
        if not target.startswith(pkg.path + "."):
            target = in_scope(obj, target) or target
        return f"[`{shown}`][{anchor(pkg, target, exported)}]"

    return ROLE.sub(crossref, text)


def _objects(obj: griffe.Object) -> Any:
    yield obj
    for member in obj.members.values():
        if not member.is_alias:
            yield from _objects(member)  # type: ignore[arg-type]


def _exports(pkg: griffe.Module) -> dict[str, str]:
    """Defined path -> exported path, for every name a subpackage's ``__all__`` lists
    (a subpackage's path before the top level's: the API pages render the subpackages)."""
    out: dict[str, str] = {}
    for module in _objects(pkg):
        if not isinstance(module, griffe.Module) or not module.is_init_module or module is pkg:
            continue  # the top level is shown without its members: its names link nowhere
        for name in module.exports or ():
            member = module.members.get(str(name))
            if member is None or not member.is_alias:
                continue
            try:
                target = member.final_target.path  # through re-exports, to the definition
            except griffe.AliasResolutionError:
                continue
            if target not in out or out[target].count(".") < member.path.count("."):
                out[target] = member.path
    return out


class SphinxRoles(griffe.Extension):
    """Rewrites the roles of every docstring of the package once it is loaded."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        exported = _exports(pkg)
        for obj in _objects(pkg):
            if obj.docstring is not None:
                obj.docstring.value = convert(obj.docstring.value, obj, pkg, exported)
