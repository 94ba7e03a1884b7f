"""The PSMC cost (21)-(22) as a QP with input and rate limits (docs/model.md, section 10).

In the stacked sequence ``U = [u(k); ..; u(k+M-1)]`` (``m M`` variables) the cost (22)
is, up to a constant, ``1/2 U' P U + q' U`` with the Hessian ``P = 2 (Psi' Q Psi + R)``
fixed per controller; cpsmc uses ``P = Psi' Q Psi + R`` and ``q = -P U_cf``, where
``U_cf`` is the closed-form sequence (23): the same minimizer, so that with no active
constraint the QP gives the closed form exactly. The limits, per input channel, are

- ``u_min <= u(k+j) <= u_max``, ``j = 0..M-1``;
- ``du_min <= u(k+j) - u(k+j-1) <= du_max``, where for ``j = 0`` the previous input is
  the one applied at the plant at ``k - 1``, which the state packet carries.

Written as ``l <= A U <= u`` with ``A = [I; D]`` (``D`` the first-difference matrix), only
the first block of the rate bounds changes from step to step.

The result vocabulary is :class:`Status` and :class:`QPResult`; residuals are computed
by cpsmc (:meth:`SequenceQP.residuals`) and never taken on a solver's word.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from .._validation import float_array, positive_int
from ..errors import ProblemError

__all__ = ["Status", "InputConstraints", "SequenceQP", "QPResult", "RowBlock"]


class Status(Enum):
    """Outcome of one QP solve. Only ``SOLVED`` counts as success."""

    SOLVED = "solved"
    INACCURATE = "inaccurate"
    INFEASIBLE = "infeasible"
    MAX_ITER = "max_iter"
    ERROR = "error"


def per_input(value: Any, m: int, name: str, default: float) -> np.ndarray:
    """A number or ``m`` numbers as an ``(m,)`` float array (None gives ``default``)."""
    if value is None:
        return np.full(m, default)
    array = float_array(value, name, f"a number or {m} numbers").reshape(-1)
    if array.size == 1:
        array = np.full(m, array[0])
    if array.size != m:
        raise ProblemError(f"{name} has {array.size} entries but there are m = {m} inputs")
    nan = np.flatnonzero(np.isnan(array))
    if nan.size:
        raise ProblemError(f"{name}[{nan[0]}] is NaN; use a finite number, or +-inf for no limit")
    return array


@dataclass(frozen=True, eq=False)
class InputConstraints:
    """Input and rate limits of the actuator, per input channel.

    Parameters
    ----------
    m : int
        Number of inputs.
    u_min, u_max : float or array_like, optional
        Input limits (absent: ``-inf``, ``+inf``).
    du_min, du_max : float or array_like, optional
        Limits of ``u(k) - u(k-1)`` per step (absent: ``-inf``, ``+inf``).

    Raises
    ------
    ProblemError
        For NaN, wrong lengths, ``u_min > u_max``, ``du_min > du_max``, an infinite limit
        of the wrong sign, or a rate range that excludes holding the input
        (``du_min > 0`` or ``du_max < 0``).
    """

    m: int
    u_min: Any = None
    u_max: Any = None
    du_min: Any = None
    du_max: Any = None

    def __post_init__(self) -> None:
        m = positive_int(self.m, "m")
        object.__setattr__(self, "m", m)
        values = {
            "u_min": per_input(self.u_min, m, "u_min", -np.inf),
            "u_max": per_input(self.u_max, m, "u_max", np.inf),
            "du_min": per_input(self.du_min, m, "du_min", -np.inf),
            "du_max": per_input(self.du_max, m, "du_max", np.inf),
        }
        for lower, upper in (("u_min", "u_max"), ("du_min", "du_max")):
            lo, hi = values[lower], values[upper]
            if np.any(lo == np.inf) or np.any(hi == -np.inf):
                raise ProblemError(f"{lower} cannot be +inf and {upper} cannot be -inf")
            bad = np.flatnonzero(lo > hi)
            if bad.size:
                i = bad[0]
                raise ProblemError(
                    f"{lower}[{i}] = {lo[i]:g} > {upper}[{i}] = {hi[i]:g}; each lower limit "
                    "must be <= its upper limit"
                )
        bad = np.flatnonzero((values["du_min"] > 0) | (values["du_max"] < 0))
        if bad.size:
            i = bad[0]
            raise ProblemError(
                f"du_min[{i}] = {values['du_min'][i]:g}, du_max[{i}] = {values['du_max'][i]:g}: "
                "the rate range must contain 0 (an input that is held must be allowed)"
            )
        for name, value in values.items():
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def active(self) -> bool:
        """True if any limit is finite."""
        return bool(np.any(np.isfinite(np.concatenate([self.u_min, self.u_max, self.du_min, self.du_max]))))

    @property
    def has_rate_limits(self) -> bool:
        """True if a rate limit is finite."""
        return bool(np.any(np.isfinite(self.du_min)) or np.any(np.isfinite(self.du_max)))

    def violation(self, U: np.ndarray, u_prev: np.ndarray) -> float:
        """Largest violation of any limit by the ``(M, m)`` sequence ``U`` (0 if none)."""
        steps = np.diff(np.vstack([u_prev, U]), axis=0)
        worst = max(
            float(np.max(self.u_min - U)),
            float(np.max(U - self.u_max)),
            float(np.max(self.du_min - steps)),
            float(np.max(steps - self.du_max)),
        )
        return max(worst, 0.0)

    def feasible(self, u_prev: np.ndarray, M: int) -> bool:
        """Whether any sequence of length ``M`` meets the limits after ``u_prev``.

        The limits are separable per channel and chained in time, so forward
        propagation of the reachable interval decides it exactly.
        """
        lo = hi = np.asarray(u_prev, dtype=float)
        for _ in range(M):
            lo = np.maximum(self.u_min, lo + self.du_min)
            hi = np.minimum(self.u_max, hi + self.du_max)
            if np.any(lo > hi):
                return False
        return True

    def clip_sequence(self, U: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """The naive baseline: clip each entry in turn to the rate limits around the
        previous (clipped) entry, then to the input limits."""
        out = np.empty_like(U)
        previous = np.asarray(u_prev, dtype=float)
        for j in range(U.shape[0]):
            step = np.clip(U[j], previous + self.du_min, previous + self.du_max)
            previous = out[j] = np.clip(step, self.u_min, self.u_max)
        return out

    def saturate(self, u: np.ndarray) -> np.ndarray:
        """The actuator's physical saturation: ``u`` clipped to ``[u_min, u_max]``."""
        return np.clip(u, self.u_min, self.u_max)


