"""The ``cpsmc`` command: one module per command, and :func:`main`.

Each command module (``simulate``, ``loop``, ``reproduce``, ``backends``, ``bench``,
``campaign``, ``analyze``, ``codegen``, ``stability_map``, ``example``, ``fit_channel``)
provides the same two functions, which :func:`~cpsmc.cli.main.build_parser` and
:func:`main` call and nothing else does:

- ``add_parser(sub)``: add the command's subparser to ``sub``, what
  ``ArgumentParser.add_subparsers`` returned, with ``set_defaults(run=run)``;
- ``run(args) -> int``: run the command on the parsed ``argparse.Namespace`` and return
  the exit status. Bad input raises a :class:`~cpsmc.errors.CPSMCError`, which ``main``
  prints as one ``cpsmc: error:`` line with status 2.

May import: every layer. Nothing in the library imports it.
"""

from __future__ import annotations

from .main import main

__all__ = ["main"]
