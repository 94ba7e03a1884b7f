"""``cpsmc loop``: the loop for real, as processes over UDP on loopback."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import CPSMCError, ProblemError
from ..io.run_folder import check_out_dir
from ._common import emit, json_option, read_delays

__all__: list[str] = []  # a command module: add_parser and run, the protocol of cpsmc.cli


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the command to ``sub`` (see :mod:`cpsmc.cli`)."""
    loop = sub.add_parser(
        "loop",
        help="run the loop for real: processes over UDP on loopback, with channel relays",
        description="Plant+sensor, controller and actuator as separate processes exchanging UDP "
        "datagrams on 127.0.0.1 through one relay per link, in real time. Writes trajectory.npz "
        "(as cpsmc simulate), delays.txt (replay with cpsmc simulate --delays), packets.parquet and "
        "summary.json (docs/real-loop.md).",
    )
    loop.add_argument("scenario", help="TOML scenario file")
    loop.add_argument("--delays", metavar="FILE", help="lumped delay per step, realized exactly on the links")
    loop.add_argument("--link-delays", nargs=2, metavar=("CA", "SC"), help="per-link equivalent-delay traces")
    loop.add_argument(
        "--parametric",
        metavar="FILE",
        help="TOML with [ca] and [sc]: delay, jitter (s), p_gb, p_bg, loss_good, loss_bad (Gilbert-Elliott)",
    )
    loop.add_argument("--steps", type=int, help="number of steps (default: the scenario's)")
    loop.add_argument(
        "--seed",
        type=int,
        help="seed of the links' Markov chains and the disturbance (default: the scenario's)",
    )
    loop.add_argument("--period", type=float, help="wall-clock seconds per step (default: the scenario's T)")
    loop.add_argument("--backend", help="QP backend of a constrained scenario")
    loop.add_argument("--key", metavar="FILE", help="sign every datagram with HMAC-SHA256 under this key")
    loop.add_argument("--port-base", type=int, help="bind the nodes to PORT..PORT+4 (default: free ports)")
    loop.add_argument(
        "--realtime",
        action="store_true",
        help="with --nodes c or all-c: ask for SCHED_FIFO (root or CAP_SYS_NICE; summary.json says "
        "whether it was granted)",
    )
    loop.add_argument(
        "--nodes",
        choices=["python", "c", "all-c"],
        default="python",
        help="who runs the nodes: Python (default), or the C program built from the scenario's "
        "generated loop for the controller and the actuator (c) or every node (all-c); closed form only",
    )
    loop.add_argument("--out", required=True, help="output folder")
    json_option(loop, "summary.json")
    loop.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the command on the parsed ``args``; the exit status (see :mod:`cpsmc.cli`)."""
    from .._validation import parse_toml, read_bytes, read_text
    from ..io.scenario import load_scenario
    from ..network.channel import check_lumped_trace
    from ..realloop import LoopInterrupted, LoopSettings, run_loop
    from ..sim.metrics import format_time

    if args.delays is not None and args.steps is not None:
        raise CPSMCError("--delays fixes the run's length: it goes without --steps")
    if sum(v is not None for v in (args.delays, args.link_delays, args.parametric)) > 1:
        raise CPSMCError("give one of --delays, --link-delays and --parametric")
    delays = read_delays(args.delays) if args.delays is not None else None
    if delays is not None:
        check_lumped_trace(delays, "--delays")  # named as the flag, before any node starts
    link_delays = None
    if args.link_delays is not None:
        link_delays = (
            read_delays(args.link_delays[0], "--link-delays (C-A)"),
            read_delays(args.link_delays[1], "--link-delays (S-C)"),
        )
    parametric = None
    if args.parametric is not None:
        text = read_text(Path(args.parametric), "--parametric: link model", ProblemError)
        parametric = parse_toml(text, f"--parametric {args.parametric}", ProblemError)
    key = None
    if args.key is not None:
        key = read_bytes(Path(args.key), "--key: the key file", ProblemError, limit=1 << 16)
    out = check_out_dir(Path(args.out), "--out")
    # the scenario's chains drive the links only when no trace and no link model is given
    given = delays is not None or link_delays is not None or parametric is not None
    scenario = load_scenario(args.scenario, need_channel=not given)
    try:

        def started(ports: dict[str, int], t0: int) -> None:
            listing = ", ".join(f"{name} {port}" for name, port in ports.items())
            print(f"cpsmc: loop started on 127.0.0.1 ({listing})", file=sys.stderr, flush=True)

        summary = run_loop(
            scenario,
            out,
            delays=delays,
            link_delays=link_delays,
            parametric=parametric,
            steps=args.steps,
            seed=args.seed,
            settings=LoopSettings(
                period=args.period,
                backend=args.backend,
                key=key,
                port_base=args.port_base,
                on_start=started,
                nodes=args.nodes,
                realtime=args.realtime,
            ),
        )
    except LoopInterrupted as stop:
        if stop.started:
            print(
                f'cpsmc: interrupted: what the nodes did is in {stop.out} (summary.json: "complete": false)',
                file=sys.stderr,
            )
        else:
            print("cpsmc: interrupted during start-up: nothing ran, nothing was written", file=sys.stderr)
        return 128 + stop.signal_number
    timing = summary["timing"]
    jitter = ", ".join(f"{name} {t['jitter']['p99_us']:.0f}" for name, t in timing.items())
    emit(
        args,
        f"{summary['controller']} over UDP ({summary['mode']}), {summary['steps']} steps at "
        f"{summary['period'] * 1e3:g} ms: {summary['deadline_misses']} deadline misses, jitter p99 (us): {jitter}; "
        f"settling {format_time(summary['metrics']['settling_time'])}",
        out / "summary.json",
    )
    print(f"wrote {out}/trajectory.npz, delays.txt, packets.parquet, summary.json", file=sys.stderr)
    if not summary["replay"]["replayable"]:
        print(f"cpsmc: delays.txt does not replay this run: {summary['replay']['why']}", file=sys.stderr)
    if not summary["complete"]:
        failed = [
            f"{name} (exit {node['exit']})" for name, node in summary["nodes"].items() if node["exit"] != 0
        ]
        print(
            "cpsmc: the run is not complete: "
            + (f"node {', '.join(failed)}" if failed else "the plant did not run every step"),
            file=sys.stderr,
        )
    return 0 if summary["complete"] else 1
