"""The PSMC loop linearized at the origin as a Markov jump linear system.

Inside the boundary layer the chattering-free reference (15) is O(|s|^2), so to first
order the law sends ``U(j) = -K Phi x(j)`` (``K`` the gain of law (23)), and the input
applied at ``k`` is entry ``e(k)`` of ``U(k - a(k))``: ``e = min(a, M - 1)`` for PSMC,
``e = 0`` for the hold controller (#1). With ``a(k)`` the delay after the actuator's
logic ZOH, the loop is

    x(k+1) = A x(k) - B G_e(k) x(k - a(k)),   G_e = rows e m .. (e+1) m - 1 of K Phi,

a Markov jump linear system on ``xi(k) = [x(k); x(k-1); ..; x(k-D)]`` (``D`` the largest
applied delay) whose mode is ``(tau_ca(k), tau_sc(k), a(k))``. Both chains start in
state 0 and ``a(0) = 0``; for the "sum" composition ``a(k) = min(tau_ca(k) + tau_sc(k),
a(k-1) + 1)`` (the cap ``a(k) <= k`` then holds by itself). For the "timestamp"
composition ``a(k) = min(tau_ca(k) + tau_sc(k - tau_ca(k)), a(k-1) + 1)``, and the mode
also carries the S-C states back to ``k - tau_ca(k)``. Only the modes reachable from
``(0, 0, 0)`` are kept.
"""

from __future__ import annotations

import warnings
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._records import Record
from .._validation import check_memory
from ..control.compensator import Compensator
from ..control.controller import Controller
from ..errors import CPSMCWarning, ProblemError
from ..model.plant import Disturbance, Plant
from ..network.channel import Network
from ..sim import inputs
from .budget import mode_budget, too_many_modes
from .feedback import feedback_loop
from .invariance import start_moments
from .lumping import kept_modes
from .mjls import (
    DelayLine,
    MarkovJumpSystem,
    reachable_subspaces,
    stationary_distribution,
)

Mode = tuple[int, ...]

__all__ = [
    "LoopModel",
    "linearized_loop",
    "loop_system",
    "mismatched",
    "mode_transitions",
    "MeanSquareAnalysis",
    "analyze",
    "layer_scale",
]


@dataclass(frozen=True, eq=False)
class LoopModel:
    """The linearized loop: its modes ``(tau_ca, tau_sc, a)``, the system, the state size.

    Parameters
    ----------
    system : MarkovJumpSystem
        The jump system on ``xi(k) = [x(k); ..; x(k - D)]``, one mode per class of the
        exact lumping of the reachable modes (:func:`~cpsmc.analysis.mjls.lump`).
    modes : tuple of tuple of int
        The system's modes: for each, a reachable mode ``(tau_ca, tau_sc, a, ..)`` of its
        class (the first; the start ``(0, 0, 0)`` is mode 0).
    n_states : int
        ``n``, the plant's state size.
    history : int
        ``D``, the largest applied delay of a reachable mode.
    reachable_modes : int
        The reachable modes before lumping (0: as many as ``modes``).
    """

    system: MarkovJumpSystem
    modes: tuple[tuple[int, ...], ...]
    n_states: int
    history: int
    reachable_modes: int = 0

    def __post_init__(self) -> None:
        if not self.reachable_modes:
            object.__setattr__(self, "reachable_modes", len(self.modes))

    def initial_moments(self, x0: np.ndarray) -> np.ndarray:
        """``X_j(0)``: all mass on mode ``(0, 0, 0)`` with ``xi(0) = [x0; 0; ..; 0]``."""
        d = self.system.dimension
        xi = np.zeros(d)
        xi[: self.n_states] = x0
        X = np.zeros((len(self.modes), d, d))
        X[self.modes.index((0, 0, 0))] = np.outer(xi, xi)
        return X

    def reachable(self, disturbed: bool = False, tol: float = 1e-7) -> MarkovJumpSystem:
        """The recursion restricted to the subspaces the loop reaches from a start
        ``xi(0) = [x0; 0; ..; 0]`` in mode ``(0, 0, 0)``, any ``x0`` (and, when
        ``disturbed``, with an additive disturbance on ``x`` at every step).

        In mode ``(.., a)`` only ``x(k) .. x(k - a)`` are kept: the applied delay grows
        by at most one per step, so older states are never read again. The restriction
        is exact for such starts, and rounding errors cannot leave it (on the full
        operator they grow like its spectral radius where that exceeds 1)."""
        n, d = self.n_states, self.system.dimension
        x_block = np.eye(d, n)
        relevant = np.array([np.arange(d) < n * (mode[2] + 1) for mode in self.modes])
        bases = reachable_subspaces(
            self.system,
            {self.modes.index((0, 0, 0)): x_block},
            inject=x_block if disturbed else None,
            relevant=relevant,
            tol=tol,
        )
        return self.system.restricted(bases)


