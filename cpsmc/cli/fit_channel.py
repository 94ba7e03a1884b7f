"""``cpsmc fit-channel``: a link's transition matrix from a trace."""

from __future__ import annotations

import argparse

from ._common import read_delays

__all__: list[str] = []  # a command module: add_parser and run, the protocol of cpsmc.cli


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the command to ``sub`` (see :mod:`cpsmc.cli`)."""
    fit = sub.add_parser(
        "fit-channel",
        help="estimate a link's transition matrix from a delay trace",
        description="Maximum-likelihood estimate of one link's transition matrix (paper (5)) "
        "from its observed equivalent delays; prints the [channel.ca] (or --link sc) table, in full "
        "precision, ready to paste into a scenario, with each row's visits and each entry's interval "
        "in a simultaneous credible set of the whole matrix (Dirichlet posterior) as comments.",
    )
    fit.add_argument("trace", help="equivalent delay per step, one integer per line")
    fit.add_argument(
        "--tau-max",
        type=int,
        required=True,
        metavar="K",
        help="largest delay of a packet that arrives (the link's tau_max)",
    )
    fit.add_argument(
        "--rho-max",
        type=int,
        required=True,
        metavar="K",
        help="most consecutive dropouts (the link's rho_max); states above tau_max are dropouts",
    )
    fit.add_argument("--pseudocount", type=float, default=0.0, help="Laplace smoothing (default 0: MLE)")
    fit.add_argument(
        "--level",
        type=float,
        default=0.95,
        help="joint probability of the credible set printed as comments: the whole matrix lies in "
        "all its intervals at once with at least this posterior probability (default 0.95)",
    )
    fit.add_argument(
        "--link",
        choices=("ca", "sc"),
        default="ca",
        help="the table to print: [channel.ca] (default) or [channel.sc]",
    )
    fit.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the command on the parsed ``args``; the exit status (see :mod:`cpsmc.cli`)."""
    from ..io.channel_table import chain_table
    from ..network.channel import fit_delay_chain

    trace = read_delays(args.trace, option="trace")
    estimate = fit_delay_chain(
        trace,
        args.tau_max,
        args.rho_max,
        pseudocount=args.pseudocount,
        name=f"trace {args.trace}",
        level=args.level,
    )
    print(chain_table(args.link, estimate, args.trace), end="")
    return 0
