"""The controller and the actuator of the real loop in C (``cpsmc loop --nodes c``).

``c_node.c`` (in this package) is compiled with the scenario's generated loop
(:func:`~cpsmc.codegen.c_loop.generate`: ``psmc_sequence`` and the actuator's logic ZOH
and compensator) and the system's libcrypto (HMAC-SHA256), into one program cached by
its sources (:func:`~cpsmc.codegen.build.build_library`). It speaks the nodes' protocol
(:mod:`cpsmc.net.node`) and the datagram of :mod:`cpsmc.net.packet`, allocates before the
start time and never after. The plant and the relays stay Python processes.

Scope: the closed form (the law without ``[constraints]``), regulation or a reference
of one row; no error feedback that the generated code cannot compute (``H`` with a model
that differs from the plant, or a disturbance).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

from ..codegen.build import build_library, cache_key, compiler
from ..codegen.c_loop import UNSUPPORTED_FEEDBACK, generate
from ..errors import ProblemError
from ..io.scenario import Scenario

__all__ = ["C_NODES", "build_c_nodes", "check_c_nodes", "c_node_line"]

#: The nodes that run in C with ``--nodes c``.
C_NODES = ("controller", "actuator")
FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic")


def check_c_nodes(scenario: Scenario) -> None:
    """Refuse what the C nodes do not run, naming the key and the fix.

    Parameters
    ----------
    scenario : Scenario
        The loop's scenario.
    """
    if scenario.constraints is not None:
        raise ProblemError(
            "--nodes c runs the closed form: [constraints] (the QP) needs the Python nodes; "
            "drop --nodes c or the table",
            parameter="nodes",
        )
    if scenario.reference is not None:
        raise ProblemError(
            "--nodes c regulates to the origin: a [reference] needs the Python nodes", parameter="nodes"
        )
    law = scenario.controller().law
    if law.uses_error_feedback and (scenario.true_plant is not None or scenario.disturbance is not None):
        raise ProblemError(
            "--nodes c: " + UNSUPPORTED_FEEDBACK.replace("the Python engine", "the Python nodes")
        )


def build_c_nodes(scenario: Scenario) -> Path:
    """The node program for ``scenario`` (compiled on first use, then cached).

    Parameters
    ----------
    scenario : Scenario
        The loop's scenario (checked by :func:`check_c_nodes`).

    Returns
    -------
    pathlib.Path
        The executable: ``PROGRAM controller`` or ``PROGRAM actuator``.
    """
    check_c_nodes(scenario)
    code = generate(scenario.controller(), prefix="psmc")
    node_source = resources.files("cpsmc.net").joinpath("c_node.c").read_text(encoding="utf-8")
    key = "node-" + cache_key(code.header, code.source, node_source, compiler(), *FLAGS)

    def sources(work: Path) -> list[str]:
        (work / "psmc.h").write_text(code.header, encoding="utf-8")
        (work / "psmc.c").write_text(code.source, encoding="utf-8")
        (work / "c_node.c").write_text(node_source, encoding="utf-8")
        return [f"-I{work}", str(work / "c_node.c"), str(work / "psmc.c"), "-lcrypto"]

    return build_library("cpsmc-node", key, sources, FLAGS, what="the C nodes (needs libssl-dev)")


def c_node_line(name: str, rx_fd: int, tx_fd: int, base: dict, limits: tuple | None) -> str:
    """The configuration line of a C node (see ``c_node.c``): role, sockets, steps, period
    in ns, key (``-`` for none), run nonce, then the actuator's limits (``0``: none).

    Parameters
    ----------
    name : {"controller", "actuator"}
        The node.
    rx_fd, tx_fd : int
        Its sockets.
    base : dict
        The run's shared configuration (``steps``, ``period``, ``key``, ``run``).
    limits : tuple of numpy.ndarray, optional
        ``(u_min, u_max)`` of the actuator.
    """
    period_ns = int(round(base["period"] * 1e9))
    words = [
        name,
        str(rx_fd),
        str(tx_fd),
        str(base["steps"]),
        str(period_ns),
        base["key"] or "-",
        base["run"],
    ]
    if limits is None:
        words.append("0")
    else:
        words += ["1", *(repr(float(v)) for v in np.concatenate(limits))]
    return " ".join(words) + "\n"
