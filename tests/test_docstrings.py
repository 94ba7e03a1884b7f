"""Every public function and class documents each of its parameters (numpydoc sections).

As python-control's docstring test: the signature's parameters must all appear in the
``Parameters`` (or, for dataclasses, ``Attributes``) section, and every public callable
has a docstring at all.
"""

import dataclasses
import enum
import importlib
import inspect
import pkgutil

import pytest

import cpsmc

numpydoc = pytest.importorskip("numpydoc.docscrape", reason="numpydoc is in the test extra")


def _public_objects():
    seen = set()
    for info in pkgutil.walk_packages(cpsmc.__path__, "cpsmc."):
        if info.name.endswith("__main__") or any(part.startswith("_") for part in info.name.split(".")[1:]):
            continue
        module = importlib.import_module(info.name)
        for name in getattr(module, "__all__", []):
            obj = getattr(module, name, None)
            if not (inspect.isfunction(obj) or inspect.isclass(obj)) or id(obj) in seen:
                continue
            if getattr(obj, "__module__", "").split(".")[0] != "cpsmc":
                continue
            seen.add(id(obj))
            yield f"{obj.__module__}.{obj.__qualname__}", obj


def _documented(obj) -> set[str]:
    """Names in the Parameters and Attributes sections (of the class and its bases: a
    subclass documents what it adds)."""
    owners = (
        [obj] if inspect.isfunction(obj) else [c for c in obj.__mro__ if c.__module__.startswith("cpsmc")]
    )
    names = set()
    for owner in owners:
        doc = numpydoc.FunctionDoc(owner) if inspect.isfunction(owner) else numpydoc.ClassDoc(owner)
        for section in ("Parameters", "Attributes", "Other Parameters"):
            for item in doc[section]:
                for name in item.name.split(","):
                    names.add(name.strip().lstrip("*"))
    return names


def _parameters(obj) -> list[str]:
    if inspect.isclass(obj):
        if issubclass(obj, (BaseException, enum.Enum)) or obj.__init__ is object.__init__:
            return []  # exceptions take a message; enum members are documented one by one
        target = obj
    else:
        target = obj
    try:
        signature = inspect.signature(target)
    except (TypeError, ValueError):
        return []
    out = []
    for name, parameter in signature.parameters.items():
        if name in ("self", "cls") or parameter.kind in (parameter.VAR_POSITIONAL, parameter.VAR_KEYWORD):
            continue
        if inspect.isclass(obj) and dataclasses.is_dataclass(obj):
            field = {f.name: f for f in dataclasses.fields(obj)}.get(name)
            if field is not None and not field.init:
                continue
        out.append(name)
    return out


OBJECTS = sorted(_public_objects())


def test_there_is_a_public_api_to_check():
    assert len(OBJECTS) > 100


@pytest.mark.parametrize("name, obj", OBJECTS, ids=[name for name, _ in OBJECTS])
def test_every_parameter_is_documented(name, obj):
    assert inspect.getdoc(obj), f"{name} has no docstring"
    missing = [p for p in _parameters(obj) if p not in _documented(obj)]
    assert not missing, f"{name}: parameters not in its Parameters section: {missing}"
