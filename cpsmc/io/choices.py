"""The names the command line offers as choices: figure formats and starter plants (a
module of its own, so that the parser reads them without importing numpy, matplotlib or
the scenario schema)."""

from __future__ import annotations

__all__ = ["FORMATS", "STARTERS"]

#: PNG, or the vector formats PDF and SVG; a figure is written in the format of its suffix.
FORMATS: tuple[str, ...] = ("png", "pdf", "svg")

#: The plants ``cpsmc init`` writes a starter scenario for (:mod:`cpsmc.io.starter`).
STARTERS: tuple[str, ...] = ("paper", "double-integrator", "quadruple-tank")
