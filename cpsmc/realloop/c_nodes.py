"""The nodes of the real loop in C (``cpsmc loop --nodes c`` or ``--nodes all-c``).

``c_node.c`` (in this package) is compiled with the scenario's generated loop
(:func:`~cpsmc.codegen.c_loop.generate`: ``psmc_sequence`` and the actuator's logic ZOH
and compensator), the simulated plant's constants (``node_plant.h``) and the system's
libcrypto (HMAC-SHA256), into one program cached by its sources
(:func:`~cpsmc.codegen.build.build_library`). It speaks the nodes' protocol
(:mod:`cpsmc.realloop.node`) and the datagram of :mod:`cpsmc.realloop.packet`, and allocates before
the start time, never after. ``"c"`` runs the controller and the actuator in C;
``"all-c"`` the plant and the two relays too (relays driven by plans: not parametric
links).

Scope: the closed form (the law without ``[constraints]``), about the origin or a
``[reference]`` (the controller is given the steady state of each stamp, scheduled as
the Python controller schedules it); no error feedback that the generated code cannot
compute (``H`` with a model that differs from the plant, or a disturbance).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

from ..codegen.build import build_library, cache_key, compiler
from ..codegen.c_loop import UNSUPPORTED_FEEDBACK, generate
from ..codegen.compiled import FLAGS as ENGINE_FLAGS
from ..errors import ProblemError
from ..io.scenario import Scenario

__all__ = ["C_NODES", "build_c_nodes", "check_c_nodes", "c_node_line", "write_c_nodes"]

#: The nodes that run in C for each ``nodes`` setting.
C_NODES = {
    "python": (),
    "c": ("controller", "actuator"),
    "all-c": ("plant", "sc", "controller", "ca", "actuator"),
}
#: The engine's strict C99 build, as an executable.
FLAGS = tuple(flag for flag in ENGINE_FLAGS if flag not in ("-fPIC", "-shared"))


#: The longest key the C nodes take (``MAX_KEY_BYTES`` in ``c_node.c``); HMAC-SHA256 hashes
#: any key longer than its 64-byte block, so a longer one adds nothing.
MAX_KEY_BYTES = 256


def check_c_nodes(scenario: Scenario, key: bytes | None = None) -> None:
    """Refuse what the C nodes do not run, naming the key and the fix.

    Parameters
    ----------
    scenario : Scenario
        The loop's scenario.
    key : bytes, optional
        The run's HMAC key.
    """
    if key is not None and len(key) > MAX_KEY_BYTES:
        raise ProblemError(
            f"--key has {len(key)} bytes but the C nodes take at most {MAX_KEY_BYTES} (HMAC-SHA256 hashes "
            "any key longer than 64 bytes anyway); give a shorter key, or run the Python nodes",
            parameter="key",
        )
    if scenario.constraints is not None:
        raise ProblemError(
            "--nodes c runs the closed form: [constraints] (the QP) needs the Python nodes; "
            "drop --nodes c or the table",
            parameter="nodes",
        )
    law = scenario.controller().law
    if law.uses_error_feedback and (scenario.true_plant is not None or scenario.disturbance is not None):
        raise ProblemError(
            "--nodes c: " + UNSUPPORTED_FEEDBACK.replace("the Python engine", "the Python nodes")
        )


def _sources(scenario: Scenario) -> dict[str, str]:
    """The node program's files: the generated loop, the plant's constants, the node."""
    code = generate(scenario.controller(), prefix="psmc")
    return {
        "psmc.h": code.header,
        "psmc.c": code.source,
        "node_plant.h": _plant_header(scenario),
        "c_node.c": resources.files("cpsmc.realloop").joinpath("c_node.c").read_text(encoding="utf-8"),
    }


def write_c_nodes(scenario: Scenario, out: Path) -> list[Path]:
    """Write the node program's sources and a README with its build line into ``out``
    (``cpsmc codegen SCENARIO --nodes``).

    Parameters
    ----------
    scenario : Scenario
        The loop's scenario (checked by :func:`check_c_nodes`).
    out : pathlib.Path
        The output folder.
    """
    from .._files import atomic_write_text
    from ..codegen.build import CLANG_STRICT

    check_c_nodes(scenario)
    out.mkdir(parents=True, exist_ok=True)
    written = [atomic_write_text(out / name, text) for name, text in _sources(scenario).items()]
    readme = (
        "# The real loop's nodes in C (cpsmc loop --nodes c | all-c)\n\n"
        "One program, four roles (`node controller`, `node actuator`, `node plant`, `node relay`),\n"
        "speaking the protocol of `cpsmc.realloop.node` (configuration on stdin, JSON lines on stdout).\n"
        "Build (C99, POSIX, libcrypto):\n\n"
        f"```\ngcc {' '.join(FLAGS)} -o node c_node.c psmc.c -lcrypto -lm\n"
        f"clang {' '.join(CLANG_STRICT)} -Werror -O2 -o node c_node.c psmc.c -lcrypto -lm\n```\n"
    )
    written.append(atomic_write_text(out / "README.md", readme))
    return written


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
    files = _sources(scenario)
    key = "node-" + cache_key(*files.values(), compiler(), *FLAGS)

    def sources(work: Path) -> list[str]:
        for name, text in files.items():
            (work / name).write_text(text, encoding="utf-8")
        return [f"-I{work}", str(work / "c_node.c"), str(work / "psmc.c"), "-lcrypto"]

    return build_library("cpsmc-node", key, sources, FLAGS, what="the C nodes (needs libssl-dev)")


def _plant_header(scenario: Scenario) -> str:
    """``node_plant.h``: the simulated plant's ``A``, ``B``, ``x0`` and ``u_prev0``."""
    from ..codegen.c_loop import _literal, _matrix

    plant = scenario.true_plant or scenario.plant
    u_prev0 = np.zeros(plant.n_inputs) if scenario.u_prev0 is None else scenario.u_prev0

    def vector(name: str, values: np.ndarray) -> str:
        return f"static const double {name}[{len(values)}] = {{{', '.join(_literal(v) for v in values)}}};\n"

    return (
        "/* Generated by cpsmc: the simulated plant of the real loop's C plant node. */\n"
        + _matrix("NODE_A", plant.A)
        + _matrix("NODE_B", plant.B)
        + vector("NODE_X0", scenario.x0)
        + vector("NODE_U_PREV0", u_prev0)
    )


