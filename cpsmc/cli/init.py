"""``cpsmc init``: write a starter scenario with every key present and commented."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import CPSMCError

__all__: list[str] = []  # a command module: add_parser and run, the protocol of cpsmc.cli


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the command to ``sub`` (see :mod:`cpsmc.cli`)."""
    from ..io.choices import STARTERS

    init = sub.add_parser(
        "init",
        help="write a starter scenario to edit",
        description="Write a scenario file for a plant to start from: every key present, the optional "
        "ones commented out, with units, defaults and the z-plane convention of the sliding poles. "
        "It loads as written (cpsmc check FILE, cpsmc simulate FILE).",
    )
    init.add_argument("file", help="the scenario file to write (.toml)")
    init.add_argument("--plant", choices=STARTERS, default="paper", help="the plant (default: %(default)s)")
    init.add_argument("--force", action="store_true", help="overwrite an existing file")
    init.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the command on the parsed ``args``; the exit status (see :mod:`cpsmc.cli`)."""
    from .._files import atomic_write_text
    from ..io.starter import starter_scenario

    path = Path(args.file)
    if path.exists() and not args.force:
        raise CPSMCError(f"{path} exists; give another file, or --force to overwrite it")
    if path.exists() and path.is_dir():
        raise CPSMCError(f"{path} is a folder; give a file name such as {path / 'scenario.toml'}")
    if not path.parent.is_dir():
        raise CPSMCError(f"{path.parent} is not a folder; create it first")
    text = starter_scenario(args.plant)
    atomic_write_text(path, text)
    print(f"wrote {path} ({args.plant}); check it with: cpsmc check {path}", file=sys.stderr)
    return 0
