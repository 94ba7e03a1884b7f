"""TOML scenario files <-> objects.

A scenario holds everything one closed-loop study needs. The keys (all documented in
``docs/scenario.md``)::

    [plant]       A, B, x0, T; optional A_true, B_true, continuous, disturbance
    [surface]     C, or poles = [...] to design it
    [reaching]    law = "chattering-free" | "classic", q, eps
    [controller]  kind = "psmc" | "hold", N, M, Q, R, H
    [channel]     compose = "sum" | "timestamp"; [channel.ca], [channel.sc]:
                  tau_max, rho_max, P
    [simulation]  steps, seed, x_tolerance
    [constraints] u_min, u_max, du_min, du_max, u_prev0 (input and rate limits), x_min,
                  x_max, y_C, y_min, y_max (bounds on the predicted states and outputs),
                  soft, soft_l1, soft_l2 (soften those bounds)
    [solver]      backend, options, fallback, fast_path, kkt_check, accept_inaccurate
    [analysis]    Q_x, R_u (weights of the expected cost)
    [reference]   C_r (what is tracked), and one of value, schedule, file

Every key is checked before anything runs: an unknown or missing key, a wrong shape or
a non-stochastic matrix raises :class:`~cpsmc.errors.ScenarioError` naming the file,
the table and the key.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .._typing import FloatArray, Seed
from .._validation import (
    as_matrix,
    as_vector,
    check_finite,
    check_run_memory,
    float_array,
    parse_toml,
    positive_float,
    positive_int,
    read_text,
)
from ..control.compensator import Compensation
from ..control.controller import COMPENSATIONS, PAPER_CONTROLLERS, Controller
from ..errors import ProblemError, ScenarioError
from ..model.latency import InputLatency, held_input_model, held_input_surface, latency_plant
from ..model.law import PSMCLaw
from ..model.plant import Disturbance, Plant
from ..model.prediction import PredictionModel
from ..model.reaching import REACHING_LAWS, ReachingLawName, make_reaching_law
from ..model.reference import Reference
from ..model.sliding import SlidingSurface, design_surface
from ..network.channel import COMPOSITIONS, DelayChain, DelayTrace, Network
from ..qp.constrained import SolverConfig, check_strict_convexity
from ..qp.constraints import ConstraintSet, OutputBox, StateBox
from ..qp.problem import InputConstraints, per_input
from ..sim.records import LoopOptions
from ..sim.simulate import DEFAULT_X_TOLERANCE, SimulationResult, simulate
from .names import SignalNames
from .schema import SCHEMA, TOP_LEVEL, default

__all__ = [
    "Scenario",
    "load_scenario",
    "parse_scenario",
    "paper_scenario_path",
    "resolve_seed",
    "to_toml",
    "SCHEMA",
]

DEFAULT_STEPS: int = default("simulation", "steps")


def resolve_seed(seed: int | None) -> int:
    """``seed``, or a fresh one from the OS when None, so that every run records the
    seed that replays it.

    Parameters
    ----------
    seed : int or None
        A seed, or None for a fresh one.
    """
    if seed is None:
        return int(np.random.default_rng().integers(2**63))
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ScenarioError(f"seed = {seed!r} but must be an integer >= 0")
    return int(seed)


def paper_scenario_path(constrained: bool = False) -> Path:
    """Path of the shipped scenario of the paper's Sec. IV example.

    Parameters
    ----------
    constrained : bool
        The variant with the input and rate limits.
    """
    name = "paper_example_constrained.toml" if constrained else "paper_example.toml"
    return Path(str(resources.files("cpsmc.model.systems").joinpath(name)))


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario. Build with :func:`load_scenario` or :func:`parse_scenario`.

    Change a field with :meth:`with_overrides` (it re-validates), never by mutation.

    Parameters
    ----------
    plant : Plant
        The controller's model.
    x0 : numpy.ndarray
        ``(n,)`` initial state.
    surface : SlidingSurface
        ``C`` of (10).
    law : {"chattering-free", "classic"}
        The reaching law.
    q, eps : float
        Its parameters.
    kind : {"psmc", "hold"}
        The compensation.
    N, M : int
        Prediction and control horizons.
    Q, R, H : float or array_like
        Weights of (22) and the error-feedback correction of (20).
    network : Network or None
        The two links.
    steps : int
        Steps of a run.
    seed : int or None
        Seed of a run (None: a fresh one, recorded).
    x_tolerance : float
        Threshold of ``||x||_inf`` for the settling time.
    true_plant : Plant, optional
        The simulated plant when it differs from the model.
    disturbance : Disturbance, optional
        An additive disturbance.
    constraints : InputConstraints or ConstraintSet, optional
        The QP's limits and bounds.
    u_prev0 : numpy.ndarray, optional
        ``(m,)`` input before ``k = 0``.
    solver : SolverConfig, optional
        How the QP is solved.
    analysis_weights : tuple of numpy.ndarray, optional
        ``(Q_x, R_u)`` of the expected cost (``[analysis]``).
    analysis_plants : tuple of Plant
        The vertices of a polytope of plants a robust certificate covers
        (``[[analysis.plants]]``, each with ``A`` and ``B``; empty without).
    names : SignalNames, optional
        Names and units of the states and inputs.
    reference : Reference, optional
        The setpoint or schedule the loop tracks (``[reference]``), on ``plant``.
    latency : InputLatency, optional
        The input latency ``plant`` (and ``true_plant``) were built with
        (``[plant] input_latency``): their state is ``z = [x; u(k-1)]``
        (:mod:`cpsmc.model.latency`); None without.
    source : str
        Where it came from (error messages name it).
    """

    plant: Plant
    x0: np.ndarray
    surface: SlidingSurface
    law: ReachingLawName
    q: float
    eps: float
    kind: Compensation
    N: int
    M: int
    Q: Any
    R: Any
    H: Any
    network: Network | None
    steps: int
    seed: int | None
    x_tolerance: float = DEFAULT_X_TOLERANCE
    true_plant: Plant | None = None
    disturbance: Disturbance | None = None
    constraints: InputConstraints | None = None
    u_prev0: np.ndarray | None = None
    solver: SolverConfig | None = None
    analysis_weights: tuple[np.ndarray, np.ndarray] | None = None
    analysis_plants: tuple[Plant, ...] = ()
    names: SignalNames | None = None
    reference: Reference | None = None
    latency: InputLatency | None = None
    source: str = "<scenario>"
    _law: PSMCLaw = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._check_fields()
        with _context(self.source, "controller"):
            reaching = make_reaching_law(self.law, self.q, self.eps, self.plant.T)
            law = PSMCLaw(
                PredictionModel(self.surface, self.N, self.M), reaching, Q=self.Q, R=self.R, H=self.H
            )
        object.__setattr__(self, "_law", law)

    @property
    def signal_names(self) -> SignalNames:
        """The names and units of the states and inputs (``x1 ..``, ``u1 ..`` by default)."""
        return self.names or SignalNames.default(self.plant.n_states, self.plant.n_inputs)

    def controller(
        self, kind: Compensation | None = None, law: ReachingLawName | None = None, *, name: str | None = None
    ) -> Controller:
        """The scenario's controller, optionally with another compensation or law."""
        kind = self.kind if kind is None else kind
        with _context(self.source, "controller"):
            controller = Controller(
                self._law,
                kind,
                name or _label(self.law if law is None else law, kind),
                constraints=self.constraints,
                solver=self.solver if self.constraints is not None else None,
                reference=self.reference,
            )
            if law is not None and law != self.law:
                controller = controller.with_law(law)
        return controller

    def check_solver(self) -> None:
        """Set the solver up once, so that a missing package or an option the solver
        rejects is reported now, naming ``[solver]``, and not at the first solve.

        Raises
        ------
        ScenarioError
            For options the backend does not take.
        BackendNotFound
            If the backend's package is not installed.
        """
        if self.constraints is None:
            return
        with _context(self.source, "solver"):
            self.controller().planner()

    def paper_controllers(self) -> dict[str, Controller]:
        """PSMC, #1 and #2 on this scenario's model, surface, horizons and weights."""
        return {
            name: self.controller(kind, law, name=name) for name, (law, kind) in PAPER_CONTROLLERS.items()
        }

    def baseline_weights(self) -> tuple[np.ndarray, np.ndarray]:
        """``(Q_x, R_u)`` the baselines are designed with: the ``[analysis]`` weights of the
        expected cost, with ``R_u = 1e-4 I`` where they leave it zero (the LQR needs it
        positive definite), and ``Q_x = I`` without the table."""
        n, m = self.plant.n_states, self.plant.n_inputs
        Q_x, R_u = (
            self.analysis_weights if self.analysis_weights is not None else (np.eye(n), np.zeros((m, m)))
        )
        if np.linalg.eigvalsh((R_u + R_u.T) / 2).min() <= 0:
            R_u = 1e-4 * np.eye(m)
        return np.asarray(Q_x, dtype=float), np.asarray(R_u, dtype=float)

    def baseline_controllers(self) -> dict[str, Controller]:
        """The NCS baselines on this scenario's model, horizons, channels and limits:
        packetized predictive control (``"PPC"``) and networked predictive control
        (``"NPC"``), both with PSMC's compensator (:mod:`cpsmc.model.baselines`)."""
        from ..model.baselines import networked_predictive_law, packetized_predictive_law

        Q_x, R_u = self.baseline_weights()
        law = self._law
        out = {}
        for name, build in (("PPC", packetized_predictive_law), ("NPC", networked_predictive_law)):
            with _context(self.source, "controller"):
                out[name] = Controller(
                    build(law.prediction, law.reaching, Q_x, R_u),
                    "psmc",
                    name,
                    constraints=self.constraints,
                    solver=self.solver if self.constraints is not None else None,
                    reference=self.reference,
                )
        return out

    def named_controllers(self) -> dict[str, Controller]:
        """PSMC, #1, #2 and the baselines PPC and NPC, by name."""
        return {**self.paper_controllers(), **self.baseline_controllers()}

    def simulate(
        self,
        controller: Controller | None = None,
        *,
        trace: DelayTrace | None = None,
        rng: Seed = None,
        disturbance: FloatArray | None = None,
        delay_free_reference: bool = True,
    ) -> SimulationResult:
        """:func:`~cpsmc.sim.simulate.simulate` with this scenario's initial state, simulated
        plant, disturbance, limits and tolerance.

        Parameters
        ----------
        controller : Controller, optional
            The scenario's own by default.
        trace : DelayTrace, optional
            A given delay realization; without it the channels are sampled with ``rng``.
        rng : int, numpy.random.Generator or None
            Seed of the channels and the disturbance (the scenario's seed by default).
        disturbance : numpy.ndarray, optional
            ``(steps, n)``: replaces the scenario's random disturbance.
        delay_free_reference : bool
            Also run the loop without delay.

        Returns
        -------
        SimulationResult
            The run.
        """
        controller = self.controller() if controller is None else controller
        rng = self.seed if rng is None else rng
        return simulate(
            controller,
            self.x0,
            steps=None if trace is not None else self.steps,
            trace=trace,
            network=self.network,
            rng=rng,
            options=LoopOptions(
                plant=self.true_plant,
                disturbance=self.disturbance if disturbance is None else disturbance,
                delay_free_reference=delay_free_reference,
                x_tolerance=self.x_tolerance,
                u_prev0=self.u_prev0,
            ),
        )

    def _check_fields(self) -> None:
        """The checks of every field that the parser's own checks do not repeat, so that
        :meth:`with_overrides` cannot make an invalid scenario."""
        where = self.source
        if not isinstance(self.plant, Plant):
            raise ScenarioError(f"{where}: plant must be a Plant; got {type(self.plant).__name__}")
        n, m = self.plant.n_states, self.plant.n_inputs
        with _context(where, "simulation"):
            check_run_memory(positive_int(self.steps, "steps"), n, m)
            positive_float(self.x_tolerance, "x_tolerance")
        _check_seed(where, self.seed)
        with _context(where, "plant", "x0"):
            x0 = as_vector(self.x0, "x0", n)
        object.__setattr__(self, "x0", x0)
        _check_choice(where, "controller", "kind", self.kind, COMPENSATIONS)
        _check_choice(where, "reaching", "law", self.law, tuple(REACHING_LAWS))
        for name, value, kind in (
            ("network", self.network, Network),
            ("true_plant", self.true_plant, Plant),
            ("disturbance", self.disturbance, Disturbance),
            ("constraints", self.constraints, InputConstraints),
            ("solver", self.solver, SolverConfig),
            ("reference", self.reference, Reference),
            ("latency", self.latency, InputLatency),
        ):
            if value is not None and not isinstance(value, kind):
                raise ScenarioError(
                    f"{where}: {name} must be a {kind.__name__} or None; got {type(value).__name__}"
                )
        if self.names is not None and (
            not isinstance(self.names, SignalNames)
            or (len(self.names.states), len(self.names.inputs)) != (n, m)
        ):
            raise ScenarioError(f"{where}: names must be a SignalNames of {n} states and {m} inputs")
        if self.true_plant is not None and (self.true_plant.n_states, self.true_plant.n_inputs) != (n, m):
            raise ScenarioError(
                f"{where}: true_plant has (n, m) = ({self.true_plant.n_states}, "
                f"{self.true_plant.n_inputs}) but the plant has ({n}, {m})"
            )
        for number, vertex in enumerate(self.analysis_plants):
            if not isinstance(vertex, Plant) or (vertex.n_states, vertex.n_inputs) != (n, m):
                raise ScenarioError(
                    f"{where}: analysis_plants[{number}] must be a Plant of {n} states and {m} inputs"
                )
        object.__setattr__(self, "analysis_plants", tuple(self.analysis_plants))
        if self.constraints is not None and self.constraints.m != m:
            raise ScenarioError(
                f"{where}: constraints have m = {self.constraints.m} but the plant has m = {m}"
            )
        if self.solver is not None and self.constraints is None:
            raise ScenarioError(f"{where}: [solver] needs a [constraints] table to solve against")
        if self.reference is not None and not (
            np.array_equal(self.reference.plant.A, self.plant.A)
            and np.array_equal(self.reference.plant.B, self.plant.B)
        ):
            raise ScenarioError(f"{where}: [reference] was built on another plant; rebuild it on plant")
        if self.latency is not None and self.latency.n_states + m != n:
            raise ScenarioError(
                f"{where}: latency is of a plant of {self.latency.n_states} + {m} states but the plant "
                f"has {n}"
            )
        if self.u_prev0 is not None:
            with _context(where, "constraints", "u_prev0"):
                object.__setattr__(self, "u_prev0", as_vector(self.u_prev0, "u_prev0", m))

    def with_overrides(self, **changes: Any) -> Scenario:
        """A copy with some fields replaced (e.g. ``N=9, seed=3``), re-validated.

        Parameters
        ----------
        **changes
            Fields of :class:`Scenario` and their new values.

        Returns
        -------
        Scenario
            The new scenario; every field is checked again.

        Raises
        ------
        ScenarioError
            For an unknown field, or a value the scenario cannot take.
        """
        known = {f.name for f in fields(self) if f.init}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ScenarioError(f"{unknown[0]!r} is not a scenario field; fields: {', '.join(sorted(known))}")
        return replace(self, **changes)

    def with_backend(self, backend: str, **config: Any) -> Scenario:
        """A copy solved with another backend (other ``[solver]`` settings kept)."""
        base = self.solver or SolverConfig()
        with _context(self.source, "solver", "backend"):
            solver = replace(base, backend=backend, **config)
        return replace(self, solver=solver)

    def to_dict(self) -> dict[str, Any]:
        """The scenario as plain data (the same keys as the TOML file)."""

        def matrix(value: Any) -> Any:
            return np.asarray(value).tolist()

        plant: dict[str, Any] = {
            "A": matrix(self.plant.A),
            "B": matrix(self.plant.B),
            "x0": matrix(self.x0),
            "T": self.plant.T,
        }
        if self.plant.held_inputs:  # a plant with its input latency, written as it is sampled
            plant["held_inputs"] = self.plant.held_inputs
        if self.true_plant is not None:
            plant["A_true"] = matrix(self.true_plant.A)
            plant["B_true"] = matrix(self.true_plant.B)
        if self.disturbance is not None:
            plant["disturbance"] = {"kind": self.disturbance.kind, "scale": matrix(self.disturbance.scale)}
        if self.names is not None:
            plant.update(self.names.to_dict())
        data: dict[str, Any] = {
            "plant": plant,
            "surface": {"C": matrix(self.surface.C)},
            "reaching": {"law": self.law, "q": self.q, "eps": self.eps},
            "controller": {
                "kind": self.kind,
                "N": self.N,
                "M": self.M,
                "Q": matrix(self.Q),
                "R": matrix(self.R),
                "H": matrix(self.H),
            },
            "simulation": {"steps": self.steps, "seed": self.seed, "x_tolerance": self.x_tolerance},
        }
        if self.constraints is not None:
            c = self.constraints
            data["constraints"] = {
                "u_min": matrix(c.u_min),
                "u_max": matrix(c.u_max),
                "du_min": matrix(c.du_min),
                "du_max": matrix(c.du_max),
                "u_prev0": matrix(self.u_prev0 if self.u_prev0 is not None else np.zeros(c.m)),
            }
            if isinstance(c, ConstraintSet):
                data["constraints"].update(_bounds_to_dict(c))
        if self.solver is not None:
            data["solver"] = {
                "backend": self.solver.backend,
                "options": dict(self.solver.options),
                "fallback": self.solver.fallback,
                "fast_path": self.solver.fast_path,
                "kkt_check": self.solver.kkt_check,
                "accept_inaccurate": self.solver.accept_inaccurate,
            }
        if self.reference is not None:
            ref = self.reference
            data["reference"] = {"C_r": matrix(ref.C_r)}
            if ref.changes == 1:
                data["reference"]["value"] = matrix(ref.values[0])
            else:
                data["reference"]["schedule"] = matrix(np.column_stack([ref.times, ref.values]))
        if self.analysis_weights is not None:
            data["analysis"] = {
                "Q_x": matrix(self.analysis_weights[0]),
                "R_u": matrix(self.analysis_weights[1]),
            }
        if self.analysis_plants:
            data.setdefault("analysis", {})["plants"] = [
                {"A": matrix(vertex.A), "B": matrix(vertex.B)} for vertex in self.analysis_plants
            ]
        if self.network is not None:
            data["channel"] = {"compose": self.network.compose}
            for link in ("ca", "sc"):
                chain: DelayChain = getattr(self.network, link)
                data["channel"][link] = {
                    "tau_max": chain.tau_max,
                    "rho_max": chain.rho_max,
                    "P": matrix(chain.P),
                }
        return data


