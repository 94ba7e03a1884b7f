"""``cpsmc analyze``: the exact mean-square analysis of a scenario."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import ProblemError
from ..io.run_folder import check_out_dir
from ._common import emit, format_option, json_option

__all__: list[str] = []  # a command module: add_parser and run, the protocol of cpsmc.cli


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the command to ``sub`` (see :mod:`cpsmc.cli`)."""
    analysis = sub.add_parser(
        "analyze",
        help="exact mean-square analysis of a scenario's linearized loop",
        description="The loop linearized at the origin as a Markov jump linear system over "
        "the two links: exact E|x(k)|^2, the spectral radius of the second-moment operator "
        "(mean-square stable if < 1), the stationary second moment under the scenario's "
        "disturbance, and a figure against Monte Carlo of the real loop (docs/analysis.md).",
    )
    analysis.add_argument("scenario", help="TOML scenario file with a [channel] table")
    analysis.add_argument(
        "--controller", choices=["psmc", "hold"], help="compensation (default: the scenario's)"
    )
    analysis.add_argument(
        "--baseline", choices=["PPC", "NPC"], help="analyze an NCS baseline instead (docs/baselines.md)"
    )
    analysis.add_argument("--steps", type=int, help="steps of the transient (default: the scenario's)")
    analysis.add_argument(
        "--runs", type=int, default=1000, help="Monte Carlo runs for the figure (default 1000)"
    )
    analysis.add_argument(
        "--certificate",
        action="store_true",
        help="also build and check coupled Lyapunov matrices proving mean-square stability "
        "(certificate.npz; docs/analysis.md)",
    )
    analysis.add_argument("--out", required=True, help="output folder")
    analysis.add_argument(
        "--robust-mismatch",
        metavar="M[,MB]",
        help="also certify, in the boundary layer and in the reaching phase, every plant A (1 + s), "
        "B (1 + t) with |s| <= M and |t| <= MB (MB = M by default) at once (docs/analysis.md)",
    )
    analysis.add_argument(
        "--robust-plants",
        action="store_true",
        help="also certify, in both phases, every plant of the polytope whose vertices the scenario's "
        "[[analysis.plants]] tables give",
    )
    analysis.add_argument(
        "--posterior",
        metavar="FOLDER",
        help="also the spectral radii for chains drawn from the posterior of chains fitted to "
        "FOLDER's delays_ca.txt and delays_sc.txt with the bounds of its channel.toml (what "
        "cpsmc network writes): posterior.csv and the share of stable draws",
    )
    analysis.add_argument("--draws", type=int, default=100, help="posterior draws (default 100)")
    analysis.add_argument(
        "--robust-links",
        action="store_true",
        help="with --posterior: also one certificate for every pair of transition matrices within "
        "a joint 95%% credible set of both fits (Bonferroni over their free entries; a semidefinite "
        'program; pip install "cpsmc[analysis]")',
    )
    format_option(analysis)
    json_option(analysis, "analysis.json")
    analysis.set_defaults(run=run)


def _errors(text: str | None) -> float | tuple[float, float] | None:
    """``--robust-mismatch M`` or ``M,MB`` as numbers (their range is checked by the analysis)."""
    if text is None:
        return None
    try:
        values = [float(part) for part in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in (1, 2):
        raise ProblemError(
            f"--robust-mismatch = {text!r}: give M or M,MB, relative errors of A and B (0.05 is 5 %)",
            parameter="--robust-mismatch",
        )
    return values[0] if len(values) == 1 else (values[0], values[1])


def run(args: argparse.Namespace) -> int:
    """Run the command on the parsed ``args``; the exit status (see :mod:`cpsmc.cli`)."""
    from ..analysis.report import AnalysisOptions, write_analysis
    from ..io.scenario import load_scenario

    out = check_out_dir(Path(args.out), "--out")
    scenario = load_scenario(args.scenario)
    options = AnalysisOptions(
        kind=args.controller,
        baseline=args.baseline,
        steps=args.steps,
        runs=args.runs,
        fmt=args.format,
        certificate=args.certificate,
        robust_mismatch=_errors(args.robust_mismatch),
        robust_plants=args.robust_plants,
        posterior=None if args.posterior is None else Path(args.posterior),
        draws=args.draws,
        robust_links=args.robust_links,
    )
    done = write_analysis(scenario, out, options)
    summary = done["summary"]
    of = "" if summary["analysed"] == "the law" else f" ({summary['analysed']}: simulate runs them)"
    line = (
        f"{summary['controller']}{of}: spectral radius {summary['spectral_radius']:.6g} "
        f"({'mean-square stable' if summary['mean_square_stable'] else 'NOT mean-square stable'}), "
        f"{summary['reachable_spectral_radius']:.6g} on the states reached from the start "
        f"({'stable' if summary['reachable_mean_square_stable'] else 'NOT stable'}), "
        f"{summary['modes']} modes, E|x|^2 falls by {summary['decay_per_step']:.3g} per step from x0; "
        f"expected cost over {summary['expected_cost']['steps']} steps {summary['expected_cost']['horizon']:.6g}"
        + (
            f", {summary['expected_cost']['stationary_per_step']:.6g} per step when stationary"
            if summary["expected_cost"]["stationary_per_step"] is not None
            else ""
        )
    )
    if "robust_certificate" in summary:
        robust = summary["robust_certificate"]
        polytope = robust["polytope"]
        over = (
            f"|A error| <= {polytope['A_error']:g}, |B error| <= {polytope['B_error']:g}"
            if polytope["kind"] == "box"
            else f"the {polytope['vertices']} plants of [[analysis.plants]]"
        )
        for phase in ("layer", "reaching"):
            proof = robust[phase]
            line += f"\nrobust certificate ({phase}) for {over}: " + (
                f"proven decay {proof['proven_decay']:.6g} ({proof['method']}), verified"
                if proof["certified"]
                else f"none ({proof.get('why', 'proven decay ' + format(proof.get('proven_decay', float('nan')), '.6g'))})"
            )
    if "posterior" in summary:
        over = summary["posterior"]
        q = over["spectral_radius_quantiles"]
        low, high = over["stable_fraction_interval"]
        line += (
            f"\nover {over['draws']} posterior draws of the chains: spectral radius {q['0.5']:.4g} "
            f"[{q['0.025']:.4g}, {q['0.975']:.4g}], stable in {over['stable_fraction']:.1%} "
            f"[{low:.1%}, {high:.1%}] of them"
        )
    if "robust_links_certificate" in summary:
        box = summary["robust_links_certificate"]
        line += "\nrobust certificate over the chains' joint credible set: " + (
            f"proven decay {box['proven_decay']:.6g} at joint level {box['level']:g} "
            f"({box['vertices']} inequalities), " + ("verified" if box["certified"] else "NOT verified")
            if "gamma" in box
            else f"none ({box['why']})"
        )
    if "certificate" in summary:
        proof = summary["certificate"]
        line += "\n" + (
            f"certificate: coupled Lyapunov matrices prove E|x(k)|^2 = O(delta^k), proven decay delta = "
            f"{proof['proven_decay']:.6g} (built for {proof['gamma']:.6g}; margin {proof['margin']:.3g}), "
            f"{'checked' if proof['verified'] else 'NOT verified'}"
        )
    emit(args, line, out / "analysis.json")
    print(f"wrote {out / 'analysis.json'} and {done['figure']}", file=sys.stderr)
    return 0
