"""Many closed loops of the unconstrained PSMC law at once, as arrays.

:func:`simulate_batch` advances ``R`` independent runs together: each run has its own
delay realization (both Markov links sampled from its own seed), its own compensator
state and its own reaching-law branch, all vectorized over runs. It gives the same
trajectories as :func:`~cpsmc.sim.simulate.simulate` run by run on the same seeds, bit for
bit: the random draws come from each run's own generator in the same order, every
product is an ``einsum`` (whose summation order does not depend on how many runs are
stacked), and every elementwise operation is the one the per-run loop performs.

Scope: the closed-form law (23) with its compensation (``"psmc"`` or ``"hold"``), model
mismatch, additive disturbance, error feedback and actuator saturation. QP controllers
run through :func:`~cpsmc.sim.simulate.simulate` (one solver workspace per run).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from .._seeds import first_words
from .._threads import over_runs
from .._typing import ArrayLike, FloatArray, Seed
from .._validation import check_run_memory
from ..control.compensator import Compensator
from ..control.controller import Controller
from ..errors import ProblemError
from ..model.law import PSMCLaw
from ..model.plant import Disturbance, Plant
from ..model.reference import Reference
from ..network.channel import DelayTrace, Network
from ..qp.problem import InputConstraints
from . import inputs
from .metrics import Metrics, batch_metrics, compute_metrics
from .records import DEFAULT_X_TOLERANCE, Events, LoopOptions
from .simulate import SimulationResult, Trajectory
from .tracking import tracking_metrics

#: The names of the engines of :func:`simulate_batch` (:data:`ENGINES` maps each to its loop).
Engine = Literal["numpy", "c"]
#: Who draws the links in :func:`simulate_batch`.
Sampling = Literal["numpy", "c"]
SAMPLINGS: tuple[Sampling, ...] = ("numpy", "c")

__all__ = ["simulate_batch", "BatchResult"]


@dataclass(frozen=True, eq=False, kw_only=True)
class BatchResult(Trajectory):
    """``R`` closed-loop runs: the fields of :class:`~cpsmc.sim.simulate.Trajectory` with a
    leading run axis (``x`` is ``(R, steps + 1, n)``, ``u`` is ``(R, steps, m)``, the
    delays ``(R, steps)``, the :class:`~cpsmc.sim.records.Events` counts ``(R,)``), and:

    Attributes
    ----------
    metrics : list of Metrics
        One per run (computed by the same function as for a single run); empty when
        ``simulate_batch(metrics=False)``, and then :meth:`run` computes them.
    eta, x_tolerance : float
        Band and state tolerance of the metrics.
    reference : Reference or None
        The controller's reference (``s`` and the metrics are then about its steady
        state, as for one run).
    x_states : int or None
        The states the metrics are taken on (the plant's less its held inputs); None: all.
    """

    metrics: list[Metrics] = field(default_factory=list, repr=False)
    eta: float = np.nan
    x_tolerance: float = DEFAULT_X_TOLERANCE
    reference: Reference | None = field(default=None, repr=False)
    x_states: int | None = None

    @property
    def runs(self) -> int:
        """Number of runs ``R``."""
        return int(self.x.shape[0])

    def run(self, r: int) -> SimulationResult:
        """Run ``r`` as a :class:`~cpsmc.sim.simulate.SimulationResult`."""
        deviation = self.x[r]
        if self.reference is not None:
            deviation = deviation - self.reference.per_step(self.x.shape[1])[1]
        deviation = deviation[:, : self.x_states]  # the metrics' states (no held input)
        return SimulationResult(
            controller=self.controller,
            t=self.t,
            x=self.x[r],
            u=self.u[r],
            s=self.s[r],
            delay_lumped=self.delay_lumped[r],
            delay_applied=self.delay_applied[r],
            delay_ca=None if self.delay_ca is None else self.delay_ca[r],
            delay_sc=None if self.delay_sc is None else self.delay_sc[r],
            events=self.events.run(r),
            metrics=self.metrics[r]
            if self.metrics
            else compute_metrics(
                deviation,
                self.u[r],
                self.s[r],
                float(self.t[1] - self.t[0]),
                self.eta,
                self.x_tolerance,
                None if self.u_delay_free is None else self.u_delay_free[r],
            ),
            u_delay_free=None if self.u_delay_free is None else self.u_delay_free[r],
            r=self.r,
            tracking=() if self.reference is None else tracking_metrics(self.reference, self.x[r]),
        )


@dataclass
class _Traces:
    lumped: np.ndarray
    applied: np.ndarray
    received: np.ndarray
    ca: np.ndarray | None = None
    sc: np.ndarray | None = None
    dropouts_ca: np.ndarray | None = None
    dropouts_sc: np.ndarray | None = None


def _logic_zoh(lumped: np.ndarray) -> np.ndarray:
    applied = np.empty_like(lumped)
    previous = np.full(lumped.shape[0], -1, dtype=np.int64)
    for k in range(lumped.shape[1]):
        previous = np.minimum(np.minimum(lumped[:, k], previous + 1), k)
        applied[:, k] = previous
    return applied


def _sample(
    network: Network, steps: int, seeds: Sequence[Any], disturbance: Disturbance | None, n_states: int
) -> tuple[_Traces, np.ndarray | None]:
    """Both links (and the disturbance) for every run, drawn as simulate draws them."""
    runs = len(seeds)
    ca_draws = np.empty((runs, steps - 1))
    sc_draws = np.empty((runs, steps - 1))
    w = None if disturbance is None else np.empty((runs, steps, n_states))
    for r, seed in enumerate(seeds):
        rng = np.random.default_rng(seed)
        # DelayChain.sample: C-A first, then S-C; one call draws the same stream as two
        both = rng.random(2 * (steps - 1))
        ca_draws[r], sc_draws[r] = both[: steps - 1], both[steps - 1 :]
        if w is not None and disturbance is not None:
            w[r] = disturbance.sample(steps, n_states, rng)
    ca = network.ca.sample_from_draws(ca_draws)
    sc = network.sc.sample_from_draws(sc_draws)
    k = np.arange(steps)
    if network.compose == "sum":
        lumped = ca + sc
    else:
        lumped = ca + np.take_along_axis(sc, k - ca, axis=1)
    received = np.zeros((runs, steps), dtype=bool)
    np.put_along_axis(received, k - sc, True, axis=1)  # stamps >= 0: chains start at 0
    traces = _Traces(
        lumped,
        _logic_zoh(lumped),
        received,
        ca,
        sc,
        np.sum(network.ca.is_dropout(ca), axis=1),
        np.sum(network.sc.is_dropout(sc), axis=1),
    )
    return traces, w


def _from_traces(traces: Sequence[DelayTrace]) -> _Traces:
    steps = {trace.steps for trace in traces}
    if len(steps) != 1:
        raise ProblemError(f"traces have different lengths {sorted(steps)}; all runs need the same steps")
    stack = lambda name: np.stack([getattr(t, name) for t in traces])  # noqa: E731
    have_links = all(t.ca is not None and t.sc is not None for t in traces)
    return _Traces(
        stack("lumped"),
        stack("applied"),
        stack("received"),
        stack("ca") if have_links else None,
        stack("sc") if have_links else None,
        np.array([t.dropouts_ca for t in traces]),
        np.array([t.dropouts_sc for t in traces]),
    )


def simulate_batch(
    controller: Controller,
    x0: ArrayLike,
    *,
    seeds: Sequence[Seed] | None = None,
    traces: Sequence[DelayTrace] | None = None,
    network: Network | None = None,
    steps: int | None = None,
    engine: Engine = "numpy",
    metrics: bool = True,
    options: LoopOptions | None = None,
    sampling: Sampling = "numpy",
) -> BatchResult:
    """Simulate ``R`` runs of the unconstrained law together.

    Parameters
    ----------
    controller : Controller
        Closed-form law and compensation (no ``constraints``).
    x0 : array_like
        ``(n,)`` shared or ``(R, n)`` per-run initial states.
    seeds : sequence, optional
        One seed (int, SeedSequence or Generator state source) per run: the links, then
        the disturbance, are drawn from ``default_rng(seed)`` exactly as
        :func:`~cpsmc.sim.simulate.simulate` with ``rng=seed`` draws them.
    traces : sequence of DelayTrace, optional
        Given realizations instead of ``seeds``.
    network : Network, optional
        The links to sample (with ``seeds``).
    steps : int, optional
        Number of steps (with ``seeds``; with ``traces`` it may be given and must be theirs).
    metrics : bool
        Compute the per-run :class:`~cpsmc.sim.metrics.Metrics`.
    engine : {"numpy", "c"}
        ``"numpy"``: the runs advance together, one numpy step at a time (bit for bit
        the per-run loop). ``"c"``: the loop's generated C (:mod:`cpsmc.codegen`),
        compiled once with the system compiler and cached, runs each whole closed loop
        in C; equal to the numpy engine to rounding (1e-12 relative). The runs are split
        over the processors' threads (``$CPSMC_THREADS`` to choose how many; the numbers
        do not depend on it). It has no error feedback: ``H != 0`` with a plant that
        differs from the model, or with a disturbance, is refused.
    options : LoopOptions, optional
        The simulated plant (linear), the disturbance (a :class:`~cpsmc.Disturbance`
        drawn per run with ``seeds``, or a given ``(R, steps, n)`` array with
        ``traces``), the actuator's saturation (none by default), the input before
        ``k = 0``, the delay-free reference and the settling tolerance.
    sampling : {"numpy", "c"}
        Who draws the links from ``seeds``. ``"numpy"``: each run's ``default_rng(seed)``,
        exactly as :func:`~cpsmc.sim.simulate.simulate` (every engine gives the same
        runs). ``"c"`` (with ``engine="c"``): the generated C draws both chains with
        xoshiro256**, seeded per run from ``SeedSequence(seed)``: other draws of the
        same chains (the same statistics, a different realization), with the whole
        batch in C. No random disturbance then.

    Returns
    -------
    BatchResult
        The runs, run-major.
    """
    if controller.constraints is not None:
        raise ProblemError(
            "simulate_batch runs the unconstrained law; use simulate for a controller "
            "with constraints (a QP per step)",
            parameter="controller",
        )
    if engine not in ENGINES:
        raise ProblemError(f"engine = {engine!r} but must be one of {tuple(ENGINES)}")
    if sampling not in SAMPLINGS:
        raise ProblemError(f"sampling = {sampling!r} but must be one of {SAMPLINGS}", parameter="sampling")
    if sampling == "c" and (engine != "c" or seeds is None or network is None):
        raise ProblemError(
            "sampling='c' draws the links in the generated C: it needs engine='c' and seeds with a network",
            parameter="sampling",
        )
    options = inputs.loop_options(options)
    disturbance = options.disturbance
    law = controller.law
    plant = inputs.linear_plant(controller, options.plant, "simulate_batch")
    actuator = inputs.actuator_limits(
        options.actuator, controller, plant.n_inputs, default_to_controller=False
    )
    x_tolerance = inputs.settling_tolerance(options)
    n, m = plant.n_states, plant.n_inputs
    w: np.ndarray | None
    if traces is not None:
        if seeds is not None:
            raise ProblemError("give seeds or traces, not both")
        if isinstance(disturbance, Disturbance):
            raise ProblemError("with given traces pass the disturbance as an (R, steps, n) array")
        data = _from_traces(traces)
        inputs.run_length(steps, data.lumped.shape[1])
        if disturbance is None:
            w = None
        else:
            w = inputs.disturbance_array(disturbance, (*data.lumped.shape, n))
    else:
        if seeds is None or network is None or steps is None:
            raise ProblemError("simulate_batch needs traces, or seeds with network and steps")
        steps = inputs.run_length(steps, None)
        seeds = inputs.seed_list(seeds)
        check_run_memory(steps, n, controller.law.prediction.m, runs=len(seeds))
        if isinstance(disturbance, np.ndarray):
            raise ProblemError("with seeds give the disturbance as a Disturbance (drawn per run)")
        if sampling == "c":
            if disturbance is not None:
                raise ProblemError(
                    "sampling='c' takes no disturbance (the C draws only the links); use sampling='numpy'",
                    parameter="sampling",
                )
            # the links are drawn with the loops, below; this only gives the batch its size
            data, w = _Traces(*(np.zeros((len(seeds), steps), dtype=np.int64),) * 3), None
        else:
            data, w = _sample(network, steps, list(seeds), disturbance, n)
    runs, steps = data.lumped.shape
    X0 = inputs.initial_states(x0, n, runs)
    u_prev0 = inputs.previous_input(options.u_prev0, m)
    loop = ENGINES[engine]
    if sampling == "c":
        assert seeds is not None and network is not None
        x, u, events, data = _sampled_loop(
            controller, plant, X0, list(seeds), steps, network, actuator, u_prev0
        )
    else:
        x, u, events = loop(controller, plant, X0, data, w, actuator, u_prev0)
    u_free = None
    if options.delay_free_reference:
        # without a disturbance, runs from one x0 share one delay-free loop: run it once
        shared = w is None and bool(np.all(X0 == X0[:1]))
        rows = 1 if shared else runs
        zeros = np.zeros((rows, steps), dtype=np.int64)
        free = _Traces(zeros, zeros.copy(), np.ones((rows, steps), dtype=bool))
        u_free = loop(controller, plant, X0[:rows], free, w, actuator, u_prev0)[1]
        if shared:
            u_free = np.repeat(u_free, runs, axis=0)
    fields, deviation = inputs.trajectory_fields(controller, plant, x, u, data, events, u_free)
    s, T = fields["s"], plant.T
    per_run = []
    if metrics:  # every run at once, equal to compute_metrics run by run (tested), in threads
        eta = law.reaching.eta
        parts = over_runs(
            lambda a, b: batch_metrics(
                deviation[a:b], u[a:b], s[a:b], T, eta, x_tolerance, None if u_free is None else u_free[a:b]
            ),
            runs,
        )
        per_run = [metric for part in parts for metric in part]
    return BatchResult(
        **fields,
        metrics=per_run,
        eta=law.reaching.eta,
        x_tolerance=x_tolerance,
        reference=controller.reference,
        x_states=deviation.shape[-1],
    )


def _compiled_loop(
    controller: Controller,
    plant: Plant,
    X0: np.ndarray,
    data: _Traces,
    w: np.ndarray | None,
    actuator: InputConstraints | None,
    u_prev0: np.ndarray,
) -> tuple[FloatArray, FloatArray, Events]:
    """:func:`_loop` in generated C (the same events, the same NaN after a divergence)."""

    disturbed = w is not None and bool(np.any(w))
    _check_compiled_feedback(controller, plant, disturbed)
    compiled = _compiled(controller, plant, None)
    bounds = _bounds(actuator, plant.n_inputs)
    x, u, counts = compiled.run(
        X0,
        data.applied,
        w if disturbed else None,
        u_min=bounds[0],
        u_max=bounds[1],
        equilibria=controller.equilibria(data.applied.shape[1]),
    )
    events = _compiled_events(counts, u, u_prev0, actuator)
    return x, u, events


def _sampled_loop(
    controller: Controller,
    plant: Plant,
    X0: np.ndarray,
    seeds: list[Any],
    steps: int,
    network: Network,
    actuator: InputConstraints | None,
    u_prev0: np.ndarray,
) -> tuple[FloatArray, FloatArray, Events, _Traces]:
    """The links drawn and the loops run in generated C (``sampling="c"``)."""

    _check_compiled_feedback(controller, plant, disturbed=False)
    for r, seed in enumerate(seeds):
        if isinstance(seed, (np.random.Generator, np.random.BitGenerator)):
            raise ProblemError(
                f"seeds[{r}] is a {type(seed).__name__}; sampling='c' takes integers or SeedSequences",
                parameter="seeds",
            )
    keys = first_words(seeds)  # SeedSequence(seed).generate_state(1, uint64), all at once
    compiled = _compiled(controller, plant, network)
    x, u, counts, delays = compiled.run_sampled(
        X0,
        keys,
        steps,
        *_bounds(actuator, plant.n_inputs),
        equilibria=controller.equilibria(steps),
    )
    lumped, applied, ca, sc = delays
    events = _compiled_events(counts, u, u_prev0, actuator)
    # the C engine has no error feedback, so which state packets arrived is not needed
    traces = _Traces(lumped, applied, np.ones_like(lumped, dtype=bool), ca, sc, counts[:, 5], counts[:, 6])
    return x, u, events, traces


@functools.lru_cache(maxsize=16)
def _compiled(controller: Controller, plant: Plant, network: Network | None) -> Any:
    """The compiled loop of ``controller`` on ``plant`` (drawing ``network``'s links when
    given): generated once per these objects (they are immutable), built once per code."""
    from ..codegen.c_loop import generate
    from ..codegen.compiled import build

    return build(generate(controller, plant, network=network), plant.n_states, plant.n_inputs)


def _compiled_events(
    counts: np.ndarray, u: np.ndarray, u_prev0: np.ndarray, actuator: InputConstraints | None
) -> Events:
    """The events of the compiled loops from their counts (hold_last, zero_input,
    sequences_used, diverged_at, clipped, ..), as :func:`_loop` records them."""
    events = Events(
        hold_last=counts[:, 0], zero_input=counts[:, 1], sequences_used=counts[:, 2], diverged_at=counts[:, 3]
    )
    if actuator is None:
        return events
    return replace(
        events, actuator_clipped=counts[:, 4], rate_violations=_rate_violations(u, u_prev0, actuator)
    )


def _check_compiled_feedback(controller: Controller, plant: Plant, disturbed: bool) -> None:
    """Refuse error feedback that the generated C cannot compute (E(k) not zero)."""
    from ..codegen.c_loop import UNSUPPORTED_FEEDBACK

    law = controller.law
    if law.uses_error_feedback and (
        disturbed
        or not (
            np.array_equal(plant.A, law.prediction.plant.A)
            and np.array_equal(plant.B, law.prediction.plant.B)
        )
    ):
        raise ProblemError(
            "engine='c': " + UNSUPPORTED_FEEDBACK.replace("the Python engine", "engine='numpy'")
        )


def _bounds(actuator: InputConstraints | None, m: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The actuator's saturation as the compiled engine takes it ((None, None): none)."""
    if actuator is None:
        return None, None
    return (
        np.broadcast_to(np.asarray(actuator.u_min, dtype=float), (m,)),
        np.broadcast_to(np.asarray(actuator.u_max, dtype=float), (m,)),
    )