def _bounds_to_dict(c: ConstraintSet) -> dict[str, Any]:
    """The ``[constraints]`` keys of the state and output boxes (a LinearConstraint has
    no scenario keys: it is a Python object)."""
    out: dict[str, Any] = {}
    soft = False
    for bound in c.bounds:
        if isinstance(bound, StateBox):
            for name in ("x_min", "x_max"):
                if getattr(bound, name) is not None:
                    out[name] = getattr(bound, name).tolist()
        elif isinstance(bound, OutputBox):
            out.update(
                {"y_C": bound.C.tolist(), "y_min": bound.y_min.tolist(), "y_max": bound.y_max.tolist()}
            )
        soft = soft or bound.soft
    out.update({"soft": soft, "soft_l1": c.soft_l1, "soft_l2": c.soft_l2})
    return out


def _label(law: str, kind: str) -> str:
    for name, pair in PAPER_CONTROLLERS.items():
        if pair == (law, kind):
            return name
    return f"{kind}/{law}"


@contextmanager
def _context(source: str, table: str, key: str | None = None) -> Iterator[None]:
    """Re-raise a library error as a ScenarioError naming file, table and key."""
    try:
        yield
    except ScenarioError:
        raise
    except ProblemError as exc:
        where = f"[{table}]" + (f" {key}" if key else "")
        raise ScenarioError(f"{source}: {where}: {exc}") from exc


