"""The installed version of cpsmc (private helper at the bottom of the layers)."""

from __future__ import annotations

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("cpsmc")
except _metadata.PackageNotFoundError:  # running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
