"""The closed loop of Fig. 1: plant, two lossy links, PSMC controller, compensator.

At each step ``k`` the actuator holds the sequence computed from the state stamped
``k - d_a(k)`` (``d_a`` the applied delay of :class:`~cpsmc.network.channel.DelayTrace`); the
compensator picks its entry for ``k``; the simulated plant, which may differ from the
controller's model and carry an additive disturbance, moves on.

A sequence is computed when it is first needed, from the state and the information the
controller had at its stamp: error feedback ``E`` only uses predictions whose state and
input packets all reached the controller (the state packet carries the input applied
at the previous step, docs/model.md section 10); missing terms are 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .._typing import ArrayLike, FloatArray, IntArray, Seed
from .._validation import check_rng, check_run_memory
from ..control.compensator import Compensator, Selection
from ..control.controller import Controller
from ..model.nonlinear import NonlinearPlant
from ..model.plant import Disturbance, Plant
from ..model.prediction import ErrorFeedback
from ..network.channel import DelayTrace, Network
from ..qp.constraints import BoundViolation, bound_violations
from ..qp.problem import InputConstraints, QPResult
from . import inputs
from .inputs import about_reference
from .metrics import Metrics, compute_metrics
from .records import DEFAULT_X_TOLERANCE, STATUSES, Events, LoopOptions, SolverLog, SolverSummary
from .tracking import StepResponse, tracking_metrics

__all__ = ["simulate", "advance", "about_reference", "SimulationResult", "Trajectory", "DEFAULT_X_TOLERANCE"]


@dataclass(frozen=True, eq=False, kw_only=True)
class Trajectory:
    """The fields every result of the closed loop has; arrays time-major.

    For a :class:`SimulationResult` the shapes are as below; a
    :class:`~cpsmc.sim.BatchResult` adds a leading run axis ``R`` to every array but ``t``.

    Attributes
    ----------
    controller : str
        Controller label.
    t : numpy.ndarray
        ``(steps + 1,)`` time in seconds.
    x : numpy.ndarray
        ``(steps + 1, n)`` states of the simulated plant.
    u : numpy.ndarray
        ``(steps, m)`` inputs applied at the actuator.
    s : numpy.ndarray
        ``(steps + 1, m)`` sliding vectors ``C x`` (``C (x - x_s)`` with a reference).
    delay_lumped, delay_applied : numpy.ndarray
        ``(steps,)`` lumped delay and delay after the actuator's logic ZOH.
    delay_ca, delay_sc : numpy.ndarray or None
        ``(steps,)`` per-link equivalent delays, when drawn from the two chains.
    events : Events
        Counts of what the loop did (:class:`~cpsmc.sim.records.Events`).
    u_delay_free : numpy.ndarray or None
        ``(steps, m)`` inputs of the same run without delay, if it was made.
    r : numpy.ndarray or None
        ``(steps + 1, p)`` the reference in force at each step (shared by every run of a
        batch), None when the controller regulates to the origin.
    """

    controller: str
    t: FloatArray
    x: FloatArray
    u: FloatArray
    s: FloatArray
    delay_lumped: IntArray
    delay_applied: IntArray
    delay_ca: IntArray | None
    delay_sc: IntArray | None
    events: Events
    u_delay_free: FloatArray | None = field(default=None, repr=False)
    r: FloatArray | None = field(default=None, repr=False)

    @property
    def steps(self) -> int:
        """Number of control steps."""
        return int(self.u.shape[-2])


@dataclass(frozen=True, eq=False, kw_only=True)
class SimulationResult(Trajectory):
    """Everything one closed-loop run produced (the fields of :class:`Trajectory`, and):

    Attributes
    ----------
    metrics : Metrics
    solver : SolverSummary or None
        For a constrained controller: backend, counts per status, fast-path solves,
        fallbacks, and solve-time and iteration statistics.
    solver_log : SolverLog or None
        Per stamp: status, solve time, iterations, fast path, fallback, residuals.
    violations : dict
        Realized violations of the controller's state and output bounds
        (:func:`~cpsmc.qp.bound_violations`): per bound a
        :class:`~cpsmc.qp.BoundViolation`; empty without such bounds.
    tracking : tuple of StepResponse
        With a reference: per schedule row and tracked output, the tracking error,
        overshoot and settling time (:func:`~cpsmc.sim.tracking.tracking_metrics`).
    """

    metrics: Metrics
    solver: SolverSummary | None = None
    solver_log: SolverLog | None = field(default=None, repr=False)
    violations: dict[str, BoundViolation] = field(default_factory=dict)
    tracking: tuple[StepResponse, ...] = ()


def simulate(
    controller: Controller,
    x0: ArrayLike,
    *,
    trace: DelayTrace | None = None,
    network: Network | None = None,
    steps: int | None = None,
    rng: Seed = None,
    options: LoopOptions | None = None,
) -> SimulationResult:
    """Simulate the networked closed loop.

    Parameters
    ----------
    controller : Controller
        Law and compensation; its model is the controller's view of the plant.
    x0 : array_like
        ``(n,)`` initial state.
    steps : int, optional
        Number of control steps (taken from ``trace`` when given).
    trace : DelayTrace, optional
        A given delay realization. Without it, ``network`` is sampled.
    network : Network, optional
        The two Markov links; sampled with ``rng`` when ``trace`` is None. With neither,
        the loop has no delay.
    rng : numpy.random.Generator, int or None
        Seed or generator for the network and the disturbance (SPEC 7).
    options : LoopOptions, optional
        The simulated plant, disturbance, actuator limits, input before ``k = 0``,
        whether to run the delay-free reference, and the settling tolerance
        (:class:`~cpsmc.sim.LoopOptions`); its defaults otherwise.

    Returns
    -------
    SimulationResult
        A run whose state stops being finite is cut there: later samples are NaN and
        ``events.diverged_at`` gives the step. With the controller's reference, ``s``
        and the metrics are about the steady state in force at each step (``x - x_s``)
        and ``tracking`` says how each reference row was followed.
    """
    options = inputs.loop_options(options)
    plant = inputs.simulated_plant(controller, options.plant)
    x0 = inputs.initial_states(x0, plant.n_states)
    u_prev0 = inputs.previous_input(options.u_prev0, plant.n_inputs)
    actuator = inputs.actuator_limits(options.actuator, controller, plant.n_inputs)
    x_tolerance = inputs.settling_tolerance(options)
    steps = inputs.run_length(steps, None if trace is None else trace.steps)
    check_run_memory(steps, plant.n_states, plant.n_inputs)
    check_rng(rng)
    rng = np.random.default_rng(rng)
    if trace is None:
        trace = network.sample(steps, rng) if network is not None else DelayTrace.delay_free(steps)
    disturbance = options.disturbance
    if isinstance(disturbance, Disturbance):
        w = disturbance.sample(steps, plant.n_states, rng)
    elif disturbance is None:
        w = np.zeros((steps, plant.n_states))
    else:
        w = inputs.disturbance_array(disturbance, (steps, plant.n_states))

    x, u, events, log = _run_loop(controller, plant, x0, trace, w, actuator, u_prev0)
    u_free = None
    if options.delay_free_reference:
        u_free = _run_loop(controller, plant, x0, DelayTrace.delay_free(steps), w, actuator, u_prev0)[1]
    fields, deviation = inputs.trajectory_fields(controller, plant, x, u, trace, events, u_free)
    metrics = compute_metrics(
        deviation, u, fields["s"], plant.T, controller.law.reaching.eta, x_tolerance, u_free
    )
    backend = controller.solver.backend if controller.solver is not None else "closed-form"
    return SimulationResult(
        **fields,
        metrics=metrics,
        solver=None if log is None else SolverSummary.of(backend, log),
        solver_log=log,
        violations=bound_violations(x, controller.constraints),
        tracking=() if controller.reference is None else tracking_metrics(controller.reference, x),
    )


def _run_loop(
    controller: Controller,
    plant: Plant | NonlinearPlant,
    x0: np.ndarray,
    trace: DelayTrace,
    w: np.ndarray,
    actuator: InputConstraints | None,
    u_prev0: np.ndarray,
) -> tuple[FloatArray, FloatArray, Events, SolverLog | None]:
    """The per-step loop; returns ``x (steps+1, n)``, ``u (steps, m)``, event counts and
    the solver log (None for the plain closed form)."""
    law = controller.law
    model = law.prediction
    M, m = model.M, model.m
    steps = trace.steps
    x = np.full((steps + 1, plant.n_states), np.nan)
    u = np.full((steps, m), np.nan)
    x[0] = x0
    # the applied stamp k - d_a(k) never decreases (logic ZOH), so only the newest
    # computed sequence can still be used: memory does not grow with the run
    last_stamp = -1
    sequences_used = 0
    compensator = Compensator(M, m, controller.compensation)
    planner = controller.planner()
    log = None if planner is None else SolverLog.empty(steps)
    feedback = ErrorFeedback(model, steps) if law.uses_error_feedback else None
    offsets = controller.equilibria(steps)
    # consecutive received stamps just before each stamp: row p of E needs the packets
    # k-p .. k-1 (the state, and the inputs they carry)
    run_before = np.zeros(steps, dtype=np.int64)
    if feedback is not None:
        for k in range(1, steps):
            run_before[k] = run_before[k - 1] + 1 if trace.received[k - 1] else 0
    same_plant = plant is model.plant
    disturbed = bool(np.any(w))
    applied = trace.applied.tolist()
    clipped = 0
    diverged_at = -1
    # a diverging run overflows before it is cut; that is reported, not warned about
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(steps):
            stamp = k - applied[k]
            if stamp > last_stamp:
                last_stamp = stamp
                sequences_used += 1
                E = None if feedback is None else feedback.errors(stamp, int(run_before[stamp]))
                about = None if offsets is None else (offsets[0][stamp], offsets[1][stamp])
                sequence: np.ndarray | None
                if planner is None:
                    sequence = law.sequence(x[stamp], E, about)
                else:
                    # the state packet carries the input applied just before its stamp
                    u_before = u[stamp - 1] if stamp > 0 else u_prev0
                    sequence, result, fell_back = planner.plan(x[stamp], E, u_before, about)
                    _log(log, stamp, result, fell_back)
                if sequence is not None:  # None: the fallback sends nothing
                    compensator.receive(stamp, sequence)
            planned, _ = compensator.output(k)
            if actuator is not None:
                saturated = actuator.saturate(planned)
                # count real saturation, not a solver's 1e-12 overshoot
                clipped += int(np.any(np.abs(saturated - planned) > 1e-9 * np.maximum(1.0, np.abs(planned))))
                planned = saturated
            u[k] = planned
            x_next, predicted = advance(model.plant, plant, x[k], planned, w[k] if disturbed else None)
            x[k + 1] = x_next
            if feedback is not None and not (same_plant and not disturbed):  # else delta = 0 exactly
                feedback.record(k + 1, x_next, predicted)
            if not math.isfinite(x_next.sum()):
                diverged_at = k + 1
                x[k + 1 :] = np.nan
                break
    counts = compensator.counts
    events = Events(
        hold_last=counts[Selection.HOLD_LAST],
        zero_input=counts[Selection.ZERO],
        sequences_used=sequences_used,
        diverged_at=diverged_at,
    )
    if actuator is not None:
        moves = np.diff(np.vstack([u_prev0, u]), axis=0)
        slack = 1e-9 * np.maximum(1.0, np.abs(u))
        with np.errstate(invalid="ignore"):
            violated = np.any((moves < actuator.du_min - slack) | (moves > actuator.du_max + slack), axis=1)
        events = replace(events, actuator_clipped=clipped, rate_violations=int(np.sum(violated)))
    return x, u, events, log


def advance(
    model: Plant, plant: Plant | NonlinearPlant, x: np.ndarray, u: np.ndarray, w: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """One step of the simulated plant: ``(x(k+1), the model's prediction A x + B u)``.

    The one arithmetic of every loop that advances a plant (:func:`simulate` and the
    real loop's plant node), in einsum as :mod:`cpsmc.sim.batch`: the same numbers for one
    run or many.

    Parameters
    ----------
    model : Plant
        The controller's model.
    plant : Plant or NonlinearPlant
        The simulated plant (``model`` itself when they are the same).
    x : numpy.ndarray
        ``(n,)`` state ``x(k)``.
    u : numpy.ndarray
        ``(m,)`` applied input ``u(k)``.
    w : numpy.ndarray, optional
        ``(n,)`` additive disturbance ``w(k)``.
    """
    predicted = np.einsum("ij,j->i", model.A, x) + np.einsum("ij,j->i", model.B, u)
    if plant is model:
        return (predicted if w is None else predicted + w), predicted
    if isinstance(plant, NonlinearPlant):
        return plant.step(x, u) + (0.0 if w is None else w), predicted
    x_next = np.einsum("ij,j->i", plant.A, x) + np.einsum("ij,j->i", plant.B, u)
    return (x_next if w is None else x_next + w), predicted


def _log(log: SolverLog | None, stamp: int, result: QPResult, fell_back: bool) -> None:
    if log is None:
        return
    log.status[stamp] = STATUSES.index(result.status)
    log.solve_time[stamp] = result.solve_time
    log.iterations[stamp] = -1 if result.iterations is None else result.iterations
    log.fast_path[stamp] = result.fast_path
    log.fallback[stamp] = fell_back
    log.primal_residual[stamp] = result.primal_residual
    log.kkt_residual[stamp] = result.kkt_residual