def _check_seed(source: str, seed: object) -> int | None:
    """``[simulation] seed``: None or an integer >= 0 (the parser and the dataclass share it)."""
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise ScenarioError(f"{source}: [simulation] seed = {seed!r} but must be an integer >= 0")
    return None if seed is None else int(seed)


def _check_choice(source: str, table: str, key: str, value: object, choices: tuple[str, ...]) -> None:
    """A key that takes one of a few words (``[controller] kind``, ``[reaching] law``)."""
    if value not in choices:
        raise ScenarioError(f"{source}: [{table}] {key} = {value!r} but must be one of {choices}")


def _check_keys(source: str, table: str, data: Any) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: [{table}] must be a table; got {type(data).__name__}")
    allowed = SCHEMA[table]
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise ScenarioError(
            f"{source}: unknown key{'s' if len(unknown) > 1 else ''} "
            f"{', '.join(repr(k) for k in unknown)} in [{table}]; allowed: {', '.join(allowed)}"
        )
    missing = [key for key, required in allowed.items() if required and key not in data]
    if missing:
        raise ScenarioError(f"{source}: [{table}] is missing required key {', '.join(missing)}")
    return data


def load_scenario(path: str | Path, *, need_channel: bool = True) -> Scenario:
    """Read and validate a TOML scenario file.

    ``need_channel=False`` accepts a file without ``[channel]`` (a delay trace will be
    given instead).

    Parameters
    ----------
    path : str or pathlib.Path
        The TOML file.
    need_channel : bool
        Require a ``[channel]`` table (False when a delay trace is given instead).

    Raises
    ------
    ScenarioError
        For a missing file, invalid TOML, or any invalid key, naming file and key.
    """
    path = Path(path)
    text = read_text(path, "scenario file", ScenarioError)
    data = parse_toml(text, str(path), ScenarioError)
    return parse_scenario(data, source=str(path), need_channel=need_channel, folder=path.parent)