def _rate_violations(u: np.ndarray, u_prev0: np.ndarray, actuator: InputConstraints) -> np.ndarray:
    """Steps per run whose applied move ``u(k) - u(k-1)`` breaks the rate limits."""
    u_prev = np.broadcast_to(u_prev0, (u.shape[0], 1, u.shape[2]))
    moves = np.diff(np.concatenate([u_prev, u], axis=1), axis=1)
    slack = 1e-9 * np.maximum(1.0, np.abs(u))
    violated = np.any((moves < actuator.du_min - slack) | (moves > actuator.du_max + slack), axis=2)
    return np.sum(violated, axis=1)


def _loop(
    controller: Controller,
    plant: Plant,
    X0: np.ndarray,
    data: _Traces,
    w: np.ndarray | None,
    actuator: InputConstraints | None,
    u_prev0: np.ndarray,
) -> tuple[FloatArray, FloatArray, Events]:
    law = controller.law
    model = law.prediction
    N, M, m = model.N, model.M, model.m
    runs, steps = data.applied.shape
    n = plant.n_states
    # time-major inside the loop (each step reads and writes contiguous rows), run-major out
    # every row is written while its run lives; a diverged run's later rows are set NaN
    x = np.empty((steps + 1, runs, n))
    u = np.empty((steps, runs, m))
    x[0] = X0
    applied_by_step = np.ascontiguousarray(data.applied.T)
    held_stamp = np.full(runs, -1, dtype=np.int64)
    # the held sequence is kept as its values v = [S_r; x] (or S_r - H E): each step computes
    # only the entry it applies, G_e v, as the generated C does (the same sums as the
    # whole product G v, row by row)
    width = law.stacked_gain.shape[1]
    blocks = np.ascontiguousarray(law.stacked_gain.reshape(M, m, width))
    held = np.zeros((runs, width))
    compensator = Compensator(M, m, controller.compensation)  # its selection rule, vectorized
    same_plant = plant is model.plant
    disturbed = w is not None and bool(np.any(w))
    feedback = law.uses_error_feedback and not (same_plant and not disturbed)
    if feedback:
        CA = np.empty((N, m, n))
        CA[0] = model.C
        for i in range(1, N):
            CA[i] = CA[i - 1] @ model.plant.A
        residuals = np.zeros((runs, steps + 1, n))
        run_before = np.zeros((runs, steps), dtype=np.int64)
        for k in range(1, steps):
            run_before[:, k] = np.where(data.received[:, k - 1], run_before[:, k - 1] + 1, 0)
    hold_last = np.zeros(runs, dtype=np.int64)
    zero_input = np.zeros(runs, dtype=np.int64)
    used = np.zeros(runs, dtype=np.int64)
    clipped = np.zeros(runs, dtype=np.int64)
    alive = np.ones(runs, dtype=bool)
    diverged_at = np.full(runs, -1, dtype=np.int64)
    offsets = controller.equilibria(steps)
    held_us = None if offsets is None else np.zeros((runs, m))
    recursion = law.reaching.recursion()  # what reference_batch runs, looked up once
    reference = law.reaching.reference_batch if recursion is None else recursion.batch
    # every run alive (the usual case): whole slices instead of index arrays
    live: slice | np.ndarray = slice(None)
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(steps):
            stamp = k - applied_by_step[k]
            fresh = stamp > held_stamp
            if not isinstance(live, slice):
                fresh &= alive
            new = np.flatnonzero(fresh)
            if new.size:
                stamps = stamp[new]
                X = x[stamps, new]
                if offsets is not None:  # about the reference's steady state, as PSMCLaw.sequence
                    X = X - offsets[0][stamps]
                if feedback:
                    values = np.concatenate([reference(np.einsum("ij,rj->ri", model.C, X), N), X], axis=1)
                    _subtract_error_feedback(law, values, CA, residuals, new, stamps, run_before[new, stamps])
                    held[new] = values
                else:  # v = [S_r; x] written in place
                    held[new, : N * m] = reference(np.einsum("ij,rj->ri", model.C, X), N)
                    held[new, N * m :] = X
                if held_us is not None and offsets is not None:
                    held_us[new] = offsets[1][stamps]
                held_stamp[new] = stamps
                used[new] += 1
            index, beyond, none_yet = compensator.select(k, held_stamp)
            hold_last[live] += beyond[live]
            planned = np.einsum("rij,rj->ri", blocks[index], held)
            if held_us is not None:
                planned += held_us
            if none_yet.any():
                planned[none_yet] = 0.0
                zero_input[live] += none_yet[live]
            if actuator is not None:
                saturated = np.clip(planned, actuator.u_min, actuator.u_max)
                clipped[live] += np.any(
                    np.abs(saturated - planned) > 1e-9 * np.maximum(1.0, np.abs(planned)), axis=1
                )[live]
                planned = saturated
            applied = planned[live]
            u[k, live] = applied
            xk = x[k, live]
            predicted = np.einsum("ij,rj->ri", model.plant.A, xk) + np.einsum(
                "ij,rj->ri", model.plant.B, applied
            )
            w_k = w[live, k] if w is not None else 0.0  # w stays run-major (given by the caller)
            if same_plant:
                x_next = predicted + w_k if disturbed else predicted
            else:
                x_next = np.einsum("ij,rj->ri", plant.A, xk) + np.einsum("ij,rj->ri", plant.B, applied) + w_k
            x[k + 1, live] = x_next
            if feedback:
                residuals[live, k + 1] = x_next - predicted
            if not np.isfinite(x_next.sum()):  # one reduction; per run only when one diverged
                bad = ~np.isfinite(x_next.sum(axis=1))
                dead = np.flatnonzero(bad) if isinstance(live, slice) else live[bad]
                x[k + 1 :, dead] = np.nan
                u[k + 1 :, dead] = np.nan
                diverged_at[dead] = k + 1
                alive[dead] = False
                live = np.flatnonzero(alive)
    x = np.ascontiguousarray(x.transpose(1, 0, 2))
    u = np.ascontiguousarray(u.transpose(1, 0, 2))
    events = Events(hold_last=hold_last, zero_input=zero_input, sequences_used=used, diverged_at=diverged_at)
    if actuator is not None:
        events = replace(
            events, actuator_clipped=clipped, rate_violations=_rate_violations(u, u_prev0, actuator)
        )
    return x, u, events