@dataclass(slots=True)
class QPResult:
    """One solve of the constrained PSMC problem.

    Attributes
    ----------
    U : numpy.ndarray
        ``(M, m)`` time-major sequence (NaN when the solver returned none).
    status : Status
        Mapped from the solver's own code, then checked: a "solved" answer whose
        residuals exceed the backend's tolerance is ``INACCURATE``.
    backend : str
        Backend name.
    iterations : int or None
        Iterations, where the solver reports them.
    solve_time : float
        Seconds spent in the backend call.
    primal_residual : float
        Largest constraint violation, computed by cpsmc.
    kkt_residual : float
        Stationarity residual with multipliers estimated by cpsmc (NaN if not computed).
    fast_path : bool
        True if the closed-form sequence already met every limit and was returned
        without calling the solver (it is then the QP optimum).
    raw_status : Any
        The solver's own status code or string.
    slack : numpy.ndarray
        ``(n_soft,)`` slacks of the soft bound rows (empty without soft bounds): by how
        much the plan exceeds each softened bound.
    """

    U: np.ndarray
    status: Status
    backend: str
    iterations: int | None = None
    solve_time: float = 0.0
    primal_residual: float = np.nan
    kkt_residual: float = np.nan
    fast_path: bool = False
    raw_status: Any = None
    slack: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def success(self) -> bool:
        """``status is Status.SOLVED``."""
        return self.status is Status.SOLVED