def parse_scenario(
    data: dict[str, Any],
    source: str = "<scenario>",
    *,
    need_channel: bool = True,
    folder: str | Path | None = None,
) -> Scenario:
    """Validate a scenario given as nested dicts (parsed TOML).

    Parameters
    ----------
    data : dict
        Tables as in the module docstring.
    source : str
        Name of the file in error messages.
    need_channel : bool
        If False (a delay trace replaces the channels), ``[channel]`` may be absent.
    folder : str or pathlib.Path, optional
        Where a relative ``[reference] file`` is found (the scenario file's folder when
        loaded from a file; the working directory by default).
    """
    if not isinstance(data, dict):
        raise ScenarioError(
            f"{source}: a scenario is a dict of tables (parsed TOML); got {type(data).__name__}"
        )
    unknown = sorted(set(data) - set(TOP_LEVEL))
    if unknown:
        raise ScenarioError(
            f"{source}: unknown table{'s' if len(unknown) > 1 else ''} "
            f"{', '.join(f'[{k}]' for k in unknown)}; allowed: "
            f"{', '.join(f'[{k}]' for k in TOP_LEVEL)}"
        )
    for name, required in TOP_LEVEL.items():
        if name == "channel":
            required = need_channel
        if required and name not in data:
            raise ScenarioError(f"{source}: missing table [{name}]")

    plant, x0, true_plant, disturbance, latency = _parse_plant(source, data["plant"])
    labelled = any(
        key in data["plant"] for key in ("state_names", "state_units", "input_names", "input_units")
    )
    names = None
    n_x = plant.n_states if latency is None else latency.n_states  # the states of x
    if labelled:
        with _context(source, "plant"):
            names = SignalNames.from_table(data["plant"], n_x, plant.n_inputs)
    if latency is not None:
        _refuse_with_latency(source, data)
        names = _held_input_names(names or SignalNames.default(n_x, plant.n_inputs))
    T = plant.T
    surface = _parse_surface(source, data["surface"], plant, latency)
    reaching = _check_keys(source, "reaching", data["reaching"])
    law = reaching.get("law", default("reaching", "law"))
    _check_choice(source, "reaching", "law", law, tuple(REACHING_LAWS))
    with _context(source, "reaching"):
        make_reaching_law(law, reaching["q"], reaching["eps"], T)

    controller = _check_keys(source, "controller", data["controller"])
    kind = controller.get("kind", default("controller", "kind"))
    _check_choice(source, "controller", "kind", kind, COMPENSATIONS)
    with _context(source, "controller", "N"):
        N = positive_int(controller["N"], "N")
    with _context(source, "controller", "M"):
        M = positive_int(controller["M"], "M")

    network = _parse_channel(source, data["channel"]) if "channel" in data else None
    steps, seed, x_tolerance = _parse_simulation(source, data.get("simulation", {}))
    constraints, u_prev0 = (None, None)
    if "constraints" in data:
        constraints, u_prev0 = _parse_constraints(
            source, data["constraints"], plant, None if latency is None else latency.n_states
        )
        if latency is not None:  # the input held before k = 0 is u_prev0
            x0 = np.concatenate([x0[: latency.n_states], u_prev0])
    solver = _parse_solver(source, data["solver"], constraints) if "solver" in data else None
    weights, vertices = (
        _parse_analysis(source, data["analysis"], plant, n_x) if "analysis" in data else (None, ())
    )
    if latency is not None and weights is None:  # the default Q_x = I weighs x, not the held input
        weights, _ = _parse_analysis(source, {}, plant, n_x)
    reference = None
    if "reference" in data:
        reference = _parse_reference(
            source,
            data["reference"],
            plant,
            Path(folder or "."),
            None if latency is None else latency.n_states,
        )

    return Scenario(
        plant=plant,
        x0=x0,
        surface=surface,
        law=law,
        q=reaching["q"],
        eps=reaching["eps"],
        kind=kind,
        N=N,
        M=M,
        Q=controller.get("Q", default("controller", "Q")),
        R=controller.get("R", default("controller", "R")),
        H=controller.get("H", default("controller", "H")),
        network=network,
        steps=steps,
        seed=seed,
        x_tolerance=x_tolerance,
        true_plant=true_plant,
        disturbance=disturbance,
        constraints=constraints,
        u_prev0=u_prev0,
        solver=solver,
        analysis_weights=weights,
        analysis_plants=vertices,
        names=names,
        reference=reference,
        latency=latency,
        source=source,
    )


