"""``cpsmc backends``: the QP backends, probed one by one."""

from __future__ import annotations

import argparse

__all__: list[str] = []  # a command module: add_parser and run, the protocol of cpsmc.cli


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the command to ``sub`` (see :mod:`cpsmc.cli`)."""
    bk = sub.add_parser(
        "backends",
        help="list the QP backends, whether they are installed and usable",
        description="List every QP backend cpsmc knows. Each is probed on its own: it solves "
        "a small constrained PSMC problem, whose exact answer cpsmc computes by enumerating "
        "active sets, and is usable if its answer is within the tolerance in the 'exact to' "
        "column. Missing ones say which pip extra installs them.",
    )
    bk.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the command on the parsed ``args``; the exit status (see :mod:`cpsmc.cli`)."""
    from ..qp.backends import tolerance
    from ..qp.probe import installed_backends

    rows = installed_backends()
    width = max(len(row.name) for row in rows)
    print(f"{'backend':{width}}  usable  exact to  detail")
    for row in rows:
        exact = (
            "-"
            if row.name.endswith(":*") or row.name.startswith("closed-form")
            else f"{tolerance(row.name).exact:.0e}"
        )
        print(f"{row.name:{width}}  {'yes' if row.usable else 'no ':3}     {exact:8}  {row.detail}")
    return 0
