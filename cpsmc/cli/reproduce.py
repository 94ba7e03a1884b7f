"""``cpsmc reproduce``: the paper's Sec. IV study, or its constrained variant."""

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
    rep = sub.add_parser(
        "reproduce",
        help="reproduce the paper's Sec. IV study (Figs. 3-10)",
        description="Run the paper's example (or --scenario) under PSMC and the comparison "
        "controllers #1 and #2 on one delay realization, and write the figures of Sec. IV "
        "(states, inputs, sliding variables, delays), metrics.csv and summary.json with a "
        "verdict on each of the paper's claims (docs/reproduction.md).",
    )
    rep.add_argument("--out", default="cpsmc-reproduce", help="output folder (default: %(default)s)")
    rep.add_argument("--seed", type=int, help="seed of the delay realization (default: the scenario's)")
    rep.add_argument("--steps", type=int, help="number of steps (default: the scenario's)")
    rep.add_argument("--scenario", help="another scenario file with a [channel] table (any n and m)")
    rep.add_argument(
        "--seeds",
        type=int,
        default=0,
        metavar="K",
        help="also judge the claims on K further seeds (default 0)",
    )
    rep.add_argument(
        "--constrained",
        action="store_true",
        help="the example with |u| <= 40, |du| <= 20: closed form vs clipped vs QP",
    )
    rep.add_argument("--backend", help="QP backend for --constrained (default: the scenario's)")
    format_option(rep)
    rep.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the command on the parsed ``args``; the exit status (see :mod:`cpsmc.cli`)."""
    from ..io.scenario import load_scenario, paper_scenario_path
    from ..studies.reproduce import reproduce, reproduce_constrained

    out = check_out_dir(Path(args.out), "--out")
    scenario = load_scenario(args.scenario or paper_scenario_path(constrained=args.constrained))
    if args.constrained:
        if args.backend is not None:
            scenario = scenario.with_backend(args.backend)
        scenario.check_solver()
        summary = reproduce_constrained(
            out,
            seed=args.seed,
            scenario=scenario,
            steps=args.steps,
            report=lambda line: print(line, file=sys.stderr),
            fmt=args.format,
        )
        print(f"first PSMC input: {summary['first_input_PSMC']}")
        print((out / "constrained_metrics.md").read_text(), end="")
        print(f"results in {out}")
        return 0
    if args.backend is not None:
        raise CPSMCError("--backend goes with --constrained")
    summary = reproduce(
        out,
        seed=args.seed,
        scenario=scenario,
        steps=args.steps,
        report=lambda line: print(line, file=sys.stderr),
        extra_seeds=args.seeds,
        fmt=args.format,
    )
    for verdict in summary["verdicts"]:
        mark = "holds        " if verdict["holds"] else "does not hold"
        print(f"[{mark}] {verdict['claim']}: {verdict['measured']}")
    for row in summary["verdicts_over_seeds"] or []:
        print(f"[{row['holds']:4d}/{row['seeds']}] {row['claim']}")
    print(f"results in {out}")
    return 0
