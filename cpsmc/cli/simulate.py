"""``cpsmc simulate``: one scenario run, its files and summary."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..errors import CPSMCError, TraceError
from ..io.run_folder import RunFolder
from ._common import emit, format_option, json_option, read_delays, solver_warning

__all__: list[str] = []  # a command module: add_parser and run, the protocol of cpsmc.cli


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the command to ``sub`` (see :mod:`cpsmc.cli`)."""
    sim = sub.add_parser(
        "simulate",
        help="simulate one scenario file",
        description="Simulate one scenario: writes trajectory.npz, trajectory.csv and, last, "
        "summary.json (its presence means the run is complete).",
    )
    sim.add_argument("scenario", help="TOML scenario file (see docs/scenario.md)")
    sim.add_argument(
        "--controller", choices=["psmc", "hold"], help="compensation (overrides [controller] kind)"
    )
    sim.add_argument(
        "--law", choices=["chattering-free", "classic"], help="reaching law (overrides [reaching] law)"
    )
    sim.add_argument(
        "--baseline",
        choices=["PPC", "NPC"],
        help="run an NCS baseline instead of the scenario's controller: packetized or networked "
        "predictive control, with the same compensator and limits (docs/baselines.md)",
    )
    sim.add_argument(
        "--delays", metavar="FILE", help="lumped delay per step, one integer per line; replaces [channel]"
    )
    sim.add_argument(
        "--link-delays",
        nargs=2,
        metavar=("CA", "SC"),
        help="each link's equivalent delay per step (delays_ca.txt, delays_sc.txt of cpsmc network); "
        "replaces [channel]",
    )
    sim.add_argument(
        "--compose",
        choices=["timestamp", "sum"],
        help="with --link-delays: how the links compose (default: the scenario's [channel] compose, "
        "else timestamp, as the packets do)",
    )
    sim.add_argument("--seed", type=int, help="seed of the delay and disturbance draws")
    sim.add_argument("--steps", type=int, help="number of steps (overrides [simulation] steps)")
    sim.add_argument("--backend", help="QP backend (overrides [solver] backend; see cpsmc backends)")
    sim.add_argument(
        "--plot",
        action="store_true",
        help="also draw one panel per state and per input (named from [plant] state_names ..), "
        "the sliding variables and the delays",
    )
    sim.add_argument("--log", action="store_true", help="with --plot: |x| and |s| on a log axis")
    format_option(sim)
    json_option(sim, "summary.json")
    sim.add_argument("--out", required=True, help="output folder (created if missing)")
    sim.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the command on the parsed ``args``; the exit status (see :mod:`cpsmc.cli`)."""
    from ..io.output import SOLVER_PACKAGES, versions, write_trajectory
    from ..io.scenario import load_scenario, resolve_seed
    from ..io.summaries import RunSummary
    from ..network.channel import DelayTrace
    from ..sim.metrics import format_time

    folder = RunFolder(args.out, "--out")  # checked before any work
    out = folder.path
    trace = None
    links: dict[str, Any] | None = None
    if args.delays is not None and args.link_delays is not None:
        raise CPSMCError("give one of --delays and --link-delays")
    if args.delays is not None or args.link_delays is not None:
        # a scenario given a trace needs no [channel] table (with one, its bounds and composition apply)
        scenario = load_scenario(args.scenario, need_channel=False)
        if args.delays is not None:
            given = f"--delays {args.delays}"
            given_trace = DelayTrace.from_lumped(read_delays(args.delays), name=given)
        else:
            given = f"--link-delays {' '.join(args.link_delays)}"
            ca = read_delays(args.link_delays[0], "--link-delays (C-A)")
            sc = read_delays(args.link_delays[1], "--link-delays (S-C)")
            channel = scenario.network
            compose = args.compose or (channel.compose if channel is not None else "timestamp")
            bounds = (channel.ca.tau_max, channel.sc.tau_max) if channel is not None else None
            try:
                given_trace = DelayTrace.from_links(ca, sc, compose, tau_max=bounds)
            except TraceError as error:
                raise TraceError(f"--link-delays: {error}") from None
            links = _link_counts(given_trace, compose, bounds)
        if args.steps is not None and args.steps != given_trace.steps:
            raise TraceError(f"--steps {args.steps} but {given} holds {given_trace.steps} delays")
        scenario = scenario.with_overrides(steps=given_trace.steps)
        trace = given_trace
    else:
        scenario = load_scenario(args.scenario)
        if scenario.network is None:
            raise CPSMCError(f"{args.scenario}: no [channel] table; add one or pass --delays FILE")
        if args.steps is not None:
            scenario = scenario.with_overrides(steps=args.steps)
    seed = resolve_seed(scenario.seed if args.seed is None else args.seed)
    scenario = scenario.with_overrides(seed=seed)
    if args.controller is not None:
        scenario = scenario.with_overrides(kind=args.controller)
    if args.law is not None:
        scenario = scenario.with_overrides(law=args.law)
    if args.backend is not None:
        if scenario.constraints is None:
            raise CPSMCError(
                f"--backend {args.backend}: {args.scenario} has no [constraints] table to solve against"
            )
        scenario = scenario.with_backend(args.backend)
    scenario.check_solver()  # a missing package or a rejected option is reported here
    if args.baseline is not None:
        if args.controller is not None or args.law is not None:
            raise CPSMCError("--baseline replaces the controller: it goes without --controller and --law")
        controller = scenario.baseline_controllers()[args.baseline]
    else:
        controller = scenario.controller()

    result = scenario.simulate(controller, trace=trace, rng=seed)
    # with a given trace the seed only draws a random disturbance: say none when it drew nothing
    random_disturbance = scenario.disturbance is not None and scenario.disturbance.kind != "constant"
    seed_used = seed if trace is None or random_disturbance else None
    if links is not None:
        links["hold_last_steps"] = int(result.events.hold_last)
    folder.start()  # drops an old summary.json before any new file
    folder.add(write_trajectory(result, out, names=scenario.signal_names))
    if args.plot:
        from ..io.plotting import plot_run

        folder.add(
            plot_run(
                result,
                out / f"trajectory.{args.format}",
                title=f"{result.controller} on {Path(args.scenario).name}, "
                + _what_ran(args, links, seed_used),
                names=scenario.signal_names,
                log=args.log,
                limits=scenario.constraints,
                reference=scenario.reference,
            )
        )
    if result.tracking:
        from ..io.output import write_table

        header = list(result.tracking[0].to_dict())
        rows = [list(t.to_dict().values()) for t in result.tracking]
        folder.add(write_table(out, "tracking", header, rows))
    summary = RunSummary(
        controller=result.controller,
        seed=seed_used,
        delays="file " + args.delays
        if args.delays
        else (
            f"link files {' '.join(args.link_delays)}, composed by {links['compose']}"
            if links is not None
            else "sampled from [channel]"
        ),
        links=links,
        metrics=result.metrics,
        events=result.events,
        solver=result.solver,
        violations=result.violations,
        tracking=result.tracking,
        scenario=scenario.to_dict(),
        versions=versions(SOLVER_PACKAGES if scenario.constraints is not None else ()),
    ).to_dict()
    folder.finish(summary)  # last: a summary.json that exists means the run's files are complete
    for path in folder.written:
        print(f"wrote {path}", file=sys.stderr)
    warning = solver_warning(result.solver)
    if warning is not None:
        print(f"cpsmc: warning: {warning}", file=sys.stderr)
    metrics = result.metrics
    line = (
        f"{result.controller}: settling {format_time(metrics.settling_time)}, "
        f"reach {format_time(metrics.reach_time)}, "
        f"IAE {metrics.iae_x:.4g}, TV(u) {metrics.tv_u:.4g}, delay invariance {metrics.delay_invariance:.3g}"
    )
    line += "\n  " + _events_line(result.events, scenario.steps, links)
    for t in result.tracking:
        line += (
            f"\n  reference row {t.row} (t = {t.start:g} s) output {t.output + 1} -> {t.value:g}: "
            f"settling {format_time(t.settling_time)}, overshoot {t.overshoot:.3g} %, "
            f"final error {t.final_error:.3g}"
        )
    emit(args, line, out / "summary.json")
    return 0


def _what_ran(args: argparse.Namespace, links: dict[str, Any] | None, seed: int | None) -> str:
    """The figure's account of the delays: the files (with each link's share of steps
    without a new packet), or the seed of the chains; a seed only where it drew something."""
    if args.delays is not None:
        what = f"delays from {Path(args.delays).name}"
    elif links is not None:
        shares = ", ".join(
            f"{name} {100 * links[link]['fraction_without_a_new_packet']:.0f} % lost"
            for link, name in (("ca", "C-A"), ("sc", "S-C"))
        )
        what = (
            f"links from {Path(args.link_delays[0]).name} and {Path(args.link_delays[1]).name} "
            f"({shares}; {links['compose']})"
        )
    else:
        return f"chains sampled with seed {seed}"
    return what if seed is None else f"{what}, disturbance seed {seed}"


def _events_line(events: Any, steps: int, links: dict[str, Any] | None) -> str:
    """What the links and the actuator did, in one line of the command's output."""
    parts = []
    if links is not None:
        for link, name in (("ca", "C-A"), ("sc", "S-C")):
            count = links[link]
            above = (
                f", {count['dropout_steps']} above tau_max = {count['tau_max']}"
                if count["tau_max"] is not None
                else ""
            )
            parts.append(
                f"{name} {count['steps_without_a_new_packet']} of {steps} steps without a new packet{above}"
            )
        actuator = f"actuator: {links['actuator_held_steps']} steps on an older sequence, "
    else:
        parts.append(f"dropout steps C-A {int(events.dropouts_ca)}, S-C {int(events.dropouts_sc)}")
        actuator = "actuator: "
    parts.append(
        f"{actuator}the last entry held on {int(events.hold_last)} of {steps} steps, "
        f"zero input on {int(events.zero_input)}"
    )
    return "; ".join(parts)


