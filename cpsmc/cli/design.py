"""``cpsmc design``: the sliding poles, N and q of least exact expected cost under a
mean-square certificate with a margin."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..io.run_folder import check_out_dir
from ._common import emit, format_option, json_option

__all__: list[str] = []  # a command module: add_parser and run, the protocol of cpsmc.cli


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the command to ``sub`` (see :mod:`cpsmc.cli`)."""
    design = sub.add_parser(
        "design",
        help="choose the sliding poles, N and q of least exact expected cost, certified",
        description="Search the sliding-pole radius, the horizon N (M stays the channels' largest "
        "lumped delay + 1) and q for the least exact expected cost (the scenario's [analysis] "
        "weights) with both mean-square spectral radii at most 1 - margin, certify the choice, and "
        "write design.toml (a scenario cpsmc simulate runs), design.json and tradeoffs.png "
        "(docs/analysis.md).",
    )
    design.add_argument("scenario", help="TOML scenario file with a [channel] table")
    design.add_argument(
        "--margin", type=float, default=0.1, help="distance of the radii from 1 (default 0.1)"
    )
    design.add_argument("--steps", type=int, help="horizon of the expected cost (default: the scenario's)")
    design.add_argument("--out", required=True, help="output folder")
    format_option(design)
    json_option(design, "design.json")
    design.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the command on the parsed ``args``; the exit status (see :mod:`cpsmc.cli`)."""
    from .._files import atomic_write_text
    from ..analysis.design import design, tradeoffs
    from ..io.output import versions, write_json
    from ..io.scenario import load_scenario, to_toml

    out = check_out_dir(Path(args.out), "--out")
    scenario = load_scenario(args.scenario)
    chosen = design(scenario, margin=args.margin, steps=args.steps)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "design.toml", to_toml(chosen.scenario.to_dict()))
    figure, dropout_rows = tradeoffs(chosen, out / f"tradeoffs.{args.format}", steps=args.steps)
    write_json(
        out / "design.json", {**chosen.to_dict(), "dropout_tradeoff": dropout_rows, "versions": versions()}
    )
    emit(
        args,
        f"design: sliding poles {', '.join(f'{p:.4g}' for p in chosen.to_dict()['sliding_poles'])}, "
        f"N = {chosen.N}, M = {chosen.M}, q = {chosen.q:g}: expected cost {chosen.cost:.6g}, spectral radius "
        f"{chosen.spectral_radius:.4g}, reaching phase {chosen.reaching_radius:.4g}, certificate margin "
        f"{chosen.certificate_margin:.3g} ({'verified' if chosen.verified else 'NOT verified'})",
        out / "design.json",
    )
    print(f"wrote {out / 'design.toml'}, {out / 'design.json'} and {figure}", file=sys.stderr)
    return 0
