"""Equivalence tests: does a sample show that two loops are the same *within a margin*?

A two-sample test that does not reject says only that the runs did not tell the loops
apart; it cannot say they are equal, and with enough runs it rejects differences too small
to matter. Two one-sided tests (TOST, Schuirmann 1987) answer the question a user has: the
difference lies within a practical margin ``(-delta, delta)`` at level ``alpha`` exactly
when the ``1 - 2 alpha`` interval of the difference lies inside the margin.

- Medians (IAE, TV(u), settling time): the difference is ``log(median_b / median_a)``, its
  interval a percentile bootstrap of the two samples resampled apart, the margin
  ``log(1 + delta)`` (``delta`` relative: 0.1 is 10 %). A run that never settles counts
  as an infinite settling time: two samples whose medians are both infinite are
  equivalent, one infinite and one finite never are.
- Proportions (P(not settling)): the difference ``p_b - p_a``, its interval Newcombe's
  hybrid score interval (from the two Wilson intervals), the margin absolute.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._typing import Seed
from ..errors import ProblemError
from ..sim.metrics import wilson_interval

__all__ = ["median_equivalence", "median_interval", "proportion_equivalence", "ALPHA"]

#: The level of each one-sided test: the interval compared with the margin is 90 %.
ALPHA = 0.05


def median_interval(values: np.ndarray) -> tuple[float, float, float]:
    """The median of ``values`` and its distribution-free 95 % interval (order statistics).

    Parameters
    ----------
    values : numpy.ndarray
        The sample (inf allowed).
    """
    from scipy.stats import binom

    ordered = np.sort(values)
    n = ordered.size
    low = int(binom.ppf(0.025, n, 0.5))
    high = min(n - 1, int(binom.ppf(0.975, n, 0.5)))
    with np.errstate(invalid="ignore"):
        median = float(np.median(ordered))
    return median, float(ordered[max(low - 1, 0)]), float(ordered[high])


def _z(alpha: float) -> float:
    from scipy.stats import norm

    return float(norm.ppf(1.0 - alpha))


def median_equivalence(
    a: np.ndarray, b: np.ndarray, margin: float, *, alpha: float = ALPHA, resamples: int = 4000, rng: Seed = 0
) -> dict[str, Any]:
    """TOST of ``median(b) / median(a)`` within ``(1 + margin)^(-1, 1)``.

    Parameters
    ----------
    a, b : numpy.ndarray
        The two samples (inf allowed: a run that never settles).
    margin : float
        Relative margin ``delta > 0``.
    alpha : float
        Level of each one-sided test.
    resamples : int
        Bootstrap resamples.
    rng : int, numpy.random.Generator or None
        Seed of the bootstrap (SPEC 7).

    Returns
    -------
    dict
        ``log_ratio`` and its ``interval`` (``1 - 2 alpha``), ``margin`` (the relative
        one), ``equivalent``.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if not margin > 0:
        raise ProblemError(f"margin = {margin!r} but must be > 0", parameter="margin")
    if a.size < 2 or b.size < 2 or np.isnan(a).any() or np.isnan(b).any():
        raise ProblemError("each sample needs at least two values and no NaN", parameter="a")
    generator = np.random.default_rng(rng)

    def log_ratio(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):  # medians of infinite settling times
            mx, my = np.median(x, axis=-1), np.median(y, axis=-1)
            value = np.log(my) - np.log(mx)
        both_inf = np.isinf(mx) & np.isinf(my)
        both_zero = (mx == 0) & (my == 0)
        return np.where(both_inf | both_zero, 0.0, np.where(np.isnan(value), np.inf, value))

    point = float(log_ratio(a, b))
    draws_a = a[generator.integers(0, a.size, size=(resamples, a.size))]
    draws_b = b[generator.integers(0, b.size, size=(resamples, b.size))]
    boot = log_ratio(draws_a, draws_b)
    with np.errstate(invalid="ignore"):  # a quantile between two infinite ratios
        low, high = (float(v) for v in np.quantile(boot, [alpha, 1.0 - alpha]))
    low, high = (math.inf if math.isnan(v) else v for v in (low, high))
    bound = math.log1p(margin)
    return {
        "log_ratio": point,
        "interval": [low, high],
        "margin": margin,
        "equivalent": bool(-bound < low and high < bound),
    }


def proportion_equivalence(
    k_a: int, n_a: int, k_b: int, n_b: int, margin: float, *, alpha: float = ALPHA
) -> dict[str, Any]:
    """TOST of ``k_b / n_b - k_a / n_a`` within ``(-margin, margin)``.

    Parameters
    ----------
    k_a, n_a, k_b, n_b : int
        Successes and trials of each sample.
    margin : float
        Absolute margin ``> 0``.
    alpha : float
        Level of each one-sided test.

    Returns
    -------
    dict
        ``difference`` and its Newcombe ``interval`` (``1 - 2 alpha``), ``margin``,
        ``equivalent``.
    """
    if not margin > 0:
        raise ProblemError(f"margin = {margin!r} but must be > 0", parameter="margin")
    if min(n_a, n_b) < 1 or not (0 <= k_a <= n_a and 0 <= k_b <= n_b):
        raise ProblemError(f"counts {k_a}/{n_a} and {k_b}/{n_b} are not proportions", parameter="k_a")
    z = _z(alpha)
    p_a, p_b = k_a / n_a, k_b / n_b
    low_a, high_a = wilson_interval(k_a, n_a, z)
    low_b, high_b = wilson_interval(k_b, n_b, z)
    difference = p_b - p_a
    low = difference - math.sqrt((p_b - low_b) ** 2 + (high_a - p_a) ** 2)
    high = difference + math.sqrt((high_b - p_b) ** 2 + (p_a - low_a) ** 2)
    return {
        "difference": difference,
        "interval": [low, high],
        "margin": margin,
        "equivalent": bool(-margin < low and high < margin),
    }
