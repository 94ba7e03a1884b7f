"""Discrete LTI plants, paper (1): ``x(k+1) = A x(k) + B u(k)``.

The controller's *model* and the *simulated plant* are both :class:`Plant` objects and
are kept apart, so mismatch studies replace one without touching the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._typing import ArrayLike
from .._validation import as_matrix, float_array, positive_float
from ..errors import ProblemError

__all__ = ["Plant", "Disturbance", "DISTURBANCE_KINDS"]


@dataclass(frozen=True, eq=False)
class Plant:
    """A discrete-time LTI plant ``x(k+1) = A x(k) + B u(k)``.

    Parameters
    ----------
    A : array_like
        ``(n, n)`` state matrix.
    B : array_like
        ``(n, m)`` input matrix.
    T : float
        Sampling time in seconds (used for the reaching law and the time axis).
    held_inputs : int
        How many of the last states are the input held from the step before (a plant
        sampled with an input latency, :mod:`cpsmc.model.latency`): the metrics (settling,
        IAE) are taken on the first ``n - held_inputs`` states, ``x``. 0 by default.

    Raises
    ------
    ProblemError
        If a matrix is not finite or the shapes do not agree.
    """

    A: np.ndarray
    B: np.ndarray
    T: float
    held_inputs: int = 0

    def __post_init__(self) -> None:
        A = as_matrix(self.A, "A")
        if A.shape[0] != A.shape[1]:
            raise ProblemError(f"A has shape {A.shape} but must be square (n, n)")
        n = A.shape[0]
        if n == 0:
            raise ProblemError(f"A has shape {A.shape} but a plant needs at least one state")
        B = as_matrix(self.B, "B", (n, None))
        if B.shape[1] == 0:
            raise ProblemError(f"B has shape {B.shape} but must have at least one column")
        A.setflags(write=False)
        B.setflags(write=False)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "T", positive_float(self.T, "T"))
        held = self.held_inputs
        if isinstance(held, bool) or not isinstance(held, (int, np.integer)) or not 0 <= held < n:
            raise ProblemError(
                f"held_inputs = {held!r} but must be an integer in [0, n) = [0, {n})", parameter="held_inputs"
            )
        object.__setattr__(self, "held_inputs", int(held))

    @property
    def n_states(self) -> int:
        """State dimension ``n``."""
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        """Input dimension ``m``."""
        return self.B.shape[1]

    @property
    def x_states(self) -> int:
        """The states the metrics are taken on: ``n`` less the held inputs."""
        return self.n_states - self.held_inputs

    @classmethod
    def from_continuous(cls, A: ArrayLike, B: ArrayLike, T: float) -> Plant:
        """Discretize ``dx/dt = A x + B u`` by zero-order hold with sampling time ``T``.

        Uses :func:`scipy.signal.cont2discrete` (method ``"zoh"``).
        """
        from scipy.signal import cont2discrete

        A = as_matrix(A, "A")
        if A.shape[0] != A.shape[1]:
            raise ProblemError(f"A has shape {A.shape} but must be square (n, n)")
        B = as_matrix(B, "B", (A.shape[0], None))
        T = positive_float(T, "T")
        n, m = B.shape
        Ad, Bd, *_ = cont2discrete((A, B, np.eye(n), np.zeros((n, m))), T, method="zoh")
        return cls(Ad, Bd, T)

    @classmethod
    def from_scipy(cls, system: Any) -> Plant:
        """Build a plant from a discrete :mod:`scipy.signal` system (``dlti`` or a
        ``StateSpace``/``TransferFunction``/``ZerosPolesGain`` with ``dt``).

        A continuous system is refused with a pointer to :meth:`from_continuous`, which
        needs the sampling time.
        """
        from scipy import signal

        if not isinstance(system, (signal.lti, signal.dlti)):
            raise ProblemError(f"system must be a scipy.signal system; got {type(system).__name__}")
        dt = getattr(system, "dt", None)
        if dt is None:
            raise ProblemError(
                "system is a continuous scipy.signal system; use "
                "Plant.from_continuous(A, B, T) to discretize it with a sampling time"
            )
        ss = system.to_ss()
        return cls(ss.A, ss.B, float(dt))

    @classmethod
    def from_control(cls, system: Any) -> Plant:
        """Build a plant from a discrete python-control ``StateSpace``.

        python-control is imported only here, so it stays an optional dependency.
        """
        try:
            import control
        except ImportError as exc:  # the caller passed an object we cannot check
            from ..errors import BackendNotFound

            raise BackendNotFound("python-control is not installed: pip install control") from exc
        if not isinstance(system, control.StateSpace):
            raise ProblemError(f"system must be a control.StateSpace; got {type(system).__name__}")
        dt = system.dt
        if dt is None or dt is True or dt == 0:
            raise ProblemError(
                f"system has dt = {dt!r}; a discrete plant with a numeric sampling time is "
                "needed (use control.c2d(system, T) or Plant.from_continuous(A, B, T))"
            )
        return cls(np.asarray(system.A), np.asarray(system.B), float(dt))

    @classmethod
    def from_any(cls, system: Any) -> Plant:
        """Dispatch on the type of ``system``: a :class:`Plant`, a scipy.signal system
        or a python-control ``StateSpace``."""
        if isinstance(system, Plant):
            return system
        module = type(system).__module__.split(".")[0]
        if module == "control":
            return cls.from_control(system)
        if module == "scipy":
            return cls.from_scipy(system)
        raise ProblemError(
            f"cannot build a Plant from {type(system).__name__}; pass Plant(A, B, T), a "
            "scipy.signal discrete system or a python-control StateSpace"
        )


DISTURBANCE_KINDS: tuple[str, ...] = ("gaussian", "uniform", "constant")


@dataclass(frozen=True, eq=False)
class Disturbance:
    """An additive disturbance ``w(k)`` on the simulated plant.

    ``x(k+1) = A x(k) + B u(k) + w(k)``, with ``w(k)`` independent across ``k`` (or the
    same at every ``k``).

    Parameters
    ----------
    kind : {"gaussian", "uniform", "constant"}
        ``"gaussian"``: ``w_i ~ N(0, scale_i^2)``; ``"uniform"``: ``w_i ~ U(-scale_i,
        scale_i)`` (a bounded disturbance); ``"constant"``: ``w_i = scale_i`` at every
        step (a load, or a bias: what leaves an offset; nothing is drawn).
    scale : float or array_like
        Standard deviation, bound or value, scalar or one per state (a constant may
        be negative).
    """

    kind: str = "gaussian"
    scale: Any = 0.0  # a float or (n,) values; stored as an array

    def __post_init__(self) -> None:
        if self.kind not in DISTURBANCE_KINDS:
            raise ProblemError(f"kind = {self.kind!r} but must be one of {DISTURBANCE_KINDS}")
        scale = np.atleast_1d(float_array(self.scale, "scale", "a number >= 0 or one per state"))
        signed = self.kind == "constant"
        if scale.ndim != 1 or not np.all(np.isfinite(scale)) or (not signed and np.any(scale < 0)):
            raise ProblemError(
                f"scale = {self.scale!r} but must be a {'finite number' if signed else 'number >= 0'} "
                "or one per state"
            )
        object.__setattr__(self, "scale", scale)

    def sample(self, steps: int, n_states: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """Draw ``(steps, n)`` time-major disturbances."""
        if self.scale.size not in (1, n_states):
            raise ProblemError(f"scale has {self.scale.size} entries but the plant has n = {n_states} states")
        if self.kind == "constant":  # draws nothing: the stream of the links is unchanged
            return np.broadcast_to(self.scale, (steps, n_states)).copy()
        rng = np.random.default_rng(rng)
        if self.kind == "gaussian":
            draws = rng.standard_normal((steps, n_states))
        else:
            draws = rng.uniform(-1.0, 1.0, (steps, n_states))
        return draws * self.scale
