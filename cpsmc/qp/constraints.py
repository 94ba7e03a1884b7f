"""The constraint layer of the constrained PSMC: bounds on the predicted states and
outputs and general linear constraints on the stacked prediction, each hard or soft,
composed with the input and rate limits into one QP.

The controller predicts, from the state ``x(k)`` it holds (the model's prediction,
without the error-feedback correction),

    x(k+j|k) = A^j x(k) + sum_{i=0}^{min(j,M)-1} A^(j-1-i) B u(k+i),   j = 1..N,

stacked as ``X = Phi_x x + Psi_x U`` (:class:`~cpsmc.model.prediction.PredictionModel`). Each
constraint below turns into rows ``lower + L x <= G U <= upper + K x``
(:class:`~cpsmc.qp.RowBlock`); :class:`ConstraintSet` holds them with the input and rate
limits, and :class:`~cpsmc.qp.SequenceQP` assembles the QP once per controller (only the
``x``- and ``u_prev``-dependent vectors change per step).

Soft rows: each finite bound row ``r`` gets a slack ``e_r >= 0`` shared by its two sides
(at most one side can be violated), ``x(k+j|k) <= x_max + e_r``, ``x(k+j|k) >= x_min -
e_r``, and the cost becomes ``J + soft_l1 sum(e) + soft_l2 e'e`` with ``J`` cost (22)
itself. Input and rate limits are always hard (they are the actuator's).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._records import Record
from .._validation import as_matrix, check_finite, float_array
from ..errors import ProblemError
from ..model.prediction import PredictionModel
from .problem import InputConstraints, RowBlock

__all__ = [
    "StateBox",
    "OutputBox",
    "LinearConstraint",
    "ConstraintSet",
    "PredictionConstraint",
    "BoundViolation",
    "bound_violations",
]


def _bound_vector(value: Any, name: str) -> np.ndarray | None:
    """A bound as a float vector (``-inf``/``inf`` entries allowed, NaN refused), or None."""
    if value is None:
        return None
    array = float_array(value, name, "a number or a list of numbers").reshape(-1)
    if array.size == 0:
        raise ProblemError(f"{name} is empty; give a number, or one per entry", parameter=name)
    nan = np.flatnonzero(np.isnan(array))
    if nan.size:
        raise ProblemError(f"{name}[{nan[0]}] is NaN; use a number, or -inf/inf for no bound")
    return array


def _pair(
    lower: Any, upper: Any, lower_name: str, upper_name: str
) -> tuple[np.ndarray | None, np.ndarray | None]:
    lo = _bound_vector(lower, lower_name)
    hi = _bound_vector(upper, upper_name)
    if lo is None and hi is None:
        raise ProblemError(f"give {lower_name} or {upper_name} (or both)")
    if lo is not None and hi is not None:
        if lo.size != hi.size:
            raise ProblemError(f"{lower_name} has {lo.size} entries but {upper_name} has {hi.size}")
        bad = np.flatnonzero(lo > hi)
        if bad.size:
            i = bad[0]
            raise ProblemError(
                f"{lower_name}[{i}] = {lo[i]:g} > {upper_name}[{i}] = {hi[i]:g}; each lower "
                "bound must be <= its upper bound"
            )
    for name, value, wrong in ((lower_name, lo, np.inf), (upper_name, hi, -np.inf)):
        if value is not None and np.any(value == wrong):
            raise ProblemError(f"{name} cannot hold {wrong}: that bound could never be met")
    return lo, hi


def _expand(value: np.ndarray | None, size: int, name: str, default: float) -> np.ndarray:
    if value is None:
        return np.full(size, default)
    if value.size == 1:
        return np.full(size, value[0])
    if value.size != size:
        raise ProblemError(f"{name} has {value.size} entries but must have 1 or {size}")
    return value


class PredictionConstraint:
    """A constraint on the prediction ``X = Phi_x x + Psi_x U`` (base of the classes
    below): :meth:`rows` turns it into QP rows for one prediction model."""

    soft: bool = False

    def rows(self, model: PredictionModel) -> RowBlock:  # pragma: no cover - abstract
        raise NotImplementedError

    def bounds_on(self, n_states: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]] | None:
        """``(C, lower, upper, names)`` of a box on ``C x`` for measuring realized
        violations, or None for a constraint that is not a box."""
        return None


def _box_rows(
    model: PredictionModel, C: np.ndarray, lower: np.ndarray, upper: np.ndarray, soft: bool
) -> RowBlock:
    """Rows ``lower <= C x(k+j|k) <= upper`` for ``j = 1..N``, one per finite component."""
    n, N = model.plant.n_states, model.N
    G, lo, hi, lo_x, hi_x = [], [], [], [], []
    for j in range(N):
        Cj_Psi = C @ model.Psi_x[j * n : (j + 1) * n]
        Cj_Phi = C @ model.Phi_x[j * n : (j + 1) * n]
        for i in range(C.shape[0]):
            if not (np.isfinite(lower[i]) or np.isfinite(upper[i])):
                continue
            G.append(Cj_Psi[i])
            lo.append(lower[i])
            hi.append(upper[i])
            lo_x.append(-Cj_Phi[i])
            hi_x.append(-Cj_Phi[i])
    m_u = model.m * model.M
    return RowBlock(
        np.array(G).reshape(-1, m_u),
        np.array(lo),
        np.array(hi),
        np.array(lo_x).reshape(-1, n),
        np.array(hi_x).reshape(-1, n),
        soft,
    )


@dataclass(frozen=True, eq=False)
class StateBox(PredictionConstraint):
    """``x_min <= x(k+j|k) <= x_max`` for every ``j = 1..N``, per component.

    Parameters
    ----------
    x_min, x_max : float or array_like, optional
        One bound for every state or one per state; ``-inf`` / ``inf`` entries mean
        unbounded.
    soft : bool
        Soften every finite row (one slack each).
    """

    x_min: Any = None
    x_max: Any = None
    soft: bool = False

    def __post_init__(self) -> None:
        lo, hi = _pair(self.x_min, self.x_max, "x_min", "x_max")
        object.__setattr__(self, "x_min", lo)
        object.__setattr__(self, "x_max", hi)
        _check_soft_flag(self.soft)

    def limits(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(x_min, x_max)`` as ``(n,)`` vectors (infinite where a side is unbounded)."""
        lo = _expand(self.x_min, n, "x_min", -np.inf)
        hi = _expand(self.x_max, n, "x_max", np.inf)
        return lo, hi

    def rows(self, model: PredictionModel) -> RowBlock:
        n = model.plant.n_states
        lo, hi = self.limits(n)
        return _box_rows(model, np.eye(n), lo, hi, self.soft)

    def bounds_on(self, n_states: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
        lo, hi = self.limits(n_states)
        return np.eye(n_states), lo, hi, [f"x[{i + 1}]" for i in range(n_states)]


@dataclass(frozen=True, eq=False)
class OutputBox(PredictionConstraint):
    """``y_min <= C_y x(k+j|k) <= y_max`` for every ``j = 1..N``.

    Parameters
    ----------
    C : array_like
        ``(p, n)`` output matrix (``y_C`` in a scenario).
    y_min, y_max : float or array_like, optional
        One bound for every output or one per output.
    soft : bool
    """

    C: Any = None
    y_min: Any = None
    y_max: Any = None
    soft: bool = False

    def __post_init__(self) -> None:
        if self.C is None:
            raise ProblemError("y_C (the output matrix) is required with y_min or y_max")
        C = as_matrix(self.C, "y_C")
        if C.size == 0:
            raise ProblemError(f"y_C has shape {C.shape}; give at least one output row", parameter="y_C")
        lo, hi = _pair(self.y_min, self.y_max, "y_min", "y_max")
        p = C.shape[0]
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "y_min", _expand(lo, p, "y_min", -np.inf))
        object.__setattr__(self, "y_max", _expand(hi, p, "y_max", np.inf))
        _check_soft_flag(self.soft)

    def _check(self, n: int) -> None:
        if self.C.shape[1] != n:
            raise ProblemError(f"y_C has shape {self.C.shape} but must be (p, n) with n = {n} states")

    def rows(self, model: PredictionModel) -> RowBlock:
        self._check(model.plant.n_states)
        return _box_rows(model, self.C, self.y_min, self.y_max, self.soft)

    def bounds_on(self, n_states: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
        self._check(n_states)
        return self.C, self.y_min, self.y_max, [f"y[{i + 1}]" for i in range(self.C.shape[0])]


@dataclass(frozen=True, eq=False)
class LinearConstraint(PredictionConstraint):
    """``G_x X + G_u U <= h + F x(k)`` on the stacked prediction.

    ``X`` is ``(n N,)`` (block ``j`` is ``x(k+j+1|k)``), ``U`` is ``(m M,)`` (block ``j``
    is ``u(k+j)``), ``x(k)`` the state the controller holds. In ``U`` these are the rows
    ``(G_x Psi_x + G_u) U <= h + (F - G_x Phi_x) x``.

    Parameters
    ----------
    h : array_like
        ``(r,)`` right-hand side.
    G_x : array_like, optional
        ``(r, n N)``; zero when omitted.
    G_u : array_like, optional
        ``(r, m M)``; zero when omitted.
    F : array_like, optional
        ``(r, n)``; zero when omitted.
    soft : bool
    name : str
        Label of the rows in reports.
    """

    h: Any = None
    G_x: Any = None
    G_u: Any = None
    F: Any = None
    soft: bool = False
    name: str = "linear"

    def __post_init__(self) -> None:
        if self.h is None:
            raise ProblemError("LinearConstraint needs h (the right-hand side)")
        h = float_array(self.h, "h", "a vector of numbers").reshape(-1)
        check_finite(h, "h")
        object.__setattr__(self, "h", h)
        if self.G_x is None and self.G_u is None:
            raise ProblemError("LinearConstraint needs G_x or G_u (or both)")
        for key in ("G_x", "G_u", "F"):
            value = getattr(self, key)
            if value is not None:
                matrix = as_matrix(value, key)
                if matrix.shape[0] != h.size:
                    raise ProblemError(f"{key} has {matrix.shape[0]} rows but h has {h.size} entries")
                object.__setattr__(self, key, matrix)
        _check_soft_flag(self.soft)

    def rows(self, model: PredictionModel) -> RowBlock:
        n, N, m_u = model.plant.n_states, model.N, model.m * model.M
        r = self.h.size
        G = np.zeros((r, m_u))
        K = np.zeros((r, n))
        for key, shape in (("G_x", (r, n * N)), ("G_u", (r, m_u)), ("F", (r, n))):
            value = getattr(self, key)
            if value is not None and value.shape != shape:
                raise ProblemError(
                    f"{key} has shape {value.shape} but must be {shape} here (n = {n}, N = {N}, m M = {m_u})"
                )
        if self.G_x is not None:
            G += self.G_x @ model.Psi_x
            K -= self.G_x @ model.Phi_x
        if self.G_u is not None:
            G += self.G_u
        if self.F is not None:
            K += self.F
        return RowBlock(G, np.full(r, -np.inf), self.h.copy(), np.zeros((r, n)), K, self.soft)


def _check_soft_flag(value: Any) -> None:
    if not isinstance(value, bool):
        raise ProblemError(f"soft must be true or false; got {value!r}")


@dataclass(frozen=True, eq=False)
class ConstraintSet(InputConstraints):
    """Input and rate limits (hard, the actuator's) with constraints on the prediction.

    Everything that takes :class:`~cpsmc.qp.InputConstraints` takes a ConstraintSet (the
    actuator saturates at its input limits); the constrained law adds its ``bounds`` to
    the QP.

    Parameters
    ----------
    m : int
    u_min, u_max, du_min, du_max : optional
        As in :class:`~cpsmc.qp.InputConstraints`.
    bounds : sequence of StateBox, OutputBox or LinearConstraint
    soft_l1, soft_l2 : float
        Weights of the slacks of the soft rows in the cost, ``>= 0``; with soft rows at
        least one must be positive (``soft_l2 > 0`` keeps the QP strictly convex).

    Examples
    --------
    >>> limits = ConstraintSet(2, -40, 40, -20, 20, bounds=[StateBox(x_max=[np.inf, np.inf, 4.0], soft=True)],
    ...                        soft_l1=100.0, soft_l2=1000.0)
    >>> limits.has_soft
    True
    """

    bounds: Sequence[PredictionConstraint] = field(default=())
    soft_l1: float = 0.0
    soft_l2: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if (
            self.bounds is None
            or isinstance(self.bounds, (str, bytes))
            or not hasattr(self.bounds, "__iter__")
        ):
            raise ProblemError(
                f"bounds must be a sequence of StateBox, OutputBox or LinearConstraint (() for none); "
                f"got {self.bounds!r}",
                parameter="bounds",
            )
        bounds = tuple(self.bounds)
        for i, bound in enumerate(bounds):
            if not isinstance(bound, PredictionConstraint):
                raise ProblemError(
                    f"bounds[{i}] is a {type(bound).__name__}; give StateBox, OutputBox or "
                    "LinearConstraint objects"
                )
        object.__setattr__(self, "bounds", bounds)
        for name in ("soft_l1", "soft_l2"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float, np.integer, np.floating))
                or not np.isfinite(value)
                or value < 0
            ):
                raise ProblemError(f"{name} = {value!r} but must be a finite number >= 0")
            object.__setattr__(self, name, float(value))
        if self.has_soft and self.soft_l1 == 0 and self.soft_l2 == 0:
            raise ProblemError(
                "soft bounds need soft_l1 > 0 or soft_l2 > 0 (e.g. soft_l1 = 100, soft_l2 = 1000); "
                "with both 0 a softened bound costs nothing and constrains nothing"
            )

    @property
    def has_soft(self) -> bool:
        """True if some bound is soft."""
        return any(b.soft for b in self.bounds)

    def rows(self, model: PredictionModel) -> tuple[RowBlock, ...]:
        """The QP rows of every bound for one prediction model."""
        return tuple(block for block in (b.rows(model) for b in self.bounds) if block.size)


