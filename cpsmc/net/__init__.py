"""The old name of :mod:`cpsmc.realloop`, kept for one release (it was too close to
:mod:`cpsmc.network`, the Markov channels).

``import cpsmc.net`` and ``import cpsmc.net.<module>`` give the very modules of
:mod:`cpsmc.realloop` (the same objects, so ``isinstance`` and registries agree) with a
:class:`DeprecationWarning`.

May import: :mod:`cpsmc.realloop` only.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from types import ModuleType
from typing import Any

from ..realloop import *  # noqa: F403 - the alias re-exports the whole public API
from ..realloop import __all__  # noqa: F401

OLD, NEW = __name__, __name__.rsplit(".", 1)[0] + ".realloop"

warnings.warn(
    f"{OLD} is renamed {NEW}; the old name goes in the next release", DeprecationWarning, stacklevel=2
)


class _Alias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Resolves ``cpsmc.net.X`` to the already imported (or now imported) ``cpsmc.realloop.X``."""

    def find_spec(
        self, name: str, path: Any = None, target: Any = None
    ) -> importlib.machinery.ModuleSpec | None:
        if not name.startswith(OLD + "."):
            return None
        return importlib.util.spec_from_loader(name, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        return importlib.import_module(NEW + spec.name[len(OLD) :])

    def exec_module(self, module: ModuleType) -> None:
        pass  # the module ran under its own name


if not any(isinstance(finder, _Alias) for finder in sys.meta_path):
    sys.meta_path.insert(0, _Alias())
