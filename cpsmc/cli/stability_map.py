"""``cpsmc stability-map``: the mean-square stability boundary."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..io.run_folder import check_out_dir
from ._common import format_option, grid

__all__: list[str] = []  # a command module: add_parser and run, the protocol of cpsmc.cli


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the command to ``sub`` (see :mod:`cpsmc.cli`)."""
    stability = sub.add_parser(
        "stability-map",
        help="mean-square stability boundary over mismatch and dropout",
        description="The spectral radius of the linearized loop (H = 0) of PSMC and #1 over "
        "model mismatch (A (1 + m), B (1 - m)) and dropout probability on both links "
        "(tau_max = rho_max = 2), Monte Carlo points of the real loop, the delay invariance as "
        "N - M grows, and the reaching phase at 10% mismatch (docs/studies/mean-square.md).",
    )
    stability.add_argument("scenario", help="TOML scenario file: plant, surface, law, x0 and [channel]")
    stability.add_argument(
        "--mismatch", default="0:0.3:16", help="grid of m: start:stop:count or a list (default 0:0.3:16)"
    )
    stability.add_argument(
        "--dropout", default="0:0.6:13", help="grid of dropout probabilities (default 0:0.6:13)"
    )
    stability.add_argument("--runs", type=int, default=300, help="Monte Carlo runs per point (default 300)")
    stability.add_argument("--out", required=True, help="output folder")
    format_option(stability)
    stability.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the command on the parsed ``args``; the exit status (see :mod:`cpsmc.cli`)."""
    from ..analysis.study import write_stability_study
    from ..io.scenario import load_scenario

    mismatches, dropouts = grid(args.mismatch, "--mismatch"), grid(args.dropout, "--dropout")
    out = check_out_dir(Path(args.out), "--out")
    scenario = load_scenario(args.scenario)
    done = write_stability_study(scenario, out, mismatches, dropouts, runs=args.runs, fmt=args.format)
    for row in done["horizons"]:
        print(
            f"N = {row['N']:2d}, M = {row['M']:2d}: invariance residual {row['invariance_residual']:.2e}, "
            f"spectral radius {row['spectral_radius']:.4f}, reachable {row['reachable_spectral_radius']:.4f}"
        )
    print(f"wrote {out} ({', '.join(str(f.name) for f in done['figures'])})", file=sys.stderr)
    return 0
