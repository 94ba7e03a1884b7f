"""What every engine of the loop takes, checked once, and the records of a run, assembled once.

The step loop (:func:`~cpsmc.sim.simulate`), the batched engines
(:func:`~cpsmc.sim.simulate_batch`, numpy and C), the real loop
(:func:`~cpsmc.realloop.run_loop`) and the analysis (:func:`~cpsmc.analysis.analyze`)
read their plant, initial state, limits, disturbance, length and seeds through these
functions, so a bad input gets the same one-line :class:`~cpsmc.errors.ProblemError`
from each of them (``tests/test_engines.py`` holds them to one table), and a run's
time axis, sliding variable and event counts are assembled by :func:`trajectory_fields`
for the step loop and the batch alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any, cast

import numpy as np

from .._threads import over_runs
from .._typing import ArrayLike, FloatArray, IntArray, Seed
from .._validation import as_vector, check_finite, check_rng, positive_float, positive_int
from ..control.controller import Controller
from ..errors import ProblemError
from ..model.nonlinear import NonlinearPlant
from ..model.plant import Plant
from ..qp.problem import InputConstraints
from .records import Events, LoopOptions

__all__ = [
    "loop_options",
    "simulated_plant",
    "linear_plant",
    "check_plant_against_model",
    "initial_states",
    "previous_input",
    "actuator_limits",
    "run_length",
    "seed_list",
    "disturbance_array",
    "settling_tolerance",
    "trajectory_fields",
    "about_reference",
]


def loop_options(options: LoopOptions | None) -> LoopOptions:
    """``options``, or the defaults; anything but a :class:`~cpsmc.sim.LoopOptions` is refused.

    Parameters
    ----------
    options : LoopOptions or None
        What the caller gave.
    """
    options = LoopOptions() if options is None else options
    if not isinstance(options, LoopOptions):
        raise ProblemError(f"options must be a LoopOptions; got {type(options).__name__}")
    return options


def check_plant_against_model(plant: Plant | NonlinearPlant, model: Plant) -> None:
    """Refuse a simulated plant the controller's model cannot drive: other ``(n, m)``, or
    another sampling time (the loop would step it at the model's ``T`` while its
    discretization assumes its own).

    Parameters
    ----------
    plant : Plant or NonlinearPlant
        The simulated plant.
    model : Plant
        The controller's model.
    """
    if (plant.n_states, plant.n_inputs) != (model.n_states, model.n_inputs):
        raise ProblemError(
            f"plant has (n, m) = ({plant.n_states}, {plant.n_inputs}) but the controller's "
            f"model has ({model.n_states}, {model.n_inputs})"
        )
    if abs(plant.T - model.T) > 1e-12 * model.T:
        raise ProblemError(f"plant has T = {plant.T:g} but the controller's model has T = {model.T:g}")


def simulated_plant(controller: Controller, plant: Any) -> Plant | NonlinearPlant:
    """The plant the loop moves: ``plant``, or the controller's model when it is None.

    Parameters
    ----------
    controller : Controller
        Its law's model is the default and what ``plant`` is checked against.
    plant : Plant, NonlinearPlant or None
        The simulated plant.
    """
    model = controller.law.prediction.plant
    plant = model if plant is None else plant
    if not isinstance(plant, (Plant, NonlinearPlant)):
        raise ProblemError(f"plant must be a Plant or a NonlinearPlant; got {type(plant).__name__}")
    check_plant_against_model(plant, model)
    return plant


def linear_plant(controller: Controller, plant: Any, engine: str) -> Plant:
    """:func:`simulated_plant` for an engine that runs linear plants only (a
    :class:`~cpsmc.model.NonlinearPlant` is refused, naming ``simulate``).

    Parameters
    ----------
    controller : Controller
        Its law's model is the default.
    plant : Plant or None
        The simulated plant.
    engine : str
        The engine's name, for the message.
    """
    plant = controller.law.prediction.plant if plant is None else plant
    if not isinstance(plant, Plant):
        raise ProblemError(
            f"{engine} needs a linear Plant; got {type(plant).__name__} (use simulate, "
            "run by run, for a NonlinearPlant)"
        )
    check_plant_against_model(plant, controller.law.prediction.plant)
    return plant


def initial_states(x0: ArrayLike, n: int, runs: int | None = None) -> FloatArray:
    """``x0`` as ``(n,)`` (one run), or as ``(R, n)`` when ``runs`` is given (a shared
    ``(n,)`` start is broadcast); finite.

    Parameters
    ----------
    x0 : array_like
        The initial state(s).
    n : int
        The plant's state dimension.
    runs : int, optional
        The batch's ``R``.
    """
    if runs is None:
        return as_vector(x0, "x0", n)
    x0 = np.asarray(x0, dtype=float)
    X0 = np.broadcast_to(as_vector(x0, "x0", n), (runs, n)) if x0.ndim == 1 else x0
    if X0.shape != (runs, n) or not np.all(np.isfinite(X0)):
        raise ProblemError(
            f"x0 has shape {x0.shape} but must be (n,) = ({n},) or (R, n) = ({runs}, {n}), finite"
        )
    return X0


def previous_input(u_prev0: ArrayLike | None, m: int) -> FloatArray:
    """The input applied before ``k = 0`` (zero by default), ``(m,)``.

    Parameters
    ----------
    u_prev0 : array_like or None
        :attr:`~cpsmc.sim.LoopOptions.u_prev0`.
    m : int
        The plant's number of inputs.
    """
    return np.zeros(m) if u_prev0 is None else as_vector(u_prev0, "u_prev0", m)


def actuator_limits(
    actuator: InputConstraints | None, controller: Controller, m: int, *, default_to_controller: bool = True
) -> InputConstraints | None:
    """The actuator's saturation: ``actuator``, else (for the step loop) the controller's
    own limits; its ``m`` must be the plant's.

    Parameters
    ----------
    actuator : InputConstraints or None
        :attr:`~cpsmc.sim.LoopOptions.actuator`.
    controller : Controller
        Its ``constraints`` are the step loop's default.
    m : int
        The plant's number of inputs.
    default_to_controller : bool
        False for the batched engines, which run the unconstrained law only.
    """
    if actuator is None and default_to_controller:
        actuator = controller.constraints
    if actuator is not None and actuator.m != m:
        raise ProblemError(f"actuator has m = {actuator.m} but the plant has m = {m} inputs")
    return actuator


def settling_tolerance(options: LoopOptions) -> float:
    """The state tolerance of the metrics' settling time, ``> 0``.

    Parameters
    ----------
    options : LoopOptions
        Its ``x_tolerance``.
    """
    return positive_float(options.x_tolerance, "x_tolerance")


def run_length(steps: int | None, trace_steps: int | None) -> int:
    """The number of steps: the trace's when there is one (``steps``, if given, must agree),
    else ``steps``, a positive integer.

    Parameters
    ----------
    steps : int or None
        The number asked for.
    trace_steps : int or None
        The given delay trace's length.
    """
    if trace_steps is not None:
        if steps is not None and steps != trace_steps:
            raise ProblemError(f"steps = {steps} but the delay trace has {trace_steps} samples")
        return trace_steps
    if steps is None:
        raise ProblemError("steps is required when no delay trace is given")
    return positive_int(steps, "steps")


def seed_list(seeds: Sequence[Seed]) -> list[Any]:
    """``seeds`` as a list of valid SPEC 7 seeds (one per run), not empty.

    Parameters
    ----------
    seeds : sequence
        One seed per run.
    """
    seeds = list(seeds)
    if not seeds:
        raise ProblemError("seeds is empty; give at least one seed", parameter="seeds")
    if all(type(seed) is int for seed in seeds) and min(cast(list[int], seeds)) >= 0:
        return seeds  # the common case, checked at once
    for i, seed in enumerate(seeds):
        check_rng(seed, f"seeds[{i}]")
    return seeds


def disturbance_array(w: ArrayLike, shape: tuple[int, ...]) -> FloatArray:
    """A given disturbance as a finite array of ``shape`` (``(steps, n)`` for one run,
    ``(R, steps, n)`` for a batch).

    Parameters
    ----------
    w : array_like
        The disturbance.
    shape : tuple of int
        The shape it must have.
    """
    w = np.asarray(w, dtype=float)
    if w.shape != shape:
        what = "(steps, n)" if len(shape) == 2 else "(R, steps, n)"
        raise ProblemError(
            f"disturbance has shape {w.shape} but must be {what} = ({', '.join(str(s) for s in shape)})"
        )
    check_finite(w, "disturbance")
    return w


def about_reference(controller: Controller, x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """``(x - x_s(k), r(k))``: the deviation from the steady state in force at each step
    and the reference itself; ``(x, None)`` without a reference.

    Parameters
    ----------
    controller : Controller
        Its ``reference`` (if any) gives the schedule.
    x : numpy.ndarray
        ``(..., steps + 1, n)`` time-major states (a leading run axis allowed).
    """
    if controller.reference is None:
        return x, None
    r, x_s, _ = controller.reference.per_step(x.shape[-2])
    return x - x_s, r


def trajectory_fields(
    controller: Controller,
    plant: Plant | NonlinearPlant,
    x: FloatArray,
    u: FloatArray,
    delays: Any,
    events: Events,
    u_delay_free: FloatArray | None,
) -> tuple[dict[str, Any], FloatArray]:
    """The fields every :class:`~cpsmc.sim.Trajectory` has, from what an engine computed,
    and the deviation from the reference's steady state the metrics are taken on.

    Parameters
    ----------
    controller : Controller
        Its name, surface ``C`` and reference.
    plant : Plant or NonlinearPlant
        Its ``T`` gives the time axis.
    x, u : numpy.ndarray
        ``(..., steps + 1, n)`` states and ``(..., steps, m)`` inputs (a leading run axis
        for a batch).
    delays : DelayTrace or the batch's traces
        Its ``lumped``, ``applied`` (``(..., steps)``), ``ca``, ``sc`` (or None) and the
        dropout counts ``dropouts_ca``, ``dropouts_sc`` of each run (None: none counted).
    events : Events
        The engine's counts; the ZOH caps and dropouts are filled in here.
    u_delay_free : numpy.ndarray or None
        The delay-free rerun's inputs.

    Returns
    -------
    fields : dict
        Keyword arguments of the result's constructor (``controller``, ``t``, ``x``,
        ``u``, ``s``, the delays, ``events``, ``u_delay_free``, ``r``).
    deviation : numpy.ndarray
        ``x - x_s(k)`` (``x`` without a reference), of the states the metrics are taken
        on (:attr:`Plant.x_states <cpsmc.model.plant.Plant.x_states>`: not a held input).
    """
    deviation, r = about_reference(controller, x)
    # one contraction per run, in the same order for one run and for a batch
    C = controller.law.prediction.C
    if x.ndim == 2:
        s = np.einsum("ij,kj->ki", C, deviation)
    else:  # a batch: slices of runs in threads (einsum releases the GIL), the same numbers
        s = np.empty((*deviation.shape[:2], C.shape[0]))
        over_runs(lambda a, b: np.einsum("ij,rkj->rki", C, deviation[a:b], out=s[a:b]), x.shape[0])
    lumped: IntArray = delays.lumped
    applied: IntArray = delays.applied
    batch = applied.ndim > 1
    none = np.zeros(applied.shape[0], dtype=np.int64) if batch else 0
    events = replace(
        events,
        zoh_capped=np.sum(applied < lumped, axis=-1) if batch else int(np.sum(applied < lumped)),
        dropouts_ca=none if delays.dropouts_ca is None else delays.dropouts_ca,
        dropouts_sc=none if delays.dropouts_sc is None else delays.dropouts_sc,
    )
    steps = u.shape[-2]
    fields = dict(
        controller=controller.name,
        t=np.arange(steps + 1) * plant.T,
        x=x,
        u=u,
        s=s,
        delay_lumped=lumped,
        delay_applied=applied,
        delay_ca=delays.ca,
        delay_sc=delays.sc,
        events=events,
        u_delay_free=u_delay_free,
        r=r,
    )
    held = getattr(plant, "held_inputs", 0)  # a nonlinear plant holds none
    return fields, deviation[..., : deviation.shape[-1] - held] if held else deviation
