"""``cpsmc check``: validate a scenario and print its design, without running the loop."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__: list[str] = []  # a command module: add_parser and run, the protocol of cpsmc.cli

#: The exit status of a well-formed scenario whose design has findings (2: not well-formed).
FINDINGS_STATUS = 1


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the command to ``sub`` (see :mod:`cpsmc.cli`)."""
    check = sub.add_parser(
        "check",
        help="validate a scenario and print its design without running it",
        description="Validate a scenario and print its design: the sliding poles and their radius, "
        "the reaching law and its band, the gains' norms, the invariance residual of every "
        "applied delay for the given N and M (exact), the mean-square spectral radii under the "
        "channel (in and outside the boundary layer) and the QP's size. Nothing is run or written. "
        "Exit status: 0 the file is well-formed and no finding was made; 1 it is well-formed but "
        "the design is not sound (findings, listed first: an unstable sliding motion, a mean-square "
        "radius >= 1 in either phase, N < M, limits that cannot hold the steady state); 2 the file "
        "is not a valid scenario.",
    )
    check.add_argument("scenario", help="TOML scenario file")
    check.add_argument("--json", action="store_true", help="print the design as JSON on stdout")
    check.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the command on the parsed ``args``; the exit status (see :mod:`cpsmc.cli`)."""
    from .._validation import parse_toml, read_text
    from ..analysis.summary import design_summary
    from ..errors import ScenarioError
    from ..io.scenario import parse_scenario
    from ..io.schema import defaults_used

    path = Path(args.scenario)  # read once: the scenario, and the keys it leaves to their defaults
    data = parse_toml(read_text(path, "scenario file", ScenarioError), str(path), ScenarioError)
    scenario = parse_scenario(data, source=str(path), need_channel=False, folder=path.parent)
    design = design_summary(scenario)
    design["defaults"] = defaults_used(data)
    status = FINDINGS_STATUS if design["findings"] else 0
    if args.json:
        print(json.dumps(design, indent=2))
        return status
    plant, reaching = design["plant"], design["reaching"]
    poles = ", ".join(f"{re:.4g}{im:+.4g}j" if im else f"{re:.4g}" for re, im in design["sliding_poles"])
    findings = design["findings"]
    lines = [
        f"{args.scenario}: well-formed, but the design is NOT sound ({len(findings)} "
        f"finding{'s' if len(findings) > 1 else ''}):"
        if findings
        else f"{args.scenario}: well-formed; no finding on the design",
        *(f"  {f['code']}: {f['message']}" for f in findings),
        f"n = {plant['n']}, m = {plant['m']}, T = {plant['T']:g} s",
        f"sliding poles (z-plane): {poles or 'none (n = m)'}; largest |z| {design['sliding_pole_radius']:.4g}",
        f"reaching law: {reaching['law']}, q = {reaching['q']:g}, eps = {reaching['eps']:g}, "
        f"1 - qT = {reaching['1 - qT']:.4g}, band {reaching['band']:.4g}",
        f"horizons N = {design['horizons']['N']}, M = {design['horizons']['M']}; gains |K| = "
        f"{design['gains']['K_norm']:.4g}, |K Phi| = {design['gains']['K_Phi_norm']:.4g}",
    ]
    if "channel" in design:
        if "invariance_not_computed" in design:
            invariance = f"not computed ({design['invariance_not_computed']})"
        elif design["invariance_exact"]:
            invariance = "exact (every residual 0)"
        else:
            invariance = f"residual up to {max(design['invariance_residuals'].values()):.3g}"
        lines.append(
            f"channel: lumped delays up to {design['channel']['largest_lumped_delay']}; invariance {invariance}"
        )
        ms = design["mean_square"]
        if "not_analyzed" in ms:
            lines.append(f"mean square: not analyzed ({ms['not_analyzed']})")
        else:
            lines.append(
                f"mean square ({ms['of']}): spectral radius {ms['spectral_radius']:.6g}, from the start "
                f"{ms['reachable_spectral_radius']:.6g}, reaching phase {ms['reaching_phase_spectral_radius']:.6g}"
                f" ({'stable' if max(ms['spectral_radius'], ms['reaching_phase_spectral_radius']) < 1 else 'NOT stable'})"
            )
    else:
        lines.append("channel: none ([channel] absent: simulate needs --delays)")
    if "qp" in design:
        qp = design["qp"]
        lines.append(f"QP: backend {qp['backend']}, {qp['variables']} variables, {qp['rows']} rows")
    for row in design.get("reference", {}).get("rows", []):
        lines.append(
            f"reference from t = {row['t']:g} s: r = {_short(row['r'])}, steady state x_s = "
            f"{_short(row['x_s'])}, u_s = {_short(row['u_s'])}"
        )
    if design["defaults"]:
        lines.append(
            "defaults: "
            + "; ".join(
                f"[{table}] " + ", ".join(f"{key} = {value}" for key, value in keys.items())
                for table, keys in design["defaults"].items()
            )
        )
    print("\n".join(lines))
    return status


def _short(values: list[float]) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in values) + "]"
