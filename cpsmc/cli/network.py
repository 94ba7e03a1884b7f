"""``cpsmc network``: the loop's traffic through ns-3, its per-packet trace, the links'
delays and the chains fitted to them."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from ..io.run_folder import check_out_dir

if TYPE_CHECKING:
    from ..realloop.ns3 import NetworkRun
from ._common import emit, json_option, quiet_option

__all__: list[str] = []  # a command module: add_parser and run, the protocol of cpsmc.cli


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the command to ``sub`` (see :mod:`cpsmc.cli`)."""
    network = sub.add_parser(
        "network",
        help="simulate the loop's traffic over an ns-3 network and fit the links' chains",
        description="Simulate the loop's periodic datagrams (sensor to controller and controller to "
        "actuator every T, of the real loop's sizes) over the network NETSPEC describes (p2p, csma, "
        "wifi, lrwpan, lte) with ns-3, and write links.parquet (one row per packet), delays_ca.txt and "
        "delays_sc.txt (each link's equivalent delay per step), channel.toml (the fitted [channel] "
        'tables) and summary.json (docs/network.md). Needs pip install "cpsmc[ns3]".',
    )
    network.add_argument("scenario", help="TOML scenario: its T, n, m and M set the traffic")
    network.add_argument("--net", required=True, metavar="NETSPEC", help="TOML network description")
    network.add_argument("--steps", type=int, help="steps of loop traffic (default: the scenario's)")
    network.add_argument("--seed", type=int, help="the run's seed (default: the NETSPEC's seed)")
    network.add_argument("--out", required=True, help="output folder")
    json_option(network, "summary.json")
    quiet_option(network)
    network.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the command on the parsed ``args``; the exit status (see :mod:`cpsmc.cli`)."""
    from .._validation import positive_int
    from ..errors import ScenarioError
    from ..io.scenario import load_scenario
    from ..realloop.ns3 import find_ns3, load_netspec, simulate_network, write_network
    from ..realloop.ns3.run import unmodelled_latency

    out = check_out_dir(Path(args.out), "--out")
    scenario = load_scenario(args.scenario, need_channel=False)
    spec = load_netspec(args.net)
    if args.seed is not None:
        spec = spec.with_seed(positive_int(args.seed, "--seed", minimum=0, error=ScenarioError))
    steps = None if args.steps is None else positive_int(args.steps, "--steps", minimum=2)
    find_ns3()
    run = simulate_network(scenario, spec, steps)
    latency = unmodelled_latency(scenario, spec)
    if latency > 0:
        print(
            f"cpsmc: note: the actuator reads at {latency * 1e3:g} ms into each period while the scenario's "
            f"plant takes u(k) from kT; [plant] input_latency = {latency:g} (with continuous = true) models "
            "it (docs/scenario.md)",
            file=sys.stderr,
        )
    written = write_network(run, out, scenario_source=str(args.scenario))
    sc, ca = (_link_line(run, link) for link in ("sc", "ca"))
    emit(
        args,
        f"network {spec.kind} (seed {spec.seed}), {run.steps} steps: S-C {sc}; C-A {ca}; "
        f"ns-3 {run.ns3_seconds:.2f} s"
        + (f", compiled in {run.compile_seconds:.1f} s" if run.compile_seconds else ""),
        written["summary"],
    )
    print(f"wrote {', '.join(p.name for p in written.values())} in {out}", file=sys.stderr)
    return 0


def _link_line(run: NetworkRun, link: str) -> str:
    """One link's loss, mean delay and bounds, for the command's line."""
    packets = run.packets[link]
    inside = packets["step"] >= 0
    lost = packets["lost"][inside]
    delay = (packets["recv_ns"] - packets["send_ns"])[inside][~lost]
    tau_max, rho_max = run.bounds[link]
    mean = f"{delay.mean() / 1e6:.3f} ms" if delay.size else "none arrived"
    return f"loss {lost.mean():.1%}, mean delay {mean}, tau_max {tau_max}, rho_max {rho_max}"