def linearized_loop(
    controller: Controller,
    network: Network,
    plant: Plant | None = None,
    phase: str = "layer",
    *,
    lumped: bool = True,
) -> LoopModel:
    """The MJLS of the loop of ``controller`` over ``network`` (see the module docstring).

    Parameters
    ----------
    controller : Controller
        The closed-form controller and its compensation.
    network : Network
        The two Markov links.
    plant : Plant, optional
        The simulated plant (the controller's model by default).
    phase : {"layer", "reaching"}
        ``"layer"``: inside the boundary layer, where the reference (15) is O(|s|^2) and
        the law sends ``-K Phi x``. ``"reaching"``: outside it, where the reference is the
        exponential part of the reaching law, ``s_r(k + p) = (1 - qT)^p s(k)``, so the law
        sends ``-K (Phi - Lambda C) x`` with ``Lambda`` the stacked ``(1 - qT)^p I``.
    lumped : bool
        Merge the modes that are exactly lumpable (:func:`~cpsmc.analysis.mjls.lump`):
        the same moments and radius from fewer modes. ``False`` keeps one mode per
        reachable mode (a certificate over varying transition matrices needs them).

    Raises
    ------
    ProblemError
        For the classic reaching law (its sign term has no linearization at the origin),
        and for error feedback with a model that differs from the plant (``E(k)`` would
        then depend on which packets arrived).
    """
    law = controller.law
    model = law.prediction
    description = law.reaching.recursion()
    if description is None:
        raise ProblemError(
            f"the reaching law {type(law.reaching).__name__} has no recursion() (a "
            "ReachingRecursion): the analysis needs the law as a piecewise recursion"
        )
    if description.band is None:
        raise ProblemError(
            "the classic reaching law (11) has no linearization at the origin: its term "
            "-eps T sgn(s) does not vanish as s -> 0; analyze the chattering-free law"
        )
    # inside the band the reference is quadratic in s (14): its linearization at the origin is 0
    if mismatched(controller, plant) and law.uses_error_feedback:
        raise ProblemError(
            "error feedback with a model that differs from the plant makes E(k) depend on which "
            "state packets arrived; set H = 0 to analyze the mismatched loop"
        )
    plant = model.plant if plant is None else plant
    n, m, M = model.plant.n_states, model.m, model.M
    if phase == "layer":
        gain = law.state_gain  # U = -gain x, (m M, n)
    elif phase == "reaching":
        gain = law.reaching_gain(1.0 - law.reaching.q * model.plant.T)
    else:
        raise ProblemError(f"phase = {phase!r} but must be 'layer' or 'reaching'", parameter="phase")
    modes, transitions = _reachable_modes(network, n)
    history = max(mode[2] for mode in modes)
    d = n * (history + 1)
    kept, P = kept_modes(modes, transitions, [mode[2] for mode in modes], lumped)
    compensator = Compensator(M, m, controller.compensation)
    top = np.zeros((len(kept), n, d))  # x(k+1) = A x(k) - B G_e x(k - a); the history shifts
    for i, a in enumerate(mode[2] for mode in kept):
        entry = compensator.entry(a)
        top[i, :, :n] = plant.A
        top[i, :, a * n : (a + 1) * n] -= plant.B @ gain[entry * m : (entry + 1) * m]
    system = MarkovJumpSystem(DelayLine(top), P) if history else MarkovJumpSystem(list(top), P)
    return LoopModel(system, tuple(kept), n, history, len(modes))


