"""``cpsmc example``: worked examples beyond the paper."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import CPSMCError
from ..io.run_folder import check_out_dir
from ._common import format_option

__all__: list[str] = []  # a command module: add_parser and run, the protocol of cpsmc.cli


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the command to ``sub`` (see :mod:`cpsmc.cli`)."""
    from ..studies.catalog import EXAMPLES

    examples = "\n".join(f"  {name:17} {line}" for name, line in EXAMPLES.items())
    example = sub.add_parser(
        "example",
        help="run a worked example beyond the paper (" + ", ".join(EXAMPLES) + ")",
        description=f"Worked examples (docs/nonlinear.md):\n{examples}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    example.add_argument("name", metavar="NAME", help="one of: " + ", ".join(EXAMPLES))
    example.add_argument("--out", required=True, help="output folder")
    example.add_argument(
        "--seed", type=int, default=2019, help="seed of the delay realization (default 2019)"
    )
    example.add_argument("--steps", type=int, default=240, help="number of steps (default 240)")
    example.add_argument("--backend", default="daqp", help="QP backend (default daqp)")
    format_option(example)
    example.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the command on the parsed ``args``; the exit status (see :mod:`cpsmc.cli`)."""
    from ..studies.examples import EXAMPLES

    if args.name not in EXAMPLES:
        raise CPSMCError(f"example {args.name!r} is not one of {', '.join(EXAMPLES)}")
    out = check_out_dir(Path(args.out), "--out")
    runner, _ = EXAMPLES[args.name]
    runner(
        out,
        seed=args.seed,
        steps=args.steps,
        backend=args.backend,
        fmt=args.format,
        report=lambda line: print(line, file=sys.stderr),
    )
    for path in sorted(out.glob("*_metrics.md")):
        print(path.read_text(), end="")
    print(f"results in {out}")
    return 0
