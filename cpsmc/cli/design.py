"""``cpsmc design``: the sliding poles, q, eps, N and H (and the QP's input weight with
limits) of least expected cost of the loop that runs, under a mean-square certificate
with a margin."""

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
        help="choose the sliding poles, q, eps, N and H of least expected cost of the loop, certified",
        description="Search the sliding-pole radius, q, eps, the horizon N (M stays the channels' "
        "largest lumped delay + 1), the error-feedback gain (under a mismatch or a disturbance, "
        "'timestamp' composition) and, with limits, the QP's input weight, jointly (a grid, then "
        "local searches), for the least expected cost of the loop that runs (the scenario's "
        "[analysis] weights; exact for N = M without mismatch, disturbance or limits, else Monte "
        "Carlo on common runs with its interval) with both mean-square spectral radii at most "
        "1 - margin; compare the choice with the runner-up on more runs, certify it, and write "
        "design.toml (a scenario cpsmc simulate runs), design.json and tradeoffs.png "
        "(docs/analysis.md).",
    )
    design.add_argument("scenario", help="TOML scenario file with a [channel] table")
    design.add_argument(
        "--margin", type=float, default=0.1, help="distance of the radii from 1 (default 0.1)"
    )
    design.add_argument("--steps", type=int, help="horizon of the expected cost (default: the scenario's)")
    design.add_argument(
        "--runs", type=int, default=64, help="common runs of the search's Monte Carlo estimates (default 64)"
    )
    design.add_argument(
        "--max-runs",
        type=int,
        default=4096,
        help="most common runs of the comparison with the runner-up (default 4096)",
    )
    design.add_argument("--seed", type=int, default=0, help="root seed of the common runs (default 0)")
    design.add_argument(
        "--violation",
        type=float,
        default=0.05,
        help="with state or output bounds: the largest share of runs that may leave one (default 0.05)",
    )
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
    chosen = design(
        scenario,
        margin=args.margin,
        steps=args.steps,
        runs=args.runs,
        max_runs=args.max_runs,
        seed=args.seed,
        violation=args.violation,
    )
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "design.toml", to_toml(chosen.scenario.to_dict()))
    record = {**chosen.to_dict(), "versions": versions()}
    write_json(out / "design.json", record)  # the design is kept should the trade-offs fail
    figure, dropout_rows = tradeoffs(chosen, out / f"tradeoffs.{args.format}", steps=args.steps)
    write_json(out / "design.json", {**record, "dropout_tradeoff": dropout_rows})
    objective = chosen.objective
    assert objective is not None
    value = (
        f"{objective.mean:.6g} (exact)"
        if objective.exact
        else f"{objective.mean:.6g} in [{objective.interval[0]:.6g}, {objective.interval[1]:.6g}] "
        f"({objective.runs} runs)"
    )
    runner = chosen.runner_up
    versus = (
        f"; runner-up N = {runner['N']}, pole radius {runner['pole_radius']:.4g}: "
        f"{runner['objective']['value']:.6g} ({'distinguishable' if chosen.distinguishable else 'a tie'} "
        f"at {chosen.runs} runs)"
        if runner
        else "; no runner-up (one admissible cell)"
    )
    emit(
        args,
        f"design: sliding poles {', '.join(f'{p:.4g}' for p in chosen.to_dict()['sliding_poles'])}, "
        f"N = {chosen.N}, M = {chosen.M}, q = {chosen.q:.4g}, eps = {chosen.eps:.4g}, H = {chosen.H:g}"
        + ("" if chosen.input_weight is None else f", R = {chosen.input_weight:g}")
        + f": expected cost of the loop {value}{versus}; spectral radius {chosen.spectral_radius:.4g}, "
        f"reaching phase {chosen.reaching_radius:.4g}, certificate margin {chosen.certificate_margin:.3g} "
        f"({'verified' if chosen.verified else 'NOT verified'})",
        out / "design.json",
    )
    print(f"wrote {out / 'design.toml'}, {out / 'design.json'} and {figure}", file=sys.stderr)
    return 0