def _refuse_with_latency(source: str, data: dict[str, Any]) -> None:
    """The table an input latency does not combine with yet: ``[[analysis.plants]]`` gives
    discrete vertices, which do not say what a plant does within a period."""
    analysis = data.get("analysis")
    if isinstance(analysis, dict) and "plants" in analysis:  # a malformed table: its own check says so
        raise ScenarioError(
            f"{source}: [analysis] plants is not supported with [plant] input_latency yet: remove one of "
            "them (discrete vertices do not say what a plant does within a period)"
        )


def _held_input_columns(matrix: Any, n_x: int, m: int) -> Any:
    """A matrix over ``x`` (``n_x`` columns) written over ``z = [x; u(k-1)]``: zeros for the
    held input; anything else is left for its own check."""
    try:
        array = np.asarray(matrix, dtype=float)
    except (TypeError, ValueError):
        return matrix
    if array.ndim == 2 and array.shape[1] == n_x:
        return np.hstack([array, np.zeros((array.shape[0], m))])
    return matrix


def _held_input_names(names: SignalNames) -> SignalNames:
    """The names of ``z = [x; u(k-1)]``: the held inputs are ``u1(k-1)`` .. in the inputs' units."""
    return SignalNames(
        names.states + tuple(f"{u}(k-1)" for u in names.inputs),
        names.state_units + names.input_units,
        names.inputs,
        names.input_units,
    )


def _parse_reference(
    source: str, table: Any, plant: Plant, folder: Path, n_x: int | None = None
) -> Reference:
    """``[reference]``: ``C_r`` and one of ``value`` (a setpoint), ``schedule`` (rows of
    time in seconds then the values) or ``file`` (the same rows as CSV).

    With an input latency (``n_x`` states of ``x`` in a plant of ``z = [x; u(k-1)]``) a
    ``C_r`` of ``n_x`` columns, or the default (every state of ``x``), is over ``x``."""
    table = _check_keys(source, "reference", table)
    given = [key for key in ("value", "schedule", "file") if key in table]
    if len(given) != 1:
        raise ScenarioError(
            f"{source}: [reference] needs exactly one of value, schedule or file; got "
            f"{', '.join(given) or 'none'}"
        )
    key = given[0]
    if key == "value":
        times: Any = (0.0,)
        values: Any = table["value"]
    else:
        if key == "schedule":
            with _context(source, "reference", "schedule"):
                rows = float_array(table["schedule"], "schedule", "rows of (time in s, value, ...)")
        else:
            rows = _reference_file(source, table["file"], folder)
        if rows.ndim != 2 or rows.shape[1] < 2 or rows.shape[0] < 1:
            raise ScenarioError(
                f"{source}: [reference] {key} must be rows of (time in s, value, ...), at least one row "
                f"of two numbers; got shape {rows.shape}"
            )
        times, values = rows[:, 0], rows[:, 1:]
    C_r = table.get("C_r")
    if n_x is not None:
        m = plant.n_states - n_x
        C_r = (
            np.hstack([np.eye(n_x), np.zeros((n_x, m))]) if C_r is None else _held_input_columns(C_r, n_x, m)
        )
    with _context(source, "reference", key):
        return Reference(plant, values, times, C_r)