def c_node_line(
    name: str,
    rx_fd: int,
    tx_fd: int,
    base: dict,
    *,
    plan: np.ndarray | None = None,
    disturbance: np.ndarray | None = None,
    about: tuple[np.ndarray, np.ndarray] | None = None,
) -> str:
    """The configuration of a C node (see ``c_node.c``): role, sockets, steps, period in
    ns, key (``-`` for none), run nonce, then the role's numbers: the actuator's limits
    (``0``: none), the plant's disturbance (``0``, or ``1`` and ``steps x n`` values), a
    relay's link and plan.

    Parameters
    ----------
    name : {"plant", "sc", "controller", "ca", "actuator"}
        The node.
    rx_fd, tx_fd : int
        Its sockets.
    base : dict
        The run's shared configuration (``steps``, ``period``, ``key``, ``run``).
    plan : numpy.ndarray, optional
        A relay's delivery step of each packet (-1: dropped).
    disturbance : numpy.ndarray, optional
        The plant's ``(steps, n)`` disturbance.
    about : tuple of numpy.ndarray, optional
        The controller's ``(x_s, u_s)`` of each stamp (``(steps, n)``, ``(steps, m)``).
    """
    period_ns = int(round(base["period"] * 1e9))
    role = "relay" if name in ("sc", "ca") else name
    words = [
        role,
        str(rx_fd),
        str(tx_fd),
        str(base["steps"]),
        str(period_ns),
        base["key"] or "-",
        base["run"],
    ]
    if name == "controller":
        words.append("0" if about is None else "1")
        if about is not None:
            words += [repr(float(v)) for v in np.hstack(about).reshape(-1)]
    elif name == "actuator":
        words.append("0")  # no limits: the C nodes run the closed form
    elif name == "plant":
        words.append("0" if disturbance is None else "1")
        if disturbance is not None:
            words += [repr(float(v)) for v in np.asarray(disturbance).reshape(-1)]
    elif role == "relay":
        if plan is None:
            raise ProblemError("the C relays follow plans: parametric links need the Python relays")
        words.append(name)
        words += [str(int(v)) for v in plan]
    return " ".join(words) + "\n"
