"""Reaching laws (11)-(14) and the reference trajectory (15).

Both laws act on the sliding vector ``s in R^m``:

- classic (Gao 1995), paper (11): ``s+ = (1 - qT) s - eps T sgn(s)``, componentwise;
  its quasi-sliding band is ``eps T / (2 - qT)`` (equal-amplitude chattering);
- chattering-free vector law, paper (12)-(14), with ``eta = eps T / (1 - qT)``: the
  classic step while ``||s||_inf > eta``, else ``s+_i = -eps T |s_i|^2 / eta sgn(s_i)``.
  The switch looks at the infinity norm of the whole vector (``<= eta`` takes the
  inner branch); ``sgn(0) = 0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from .._validation import positive_float
from ..errors import ProblemError

__all__ = [
    "ReachingLaw",
    "ClassicReachingLaw",
    "ChatteringFreeReachingLaw",
    "ReachingRecursion",
    "ReachingLawName",
    "make_reaching_law",
    "reaching_step_bound",
    "REACHING_LAWS",
]


@dataclass(frozen=True)
class ReachingLaw:
    """Common parameters and checks of the reaching laws.

    Parameters
    ----------
    q : float
        Exponential rate, ``q > 0`` with ``0 < 1 - qT < 1``.
    eps : float
        Switching gain, ``eps > 0``.
    T : float
        Sampling time in seconds.
    """

    q: float
    eps: float
    T: float
    name: ClassVar[str] = ""

    def __post_init__(self) -> None:
        q = positive_float(self.q, "q")
        eps = positive_float(self.eps, "eps")
        T = positive_float(self.T, "T")
        if not 0 < 1 - q * T < 1:
            raise ProblemError(
                f"1 - q T = {1 - q * T:g} with q = {q:g}, T = {T:g}; the reaching law needs "
                f"0 < 1 - q T < 1, i.e. 0 < q < 1/T = {1 / T:g}"
            )
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "eps", eps)
        object.__setattr__(self, "T", T)

    @property
    def decay(self) -> float:
        """The factor ``1 - qT``."""
        return 1.0 - self.q * self.T

    @property
    def eta(self) -> float:
        """Half-width of the band of paper (39), ``eta = eps T / (1 - qT)``."""
        return self.eps * self.T / self.decay

    @property
    def classic_band(self) -> float:
        """Equal-amplitude chattering band of the classic law, ``eps T / (2 - qT)``."""
        return self.eps * self.T / (2.0 - self.q * self.T)

    def step(self, s: np.ndarray) -> np.ndarray:
        """One step of the law: ``s(k+1)`` from ``s(k)``.

        A law of your own overrides this method (and may override :meth:`recursion`,
        which the C generator and the analysis read).

        Parameters
        ----------
        s : numpy.ndarray
            ``(m,)`` sliding vector ``s(k)``.

        Returns
        -------
        numpy.ndarray
            ``(m,)`` the next ``s(k+1)``.
        """
        raise NotImplementedError(f"{type(self).__name__} does not define step(s)")

    def recursion(self) -> ReachingRecursion | None:
        """The law as the piecewise recursion every engine can run, or None.

        The closed-form step and the batched engine run any law (through :meth:`step`
        when this is None); the generated C and the mean-square analysis need this
        description and refuse a law without one.

        Returns
        -------
        ReachingRecursion or None
            The built-in laws return theirs; the base class returns None.
        """
        return None

    def reference(self, s0: np.ndarray, horizon: int) -> np.ndarray:
        """Reference trajectory (15): ``s_r(k+1) .. s_r(k+N)`` from ``s_r(k) = s0``.

        Parameters
        ----------
        s0 : numpy.ndarray
            ``(m,)`` current sliding vector ``s(k) = C x(k)``.
        horizon : int
            Prediction horizon ``N``.

        Returns
        -------
        numpy.ndarray
            ``(N, m)`` time-major reference; row ``p - 1`` is ``s_r(k + p)``.
        """
        s = np.asarray(s0, dtype=float).reshape(-1)
        return self.reference_stacked(s, horizon).reshape(horizon, s.size)

    def reference_stacked(self, s0: np.ndarray, horizon: int) -> np.ndarray:
        """:meth:`reference` stacked as ``S_r(k+1)``, ``(N m,)``, the form law (23) uses.

        Parameters
        ----------
        s0 : numpy.ndarray
            ``(m,)`` current sliding vector.
        horizon : int
            Prediction horizon ``N``.

        Returns
        -------
        numpy.ndarray
            ``(N m,)`` stacked reference.
        """
        return np.array(self.reference_values(np.asarray(s0, dtype=float).reshape(-1).tolist(), horizon))

    def reference_values(self, s0: list[float], horizon: int) -> list[float]:
        """:meth:`reference_stacked` as a list of Python floats: what law (23) calls per step.

        Parameters
        ----------
        s0 : list of float
            ``(m,)`` current sliding vector.
        horizon : int
            Prediction horizon ``N``.

        Returns
        -------
        list of float
            ``N m`` values, ``s_r(k+1)`` first.

        Notes
        -----
        With a :meth:`recursion` the loop runs on Python floats with the constants bound
        once: for the few components of ``s`` that is several times faster than ``N``
        rounds of small numpy calls, and it gives the same numbers as :meth:`step` bit for
        bit (the same operations in the same order; tested). Without one, ``N`` calls of
        :meth:`step`.
        """
        description = self.recursion()
        if description is not None:
            return description.values(s0, horizon)
        s = np.array(s0, dtype=float)
        out: list[float] = []
        for _ in range(horizon):
            s = np.asarray(self.step(s), dtype=float)
            out += s.tolist()
        return out

    def reference_batch(self, S: np.ndarray, horizon: int) -> np.ndarray:
        """The reference of many runs at once: row ``r`` is ``reference_stacked(S[r])``.

        Parameters
        ----------
        S : numpy.ndarray
            ``(R, m)`` sliding vectors, one run per row.
        horizon : int
            Prediction horizon ``N``.

        Returns
        -------
        numpy.ndarray
            ``(R, N m)``, equal to the per-run reference bit for bit (vectorized over the
            runs with a :meth:`recursion`, row by row without one).
        """
        S = np.asarray(S, dtype=float)
        description = self.recursion()
        if description is not None:
            return description.batch(S, horizon)
        out = np.empty((S.shape[0], horizon * S.shape[1]))
        for r in range(S.shape[0]):
            out[r] = self.reference_values(S[r].tolist(), horizon)
        return out


@dataclass(frozen=True)
class ReachingRecursion:
    """A reaching law as a piecewise recursion, the form the engines share.

    Outside the band (``||s||_inf > band``, or everywhere when ``band`` is None):
    ``s+ = decay s - switching sgn(s)``; inside: ``s+_i = inner |s_i| s_i``. Once inside,
    the recursion never leaves (Theorem 1), so the inner branch is kept from then on.

    Parameters
    ----------
    decay : float
        ``1 - qT``.
    switching : float
        ``eps T``.
    band : float or None
        ``eta = eps T / (1 - qT)`` of the chattering-free law (12)-(14); None for the
        classic law (11), which has no inner branch.
    inner : float
        ``-eps T / eta``, the factor of ``|s_i| s_i`` in (14) (unused without a band).

    Notes
    -----
    Near ``s = 0`` the inner branch is quadratic, so a law with a band has a zero
    linearization at the origin: the analysis of the loop inside the layer reads that.
    """

    decay: float
    switching: float
    band: float | None
    inner: float = 0.0

    def values(self, s: list[float], horizon: int) -> list[float]:
        """``N`` steps from ``s`` as a flat list (see :meth:`ReachingLaw.reference_values`).

        Parameters
        ----------
        s : list of float
            ``(m,)`` start.
        horizon : int
            Number of steps ``N``.

        Returns
        -------
        list of float
            ``N m`` values.
        """
        decay, gain, band, inner = self.decay, self.switching, self.band, self.inner
        out: list[float] = []
        if band is None:  # the classic law: one branch
            for _ in range(horizon):
                s = [decay * v - (gain if v > 0 else -gain if v < 0 else 0.0 * v) for v in s]
                out += s
            return out
        if len(s) == 2:  # two inputs (the paper's example): unrolled, same operations
            return _recursion_2(s[0], s[1], horizon, decay, gain, band, inner)
        outside = True
        for _ in range(horizon):
            # once inside the band the law never leaves it (Theorem 1): stop testing
            if outside and max(map(abs, s)) > band:
                s = [decay * v - (gain if v > 0 else -gain if v < 0 else 0.0 * v) for v in s]
            else:
                outside = False
                s = [inner * abs(v) * v for v in s]
            out += s
        return out

    def batch(self, S: np.ndarray, horizon: int) -> np.ndarray:
        """:meth:`values` of every row of ``S`` at once, each run on its own branch.

        Parameters
        ----------
        S : numpy.ndarray
            ``(R, m)`` starts.
        horizon : int
            Number of steps ``N``.

        Returns
        -------
        numpy.ndarray
            ``(R, N m)``, equal to :meth:`values` row by row bit for bit.
        """
        decay, gain, band, inner = self.decay, self.switching, self.band, self.inner
        steps: list[np.ndarray] = []
        # gain * sign(v) is the per-run "gain if v > 0 else -gain if v < 0 else 0.0 * v",
        # signed zeros and NaN included
        if band is None:
            for _ in range(horizon):
                S = decay * S - gain * np.sign(S)
                steps.append(S)
            return np.concatenate(steps, axis=1)  # (R, N m): the steps side by side
        outside = np.ones(S.shape[0], dtype=bool)
        p = 0
        while p < horizon:
            magnitude = np.abs(S)
            # ||s||_inf per run, column by column (a reduction over axis 1 is slow for few columns)
            widest = magnitude[:, 0]
            for i in range(1, S.shape[1]):
                widest = np.maximum(widest, magnitude[:, i])
            outside &= widest > band
            if not outside.any():  # every run inside the band: it never leaves (Theorem 1)
                break
            if outside.all():
                S = decay * S - gain * np.sign(S)
            else:
                S = np.where(outside[:, None], decay * S - gain * np.sign(S), inner * magnitude * S)
            steps.append(S)
            p += 1
        for _ in range(p, horizon):  # inside the band from here on: no test
            S = inner * np.abs(S) * S
            steps.append(S)
        return np.concatenate(steps, axis=1)  # (R, N m): the steps side by side


@dataclass(frozen=True)
class ClassicReachingLaw(ReachingLaw):
    """Classic exponential reaching law, paper (11) (Gao, Wang, Homaifa 1995)."""

    name: ClassVar[str] = "classic"

    def step(self, s: np.ndarray) -> np.ndarray:
        return self.decay * s - self.eps * self.T * np.sign(s)

    def recursion(self) -> ReachingRecursion:
        return ReachingRecursion(self.decay, self.eps * self.T, None)


@dataclass(frozen=True)
class ChatteringFreeReachingLaw(ReachingLaw):
    """Chattering-free vector reaching law, paper (12)-(14).

    Raises
    ------
    ProblemError
        Besides the conditions of :class:`ReachingLaw`, if not ``0 < eps T < 1``.
    """

    name: ClassVar[str] = "chattering-free"

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.eps * self.T < 1:
            raise ProblemError(
                f"eps T = {self.eps * self.T:g} with eps = {self.eps:g}, T = {self.T:g}; "
                "the chattering-free law needs 0 < eps T < 1"
            )

    def step(self, s: np.ndarray) -> np.ndarray:
        if np.max(np.abs(s)) > self.eta:
            return self.decay * s - self.eps * self.T * np.sign(s)
        # inner branch (14): -eps T |s_i|^2 / eta sgn(s_i) = -(eps T / eta) |s_i| s_i
        return -(self.eps * self.T / self.eta) * np.abs(s) * s

    def recursion(self) -> ReachingRecursion:
        return ReachingRecursion(self.decay, self.eps * self.T, self.eta, -(self.eps * self.T / self.eta))


#: The names of the built-in reaching laws (scenario files, ``make_reaching_law``).
ReachingLawName = Literal["chattering-free", "classic"]

REACHING_LAWS: dict[str, type[ReachingLaw]] = {
    ChatteringFreeReachingLaw.name: ChatteringFreeReachingLaw,
    ClassicReachingLaw.name: ClassicReachingLaw,
}


def make_reaching_law(name: ReachingLawName, q: float, eps: float, T: float) -> ReachingLaw:
    """Return the built-in reaching law called ``name``.

    Parameters
    ----------
    name : {"chattering-free", "classic"}
        The law: (12)-(14) or (11).
    q, eps : float
        Exponential rate and switching gain.
    T : float
        Sampling time in seconds.

    Returns
    -------
    ReachingLaw
        The law, validated.
    """
    try:
        cls = REACHING_LAWS[name]
    except KeyError:
        raise ProblemError(f"law = {name!r} but must be one of {tuple(REACHING_LAWS)}") from None
    return cls(q=q, eps=eps, T=T)


def reaching_step_bound(s0: np.ndarray, eta: float) -> np.ndarray:
    """Theorem 1: steps within which ``|s_i| <= eta`` is reached from ``s_i(0)``.

    Parameters
    ----------
    s0 : array_like
        ``(m,)`` initial sliding vector.
    eta : float
        Band half-width, ``eps T / (1 - qT)``.

    Returns
    -------
    numpy.ndarray
        ``(m,)`` integers ``m_i* = floor(m_i) + 1`` with ``m_i = (s_i(0)^2 - eta^2) /
        eta^2`` (paper (40)-(41)); 0 for a component already in the band.

    Notes
    -----
    Outside the band ``s_i^2`` drops by at least ``eta^2`` per step (paper (50)), and
    the band is never left once entered.
    """
    eta = positive_float(eta, "eta")
    s0 = np.atleast_1d(np.asarray(s0, dtype=float))
    bound = np.zeros(s0.shape, dtype=np.int64)
    for i, value in enumerate(s0):
        if abs(value) > eta:
            bound[i] = math.floor((value**2 - eta**2) / eta**2) + 1
    return bound


def _recursion_2(
    a: float, b: float, horizon: int, decay: float, gain: float, eta: float, inner: float
) -> list[float]:
    """The chattering-free recursion for ``m = 2`` without per-step lists."""
    out: list[float] = []
    outside = True
    for _ in range(horizon):
        if outside and ((a if a >= 0 else -a) > eta or (b if b >= 0 else -b) > eta):
            a = decay * a - (gain if a > 0 else -gain if a < 0 else 0.0 * a)
            b = decay * b - (gain if b > 0 else -gain if b < 0 else 0.0 * b)
        else:
            outside = False
            a = inner * abs(a) * a
            b = inner * abs(b) * b
        out.append(a)
        out.append(b)
    return out