def _reference_file(source: str, name: Any, folder: Path) -> np.ndarray:
    """The rows of a ``[reference] file``: CSV of time then values, ``#`` comments and a
    header line allowed, relative to the scenario's folder."""
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{source}: [reference] file must be a file name such as 'ref.csv'; got {name!r}")
    path = Path(name) if Path(name).is_absolute() else folder / name
    text = read_text(path, "[reference] file", ScenarioError)
    rows = []
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        cells = [cell.strip() for cell in line.split(",")]
        try:
            rows.append([float(cell) for cell in cells])
        except ValueError:
            if not rows and number == 1:
                continue  # a header line
            raise ScenarioError(
                f"{source}: [reference] file {path} line {number} is not numbers: {line[:60]!r}"
            ) from None
    if not rows or len({len(r) for r in rows}) != 1:
        raise ScenarioError(
            f"{source}: [reference] file {path} needs rows of equal length (time, value, ...); "
            f"got {len(rows)} rows"
        )
    return np.array(rows)


def _parse_plant(
    source: str, plant_data: Any
) -> tuple[Plant, np.ndarray, Plant | None, Disturbance | None, InputLatency | None]:
    """``[plant]``: the model, ``x0``, the simulated plant, the disturbance and the input
    latency (the plant of ``z = [x; u(k-1)]``, :mod:`cpsmc.model.latency`)."""
    plant_data = _check_keys(source, "plant", plant_data)
    with _context(source, "plant", "T"):
        T = positive_float(plant_data["T"], "T")
    continuous = plant_data.get("continuous", default("plant", "continuous"))
    if not isinstance(continuous, bool):
        raise ScenarioError(f"{source}: [plant] continuous must be true or false; got {continuous!r}")
    timing = _parse_latency(source, plant_data, T, continuous)
    held = plant_data.get("held_inputs", default("plant", "held_inputs"))
    if held and (continuous or timing is not None):
        raise ScenarioError(
            f"{source}: [plant] held_inputs is for a discrete plant that already has its held inputs; "
            "with continuous = true give input_latency instead"
        )

    def make(A: Any, B: Any, T: float) -> Plant:
        if continuous:
            return Plant.from_continuous(A, B, T)
        return Plant(A, B, T, held_inputs=held)

    with _context(source, "plant", "A, B"):
        plant = make(plant_data["A"], plant_data["B"], T)
    with _context(source, "plant", "x0"):
        x0 = as_vector(plant_data["x0"], "x0", plant.n_states)
    true_plant = None
    if "A_true" in plant_data or "B_true" in plant_data:
        with _context(source, "plant", "A_true, B_true"):
            true_plant = make(plant_data.get("A_true", plant.A), plant_data.get("B_true", plant.B), T)
            if true_plant.B.shape != plant.B.shape:
                raise ProblemError(f"B_true has shape {true_plant.B.shape} but B has {plant.B.shape}")
    disturbance = None
    if "disturbance" in plant_data:
        dist = _check_keys(source, "plant.disturbance", plant_data["disturbance"])
        with _context(source, "plant.disturbance"):
            disturbance = Disturbance(dist.get("kind", default("plant.disturbance", "kind")), dist["scale"])
            if disturbance.scale.size not in (1, plant.n_states):
                raise ProblemError(f"scale has {disturbance.scale.size} entries but n = {plant.n_states}")
    if timing is None:
        return plant, x0, true_plant, disturbance, None
    latency = InputLatency(timing[0], timing[1], plant.n_states)

    # the plant of z = [x; u(k-1)]: the simulated one always has the latency; the model
    # has it too, or is the zero-order-hold plant on z (the law that ignores it)
    n, m = plant.n_states, plant.n_inputs
    with _context(source, "plant", "input_latency"):
        delayed = latency_plant(
            plant_data.get("A_true", plant_data["A"]),
            plant_data.get("B_true", plant_data["B"]),
            T,
            latency.seconds,
        )
        if not latency.in_model:
            model = held_input_model(plant)
        elif true_plant is None:  # the model is the simulated plant: sampled once
            model = delayed
        else:
            model = latency_plant(plant_data["A"], plant_data["B"], T, latency.seconds)
    simulated = None if latency.in_model and true_plant is None else delayed
    if disturbance is not None:  # w(k) acts on x, never on the held input
        scale = np.broadcast_to(disturbance.scale, (n,))
        disturbance = Disturbance(disturbance.kind, np.concatenate([scale, np.zeros(m)]))
    return model, np.concatenate([x0, np.zeros(m)]), simulated, disturbance, latency


def _parse_latency(
    source: str, plant_data: dict[str, Any], T: float, continuous: bool
) -> tuple[float, bool] | None:
    """``[plant] input_latency`` and ``latency_in_model``; None at zero latency."""
    seconds = plant_data.get("input_latency", default("plant", "input_latency"))
    in_model = plant_data.get("latency_in_model", default("plant", "latency_in_model"))
    if not isinstance(in_model, bool):
        raise ScenarioError(f"{source}: [plant] latency_in_model must be true or false; got {in_model!r}")
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not 0 <= seconds < T:
        raise ScenarioError(
            f"{source}: [plant] input_latency = {seconds!r} but must be a number of seconds in [0, T) = "
            f"[0, {T}): the input of step k acts from kT + input_latency"
        )
    if seconds == 0:
        if "latency_in_model" in plant_data:
            raise ScenarioError(f"{source}: [plant] latency_in_model needs input_latency > 0")
        return None
    if not continuous:
        raise ScenarioError(
            f"{source}: [plant] input_latency needs the continuous-time plant (continuous = true, A and B "
            "of dx/dt = A x + B u): a discrete A and B do not say what the plant does within a period"
        )
    return float(seconds), in_model