@dataclass(frozen=True, eq=False)
class RowBlock:
    """Rows ``lower + L x <= G U <= upper + K x`` of the QP, affine in the state ``x``.

    Built by the constraint objects of :mod:`cpsmc.qp.constraints` from the prediction
    ``X = Phi_x x + Psi_x U``; ``-inf`` / ``inf`` bounds mean a side is absent.

    Attributes
    ----------
    G : numpy.ndarray
        ``(r, m M)``.
    lower, upper : numpy.ndarray
        ``(r,)`` constant parts of the bounds.
    lower_x, upper_x : numpy.ndarray
        ``(r, n)`` their dependence on the state the controller holds.
    soft : bool
        Each row gets a slack ``e_r >= 0``: ``lower - e_r <= G U <= upper + e_r``.
    """

    G: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    lower_x: np.ndarray
    upper_x: np.ndarray
    soft: bool = False

    @property
    def size(self) -> int:
        return int(self.G.shape[0])


@dataclass(frozen=True, eq=False)
class SequenceQP:
    """The QP data fixed per controller: Hessian, constraint matrix, fixed bounds.

    Variables ``z = [U; e]``: the stacked sequence (``m M``) and one slack per soft row
    (``n_soft``). The cost is cost (22) itself plus the soft penalties, halved (the same
    minimizer): ``1/2 z' P z + q' z`` with ``P = blockdiag(H, soft_l2 I)`` and ``q =
    [-H U_cf; soft_l1 / 2]``, ``H = Psi' Q Psi + R``; without soft rows it is the QP of
    input and rate limits alone.

    Parameters
    ----------
    hessian : numpy.ndarray
        ``Psi' Q Psi + R`` (``(mM, mM)``, positive definite: :class:`~cpsmc.model.law.PSMCLaw`
        checks it).
    constraints : InputConstraints
    M : int
        Control horizon.
    rows : tuple of RowBlock
        Bounds on the prediction (state, output, general linear), hard or soft.
    soft_l1, soft_l2 : float
        Weights of ``sum(e)`` and ``e' e`` in the cost.
    state_prediction : tuple of numpy.ndarray, optional
        ``(Phi_x, Psi_x)`` of the law, for backends that state constraints of their own
        on the predicted states (the CasADi hook).

    Attributes
    ----------
    P : numpy.ndarray
        ``(n_z, n_z)`` Hessian.
    A : numpy.ndarray
        ``(n_rows, n_z)``: ``[I; D 0; G_hard 0; G_soft -I (upper sides); G_soft I (lower
        sides)]``. The first ``n_z`` rows are the simple bounds of every variable (the
        input limits, and ``e >= 0``); rows ``n_z .. n_z+m-1`` are ``u(k) - u_prev``.
    state_rows : numpy.ndarray
        Indices of the rows of ``A`` whose bounds move with the state ``x(k)``.
    state_lower, state_upper : numpy.ndarray
        ``(len(state_rows), n)``: at state ``x`` the bounds of those rows are shifted by
        ``state_lower @ x`` and ``state_upper @ x`` (:meth:`bounds`; the embedded code
        generator writes the same matrices).
    """

    hessian: np.ndarray
    constraints: InputConstraints
    M: int
    rows: tuple[RowBlock, ...] = ()
    soft_l1: float = 0.0
    soft_l2: float = 0.0
    state_prediction: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    P: np.ndarray = field(init=False, repr=False)
    A: np.ndarray = field(init=False, repr=False)
    n_soft: int = field(init=False)
    _lower: np.ndarray = field(init=False, repr=False)
    _upper: np.ndarray = field(init=False, repr=False)
    state_rows: np.ndarray = field(init=False, repr=False)
    state_lower: np.ndarray = field(init=False, repr=False)
    state_upper: np.ndarray = field(init=False, repr=False)
    _hard_rows: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        c, M = self.constraints, self.M
        m = c.m
        n_u = m * M
        if self.hessian.shape != (n_u, n_u):
            raise ProblemError(f"hessian has shape {self.hessian.shape} but must be ({n_u}, {n_u})")
        rows = tuple(self.rows)
        soft = [b for b in rows if b.soft]
        n_soft = sum(b.size for b in soft)
        n_z = n_u + n_soft
        n_x = rows[0].lower_x.shape[1] if rows else 0
        D = np.eye(n_u) - np.eye(n_u, k=-m)
        blocks = [np.eye(n_z), np.hstack([D, np.zeros((n_u, n_soft))])]
        lower = [np.tile(c.u_min, M), np.zeros(n_soft), np.tile(c.du_min, M)]
        upper = [np.tile(c.u_max, M), np.full(n_soft, np.inf), np.tile(c.du_max, M)]
        lower_x: list[np.ndarray] = []
        upper_x: list[np.ndarray] = []
        hard_rows: list[np.ndarray] = []
        start = 2 * n_u + n_soft
        for b in rows:
            if not b.soft:
                blocks.append(np.hstack([b.G, np.zeros((b.size, n_soft))]))
                lower.append(b.lower)
                upper.append(b.upper)
                lower_x.append(b.lower_x)
                upper_x.append(b.upper_x)
                hard_rows.append(np.arange(start, start + b.size))
                start += b.size
        offset = 0
        for b in soft:  # upper sides: G U - e <= upper; lower sides: G U + e >= lower
            E = np.zeros((b.size, n_soft))
            E[:, offset : offset + b.size] = np.eye(b.size)
            blocks += [np.hstack([b.G, -E]), np.hstack([b.G, E])]
            infinite = np.full(b.size, np.inf)
            lower += [-infinite, b.lower]
            upper += [b.upper, infinite]
            zero = np.zeros_like(b.lower_x)
            lower_x += [zero, b.lower_x]
            upper_x += [b.upper_x, zero]
            offset += b.size
        A = np.vstack(blocks)
        P = np.zeros((n_z, n_z))
        P[:n_u, :n_u] = self.hessian
        P[n_u:, n_u:] = self.soft_l2 * np.eye(n_soft)
        x_rows = np.arange(2 * n_u + n_soft, A.shape[0])
        values = {
            "P": P,
            "A": A,
            "_lower": np.concatenate(lower),
            "_upper": np.concatenate(upper),
            "state_rows": x_rows,
            "state_lower": np.vstack(lower_x) if lower_x else np.zeros((0, n_x)),
            "state_upper": np.vstack(upper_x) if upper_x else np.zeros((0, n_x)),
            "_hard_rows": np.concatenate(hard_rows) if hard_rows else np.zeros(0, dtype=int),
        }
        for name, value in values.items():
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "rows", rows)
        object.__setattr__(self, "n_soft", n_soft)

    @property
    def m(self) -> int:
        return self.constraints.m

    @property
    def n_inputs(self) -> int:
        """``m M``: the sequence's part of the variables."""
        return self.m * self.M

    @property
    def n_variables(self) -> int:
        """``m M + n_soft``."""
        return self.m * self.M + self.n_soft

    @property
    def state_dimension(self) -> int:
        """``n``, the size of the state the bounds depend on (0 if none does)."""
        if self.state_prediction is not None:
            return int(self.state_prediction[0].shape[1])
        return int(self.state_lower.shape[1])

    @property
    def has_state_rows(self) -> bool:
        """True when some bound depends on the state (so ``bounds`` needs ``x``)."""
        return self.state_rows.size > 0

    def bounds(self, u_prev: np.ndarray, x: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(l, u)`` of ``l <= A z <= u`` for this step's previous input and state
        (``x = 0`` when omitted: the pattern of finite bounds is the same for any ``x``)."""
        n_z, m = self.n_variables, self.m
        lower, upper = self._lower.copy(), self._upper.copy()
        lower[n_z : n_z + m] += u_prev
        upper[n_z : n_z + m] += u_prev
        if x is not None and self.state_rows.size:
            # -inf + finite stays -inf: an absent side stays absent
            lower[self.state_rows] += self.state_lower @ x
            upper[self.state_rows] += self.state_upper @ x
        return lower, upper

    def linear_term(self, U_closed_form: np.ndarray) -> np.ndarray:
        """``q = [-H U_cf; soft_l1 / 2]``: the linear term whose unconstrained minimizer in
        ``U`` is ``U_cf`` (the soft part prices each unit of slack)."""
        q_u = -(self.hessian @ U_closed_form.reshape(-1)[: self.n_inputs])
        if not self.n_soft:
            return q_u
        return np.concatenate([q_u, np.full(self.n_soft, 0.5 * self.soft_l1)])

    def lift(self, U: np.ndarray) -> np.ndarray:
        """``z = [U; 0]``: a sequence with every slack zero."""
        flat = np.asarray(U, dtype=float).reshape(-1)
        return flat if not self.n_soft else np.concatenate([flat, np.zeros(self.n_soft)])

    def feasible(self, u_prev: np.ndarray, x: np.ndarray | None = None) -> bool:
        """Whether any sequence meets the hard limits and hard bounds (soft rows always
        can, with slack). Input and rate limits alone are decided exactly by interval
        propagation; with hard bounds on the prediction, by a linear program (HiGHS)."""
        if not self.constraints.feasible(u_prev, self.M):
            return False
        if not self._hard_rows.size:
            return True
        import scipy.optimize

        lower, upper = self.bounds(u_prev, x)
        n_u = self.n_inputs
        rows = np.concatenate([np.arange(self.n_variables, self.n_variables + n_u), self._hard_rows])
        G = self.A[rows, :n_u]
        lo, hi = lower[rows], upper[rows]
        A_ub = np.vstack([G[np.isfinite(hi)], -G[np.isfinite(lo)]])
        b_ub = np.concatenate([hi[np.isfinite(hi)], -lo[np.isfinite(lo)]])
        box = [
            (None if not np.isfinite(a) else a, None if not np.isfinite(b) else b)
            for a, b in zip(lower[:n_u], upper[:n_u], strict=True)
        ]
        # feasibility within a hair: a bound met to 1e-9 counts (as the residual check)
        result = scipy.optimize.linprog(
            np.zeros(n_u), A_ub=A_ub, b_ub=b_ub + 1e-9, bounds=box, method="highs"
        )
        return bool(result.status == 0)

    def residuals(
        self,
        U: np.ndarray,
        q: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        kkt: bool = True,
        active: float = 1e-7,
    ) -> tuple[float, float]:
        """``(primal, kkt)`` residuals of a candidate ``U``, computed independently.

        ``primal`` is the largest violation of ``l <= A U <= u``. ``kkt`` is
        ``||P U + q + A' y||_inf / max(1, ||q||_inf)`` with nonnegative multipliers ``y``
        of the constraints active at ``U`` (within ``active`` relative), estimated by
        nonnegative least squares: a non-optimal ``U`` has a large residual whatever the
        solver said. NaN for a non-finite ``U``.
        """
        x = np.asarray(U, dtype=float).reshape(-1)
        if not math.isfinite(x.sum()):
            return np.nan, np.nan
        Ax = self.A @ x
        # with x finite, lower - Ax and Ax - upper are finite or -inf: no NaN
        primal = max(float(np.maximum(lower - Ax, Ax - upper).max()), 0.0)
        if not kkt:
            return primal, np.nan
        gradient = self.P @ x + q
        scale = max(1.0, float(np.max(np.abs(q))))
        tol = active * np.maximum(1.0, np.abs(Ax))
        at_upper = np.isfinite(upper) & (Ax >= upper - tol)
        at_lower = np.isfinite(lower) & (Ax <= lower + tol)
        columns = np.vstack([self.A[at_upper], -self.A[at_lower]]).T
        if columns.shape[1] == 0:
            return primal, float(np.max(np.abs(gradient))) / scale
        import scipy.optimize  # only here: it costs a quarter of a second to import

        # min ||columns y + gradient|| over y >= 0
        y, _ = scipy.optimize.nnls(columns, -gradient)
        return primal, float(np.max(np.abs(columns @ y + gradient))) / scale
