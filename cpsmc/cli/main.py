"""The ``cpsmc`` command: the parser of every command and :func:`main`.

Each command is one module of :mod:`cpsmc.cli` with ``add_parser(sub)`` and ``run(args)``.
Errors in the input (scenario, delay file, arguments) are reported as one line
``cpsmc: error: ...`` with exit status 2, before any simulation runs; warnings as
``cpsmc: warning: ...`` lines. A campaign stopped by Ctrl-C or SIGTERM keeps its
finished chunks, says how to resume, and exits with ``128 + signal``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import sys
import warnings
from collections.abc import Sequence
from typing import Any, cast

from ..errors import CPSMCError, CPSMCWarning
from . import (
    analyze,
    backends,
    bench,
    campaign,
    check,
    codegen,
    design,
    example,
    fit_channel,
    init,
    loop,
    network,
    reproduce,
    simulate,
    stability_map,
)

__all__ = ["main", "build_parser"]

#: The commands in the order ``cpsmc --help`` lists them (``campaign`` adds ``study``).
COMMANDS = (
    simulate,
    loop,
    reproduce,
    backends,
    bench,
    campaign,
    analyze,
    codegen,
    stability_map,
    example,
    fit_channel,
    network,
    init,
    check,
    design,
)


class _Version(argparse.Action):
    """``--version``: the installed version, read only when asked (importlib.metadata is
    slow to import)."""

    def __call__(self, parser: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> None:
        from .._version import __version__

        print(f"cpsmc {__version__}")  # on stdout, as argparse's version action prints
        parser.exit()


class _OnlyCommand:
    """The subparsers of ``cpsmc``, with the options of one command only: every command
    keeps its name and one-line help (what ``cpsmc --help`` lists), but only the command
    being run gets its options, since building them all is most of the time ``--help``
    takes. ``command=None`` builds every command in full."""

    def __init__(self, sub: argparse._SubParsersAction[argparse.ArgumentParser], command: str | None) -> None:
        self._sub, self._command = sub, command

    def add_parser(self, name: str, **kwargs: Any) -> Any:
        if self._command is None or name == self._command:
            return self._sub.add_parser(name, **kwargs)
        self._sub.add_parser(name, help=kwargs.get("help"))
        return _Ignored()


class _Ignored:
    """Takes every call a command's ``add_parser`` makes on a parser that is not built."""

    def __getattr__(self, name: str) -> Any:
        return lambda *args, **kwargs: self


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser (exposed for the docs and tests).

    Parameters
    ----------
    command : str, optional
        Build only this command's options (the others keep their name and help, and
        ``cpsmc --help`` prints the same); every command's by default.

    Returns
    -------
    argparse.ArgumentParser
        ``cpsmc`` with one subparser per command.
    """
    parser = argparse.ArgumentParser(
        prog="cpsmc",
        description="Predictive sliding-mode control of networked systems "
        "with delay and packet dropout (Zhang et al., IEEE Access 2019).",
    )
    parser.add_argument("--version", action=_Version, nargs=0, help="show the installed version and exit")
    sub = parser.add_subparsers(dest="command", required=True)
    only = cast("argparse._SubParsersAction[argparse.ArgumentParser]", _OnlyCommand(sub, command))
    for module in COMMANDS:
        module.add_parser(only)
    return parser


def _show_warning(
    message: Any,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: Any = None,
    line: str | None = None,
) -> None:
    """cpsmc's warnings as one ``cpsmc: warning:`` line (others as Python prints them)."""
    if issubclass(category, CPSMCWarning):
        print(f"cpsmc: warning: {message}", file=sys.stderr)
    else:
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


#: A library parameter -> the flag that sets it on the command line.
FLAGS = {
    "backend": "--backend",
    "dask": "--dask",
    "out": "--out",
    "resume": "--resume",
    "format": "--format",
    "families": "--families",
    "constrained": "reproduce --constrained",
    "port_base": "--port-base",
    "period": "--period",
    "key": "--key",
    "prefix": "--prefix",
    "runs": "--runs",
    "dpi": "--dpi",
}


def command_line_message(exc: CPSMCError) -> str:
    """The library's message with its parameters named as the command line's flags.

    Parameters
    ----------
    exc : CPSMCError
        The error; its ``parameter`` says which argument the message starts with.

    Returns
    -------
    str
        ``"--out X is an existing file"`` for the library's ``"out X is an existing file"``.
    """
    message = str(exc)
    if exc.parameter is None:
        return message
    for parameter, flag in FLAGS.items():
        message = re.sub(rf"(?<![\w-]){parameter}=True", flag, message)
        message = re.sub(rf"\banother {parameter}\b", f"another {flag}", message)
    if exc.parameter in FLAGS and re.match(rf"{exc.parameter}[ :]", message):
        message = FLAGS[exc.parameter] + message[len(exc.parameter) :]
    return message


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cpsmc`` console script.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments (``sys.argv[1:]`` by default).
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    command = argv[0] if argv and not argv[0].startswith("-") else ""  # "": no command's options
    args = build_parser(command).parse_args(argv)
    import logging  # after the parse: not for --help

    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    for name in ("steps", "seed", "seeds", "workers", "runs"):
        value = getattr(args, name, None)
        minimum = 1 if name in ("steps", "workers") else 2 if name == "runs" else 0
        if value is not None and value < minimum:
            print(f"cpsmc: error: --{name} {value} must be >= {minimum}", file=sys.stderr)
            return 2
    try:
        from .._process import sigterm_raises
        from .._progress import quiet

        dpi = getattr(args, "dpi", None)
        if dpi is None:  # the plotting module (numpy, the loop) only for a command given --dpi
            resolution: contextlib.AbstractContextManager[None] = contextlib.nullcontext()
        else:
            from ..io.plotting import figure_dpi

            resolution = figure_dpi(dpi)
        with (
            warnings.catch_warnings(),
            resolution,
            # --quiet, or --json into a pipe (a program reads it): no progress
            quiet(
                getattr(args, "quiet", False) or (getattr(args, "json", False) and not sys.stdout.isatty())
            ),
            sigterm_raises(),  # clean-up runs on SIGTERM as on Ctrl-C: no orphan, no scratch left
        ):
            warnings.showwarning = _show_warning
            return int(args.run(args))
    except KeyboardInterrupt as exc:  # Ctrl-C or SIGTERM outside a command that keeps partial work
        signum = getattr(exc, "signum", signal.SIGINT)
        print(
            f"cpsmc: stopped by {signal.Signals(signum).name}; every file written before it is complete "
            "(written whole, then renamed)",
            file=sys.stderr,
        )
        return 128 + signum
    except CPSMCError as exc:
        print(f"cpsmc: error: {command_line_message(exc)}", file=sys.stderr)
        return 2
    except MemoryError:  # an allocation past what the estimates before the work foresaw
        print(
            "cpsmc: error: out of memory; every file written before it is complete (written whole, then "
            "renamed); give smaller delay bounds, fewer steps or fewer runs",
            file=sys.stderr,
        )
        return 2
    except BrokenPipeError:  # `cpsmc backends | head`: the reader left, nothing is wrong
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:  # an --out that became unwritable during the run, a full disk
        where = f"{exc.filename}: " if exc.filename else ""
        print(
            f"cpsmc: error: {where}{exc.strerror or exc}; every file written before it is complete "
            "(written whole, then renamed)",
            file=sys.stderr,
        )
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