def _parse_surface(
    source: str, surface_data: Any, plant: Plant, latency: InputLatency | None = None
) -> SlidingSurface:
    """``[surface]``: ``C`` given, or designed from z-plane poles.

    With an input latency the plant's state is ``z = [x; u(k-1)]``: a ``C`` of ``n``
    columns is ``[C, 0]``, and ``n - m`` poles are those of ``x``'s sliding motion, the
    held input's ``m`` more placed at 0 when the model has the latency (the law that
    ignores it uses the surface of the zero-order-hold plant, ``[C, 0]``).
    """
    surface_data = _check_keys(source, "surface", surface_data)
    if ("C" in surface_data) == ("poles" in surface_data):
        raise ScenarioError(f"{source}: [surface] needs exactly one of C or poles")
    with _context(source, "surface", "C" if "C" in surface_data else "poles"):
        if latency is None:
            return (
                SlidingSurface(surface_data["C"], plant)
                if "C" in surface_data
                else design_surface(plant, surface_data["poles"])
            )
        n, m = latency.n_states, plant.n_inputs
        if "C" in surface_data:
            C = as_matrix(float_array(surface_data["C"], "C", "a matrix of numbers"), "C", (m, None))
            return SlidingSurface(held_input_surface(C, m) if C.shape[1] == n else C, plant)
        poles = np.atleast_1d(np.asarray(surface_data["poles"]))
        if not latency.in_model:
            zoh = Plant(plant.A[:n, :n], plant.B[:n], plant.T)
            return SlidingSurface(held_input_surface(design_surface(zoh, poles).C, m), plant)
        if poles.shape == (n - m,):
            poles = np.concatenate([poles, np.zeros(m)])
        return design_surface(plant, poles)


def _parse_channel(source: str, channel: Any) -> Network:
    """``[channel]``: the two links and their composition."""
    channel = _check_keys(source, "channel", channel)
    compose = channel.get("compose", default("channel", "compose"))
    if compose not in COMPOSITIONS:
        raise ScenarioError(f"{source}: [channel] compose = {compose!r} but must be one of {COMPOSITIONS}")
    chains = {}
    for link in ("ca", "sc"):
        table = _check_keys(source, f"channel.{link}", channel[link])
        with _context(source, f"channel.{link}"):
            chains[link] = DelayChain(table["tau_max"], table["rho_max"], table["P"], name="P")
    network = Network(chains["ca"], chains["sc"], compose)

    return network


def _parse_simulation(source: str, simulation: Any) -> tuple[int, int | None, float]:
    """``[simulation]``: steps, seed and the settling tolerance."""
    simulation = _check_keys(source, "simulation", simulation)
    with _context(source, "simulation", "steps"):
        steps = positive_int(simulation.get("steps", DEFAULT_STEPS), "steps")
    seed = _check_seed(source, simulation.get("seed"))
    with _context(source, "simulation", "x_tolerance"):
        x_tolerance = positive_float(
            simulation.get("x_tolerance", default("simulation", "x_tolerance")), "x_tolerance"
        )

    return steps, seed, x_tolerance


def _parse_constraints(
    source: str, table: Any, plant: Plant, n_x: int | None = None
) -> tuple[InputConstraints, np.ndarray]:
    """``[constraints]``: the limits (and the bounds on the prediction) and ``u_prev0``.

    With an input latency (``n_x`` states of ``x``) bounds of ``n_x`` entries (``y_C`` of
    ``n_x`` columns) are on ``x``: the held input is unbounded by them (the input limits
    bound it)."""
    table = _check_keys(source, "constraints", table)
    constraints: InputConstraints
    if n_x is not None:
        table = _bounds_over_x(table, n_x, plant.n_states - n_x)
    bounds = _prediction_bounds(source, table, plant.n_states)
    with _context(source, "constraints"):
        limits = (
            plant.n_inputs,
            table.get("u_min"),
            table.get("u_max"),
            table.get("du_min"),
            table.get("du_max"),
        )
    if bounds or any(key in table for key in ("soft", "soft_l1", "soft_l2")):
        with _context(source, "constraints", "soft_l1, soft_l2"):
            constraints = ConstraintSet(
                *limits,
                bounds=bounds,
                soft_l1=table.get("soft_l1", default("constraints", "soft_l1")),
                soft_l2=table.get("soft_l2", default("constraints", "soft_l2")),
            )
    else:
        with _context(source, "constraints"):
            constraints = InputConstraints(*limits)
    with _context(source, "constraints", "u_prev0"):
        u_prev0 = as_vector(
            per_input(table.get("u_prev0"), plant.n_inputs, "u_prev0", default("constraints", "u_prev0")),
            "u_prev0",
            plant.n_inputs,
        )
    return constraints, u_prev0


