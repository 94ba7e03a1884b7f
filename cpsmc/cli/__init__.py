"""The ``cpsmc`` command: one module per command, and :func:`main`.

May import: every layer. Nothing in the library imports it.
"""

from __future__ import annotations

from .main import main

__all__ = ["main"]
