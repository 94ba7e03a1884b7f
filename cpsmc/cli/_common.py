"""Helpers the command modules share: the delay-file reader, option groups, grids."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import CPSMCError, TraceError

if TYPE_CHECKING:
    import numpy as np

    from ..sim.records import SolverSummary

__all__ = ["read_delays", "solver_warning", "grid", "format_option", "campaign_options"]

_INTEGER = re.compile(r"[+-]?[0-9]+")


def read_delays(path: str, option: str = "--delays") -> np.ndarray:
    """One integer per line, digits only (blank lines and ``#`` comments ignored);
    ``option`` names the argument in error messages."""
    import numpy as np

    from .._validation import read_text

    lines = read_text(Path(path), f"{option}: delay file", TraceError).splitlines()
    values = []
    for number, line in enumerate(lines, start=1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        if not _INTEGER.fullmatch(text):  # int() would also take "1_0" as 10
            raise TraceError(f"{option}: {path}, line {number}: {text!r} is not an integer (digits only)")
        value = int(text)
        if abs(value) > 2**62:  # past int64: no delay is that long
            raise TraceError(f"{option}: {path}, line {number}: {text[:24]!r} is too large for a delay")
        values.append(value)
    if not values:
        raise TraceError(f"{option}: {path} holds no delay")
    return np.array(values, dtype=np.int64)


def solver_warning(solver: SolverSummary | None) -> str | None:
    """A warning line when some solves of a run did not succeed, else None."""
    if solver is None:
        return None
    failed = solver.failed
    if not failed:
        return None
    counts = ", ".join(f"{count} {status}" for status, count in failed.items())
    return (
        f"{sum(failed.values())} of {solver.sequences} solves did not succeed ({counts}); "
        f"the fallback was taken {solver.fallbacks} times (see summary.json, solver)"
    )


def grid(text: str, name: str) -> list[float]:
    """``start:stop:count`` (``count`` evenly spaced values) or a comma-separated list."""
    import numpy as np

    try:
        if ":" in text:
            start, stop, count = text.split(":")
            values = [float(v) for v in np.linspace(float(start), float(stop), int(count))]
        else:
            values = [float(v) for v in text.split(",")]
        if not values or not all(np.isfinite(values)):
            raise ValueError
        return values
    except ValueError:
        raise CPSMCError(
            f"{name} = {text!r}: give start:stop:count (e.g. 0:0.3:16) or a list of finite numbers (0,0.1,0.2)"
        ) from None


def json_option(p: argparse.ArgumentParser, what: str) -> None:
    """``--json``: print ``what`` (the command's summary file) as JSON on stdout; every
    other message then goes to stderr."""
    p.add_argument(
        "--json", action="store_true", help=f"print {what} as JSON on stdout (messages go to stderr)"
    )


def emit(args: argparse.Namespace, line: str, summary_file: Path) -> None:
    """The command's one-line result on stdout, or with ``--json`` its summary file there
    and the line on stderr."""
    if getattr(args, "json", False):
        print(line, file=sys.stderr)
        print(summary_file.read_text(encoding="utf-8"), end="")
    else:
        print(line)


def format_option(p: argparse.ArgumentParser) -> None:
    """``--format`` of every command that draws."""
    from ..io.choices import FORMATS

    p.add_argument(
        "--format",
        choices=FORMATS,
        default="png",
        help="figure format (default: %(default)s; pdf and svg are vector figures)",
    )
    quiet_option(p)
    p.add_argument(
        "--dpi",
        type=int,
        default=None,
        help="resolution of PNG figures, dots per inch (default 120; 30 to 1200)",
    )


def quiet_option(p: argparse.ArgumentParser) -> None:
    """``--quiet`` of every command that shows progress."""
    p.add_argument(
        "--quiet",
        action="store_true",
        help="no progress and no 'compiling' lines (no bar either when stderr is not a terminal)",
    )


def campaign_options(p: argparse.ArgumentParser, out_required: bool) -> None:
    """The options ``campaign`` and ``study`` share."""
    p.add_argument("--out", required=out_required, help="output folder (the dataset)")
    p.add_argument("--workers", type=int, default=1, help="processes on this machine (default 1)")
    p.add_argument(
        "--dask",
        metavar="ADDRESS",
        help="run on the Dask scheduler at ADDRESS instead (e.g. tcp://127.0.0.1:8786)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="finish an interrupted run in --out (the spec must be the one it was made with)",
    )
    format_option(p)