def _reachable_modes(network: Network, n: int) -> tuple[list[Mode], list[tuple[int, int, float]]]:
    """The modes reachable from ``(0, 0, 0)`` and the transitions ``(i, j, probability)``,
    refused past what an analysis of an ``n``-state plant can hold."""
    modes, moves = mode_transitions(network, mode_budget(network, n), n)
    Pi, Delta = network.ca.P, network.sc.P
    return modes, [
        (i, j, float(Pi[ca, ca_next] * Delta[sc, sc_next])) for i, j, ca, ca_next, sc, sc_next in moves
    ]


def mode_transitions(
    network: Network, max_modes: int | None = None, per_step: int = 1
) -> tuple[list[Mode], list[tuple[int, int, int, int, int, int]]]:
    """The modes reachable from ``(0, 0, 0)`` through the links' nonzero entries, and each
    transition ``(i, j, ca, ca_next, sc, sc_next)``: from mode ``i`` to mode ``j`` when the
    C-A link goes from ``ca`` to ``ca_next`` and the S-C link from ``sc`` to ``sc_next``
    (its probability is ``Pi[ca, ca_next] Delta[sc, sc_next]``).

    A mode is ``(tau_ca(k), tau_sc(k), a(k))``, and for the "timestamp" composition
    also ``tau_sc(k-1) .. tau_sc(k - tau_ca(k))``: the lumped delay there is ``tau_ca(k)
    + tau_sc(k - tau_ca(k))``, and since ``tau_ca`` grows by at most one per step the
    next step reads no S-C state older than ``k - tau_ca(k)``. Past S-C states before
    time 0 are never read (``tau_ca(k) <= k``).

    Parameters
    ----------
    network : Network
        The two links (their nonzero entries decide what is reachable).
    max_modes : int, optional
        Refuse (:func:`too_many_modes`) past this many modes.
    per_step : int
        The state's width per step of history, for that error's estimate.
    """
    Pi, Delta = network.ca.P, network.sc.P
    timestamp = network.compose == "timestamp"
    start: Mode = (0, 0, 0)
    modes: list[Mode] = [start]
    index = {start: 0}
    transitions: list[tuple[int, int, int, int, int, int]] = []
    queue = deque([start])
    while queue:
        mode = queue.popleft()
        ca, sc, a = mode[:3]
        past_sc = (sc, *mode[3:])  # tau_sc(k), tau_sc(k-1), .., tau_sc(k - tau_ca(k)) when timestamped
        for ca_next in map(int, np.flatnonzero(Pi[ca])):
            for sc_next in map(int, np.flatnonzero(Delta[sc])):
                if timestamp:
                    older = (sc_next, *past_sc)[: ca_next + 1]  # tau_sc(k+1) .. tau_sc(k+1 - tau_ca(k+1))
                    lumped = ca_next + older[ca_next]
                    nxt: Mode = (ca_next, sc_next, min(lumped, a + 1), *older[1:])
                else:
                    nxt = (ca_next, sc_next, min(ca_next + sc_next, a + 1))
                if nxt not in index:
                    if max_modes is not None and len(modes) >= max_modes:
                        raise too_many_modes(max_modes, network, per_step)
                    index[nxt] = len(modes)
                    modes.append(nxt)
                    queue.append(nxt)
                transitions.append((index[mode], index[nxt], ca, ca_next, sc, sc_next))
    return modes, transitions


