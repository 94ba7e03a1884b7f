"""``cpsmc bench solvers``: the closed-loop solver benchmark."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..io.run_folder import check_out_dir
from ._common import format_option

__all__: list[str] = []  # a command module: add_parser and run, the protocol of cpsmc.cli


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the command to ``sub`` (see :mod:`cpsmc.cli`)."""
    bench = sub.add_parser(
        "bench",
        help="benchmarks",
        description="Benchmarks of cpsmc on this machine: `cpsmc bench solvers` times every installed "
        "QP backend on the constrained example against a baseline measured in the same run "
        "(docs/benchmarks.md).",
    )
    bench_sub = bench.add_subparsers(dest="what", required=True)
    solvers = bench_sub.add_parser(
        "solvers", help="closed-loop QP benchmark of every backend, the loop, and peers"
    )
    solvers.add_argument("--quick", action="store_true", help="small problems, warm only (a smoke test)")
    solvers.add_argument("--out", default="cpsmc-bench", help="output folder (default: %(default)s)")
    solvers.add_argument("--backends", help="comma-separated backends (default: every usable one)")
    solvers.add_argument("--no-peers", action="store_true", help="skip do-mpc and the rebuilt CasADi Opti")
    solvers.add_argument("--families", metavar="TEXT", help="only the families whose name contains TEXT")
    format_option(solvers)
    solvers.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the command on the parsed ``args``; the exit status (see :mod:`cpsmc.cli`)."""
    from ..studies.bench import run_solver_benchmark

    backends = [name.strip() for name in args.backends.split(",")] if args.backends else None
    out = check_out_dir(Path(args.out), "--out")
    run_solver_benchmark(
        out,
        quick=args.quick,
        backends=backends,
        peers=not args.no_peers,
        report=lambda line: print(line, file=sys.stderr),
        fmt=args.format,
        only=args.families,
    )
    print((out / "results.md").read_text(), end="")
    print(f"results in {out}")
    return 0
