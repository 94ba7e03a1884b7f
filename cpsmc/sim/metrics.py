"""Scalar measures of a closed-loop run: convergence, chattering, delay invariance.

All times are in seconds (step index times ``T``); a quantity that is never reached is
NaN, so a table of many runs stays numeric.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .._records import Record

__all__ = [
    "Metrics",
    "compute_metrics",
    "batch_metrics",
    "stays_below_from",
    "format_time",
    "wilson_interval",
    "TIME_METRICS",
    "NEVER",
    "Z95",
]

#: The standard normal quantile of a two-sided 95 % interval.
Z95 = 1.959963984540054

#: The metrics that are times, NaN when the event never happened.
TIME_METRICS = ("settling_time", "reach_time")
#: How every output says that a time never came (a run that never settled).
NEVER = "never"


def format_time(value: float, digits: int = 3) -> str:
    """``"0.75 s"``, or :data:`NEVER` for a time that never came (NaN).

    Parameters
    ----------
    value : float
        Seconds, NaN if never.
    digits : int
        Significant digits.
    """
    return f"{value:.{digits}g} s" if value is not None and np.isfinite(value) else NEVER


@dataclass(frozen=True)
class Metrics(Record):
    """Metrics of one run.

    Attributes
    ----------
    reach_time : float
        First time from which ``|s_i(k)| <= eta`` for every ``i`` and every later
        ``k`` (the band of paper (39)); NaN if the run ends outside it.
    settling_time : float
        First time from which ``||x(k)||_inf <= x_tolerance`` for every later ``k``.
    iae_x : float
        Integral of absolute error, ``T * sum_k ||x(k)||_1``.
    tv_u : float
        Total variation of the input, ``sum_k ||u(k+1) - u(k)||_1``: chattering.
    s_band_amplitude : float
        ``max ||s(k)||_inf`` over ``k`` from the reach time on (NaN if not reached).
    s_tail_amplitude : float
        ``max ||s(k)||_inf`` over the last quarter of the run: the residual band
        (``~ eps T / (2 - qT)`` for the classic law, -> 0 for the chattering-free one).
    max_abs_u : float
        ``max |u_i(k)|``.
    final_x_norm : float
        ``||x(end)||_inf``.
    delay_invariance : float
        ``max |u(k) - u_free(k)|`` against the same run without delay (NaN when no
        delay-free run was made). Zero to rounding for a perfect model with ``N = M``
        and all delays ``<= M - 1`` (paper Sec. III-C); not zero when ``N > M``.
    """

    reach_time: float
    settling_time: float
    iae_x: float
    tv_u: float
    s_band_amplitude: float
    s_tail_amplitude: float
    max_abs_u: float
    final_x_norm: float
    delay_invariance: float

    def to_dict(self) -> dict[str, float]:
        """Plain ``{name: float}``."""
        return {key: float(value) for key, value in asdict(self).items()}


def stays_below_from(values: np.ndarray, limit: float) -> int | None:
    """First index from which ``values <= limit`` holds to the end, or None.

    NaN counts as above the limit (a diverged run never settles).

    Parameters
    ----------
    values : numpy.ndarray
        A signal.
    limit : float
        The threshold.
    """
    inside = values <= limit
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return 0 if outside.size == 0 else int(outside[-1]) + 1


def compute_metrics(
    x: np.ndarray,
    u: np.ndarray,
    s: np.ndarray,
    T: float,
    eta: float,
    x_tolerance: float,
    u_delay_free: np.ndarray | None = None,
) -> Metrics:
    """Compute :class:`Metrics` from time-major arrays.

    Parameters
    ----------
    x : numpy.ndarray
        ``(steps + 1, n)`` states.
    u : numpy.ndarray
        ``(steps, m)`` applied inputs.
    s : numpy.ndarray
        ``(steps + 1, m)`` sliding vectors.
    T : float
        Sampling time.
    eta : float
        Band half-width for ``reach_time``.
    x_tolerance : float
        Threshold of ``||x||_inf`` for ``settling_time``.
    u_delay_free : numpy.ndarray, optional
        ``(steps, m)`` inputs of the same run without delay.
    """
    s_norm = np.max(np.abs(s), axis=1)
    x_norm = np.max(np.abs(x), axis=1)
    reach = stays_below_from(s_norm, eta)
    settle = stays_below_from(x_norm, x_tolerance)
    tail = s_norm[-max(1, s_norm.size // 4) :]
    with np.errstate(invalid="ignore"):
        invariance = float(np.max(np.abs(u - u_delay_free))) if u_delay_free is not None else np.nan
        return Metrics(
            reach_time=np.nan if reach is None else reach * T,
            settling_time=np.nan if settle is None else settle * T,
            iae_x=float(T * np.sum(np.abs(x))),
            tv_u=float(np.sum(np.abs(np.diff(u, axis=0)))),
            s_band_amplitude=np.nan if reach is None else float(np.max(s_norm[reach:])),
            s_tail_amplitude=float(np.max(tail)),
            max_abs_u=float(np.max(np.abs(u))) if u.size else 0.0,
            final_x_norm=float(x_norm[-1]),
            delay_invariance=invariance,
        )


def _first_from_which(inside: np.ndarray) -> np.ndarray:
    """Per row of ``inside`` ``(R, K)``: the first index from which it is True to the end,
    or -1 when the last is False (:func:`stays_below_from`, row by row)."""
    K = inside.shape[1]
    outside = ~inside
    # the last outside index per row: K - 1 - (index of the first True in the reversed row)
    last_out = np.where(outside.any(axis=1), K - 1 - np.argmax(outside[:, ::-1], axis=1), -1)
    return np.where(inside[:, -1], last_out + 1, -1)


def _norm_inf(magnitudes: np.ndarray) -> np.ndarray:
    """The largest entry along the last (short) axis, NaN if any is NaN: the columns'
    elementwise maximum, many times faster than a reduction over an axis of 2 or 3."""
    out = magnitudes[..., 0].copy()
    for i in range(1, magnitudes.shape[-1]):
        np.maximum(out, magnitudes[..., i], out=out)
    return out


def batch_metrics(
    x: np.ndarray,
    u: np.ndarray,
    s: np.ndarray,
    T: float,
    eta: float,
    x_tolerance: float,
    u_delay_free: np.ndarray | None = None,
) -> list[Metrics]:
    """:func:`compute_metrics` of every run of a batch at once, equal to it run by run
    (every sum is a row's own reduction, in the order the per-run function adds).

    Parameters
    ----------
    x : numpy.ndarray
        ``(R, steps + 1, n)`` states.
    u : numpy.ndarray
        ``(R, steps, m)`` applied inputs.
    s : numpy.ndarray
        ``(R, steps + 1, m)`` sliding vectors.
    T, eta, x_tolerance : float
        As :func:`compute_metrics`.
    u_delay_free : numpy.ndarray, optional
        ``(R, steps, m)`` inputs of the same runs without delay.
    """
    runs = x.shape[0]
    abs_x = np.abs(x)
    s_norm, x_norm = _norm_inf(np.abs(s)), _norm_inf(abs_x)
    reach = _first_from_which(s_norm <= eta)
    settle = _first_from_which(x_norm <= x_tolerance)
    K = s_norm.shape[1]
    tail = s_norm[:, -max(1, K // 4) :]
    iae = T * np.sum(abs_x.reshape(runs, -1), axis=1)
    tv = np.sum(np.abs(np.diff(u, axis=1)).reshape(runs, -1), axis=1)
    # the band from the reach time on: the rest of the row masked out of the maximum
    after = np.arange(K)[None, :] >= np.where(reach < 0, K, reach)[:, None]
    with np.errstate(invalid="ignore"):
        band = np.max(np.where(after, s_norm, -np.inf), axis=1)
        invariance = (
            np.max(np.abs(u - u_delay_free).reshape(runs, -1), axis=1)
            if u_delay_free is not None
            else np.full(runs, np.nan)
        )
    max_u = np.max(np.abs(u).reshape(runs, -1), axis=1) if u.size else np.zeros(runs)
    nan = np.nan
    reach_t = np.where(reach < 0, nan, reach * T)  # the same product as reach * T per run
    settle_t = np.where(settle < 0, nan, settle * T)
    band = np.where(reach < 0, nan, band)
    columns = (reach_t, settle_t, iae, tv, band, np.max(tail, axis=1), max_u, x_norm[:, -1], invariance)
    # Python floats from each column at once (indexing numpy scalars run by run is the slow
    # part); a NaN is numpy's one nan object, as compute_metrics gives, so records compare equal
    return [
        Metrics(*(nan if value != value else value for value in row))
        for row in zip(*(column.tolist() for column in columns), strict=True)
    ]


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """95% Wilson score interval of a proportion ``successes / n``.

    Parameters
    ----------
    successes : int
        Successes.
    n : int
        Trials.
    z : float
        The normal quantile (95% by default).
    """
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    denominator = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)
