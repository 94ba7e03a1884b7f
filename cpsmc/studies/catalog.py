"""What ``cpsmc study`` and ``cpsmc example`` run, by name, with one line each (read by
the command line's parser without importing the studies themselves)."""

from __future__ import annotations

from .specs import PROGRAM_STUDIES, STUDIES

__all__ = ["EXAMPLES", "PROGRAM_STUDIES", "STUDIES"]

#: The worked examples beyond the paper: name -> what it shows (their runners:
#: ``cpsmc.studies.examples.EXAMPLES``).
EXAMPLES: dict[str, str] = {
    "quadruple-tank": "PSMC on the nonlinear quadruple-tank process with level bounds, hard and soft",
}
