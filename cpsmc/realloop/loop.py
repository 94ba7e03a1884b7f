"""``cpsmc loop``: the loop of the paper's Fig. 1 as five OS processes over UDP on the
loopback interface, with the outputs of ``cpsmc simulate`` plus what the network did.

:func:`run_loop` is three steps, one module each: :func:`~cpsmc.realloop.plan.plan_loop`
validates everything and plans the links (nothing runs yet);
:class:`~cpsmc.realloop.processes.NodeGroup` binds the sockets, starts the nodes
(:mod:`cpsmc.realloop.node`) with their configuration, key and a fresh run nonce on a
pipe, hands them a common start time, collects what they stream and kills any node that
outlives the run, on every exit path; :func:`~cpsmc.realloop.record.write_run` writes
``trajectory.npz``, ``delays.txt``, ``packets.parquet`` and ``summary.json``. On SIGINT
or SIGTERM the nodes stop, what they recorded is written with ``"complete": false`` and
:class:`LoopInterrupted` is raised. Nothing is written to disk but the outputs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .._typing import ArrayLike
from ..io.scenario import Scenario
from .plan import MAX_PERIOD, NODES, Faults, LoopPlan, LoopSettings, plan_loop
from .processes import START_TIMEOUT, LoopError, LoopInterrupted, NodeGroup
from .record import REPLAY_ATOL, write_run

__all__ = [
    "Faults",
    "LoopSettings",
    "LoopPlan",
    "LoopInterrupted",
    "LoopError",
    "run_loop",
    "plan_loop",
    "NODES",
    "MAX_PERIOD",
    "START_TIMEOUT",
    "REPLAY_ATOL",
]


def run_loop(
    scenario: Scenario,
    out: Path,
    *,
    delays: ArrayLike | None = None,
    link_delays: tuple[ArrayLike, ArrayLike] | None = None,
    parametric: dict[str, Any] | None = None,
    steps: int | None = None,
    seed: int | None = None,
    settings: LoopSettings | None = None,
) -> dict[str, Any]:
    """Run the real loop and write its outputs into ``out``; returns the summary.

    Parameters
    ----------
    scenario : Scenario
    out : pathlib.Path
    delays : array_like, optional
        A lumped applied-delay trace the links realize exactly (``--delays``).
    link_delays : (array_like, array_like), optional
        Equivalent-delay traces of the C-A and the S-C link.
    parametric : dict, optional
        ``{"ca": {...}, "sc": {...}}``: :class:`~cpsmc.realloop.links.ParametricLink` keys
        (delay, jitter in seconds; Gilbert-Elliott ``p_gb``, ``p_bg``, ``loss_good``,
        ``loss_bad``).
    steps, seed : int, optional
        Without a trace: the run's length (default the scenario's). The seed (default
        the scenario's) draws the scenario's chains and then its disturbance, as
        :func:`~cpsmc.sim.simulate.simulate` with ``rng=seed`` does; the plant node adds
        the disturbance.
    settings : LoopSettings, optional
        Period, backend, key, ports, faults and the start callback (:class:`LoopSettings`).

    Returns
    -------
    dict
        The content of ``summary.json``.
    """
    plan = plan_loop(
        scenario,
        out,
        delays=delays,
        link_delays=link_delays,
        parametric=parametric,
        steps=steps,
        seed=seed,
        settings=settings,
    )
    with NodeGroup(plan) as nodes:
        plan.out.mkdir(parents=True, exist_ok=True)
        (plan.out / "summary.json").unlink(missing_ok=True)  # present means complete
        nodes.run()
    results, errors = nodes.results()
    interrupted = nodes.received_signal
    summary = write_run(plan, results, nodes.stopped, errors, nodes.sent, complete=not interrupted)
    if interrupted:
        raise LoopInterrupted(plan.out, interrupted[0])
    return summary
