"""The typed records of a closed-loop run: what the loop is (:class:`LoopOptions`), what
happened (:class:`Events`) and how the solver did (:class:`SolverSummary`,
:class:`SolverLog`). Events and SolverSummary are :class:`~cpsmc._records.Record` objects (``to_dict()``, ``to_json()``), in the key order ``summary.json``
has always used.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .._records import Record
from .._typing import ArrayLike, BoolArray, FloatArray, IntArray
from ..model.nonlinear import NonlinearPlant
from ..model.plant import Disturbance, Plant
from ..qp.problem import InputConstraints, Status

__all__ = [
    "DEFAULT_X_TOLERANCE",
    "LoopOptions",
    "Events",
    "SolverSummary",
    "SolverLog",
    "STATUSES",
]

#: Default threshold of ``||x||_inf`` for the settling time (states in % deviation).
DEFAULT_X_TOLERANCE = 1e-2

#: The statuses in the order of the codes of :attr:`SolverLog.status`.
STATUSES: tuple[Status, ...] = tuple(Status)


@dataclass(frozen=True)
class LoopOptions:
    """What the simulated loop is besides the controller, the start and the delays.

    Shared by :func:`~cpsmc.sim.simulate` and :func:`~cpsmc.sim.simulate_batch`.

    Parameters
    ----------
    plant : Plant or NonlinearPlant, optional
        The simulated plant (``A_true``, ``B_true``, or nonlinear dynamics); the
        controller's model by default. The batched engines take a linear plant only.
    disturbance : Disturbance or numpy.ndarray, optional
        A random disturbance drawn after the links from each run's generator, or a given
        sequence, ``(steps, n)`` for one run and ``(R, steps, n)`` for a batch.
    actuator : InputConstraints, optional
        Physical limits of the actuator: the applied input is clipped to ``[u_min,
        u_max]`` whatever was planned, and rate violations are counted. For
        :func:`~cpsmc.sim.simulate` the controller's ``constraints`` by default.
    u_prev0 : array_like, optional
        ``(m,)`` input applied before ``k = 0`` (rate limits of the first step); 0 by
        default.
    delay_free_reference : bool
        Also run the loop without delay (same plant, same disturbance) to measure delay
        invariance.
    x_tolerance : float
        Threshold of ``||x||_inf`` for the settling time.
    """

    plant: Plant | NonlinearPlant | None = None
    disturbance: Disturbance | FloatArray | None = None
    actuator: InputConstraints | None = None
    u_prev0: ArrayLike | None = None
    delay_free_reference: bool = True
    x_tolerance: float = DEFAULT_X_TOLERANCE


@dataclass(frozen=True)
class Events(Record):
    """Counts of what the loop did; ints for one run, ``(R,)`` arrays in a batch.

    Parameters
    ----------
    hold_last : int
        Steps whose delay was beyond ``M - 1``: the last entry was held.
    zero_input : int
        Steps before any sequence arrived (zero input).
    sequences_used : int
        Sequences the actuator applied.
    diverged_at : int
        First step with a non-finite state, or -1.
    zoh_capped : int
        Steps where the logic ZOH held a newer sequence than the lumped delay pointed to.
    dropouts_ca, dropouts_sc : int
        Steps each link spent in a dropout state.
    actuator_clipped : int, optional
        With an actuator: steps whose planned input was saturated.
    rate_violations : int, optional
        With an actuator: steps whose applied move broke the rate limits (switching
        between sequences can cause it).
    """

    hold_last: int | IntArray = 0
    zero_input: int | IntArray = 0
    sequences_used: int | IntArray = 0
    diverged_at: int | IntArray = -1
    zoh_capped: int | IntArray = 0
    dropouts_ca: int | IntArray = 0
    dropouts_sc: int | IntArray = 0
    actuator_clipped: int | IntArray | None = None
    rate_violations: int | IntArray | None = None

    _ORDER = (
        "hold_last",
        "zero_input",
        "sequences_used",
        "diverged_at",
        "actuator_clipped",
        "rate_violations",
        "zoh_capped",
        "dropouts_ca",
        "dropouts_sc",
    )

    def to_dict(self) -> dict[str, Any]:
        """The counts as a dict (without the actuator's when there was none).

        Returns
        -------
        dict
            ``{name: count}`` in the order ``summary.json`` uses.
        """
        return {name: getattr(self, name) for name in self._ORDER if getattr(self, name) is not None}

    def run(self, r: int) -> Events:
        """Run ``r`` of a batch's events, as ints.

        Parameters
        ----------
        r : int
            The run.

        Returns
        -------
        Events
            One run's counts.
        """
        values: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            values[f.name] = None if value is None else int(np.asarray(value)[r])
        return Events(**values)


@dataclass(frozen=True, eq=False)
class SolverLog:
    """Per stamp ``(steps,)``: what the solver did for the sequence computed at that stamp.

    Parameters
    ----------
    status : numpy.ndarray
        int8 codes into :data:`STATUSES`, -1 where no sequence was computed.
    solve_time : numpy.ndarray
        Seconds.
    iterations : numpy.ndarray
        -1 where not reported.
    fast_path, fallback : numpy.ndarray
        bool: the closed form met every limit and no QP was solved; the fallback was taken.
    primal_residual, kkt_residual : numpy.ndarray
        Residuals computed by cpsmc (NaN where none).
    """

    status: IntArray
    solve_time: FloatArray
    iterations: IntArray
    fast_path: BoolArray
    fallback: BoolArray
    primal_residual: FloatArray
    kkt_residual: FloatArray

    @classmethod
    def empty(cls, steps: int) -> SolverLog:
        """A log of ``steps`` stamps with nothing computed yet.

        Parameters
        ----------
        steps : int
            Number of stamps.

        Returns
        -------
        SolverLog
            All codes -1, times 0, residuals NaN.
        """
        return cls(
            np.full(steps, -1, dtype=np.int8),
            np.zeros(steps),
            np.full(steps, -1, dtype=np.int64),
            np.zeros(steps, dtype=bool),
            np.zeros(steps, dtype=bool),
            np.full(steps, np.nan),
            np.full(steps, np.nan),
        )

    def status_values(self) -> np.ndarray:
        """The statuses as their names (``"solved"``, ..), ``""`` where none was computed.

        Returns
        -------
        numpy.ndarray
            ``(steps,)`` strings: what ``trajectory.npz`` stores as ``qp_status``.
        """
        names = np.array([""] + [status.value for status in STATUSES])
        return names[self.status.astype(np.int64) + 1]

    def arrays(self) -> dict[str, np.ndarray]:
        """The log as the ``qp_*`` arrays of ``trajectory.npz`` (statuses by name).

        Returns
        -------
        dict
            ``{name: (steps,) array}``.
        """
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["status"] = self.status_values()
        return out


@dataclass(frozen=True)
class SolverSummary(Record):
    """Counts and timing of the solves of one run (``summary.json``, ``solver``).

    Parameters
    ----------
    backend : str
        The backend's name.
    sequences : int
        Sequences computed.
    statuses : dict
        Count per :class:`~cpsmc.qp.Status` value.
    fast_path, solver_calls, fallbacks : int
        Closed forms that met every limit; solver calls; fallbacks taken.
    solve_time_median, solve_time_max, solve_time_total : float
        Seconds, over the solver calls.
    iterations_median : float or None
    iterations_max : int or None
        Over the calls that reported iterations.
    max_primal_residual, max_kkt_residual : float or None
        Of the answers the loop used.
    max_primal_residual_rejected, max_kkt_residual_rejected : float or None
        Of the answers it rejected (and fell back from).
    """

    backend: str
    sequences: int
    statuses: dict[str, int] = field(default_factory=dict)
    fast_path: int = 0
    solver_calls: int = 0
    fallbacks: int = 0
    solve_time_median: float = 0.0
    solve_time_max: float = 0.0
    solve_time_total: float = 0.0
    iterations_median: float | None = None
    iterations_max: int | None = None
    max_primal_residual: float | None = None
    max_kkt_residual: float | None = None
    max_primal_residual_rejected: float | None = None
    max_kkt_residual_rejected: float | None = None

    @classmethod
    def of(cls, backend: str, log: SolverLog) -> SolverSummary:
        """Summarize a run's log.

        Parameters
        ----------
        backend : str
            The backend's name.
        log : SolverLog
            The run's log.

        Returns
        -------
        SolverSummary
            Its counts and timing.
        """
        solved = log.status >= 0
        accepted = solved & ~log.fallback
        rejected = solved & log.fallback
        called = solved & ~log.fast_path
        times = log.solve_time[called]
        iterations = log.iterations[called & (log.iterations >= 0)]
        return cls(
            backend=backend,
            sequences=int(solved.sum()),
            statuses={status.value: int(np.sum(log.status == i)) for i, status in enumerate(STATUSES)},
            fast_path=int(log.fast_path.sum()),
            solver_calls=int(called.sum()),
            fallbacks=int(log.fallback.sum()),
            solve_time_median=float(np.median(times)) if times.size else 0.0,
            solve_time_max=float(np.max(times)) if times.size else 0.0,
            solve_time_total=float(np.sum(times)),
            iterations_median=float(np.median(iterations)) if iterations.size else None,
            iterations_max=int(np.max(iterations)) if iterations.size else None,
            max_primal_residual=_largest(log.primal_residual[accepted]),
            max_kkt_residual=_largest(log.kkt_residual[accepted]),
            max_primal_residual_rejected=_largest(log.primal_residual[rejected]),
            max_kkt_residual_rejected=_largest(log.kkt_residual[rejected]),
        )

    @property
    def failed(self) -> dict[str, int]:
        """The statuses other than ``solved`` that occurred, with their counts."""
        return {status: count for status, count in self.statuses.items() if status != "solved" and count}

    def to_dict(self) -> dict[str, Any]:
        """The summary as a dict.

        Returns
        -------
        dict
            Its fields, in order.
        """
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _largest(values: np.ndarray) -> float | None:
    """The largest finite value, or None when there is none (JSON null)."""
    finite = values[np.isfinite(values)]
    return float(finite.max()) if finite.size else None