@dataclass(frozen=True)
class BoundViolation(Record):
    """How often and by how much a run left one bound.

    Parameters
    ----------
    steps : int
        Steps ``k >= 1`` whose state broke the bound.
    max : float
        The largest excess (0 when it was never broken).
    """

    steps: int
    max: float

    def to_dict(self) -> dict[str, float]:
        """``{"steps": .., "max": ..}`` for JSON.

        Returns
        -------
        dict
            The two fields.
        """
        return {"steps": self.steps, "max": self.max}


def bound_violations(
    x: np.ndarray, constraints: InputConstraints | None, tolerance: float = 1e-9
) -> dict[str, BoundViolation]:
    """How often and by how much the realized states ``x(1) .. x(steps)`` left each box
    bound (states and outputs; the predicted bound is on ``j >= 1``, so ``x(0)`` is not
    counted).

    Under delay the applied input comes from an older prediction, so a hard bound on
    the prediction can be exceeded in the loop: this measures it.

    Parameters
    ----------
    x : numpy.ndarray
        ``(steps + 1, n)`` realized states.
    constraints : InputConstraints or ConstraintSet or None
        The controller's constraints; only a :class:`ConstraintSet`'s boxes count.
    tolerance : float
        Relative slack below which an excess is not counted.

    Returns
    -------
    dict
        ``{"x_max[3]": BoundViolation(steps=12, max=0.41), ..}``, one entry per finite
        bound; empty without boxes.
    """
    if not isinstance(constraints, ConstraintSet):
        return {}
    x = np.asarray(x, dtype=float)
    states = x[1:]
    finite = np.all(np.isfinite(states), axis=1)
    states = states[finite]
    out: dict[str, BoundViolation] = {}
    for bound in constraints.bounds:
        box = bound.bounds_on(x.shape[1])
        if box is None:
            continue
        C, lower, upper, names = box
        values = states @ C.T
        for i, name in enumerate(names):
            base, index = name.split("[")
            for side, limit, excess in (
                ("min", lower[i], lower[i] - values[:, i]),
                ("max", upper[i], values[:, i] - upper[i]),
            ):
                if not np.isfinite(limit):
                    continue
                over = excess > tolerance * max(1.0, abs(limit))
                out[f"{base}_{side}[{index}"] = BoundViolation(
                    int(over.sum()), float(excess[over].max()) if over.any() else 0.0
                )
    return out