def _parse_analysis(
    source: str, table: Any, plant: Plant, n_x: int | None = None
) -> tuple[tuple[np.ndarray, np.ndarray] | None, tuple[Plant, ...]]:
    """``[analysis]``: the weights ``Q_x`` (``n x n``) and ``R_u`` (``m x m``) of the expected
    cost, each a number (that times the identity) or a matrix; identity and zero by default
    (None when the table only lists plants); and ``[[analysis.plants]]``, the vertices of a
    polytope of plants, each with ``A`` (``n x n``) and ``B`` (``n x m``).

    With an input latency (``n_x`` states of ``x`` in a plant of ``n_x + m``) ``Q_x`` weighs
    ``x`` and is padded with zeros for the held input."""
    table = _check_keys(source, "analysis", table)
    n, m = plant.n_states, plant.n_inputs
    n_x = n if n_x is None else n_x
    out = []
    for key, size in (("Q_x", n_x), ("R_u", m)):
        with _context(source, "analysis", key):
            value = table.get(key, default("analysis", key))
            array = float_array(value, key, "a number or a square matrix of numbers")
            matrix = float(array) * np.eye(size) if array.ndim == 0 else as_matrix(array, key, (size, size))
            check_finite(matrix, key)
            if (
                not np.allclose(matrix, matrix.T)
                or np.linalg.eigvalsh((matrix + matrix.T) / 2).min() < -1e-12
            ):
                raise ProblemError(f"{key} must be symmetric positive semidefinite", parameter=key)
        if size < n and key == "Q_x":
            matrix = np.pad(matrix, (0, n - size))
        out.append(matrix)
    vertices = []
    entries = table.get("plants", [])
    if not isinstance(entries, list) or not all(isinstance(entry, dict) for entry in entries):
        raise ScenarioError(f"{source}: [analysis] plants must be an array of tables [[analysis.plants]]")
    for number, entry in enumerate(entries):
        where = f"plants[{number}]"
        unknown = sorted(set(entry) - {"A", "B"})
        if unknown or not {"A", "B"} <= set(entry):
            raise ScenarioError(
                f"{source}: [analysis] {where} must have exactly the keys A and B; got {sorted(entry)}"
            )
        with _context(source, "analysis", where):
            A = as_matrix(float_array(entry["A"], "A", "a matrix of numbers"), "A", (n, n))
            B = as_matrix(float_array(entry["B"], "B", "a matrix of numbers"), "B", (n, m))
            vertices.append(Plant(A, B, plant.T))
    weighted = "Q_x" in table or "R_u" in table or not vertices
    return ((out[0], out[1]) if weighted else None), tuple(vertices)


def _parse_solver(source: str, table: Any, constraints: InputConstraints | None) -> SolverConfig:
    """``[solver]``: the backend and its settings, checked against the constraints."""
    table = _check_keys(source, "solver", table)
    if constraints is None:
        raise ScenarioError(f"{source}: [solver] needs a [constraints] table to solve against")
    with _context(source, "solver"):
        solver = SolverConfig(**table)
    if isinstance(constraints, ConstraintSet):
        with _context(source, "constraints"):  # the check the constrained law makes, before any run
            check_strict_convexity(solver.backend, constraints.has_soft, constraints.soft_l2)

    return solver


def _bounds_over_x(table: dict[str, Any], n_x: int, m: int) -> dict[str, Any]:
    """``[constraints]`` with the state bounds of ``n_x`` entries and ``y_C`` of ``n_x``
    columns written over ``z = [x; u(k-1)]`` (the held input: no bound, zero columns)."""
    out = dict(table)
    for key, fill in (("x_min", -np.inf), ("x_max", np.inf)):
        value = table.get(key)
        if isinstance(value, list) and len(value) == n_x:  # else its own check says what is wrong
            out[key] = [*value, *([fill] * m)]
    if "y_C" in table:
        out["y_C"] = _held_input_columns(table["y_C"], n_x, m)
    return out


def _prediction_bounds(source: str, table: dict[str, Any], n: int) -> tuple[StateBox | OutputBox, ...]:
    """The state and output boxes of a ``[constraints]`` table, checked against ``n``."""
    soft = table.get("soft", default("constraints", "soft"))
    if not isinstance(soft, bool):
        raise ScenarioError(f"{source}: [constraints] soft must be true or false; got {soft!r}")
    bounds: list[StateBox | OutputBox] = []
    if "x_min" in table or "x_max" in table:
        with _context(source, "constraints", "x_min, x_max"):
            box = StateBox(table.get("x_min"), table.get("x_max"), soft=soft)
            for name, value in (("x_min", box.x_min), ("x_max", box.x_max)):
                if value is not None and value.size != n:
                    raise ProblemError(f"{name} has {value.size} entries but the plant has n = {n} states")
        bounds.append(box)
    if "y_C" in table or "y_min" in table or "y_max" in table:
        if "y_C" not in table:
            raise ScenarioError(f"{source}: [constraints] y_min / y_max need y_C, the output matrix (p x n)")
        if "y_min" not in table and "y_max" not in table:
            raise ScenarioError(f"{source}: [constraints] y_C needs y_min or y_max")
        with _context(source, "constraints", "y_C, y_min, y_max"):
            output = OutputBox(table["y_C"], table.get("y_min"), table.get("y_max"), soft=soft)
            output.bounds_on(n)  # the shape of y_C against n
        bounds.append(output)
    if soft and not bounds:
        raise ScenarioError(
            f"{source}: [constraints] soft = true but there is no state or output bound to soften "
            "(x_min, x_max, y_min, y_max)"
        )
    return tuple(bounds)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        number = float(value)
        if np.isnan(number):
            return "nan"
        if np.isinf(number):
            return "inf" if number > 0 else "-inf"
        return repr(number)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    raise ScenarioError(f"cannot write {value!r} to TOML")


def to_toml(data: dict[str, Any]) -> str:
    """Write scenario data (:meth:`Scenario.to_dict`) as a TOML file :func:`load_scenario`
    reads back; ``None`` values are left out.

    Parameters
    ----------
    data : dict
        Scenario data.
    """
    lines: list[str] = []

    def table(name: str, body: dict[str, Any]) -> None:
        scalars = {k: v for k, v in body.items() if not (isinstance(v, dict) and k in ("ca", "sc"))}
        lines.append(f"[{name}]")
        for key, value in scalars.items():
            if value is not None:
                lines.append(f"{key} = {_toml_value(value)}")
        lines.append("")
        for key, value in body.items():
            if isinstance(value, dict) and key in ("ca", "sc"):
                table(f"{name}.{key}", value)

    for name, body in data.items():
        table(name, body)
    return "\n".join(lines)