def _link_counts(trace: Any, compose: str, bounds: tuple[int, int] | None) -> dict[str, Any]:
    """What the two link traces hold, for summary.json: the composition used, and per link
    the steps without a new packet (its delay grew by one: the packet of that step was
    lost or is late), their share and longest run, and, with the scenario's bounds, the
    dropout steps of the chain model (delays above tau_max; isolated losses are not), and
    the steps the actuator ran on an older sequence."""

    import numpy as np

    def held(delays: Any) -> Any:
        return np.diff(delays) == 1

    def longest(flags: Any) -> int:
        run = best = 0
        for flag in flags:
            run = run + 1 if flag else 0
            best = max(best, run)
        return best

    out: dict[str, Any] = {"compose": compose}
    for link in ("ca", "sc"):
        delays = getattr(trace, link)
        tau_max = None if bounds is None else bounds[0 if link == "ca" else 1]
        flags = held(delays)
        out[link] = {
            "steps_without_a_new_packet": int(flags.sum()),
            "fraction_without_a_new_packet": float(flags.sum() / delays.size),
            "longest_run_without_a_new_packet": longest(flags),
            "dropout_steps": None if tau_max is None else int(np.sum(delays > tau_max)),
            "tau_max": tau_max,
        }
    out["actuator_held_steps"] = int(held(trace.applied).sum())
    return out