@dataclass(frozen=True)
class MeanSquareAnalysis(Record):
    """What :func:`analyze` found.

    Attributes
    ----------
    second_moment : numpy.ndarray
        ``(K + 1,)`` exact ``E|x(k)|^2`` of the linearized loop from ``x0``.
    spectral_radius : float
        Of the second-moment operator over every reachable mode and every history (the
        standard test; conservative, see ``reachable_spectral_radius``).
    mean_square_stable : bool
        ``spectral_radius < 1``.
    modes : int
        Reachable modes ``(tau_ca, tau_sc, a, ..)``.
    history : int
        Largest applied delay ``D`` (the state is ``x(k) .. x(k-D)``).
    decay_per_step : float
        The factor by which ``E|x(k)|^2`` falls per step from the real start (geometric
        mean over the steps where it is above 1e-20 of its start). It can be far below
        the spectral radius: the operator test also covers mode and history
        combinations the loop never produces from ``(0, 0, 0)``.
    stationary_second_moment : numpy.ndarray or None
        ``(n, n)`` stationary ``E[x x']`` (the covariance: the mean is 0) under an
        additive disturbance, when one is given and the loop is mean-square stable from
        its start.
    reachable_spectral_radius : float
        The mean-square test for the loop as it is started (``[x0; 0; ..; 0]`` in mode
        ``(0, 0, 0)``): ``rho(A - B G_0)^2`` when every invariance residual is exactly
        zero and there is no disturbance (the loop is then its delay-free trajectory),
        else the radius of the operator on the states reached by inputs on ``x`` in
        every mode (what the residuals and a disturbance drive).
    reachable_mean_square_stable : bool
        ``reachable_spectral_radius < 1``.
    invariance_residuals : dict
        Applied delay ``a`` -> the largest ``|entry|`` of ``G_e(a) - G_0 (A - B G_0)^a``,
        computed in exact rational arithmetic (:mod:`cpsmc.analysis.invariance`).
    expected_cost : dict
        ``horizon``: ``E sum_{k=0}^{steps-1} x(k)' Q_x x(k) + u(k)' R_u u(k)`` from ``x0``
        (exact, by the moment recursions); ``steps``; ``stationary_per_step``: the cost per
        step under the stationary distribution when a disturbance makes it finite, else None.
    reaching_phase : dict
        ``spectral_radius`` and ``mean_square_stable`` of the loop outside the boundary
        layer (:func:`linearized_loop` with ``phase="reaching"``), and ``decides``:
        ``"reaching"`` when that phase is mean-square unstable while the layer is stable
        from the start (a start outside the layer may then never reach it), else
        ``"layer"``.
    reference : dict
        With the controller's reference: ``x_s``, ``u_s`` of its first row, about which
        every moment and cost is (``x - x_s``, ``u - u_s``), and ``until_s``, the time of
        the schedule's next row (None for a setpoint), up to which the moments hold.
    lumped_modes : int
        The modes of the exactly lumped system every number is computed on
        (:func:`~cpsmc.analysis.mjls.lump`).
    methods : dict
        How each number was computed: ``layer``, ``reaching`` and ``reachable`` hold the
        :class:`~cpsmc.analysis.mjls.SpectralRadius` of each radius (method, convergence,
        last ratios, residual, memory), ``moments`` the recursion's description.
    """

    second_moment: np.ndarray
    spectral_radius: float
    mean_square_stable: bool
    modes: int
    history: int
    decay_per_step: float = float("nan")
    stationary_second_moment: np.ndarray | None = None
    reachable_spectral_radius: float = float("nan")
    reachable_mean_square_stable: bool = False
    invariance_residuals: dict[int, float] = field(default_factory=dict)
    expected_cost: dict[str, Any] = field(default_factory=dict)
    reaching_phase: dict[str, Any] = field(default_factory=dict)
    reference: dict[str, Any] = field(default_factory=dict)
    lumped_modes: int = 0
    methods: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The content of ``analysis.json``."""
        out: dict[str, Any] = {
            "second_moment": self.second_moment.tolist(),
            "spectral_radius": self.spectral_radius,
            "mean_square_stable": self.mean_square_stable,
            "modes": self.modes,
            "lumped_modes": self.lumped_modes,
            "history": self.history,
            "decay_per_step": self.decay_per_step,
            "reachable_spectral_radius": self.reachable_spectral_radius,
            "reachable_mean_square_stable": self.reachable_mean_square_stable,
            # E|x(k)|^2 from x0 without a rank tolerance: second_moment is this same curve
            "reachable_second_moment": self.second_moment.tolist(),
            "invariance_residuals": {str(a): r for a, r in self.invariance_residuals.items()},
            "expected_cost": self.expected_cost,
            "reaching_phase": self.reaching_phase,
            "methods": self.methods,
        }
        if self.reference:
            out["reference"] = self.reference
        if self.stationary_second_moment is not None:
            out["stationary_second_moment"] = float(np.trace(self.stationary_second_moment))
            out["stationary_covariance"] = self.stationary_second_moment.tolist()
        return out


def analyze(
    controller: Controller,
    network: Network,
    x0: np.ndarray,
    steps: int,
    plant: Plant | None = None,
    disturbance: Disturbance | None = None,
    weights: tuple[np.ndarray, np.ndarray] | None = None,
) -> MeanSquareAnalysis:
    """Exact second moments and the mean-square stability test of the linearized loop,
    and with a Gaussian or uniform ``disturbance`` its stationary second moment.

    Parameters
    ----------
    controller : Controller
        The closed-form controller (no constraints) and its compensation.
    network : Network
        The two Markov links.
    x0 : array_like
        ``(n,)`` initial state.
    steps : int
        Number of steps of the transient, ``>= 1``.
    plant : Plant, optional
        The simulated plant (the controller's model by default).
    disturbance : Disturbance, optional
        An additive white disturbance (gaussian or uniform): the stationary second moment
        is then computed too.
    weights : (numpy.ndarray, numpy.ndarray), optional
        ``(Q_x, R_u)`` of the expected cost ``E sum_k x' Q_x x + u' R_u u`` (a scenario's
        ``[analysis]`` table): the identity and zero by default.

    Notes
    -----
    With error feedback (``H != 0``) and a plant that differs from the model, or a
    disturbance, the prediction errors ``E(k)`` are not zero: the loop is then the jump
    system of :mod:`cpsmc.analysis.feedback`, over the lagged states and inputs ``E``
    needs and modes that carry the received runs ("timestamp" composition only). Its
    moments are the exact recursion from the start and its radii those of the full
    operators (``invariance_residuals`` is empty: the invariance argument does not apply).

    With the controller's reference the loop is analysed about the steady state
    ``(x_s, u_s)`` of its first row, from ``x0 - x_s``: an exact change of coordinates,
    since ``(x_s, u_s)`` is an equilibrium of the model (so a simulated plant that differs
    from the model is refused: about the model's steady state it is driven by a constant).
    """
    if disturbance is not None and disturbance.kind == "constant":
        raise ProblemError(
            "a constant disturbance is not white noise: it moves the loop's equilibrium (an offset) "
            "instead of spreading it; analyze without it and measure the offset with simulate",
            parameter="disturbance",
        )
    if controller.constraints is not None:
        raise ProblemError(
            "analyze takes the unconstrained law: the controller has limits or a QP ([constraints]), "
            "under which the loop is not the linear jump system the analysis solves; analyze the "
            "scenario without [constraints], or study the limits with simulate",
            parameter="controller",
        )
    if plant is not None:  # the same checks as every engine of the loop
        plant = inputs.linear_plant(controller, plant, "analyze")
    steps = inputs.run_length(steps, None)
    x0 = inputs.initial_states(x0, controller.law.prediction.plant.n_states)
    about: dict[str, Any] = {}
    if controller.reference is not None:
        x0, about = _about_reference(controller, x0, plant)
    if controller.law.uses_error_feedback and (mismatched(controller, plant) or disturbance is not None):
        # E(k) is not zero: the loop with the prediction errors in its state
        return _analyze_feedback(controller, network, x0, steps, plant, disturbance, weights, about)
    loop = linearized_loop(controller, network, plant)
    n = loop.n_states
    system = loop.system
    # what the computation holds at once: the moments, their image and the drive's terms
    # (start_moments), or the spectral radius's arrays, whichever is larger
    check_memory(
        8.0 * 3 * (steps + 1) * n * n
        + max(4 * system.moment_bytes, system.radius_memory(system.choose_method())),
        f"the analysis of {system.modes} modes of dimension {system.dimension} over {steps} steps",
        "use fewer steps, or a smaller N or M",
        "steps",
    )
    W = None if disturbance is None else _covariance(disturbance, n)
    # from the real start, no rank decision: the delay-free trajectory plus the deviation
    # the exact invariance residuals (and the disturbance) drive
    m = controller.law.prediction.m
    Q_x, R_u = _weights(weights, n, m)
    second, residuals, stage = start_moments(loop, controller, x0, steps, plant, W, (Q_x, R_u))
    layer = system.radius()
    rho = layer.value
    # outside the boundary layer the law is another linear jump system: the loop must get
    # through that phase first, so its radius decides whether the layer is ever reached
    reaching = linearized_loop(controller, network, plant, phase="reaching").system.radius()
    driven = W is not None or any(r != 0.0 for r in residuals.values())
    model = controller.law.prediction
    true_plant = model.plant if plant is None else plant
    G0 = controller.law.state_gain[: model.m]
    reachable = system
    if driven:
        # the states inputs on x reach in every mode: what a residual or a disturbance drives
        reachable = loop.reachable(disturbed=True)
        restricted = reachable.radius()
        rho_reachable = restricted.value
        reachable_method: dict[str, Any] = restricted.to_dict()
        if rho_reachable > rho * (1.0 + 1e-6):  # impossible for a true restriction
            warnings.warn(
                f"the reachable subspaces are not well determined (their operator has spectral "
                f"radius {rho_reachable:.4g} > {rho:.4g}, the full operator's); the full operator's "
                "radius is used",
                CPSMCWarning,
                stacklevel=2,
            )
            rho_reachable, reachable = rho, system
            reachable_method = {
                **layer.to_dict(),
                "note": "the full operator's (the subspaces were not well determined)",
            }
    else:  # the loop is exactly its delay-free trajectory x_f(k) = (A - B G_0)^k x0
        rho_reachable = float(np.max(np.abs(np.linalg.eigvals(true_plant.A - true_plant.B @ G0)))) ** 2
        reachable_method = {
            "value": rho_reachable,
            "method": "delay-free: every invariance residual is exactly 0, so rho(A - B G_0)^2",
        }
    if rho_reachable >= 1.0:
        warnings.warn(
            f"the loop is not mean-square stable from its start: the second-moment operator on the "
            f"states it reaches has spectral radius {rho_reachable:.4g} >= 1",
            CPSMCWarning,
            stacklevel=2,
        )
    stationary = None
    stationary_cost = None
    if W is not None and rho_reachable < 1.0:
        d = system.dimension
        noise = np.zeros((d, d))
        noise[:n, :n] = W
        per_mode = reachable.stationary(noise, stationary_distribution(system))
        stationary = per_mode.sum(axis=0)[:n, :n]
        stationary_cost = _stationary_cost(loop, controller, per_mode, Q_x, R_u)
    return MeanSquareAnalysis(
        second_moment=second,
        spectral_radius=rho,
        mean_square_stable=bool(rho < 1.0),
        modes=loop.reachable_modes,
        history=loop.history,
        decay_per_step=_decay(second),
        stationary_second_moment=stationary,
        reachable_spectral_radius=rho_reachable,
        reachable_mean_square_stable=bool(rho_reachable < 1.0),
        invariance_residuals=residuals,
        expected_cost={"horizon": float(stage.sum()), "steps": steps, "stationary_per_step": stationary_cost},
        reaching_phase=_reaching_phase(reaching.value, rho_reachable),
        reference=about,
        lumped_modes=system.modes,
        methods={
            "moments": _MOMENTS_METHOD,
            "layer": layer.to_dict(),
            "reaching": reaching.to_dict(),
            "reachable": reachable_method,
        },
    )


#: How the moments and the expected cost are computed (``methods`` of the result).
_MOMENTS_METHOD = (
    "the exact second-moment recursion from the start, over the exactly lumped modes "
    "(no Monte Carlo, no truncation)"
)


def _weights(weights: tuple[np.ndarray, np.ndarray] | None, n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``(Q_x, R_u)`` as float arrays, the identity and zero by default; wrong shapes refused."""
    Q_x, R_u = weights if weights is not None else (np.eye(n), np.zeros((m, m)))
    Q_x, R_u = np.asarray(Q_x, dtype=float), np.asarray(R_u, dtype=float)
    if Q_x.shape != (n, n) or R_u.shape != (m, m):
        raise ProblemError(
            f"weights must be (Q_x, R_u) of shapes ({n}, {n}) and ({m}, {m}); got {Q_x.shape} and {R_u.shape}",
            parameter="weights",
        )
    return Q_x, R_u


def _covariance(disturbance: Disturbance, n: int) -> np.ndarray:
    """``E[w w']`` of a white Gaussian or uniform disturbance (uniform on ``[-s, s]``: s^2 / 3)."""
    variance = disturbance.scale**2 * (1.0 if disturbance.kind == "gaussian" else 1.0 / 3.0)
    return np.diag(np.broadcast_to(variance, (n,)))


def _decay(second: np.ndarray) -> float:
    """The geometric mean fall of ``E|x(k)|^2`` per step over the steps where it is above
    1e-20 of its start."""
    alive = np.flatnonzero(second > 1e-20 * second[0]) if second[0] > 0 else np.zeros(0, dtype=int)
    last = int(alive[-1]) if alive.size else 0
    return float((second[last] / second[0]) ** (1.0 / last)) if last > 0 else float("nan")


def _reaching_phase(rho_reaching: float, rho_layer: float) -> dict[str, Any]:
    """The reaching phase's entry of the result: its radius, and which phase decides."""
    return {
        "spectral_radius": rho_reaching,
        "mean_square_stable": bool(rho_reaching < 1.0),
        # the reaching phase decides when it is the unstable one (the loop may then never
        # reach the layer); with both stable, the layer's radius is the asymptotic rate
        "decides": "reaching" if rho_reaching >= 1.0 > rho_layer else "layer",
    }


def mismatched(controller: Controller, plant: Plant | None) -> bool:
    """True when ``plant`` is given and differs from the controller's model.

    Parameters
    ----------
    controller : Controller
        Its law's model is compared.
    plant : Plant or None
        The simulated plant.
    """
    model = controller.law.prediction.plant
    return plant is not None and not (np.array_equal(plant.A, model.A) and np.array_equal(plant.B, model.B))


def loop_system(
    controller: Controller, network: Network, plant: Plant | None = None, phase: str = "layer"
) -> MarkovJumpSystem:
    """The loop's jump system: :func:`linearized_loop`'s, or, with error feedback under a
    mismatch (``E(k) != 0``), the augmented one of :func:`~cpsmc.analysis.feedback.feedback_loop`.

    Parameters
    ----------
    controller : Controller
        The closed-form controller.
    network : Network
        The two links.
    plant : Plant, optional
        The simulated plant (the model by default).
    phase : {"layer", "reaching"}
        Inside the boundary layer or outside it.
    """
    if controller.law.uses_error_feedback and mismatched(controller, plant):
        return feedback_loop(controller, network, plant, phase).system
    return linearized_loop(controller, network, plant, phase=phase).system


def _analyze_feedback(
    controller: Controller,
    network: Network,
    x0: np.ndarray,
    steps: int,
    plant: Plant | None,
    disturbance: Disturbance | None,
    weights: tuple[np.ndarray, np.ndarray] | None,
    about: dict[str, Any],
) -> MeanSquareAnalysis:
    """:func:`analyze` for error feedback with mismatch or a disturbance
    (:mod:`cpsmc.analysis.feedback`): the moments by the exact recursion from the start,
    the radii of the full operators (no reduction: the prediction errors reach every
    direction of the lagged states)."""
    loop = feedback_loop(controller, network, plant)
    system = loop.system
    n, m = loop.n_states, controller.law.prediction.m
    method = system.choose_method()
    check_memory(
        loop.memory_bytes(method),
        f"the analysis of {system.modes} modes of dimension {system.dimension} ({loop.reachable_modes} "
        f"before lumping) by {method}",
        "use a smaller N or M",
        "steps",
    )
    Q_x, R_u = _weights(weights, n, m)
    W = None if disturbance is None else _covariance(disturbance, n)
    second, stage = loop.moments(x0, steps, (Q_x, R_u), W)
    layer = system.radius(method=method)
    rho = layer.value
    reaching = feedback_loop(controller, network, plant, phase="reaching").system.radius()
    if rho >= 1.0:
        warnings.warn(
            f"the loop with error feedback is not mean-square stable: spectral radius {rho:.4g} >= 1",
            CPSMCWarning,
            stacklevel=3,
        )
    stationary, stationary_cost = None, None
    if W is not None and rho < 1.0:
        stationary, stationary_cost = loop.stationary(W, (Q_x, R_u))
    return MeanSquareAnalysis(
        second_moment=second,
        spectral_radius=rho,
        mean_square_stable=bool(rho < 1.0),
        modes=loop.reachable_modes,
        history=max(mode[2] for mode in loop.modes),
        decay_per_step=_decay(second),
        stationary_second_moment=stationary,
        reachable_spectral_radius=rho,
        reachable_mean_square_stable=bool(rho < 1.0),
        invariance_residuals={},
        expected_cost={"horizon": float(stage.sum()), "steps": steps, "stationary_per_step": stationary_cost},
        reaching_phase=_reaching_phase(reaching.value, rho),
        reference=about,
        lumped_modes=system.modes,
        methods={
            "moments": _MOMENTS_METHOD,
            "layer": layer.to_dict(),
            "reaching": reaching.to_dict(),
            "reachable": {**layer.to_dict(), "note": "the full operator's: E(k) reaches every direction"},
        },
    )


def _about_reference(
    controller: Controller, x0: np.ndarray, plant: Plant | None
) -> tuple[np.ndarray, dict[str, Any]]:
    """The start ``x0 - x_s`` about the reference's first row, and what the result says
    about it; a simulated plant other than the model is refused (see :func:`analyze`)."""
    reference = controller.reference
    assert reference is not None
    model = controller.law.prediction.plant
    if plant is not None and not (np.array_equal(plant.A, model.A) and np.array_equal(plant.B, model.B)):
        raise ProblemError(
            "with a reference, a simulated plant that differs from the model is not at rest at the "
            "model's steady state (a constant drives the deviation); analyze the model (drop "
            "A_true/B_true) or study the mismatch with simulate",
            parameter="plant",
        )
    until = float(reference.times[1]) if reference.changes > 1 else None
    return x0 - reference.x_s[0], {
        "x_s": reference.x_s[0].tolist(),
        "u_s": reference.u_s[0].tolist(),
        "until_s": until,
    }


def _stationary_cost(
    loop: LoopModel, controller: Controller, per_mode: np.ndarray, Q_x: np.ndarray, R_u: np.ndarray
) -> float:
    """``E[x' Q_x x + u' R_u u]`` per step under the stationary mode-wise second moments
    (the stationary mean is 0): ``u = -G_e x(k - a)`` in mode ``(.., a)``."""
    model = controller.law.prediction
    n, m = loop.n_states, model.m
    gain = controller.law.state_gain
    compensator = Compensator(model.M, m, controller.compensation)
    total = float(np.sum(Q_x * per_mode.sum(axis=0)[:n, :n]))
    for j, mode in enumerate(loop.modes):
        a, e = mode[2], compensator.entry(mode[2])
        G = gain[e * m : (e + 1) * m]
        total += float(np.sum((G.T @ R_u @ G) * per_mode[j][a * n : (a + 1) * n, a * n : (a + 1) * n]))
    return total


def layer_scale(law: Any, x0: np.ndarray, depth: float) -> float:
    """The factor that puts ``x0`` at ``||C x0||_inf = depth eta``, inside the boundary
    layer where the real loop and the linearized one agree to about ``depth``.

    Parameters
    ----------
    law : PSMCLaw
        The law whose band ``eta`` and surface ``C`` are used.
    x0 : numpy.ndarray
        ``(n,)`` the start to scale.
    depth : float
        The fraction of ``eta`` at which the scaled start lies.
    """
    s0 = float(np.max(np.abs(law.prediction.C @ x0)))
    return depth * law.reaching.eta / s0 if s0 > 0 else 1.0
