"""The real loop's plan: everything decided and checked before any socket or process.

:func:`plan_loop` validates the scenario's run settings (:class:`LoopSettings`,
:class:`Faults`), draws or reads the links' delays and turns them into the relays'
delivery plans, draws the disturbance, builds the C nodes when asked for, and returns a
:class:`LoopPlan`; nothing has run and nothing is written yet.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._typing import ArrayLike
from .._validation import check_run_memory, positive_float, positive_int
from ..errors import ProblemError
from ..io.run_folder import check_out_dir
from ..io.scenario import Scenario, to_toml
from ..network.channel import check_lumped_trace
from ..network.parametric import ParametricLink
from ..sim import inputs
from .links import plan_from_link, plans_from_lumped
from .packet import NONCE_BYTES

__all__ = ["Faults", "LoopSettings", "LoopPlan", "plan_loop", "NODES", "MAX_PERIOD"]

#: The five processes: name -> role.
NODES = {"plant": "plant", "sc": "relay", "controller": "controller", "ca": "relay", "actuator": "actuator"}

#: The longest period the loop takes (seconds): a real-time loop, not a batch job.
MAX_PERIOD = 10.0


@dataclass(frozen=True)
class Faults:
    """Faults to inject (tests, studies and benchmarks).

    Parameters
    ----------
    kill_at : int, optional
        Step at which ``kill_node`` is killed with SIGKILL.
    kill_node : str
        The node to kill: ``"plant"``, ``"sc"``, ``"controller"``, ``"ca"`` or
        ``"actuator"``.
    flood_rate : float
        Random datagrams per second sent to every node's port from an address that is
        not its peer (the kernel drops them at the connected socket).
    forge_rate : float
        Datagrams per second sent to every node from its peer's own socket: forged tags,
        correctly signed datagrams of another run (a replay) and of another hop (a
        misroute). Without a key, only those of another run.
    burst : int
        Datagrams of another run (a recording replayed, signed with the key), sent all at
        once at the start time to ``burst_node`` from its peer's own socket.
    burst_node : str
        The node the burst is sent to.
    """

    kill_at: int | None = None
    kill_node: str = "controller"
    flood_rate: float = 0.0
    forge_rate: float = 0.0
    burst: int = 0
    burst_node: str = "controller"

    def __post_init__(self) -> None:
        from .._validation import finite_float

        for name in ("kill_node", "burst_node"):
            if getattr(self, name) not in NODES:
                raise ProblemError(
                    f"{name} = {getattr(self, name)!r}; choose one of {', '.join(NODES)}", parameter=name
                )
        positive_int(self.burst, "burst", minimum=0)
        if self.burst > 1_000_000:
            raise ProblemError(
                f"burst = {self.burst} but must be at most 1000000 datagrams", parameter="burst"
            )
        if self.kill_at is not None:
            positive_int(self.kill_at, "kill_at", minimum=0)
        for name in ("flood_rate", "forge_rate"):
            value = finite_float(getattr(self, name), name)
            if value < 0 or value > 1e7:
                raise ProblemError(
                    f"{name} = {value:g} but must be between 0 and 1e7 datagrams per second", parameter=name
                )


@dataclass(frozen=True)
class LoopSettings:
    """How the real loop runs, besides its scenario and its links.

    Parameters
    ----------
    period : float, optional
        Wall-clock seconds per step (default the scenario's ``T``; the model keeps ``T``).
    backend : str, optional
        QP backend of a constrained scenario.
    key : bytes, optional
        HMAC-SHA256 key: every datagram is signed and checked.
    port_base : int, optional
        Bind the nodes to ``port_base .. port_base + 4`` instead of free ports.
    faults : Faults
        Faults to inject (none by default).
    on_start : callable, optional
        Called with the nodes' ports and the start time once every node is up.
    realtime : bool
        Ask for ``SCHED_FIFO`` for the C nodes (granted to root or with
        ``CAP_SYS_NICE``; ``summary.json`` says per node whether it was).
    nodes : {"python", "c", "all-c"}
        Who runs the nodes: Python, or the C program built from the scenario's generated
        loop (:mod:`cpsmc.realloop.c_nodes`) for the controller and the actuator (``"c"``) or
        for every node (``"all-c"``: the relays then need plans, not parametric links).
    """

    period: float | None = None
    backend: str | None = None
    key: bytes | None = None
    port_base: int | None = None
    faults: Faults = field(default_factory=Faults)
    on_start: Callable[[dict[str, int], int], None] | None = None
    nodes: str = "python"
    realtime: bool = False


@dataclass(frozen=True, eq=False)
class LoopPlan:
    """What the orchestrator decided before any node started.

    Attributes
    ----------
    scenario : Scenario
        The scenario (with the backend of :attr:`LoopSettings.backend`).
    out : pathlib.Path
        The run folder (checked, not created yet).
    mode : str
        Where the delays come from: ``"lumped trace"``, ``"per-link traces"``,
        ``"parametric"`` or ``"Markov chains"``.
    steps : int
        The run's length.
    seed : int or None
        The seed of the chains and the disturbance.
    period : float
        Wall-clock seconds per step.
    key : bytes or None
        The HMAC key.
    faults : Faults
        The faults to inject.
    plans : dict
        Per relay, its delivery plan (the step at which each datagram is delivered).
    link_traces : dict
        The links' equivalent delays (``"ca"``, ``"sc"``) when known in advance.
    parametric : dict or None
        The parametric links the Python relays draw from.
    disturbance : numpy.ndarray or None
        ``(steps, n)`` the plant node adds.
    node_config : dict
        What every node is handed on its pipe (scenario, period, key, run nonce, ..).
    run_nonce : bytes
        This run's nonce (fresh random bytes, never derived from the seed).
    program : pathlib.Path or None
        The C nodes' program (:attr:`LoopSettings.nodes` ``"c"`` or ``"all-c"``).
    settings : LoopSettings
        The settings the plan was made from.
    """

    scenario: Scenario
    out: Path
    mode: str
    steps: int
    seed: int | None
    period: float
    key: bytes | None
    faults: Faults
    plans: dict[str, np.ndarray]
    link_traces: dict[str, np.ndarray]
    parametric: dict[str, Any] | None
    disturbance: np.ndarray | None
    node_config: dict[str, Any]
    run_nonce: bytes
    program: Path | None
    settings: LoopSettings

    @property
    def nodes(self) -> str:
        """Who runs the nodes (:attr:`LoopSettings.nodes`)."""
        return self.settings.nodes

    def equilibria(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The steady states of the reference per step, for the C controller (None for
        Python nodes)."""
        return None if self.program is None else self.scenario.controller().equilibria(self.steps)


def plan_loop(
    scenario: Scenario,
    out: Path,
    *,
    delays: ArrayLike | None = None,
    link_delays: tuple[ArrayLike, ArrayLike] | None = None,
    parametric: dict[str, Any] | None = None,
    steps: int | None = None,
    seed: int | None = None,
    settings: LoopSettings | None = None,
) -> LoopPlan:
    """Check every argument of :func:`~cpsmc.realloop.run_loop` and plan the run.

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    out : pathlib.Path
        The run folder (checked here, created when the nodes are up).
    delays : array_like, optional
        A lumped applied-delay trace the links realize exactly.
    link_delays : (array_like, array_like), optional
        Equivalent-delay traces of the C-A and the S-C link.
    parametric : dict, optional
        ``{"ca": {...}, "sc": {...}}``: parametric links the Python relays draw from.
    steps, seed : int, optional
        The run's length and seed (the scenario's by default).
    settings : LoopSettings, optional
        Period, backend, key, ports, faults, nodes.

    Returns
    -------
    LoopPlan
        The plan; no socket is bound, no process started, nothing written.
    """
    settings = LoopSettings() if settings is None else settings
    if not isinstance(settings, LoopSettings):
        raise ProblemError(
            f"settings must be a LoopSettings; got {type(settings).__name__}", parameter="settings"
        )
    backend, key, port_base, faults = settings.backend, settings.key, settings.port_base, settings.faults
    modes = sum(x is not None for x in (delays, link_delays, parametric))
    if modes > 1:
        raise ProblemError("give one of delays, link_delays and parametric")
    if backend is not None:
        if scenario.constraints is None:
            raise ProblemError(
                f"backend {backend}: the scenario has no [constraints] table to solve against",
                parameter="backend",
            )
        scenario = scenario.with_backend(backend)
        scenario.check_solver()
    period = scenario.plant.T if settings.period is None else positive_float(settings.period, "period")
    if period > MAX_PERIOD:
        raise ProblemError(
            f"period = {period:g} s but the real loop takes at most {MAX_PERIOD:g} s per step; "
            "the model keeps the scenario's T whatever the wall-clock period",
            parameter="period",
        )
    if key is not None and (not isinstance(key, bytes) or len(key) < 16):
        raise ProblemError(
            "key must hold at least 16 bytes (a file of random bytes: head -c 32 /dev/urandom > key)",
            parameter="key",
        )
    if port_base is not None:
        port_base = positive_int(port_base, "port_base", minimum=1024)
        if port_base + len(NODES) - 1 > 65535:
            raise ProblemError(
                f"port_base = {port_base}: the five nodes need ports up to {port_base + 4} <= 65535",
                parameter="port_base",
            )
    if not isinstance(faults, Faults):
        raise ProblemError(f"faults must be a Faults; got {type(faults).__name__}", parameter="faults")
    seed = scenario.seed if seed is None else positive_int(seed, "seed", minimum=0)
    rng = np.random.default_rng(seed)  # as simulate: the links' chains first, then the disturbance
    mode, steps, plans, link_traces, parametric = _plan_links(
        scenario, rng, delays, link_delays, parametric, steps
    )
    disturbance = None
    if scenario.disturbance is not None:  # drawn here, applied by the plant node
        disturbance = scenario.disturbance.sample(steps, scenario.plant.n_states, rng)
    if faults.kill_at is not None and not 0 <= faults.kill_at < steps:
        raise ProblemError(
            f"kill_at = {faults.kill_at} but the run has steps 0..{steps - 1}", parameter="faults"
        )
    out = check_out_dir(Path(out), "out")

    run = os.urandom(NONCE_BYTES)  # this run's nonce: never derived from the seed
    base = {
        "scenario": to_toml(scenario.to_dict()),
        "backend": backend,
        "period": period,
        "steps": steps,
        "key": key.hex() if key else None,
        "run": run.hex(),
    }
    if settings.nodes not in ("python", "c", "all-c"):
        raise ProblemError(
            f"nodes = {settings.nodes!r} but must be 'python', 'c' or 'all-c'", parameter="nodes"
        )
    if settings.realtime and settings.nodes == "python":
        raise ProblemError(
            "realtime asks the C nodes for SCHED_FIFO: set nodes = 'c' or 'all-c'", parameter="realtime"
        )
    program = None
    if settings.nodes != "python":  # checked and built before any socket or process
        from .c_nodes import build_c_nodes, check_c_nodes

        check_c_nodes(scenario, key)
        if settings.nodes == "all-c" and parametric is not None:
            raise ProblemError(
                "nodes = 'all-c': the C relays follow plans; parametric links need the Python relays "
                "(use nodes = 'c')",
                parameter="nodes",
            )
        program = build_c_nodes(scenario)
    return LoopPlan(
        scenario=scenario,
        out=out,
        mode=mode,
        steps=steps,
        seed=seed,
        period=period,
        key=key,
        faults=faults,
        plans=plans,
        link_traces=link_traces,
        parametric=parametric,
        disturbance=disturbance,
        node_config=base,
        run_nonce=run,
        program=program,
        settings=settings,
    )


def _plan_links(
    scenario: Scenario,
    rng: np.random.Generator,
    delays: ArrayLike | None,
    link_delays: tuple[ArrayLike, ArrayLike] | None,
    parametric: dict[str, Any] | None,
    steps: int | None,
) -> tuple[str, int, dict[str, np.ndarray], dict[str, np.ndarray], dict[str, Any] | None]:
    """What the relays do: ``(mode, steps, plans, link traces, parametric links)``.

    A lumped trace, per-link traces or the scenario's chains (drawn from ``rng``) become
    delivery plans; the parametric model is checked and left to the relays' own draws.
    """
    plans: dict[str, Any] = {}
    link_traces: dict[str, np.ndarray] = {}
    if delays is not None:
        trace = check_lumped_trace(delays, "delays")
        steps = inputs.run_length(steps, trace.size)
        plans["sc"], plans["ca"] = plans_from_lumped(trace)
        mode = "lumped trace"
    elif link_delays is not None:
        ca = check_lumped_trace(link_delays[0], "C-A link delays")
        sc = check_lumped_trace(link_delays[1], "S-C link delays")
        if ca.size != sc.size:
            raise ProblemError(
                f"the C-A trace has {ca.size} samples and the S-C trace {sc.size}; give equal lengths"
            )
        steps = inputs.run_length(steps, ca.size)
        link_traces = {"ca": ca, "sc": sc}
        plans = {name: plan_from_link(t, f"{name} link delays") for name, t in link_traces.items()}
        mode = "per-link traces"
    elif parametric is not None:
        if set(parametric) != {"ca", "sc"}:
            raise ProblemError("parametric needs exactly the tables [ca] and [sc]")
        parametric = {
            name: ParametricLink.from_dict(parametric[name], f"[{name}]").to_dict() for name in ("ca", "sc")
        }
        steps = inputs.run_length(scenario.steps if steps is None else steps, None)
        check_run_memory(steps, scenario.plant.n_states, scenario.plant.n_inputs)
        mode = "parametric"
    else:
        if scenario.network is None:
            raise ProblemError("the scenario has no [channel] table; add one or give a delay trace")
        steps = inputs.run_length(scenario.steps if steps is None else steps, None)
        check_run_memory(steps, scenario.plant.n_states, scenario.plant.n_inputs)
        sampled = scenario.network.sample(steps, rng)
        assert sampled.ca is not None and sampled.sc is not None
        link_traces = {"ca": sampled.ca, "sc": sampled.sc}
        plans = {name: plan_from_link(t) for name, t in link_traces.items()}
        mode = "Markov chains"
    return mode, steps, plans, link_traces, parametric
