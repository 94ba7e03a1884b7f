"""``cpsmc codegen``: generated C99 of the loop, or the embedded QP."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import CPSMCError
from ..io.run_folder import check_out_dir
from ._common import quiet_option

__all__: list[str] = []  # a command module: add_parser and run, the protocol of cpsmc.cli


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the command to ``sub`` (see :mod:`cpsmc.cli`)."""
    codegen = sub.add_parser(
        "codegen",
        help="generate C99 of the scenario's PSMC loop",
        description="Writes PREFIX.h, PREFIX.c and a README into DIR: the sequence of law (23), "
        "the closed loop on a delay trace, the actuator's logic ZOH and compensator, and a batch "
        "entry point; C99, no heap, standard headers only (docs/codegen.md).",
    )
    codegen.add_argument("scenario", help="TOML scenario file")
    codegen.add_argument("--out", required=True, help="output folder")
    codegen.add_argument("--prefix", default="psmc", help="prefix of every C name (default psmc)")
    codegen.add_argument(
        "--qp",
        action="store_true",
        help="the constrained step instead: the scenario's QP solved in C at every step "
        "(needs [constraints]; see --qp-solver)",
    )
    codegen.add_argument(
        "--qp-solver",
        choices=["active-set", "osqp"],
        default="active-set",
        help="with --qp: an exact dual active-set method, no library (default), or OSQP's generated solver",
    )
    codegen.add_argument(
        "--nodes",
        action="store_true",
        help="the real loop's nodes instead: the C program of cpsmc loop --nodes c (c_node.c with "
        "the generated loop and the plant's constants; closed form only)",
    )
    quiet_option(codegen)
    codegen.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the command on the parsed ``args``; the exit status (see :mod:`cpsmc.cli`)."""
    from ..codegen.c_loop import generate
    from ..io.scenario import load_scenario

    out = check_out_dir(Path(args.out), "--out")
    scenario = load_scenario(args.scenario, need_channel=False)
    if args.nodes:
        if args.qp:
            raise CPSMCError("--nodes and --qp: the C nodes run the closed form; choose one")
        from ..realloop.c_nodes import write_c_nodes

        for path in write_c_nodes(scenario, out):
            print(f"wrote {path}", file=sys.stderr)
        return 0
    if args.qp:
        if scenario.constraints is None:
            raise CPSMCError(
                f"--qp: {args.scenario} has no [constraints] table: the embedded QP needs limits"
            )
        from ..codegen.embedded import write_embedded

        for path in write_embedded(scenario.controller(), out, prefix=args.prefix, solver=args.qp_solver):
            print(f"wrote {path}", file=sys.stderr)
        return 0
    if scenario.constraints is not None:
        raise CPSMCError(
            f"{args.scenario}: [constraints]: the generated closed form has no limits; pass --qp for "
            "the embedded constrained step, or remove the table"
        )
    code = generate(scenario.controller(), scenario.true_plant, prefix=args.prefix)
    if scenario.disturbance is not None:
        print(
            f"cpsmc: warning: {args.scenario}: [plant] disturbance is not part of the generated code: "
            f"{code.prefix}_simulate runs without it ({code.prefix}_batch takes one as an array)",
            file=sys.stderr,
        )
    for path in code.write(out):
        print(f"wrote {path}", file=sys.stderr)
    return 0
