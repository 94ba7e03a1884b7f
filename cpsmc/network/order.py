"""Is a link first-order Markov? The likelihood-ratio test of a first-order chain against
a second-order one on the equivalent-delay traces (Anderson and Goodman 1957).

The paper models each link by one first-order chain over the equivalent delay (2)-(7):
the next state depends on the current one only. A second-order chain lets it depend on
the previous one too. On traces pooled over runs (transitions counted within each run,
never across two), with ``n_hij`` the counts of ``h -> i -> j``,

    G = 2 sum_{h,i,j} n_hij log( p(j | h, i) / p(j | i) ),

``p(j | h, i) = n_hij / n_hi.`` and ``p(j | i) = n_.ij / n_.i.`` the maximum-likelihood
estimates. Under first order ``G`` is asymptotically chi-square with as many degrees of
freedom as the second-order chain has free parameters beyond the first-order one. The
structure (5) forbids most transitions, so the successors a state can have are counted
on the traces (those of the first-order counts), and each context ``(h, i)`` seen may
reach every successor of ``i``: ``df = sum_i (c_i - 1)(s_i - 1)``, ``c_i`` the states
seen before ``i`` and ``s_i`` the states seen after it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .._records import Record
from ..errors import ProblemError

__all__ = ["MarkovOrderTest", "markov_order_test"]


@dataclass(frozen=True)
class MarkovOrderTest(Record):
    """The likelihood-ratio test of first against second order on pooled traces.

    Parameters
    ----------
    statistic : float
        ``G``.
    df : int
        Its degrees of freedom.
    p_value : float
        ``P(chi2_df >= G)``: small when the second order explains the traces better than
        sampling noise would.
    transitions : int
        Second-order transitions counted (``h -> i -> j`` within a run).
    """

    statistic: float
    df: int
    p_value: float
    transitions: int


def markov_order_test(traces: Sequence[np.ndarray]) -> MarkovOrderTest:
    """Test first order against second order on ``traces`` (see the module docstring).

    Parameters
    ----------
    traces : sequence of numpy.ndarray
        One equivalent-delay trace (integers ``>= 0``) per run.

    Returns
    -------
    MarkovOrderTest
        ``G``, its degrees of freedom and p-value. With no free parameter to test (every
        context seen has one successor), ``df = 0`` and ``p = 1``.

    Raises
    ------
    ProblemError
        For a trace that is not of non-negative integers, or fewer than three samples in
        all.
    """
    from scipy.stats import chi2

    arrays = [np.asarray(t) for t in traces]
    for r, trace in enumerate(arrays):
        if trace.ndim != 1 or (
            trace.size and (not np.issubdtype(trace.dtype, np.integer) or trace.min() < 0)
        ):
            raise ProblemError(f"traces[{r}] must be a 1-D array of integers >= 0", parameter="traces")
    triples = [np.stack([t[:-2], t[1:-1], t[2:]], axis=1) for t in arrays if t.size >= 3]
    if not triples:
        raise ProblemError("the order test needs a trace of at least three samples", parameter="traces")
    stacked = np.concatenate(triples)
    size = int(stacked.max()) + 1
    counts = np.zeros((size, size, size))
    np.add.at(counts, (stacked[:, 0], stacked[:, 1], stacked[:, 2]), 1.0)
    pair = counts.sum(axis=0)  # n_.ij: first-order counts over the same transitions
    second = counts / np.maximum(counts.sum(axis=2, keepdims=True), 1.0)
    first = pair / np.maximum(pair.sum(axis=1, keepdims=True), 1.0)
    seen = counts > 0
    ratio = np.where(seen, second / np.where(seen, np.broadcast_to(first, counts.shape), 1.0), 1.0)
    statistic = float(2.0 * np.sum(counts[seen] * np.log(ratio[seen])))
    states = pair.sum(axis=1) > 0
    predecessors = (counts.sum(axis=2) > 0).sum(axis=0)  # c_i: the h seen before i
    successors = (pair > 0).sum(axis=1)  # s_i: the j seen after i
    df = int(np.sum(np.where(states, (predecessors - 1) * (successors - 1), 0)))
    p_value = 1.0 if df <= 0 else float(chi2.sf(max(statistic, 0.0), df))
    return MarkovOrderTest(max(statistic, 0.0), max(df, 0), p_value, int(stacked.shape[0]))