def _subtract_error_feedback(
    law: PSMCLaw,
    values: np.ndarray,
    CA: np.ndarray,
    residuals: np.ndarray,
    runs: np.ndarray,
    stamps: np.ndarray,
    received_before: np.ndarray,
) -> None:
    """``S_r - H E`` in place, for the runs whose E is not zero (as ``ErrorFeedback.errors``)."""
    N, m = law.prediction.N, law.prediction.m
    rows = np.minimum(np.minimum(received_before, N), stamps)
    offsets = np.arange(N)
    index = np.clip(stamps[:, None] - offsets[None, :], 0, None)
    recent = residuals[runs[:, None], index]  # (R', N, n): delta(k), delta(k-1), ..
    within = offsets[None, :] < rows[:, None]
    recent = np.where(within[:, :, None], recent, 0.0)
    has_error = np.any(recent != 0.0, axis=(1, 2)) & (rows > 0)
    if not has_error.any():
        return
    pick = np.flatnonzero(has_error)
    terms = np.einsum("imn,rin->rim", CA, recent[pick])
    E = np.cumsum(terms, axis=1)
    E[~within[pick]] = 0.0
    correction = np.einsum("ij,rj->ri", np.asarray(law.H), E.reshape(pick.size, N * m))
    values[pick, : N * m] -= correction


#: The engines of :func:`simulate_batch`, by name: the dispatch itself, so an engine added
#: here is the one that runs (each loop takes ``(controller, plant, X0, traces, w, actuator,
#: u_prev0)`` and returns ``(x, u, events)``).
ENGINES: dict[str, Callable[..., tuple[FloatArray, FloatArray, Events]]] = {
    "numpy": _loop,
    "c": _compiled_loop,
}
