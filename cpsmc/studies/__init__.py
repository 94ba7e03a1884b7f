"""The shipped studies: campaign specs run by ``cpsmc study NAME --out DIR``.

Each has a page under ``docs/studies/`` with the question, the setting, the figures and
the answer with its uncertainty, from a full run committed beside it.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

STUDIES = ("paper-claims", "delay-bounds", "constrained-actuators", "robustness")


def study_path(name: str) -> Path:
    """Path of a shipped study's campaign spec."""
    return Path(str(resources.files("cpsmc.studies").joinpath(f"{name}.toml")))
