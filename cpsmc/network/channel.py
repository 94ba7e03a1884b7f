"""Markov equivalent-delay chains of the two network links, paper (2)-(7).

One chain per link describes long delay and consecutive dropouts together: state
``i`` of the chain is the *equivalent delay* of the newest packet the link's logic ZOH
holds. States ``0 .. tau_max`` are real delays; states ``tau_max + 1 .. tau_max +
rho_max`` count consecutive dropouts folded in as delay (paper Sec. II-B, Fig. 2).

From state ``i`` the chain may go to ``j in {0, .., min(i + 1, tau_max)}`` (a newer
packet arrives, or the held one ages by one step) and to ``j = i + 1`` while ``i + 1 <=
tau_max + rho_max`` (nothing new arrives). Every other entry of the transition matrix
is structurally zero, which is what makes the matrix cheaper to identify than the full
matrix of paper (9): :func:`count_free_entries` gives 26 against 36 for ``tau_max =
5, rho_max = 0``. :func:`fit_delay_chain` estimates the matrix from an observed trace.

The two links are composed into the lumped delay of the loop by :func:`compose_delays`
(``"sum"`` as in the paper, ``"timestamp"`` by following the packets) and the
actuator's logic ZOH, which never returns to an older sequence, by :func:`logic_zoh`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .._typing import ArrayLike
from .._validation import check_memory, float_array, positive_int
from ..errors import ChannelError, TraceError

__all__ = [
    "DelayChain",
    "ChainEstimate",
    "Network",
    "DelayTrace",
    "allowed_transitions",
    "count_free_entries",
    "fit_delay_chain",
    "fit_segments",
    "joint_boxes",
    "compose_delays",
    "logic_zoh",
    "check_lumped_trace",
]

Composition = Literal["sum", "timestamp"]
COMPOSITIONS: tuple[str, ...] = ("sum", "timestamp")

#: Rows of a transition matrix may miss 1 by this much (decimal literals in files).
ROW_SUM_TOLERANCE = 1e-9


def allowed_transitions(tau_max: int, rho_max: int) -> np.ndarray:
    """Return the boolean mask of transitions allowed by paper (5).

    Parameters
    ----------
    tau_max : int
        Largest delay of the link, in samples (``tau_bar`` in the paper).
    rho_max : int
        Largest number of consecutive dropouts of the link (``rho_bar``).

    Returns
    -------
    numpy.ndarray
        Boolean ``(tau_max + rho_max + 1, tau_max + rho_max + 1)`` mask; entry ``[i,
        j]`` is True when ``j in {0, .., min(i + 1, tau_max)} U {i + 1}``.

    Notes
    -----
    Paper (2)-(5); the example of Fig. 2 has ``tau_max = rho_max = 2``.
    """
    tau_max = positive_int(tau_max, "tau_max", minimum=0, error=ChannelError)
    rho_max = positive_int(rho_max, "rho_max", minimum=0, error=ChannelError)
    n_states = tau_max + rho_max + 1
    # the mask, the transition matrix, its counts and estimates: a few K x K arrays
    check_memory(
        32.0 * n_states * n_states,
        f"a chain of tau_max + rho_max + 1 = {n_states} states",
        "use smaller bounds",
    )
    mask = np.zeros((n_states, n_states), dtype=bool)
    for i in range(n_states):
        mask[i, : min(i + 1, tau_max) + 1] = True
        if i + 1 < n_states:
            mask[i, i + 1] = True
    return mask


def count_free_entries(tau_max: int, rho_max: int) -> tuple[int, int]:
    """Return ``(free, full)``: allowed entries of the matrix against a full matrix.

    Parameters
    ----------
    tau_max, rho_max : int
        The link's bounds.

    Examples
    --------
    >>> count_free_entries(5, 0)
    (26, 36)
    """
    mask = allowed_transitions(tau_max, rho_max)
    return int(mask.sum()), int(mask.size)


def _forbidden_reason(i: int, j: int, tau_max: int) -> str:
    if j > i + 1:
        return f"the delay grows by at most one step per sample, so state {i} reaches states <= {i + 1} only"
    if j == i:
        return f"a chain in state {i} (a dropout) cannot stay at {i}"
    return (
        f"state {j} > tau_max = {tau_max} counts consecutive dropouts and is reached only from state {j - 1}"
    )


@dataclass(frozen=True, eq=False)
class DelayChain:
    """Markov chain of the equivalent delay of one link, paper (5)-(7).

    Parameters
    ----------
    tau_max : int
        Largest delay, in samples.
    rho_max : int
        Largest number of consecutive dropouts.
    P : array_like
        ``(tau_max + rho_max + 1)``-square transition matrix, ``P[i, j] = Pr(tau(k+1)
        = j | tau(k) = i)``: ``Pi`` for the C-A link and ``Delta`` for the S-C link in
        the paper. Validated against the structure of :func:`allowed_transitions`.
    name : str, optional
        Name of the matrix in error messages (``"Pi"``, ``"Delta"``, ``"channel.ca.P"``).

    Raises
    ------
    ChannelError
        Naming the row and column of every negative or structurally forbidden entry
        and every row that does not sum to 1, or the expected size.

    Notes
    -----
    Chains start in state 0 (the paper takes the first on-time arrival as time 0).
    """

    tau_max: int
    rho_max: int
    P: np.ndarray
    name: str = "P"
    _cumulative: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        tau_max = positive_int(self.tau_max, "tau_max", minimum=0, error=ChannelError)
        rho_max = positive_int(self.rho_max, "rho_max", minimum=0, error=ChannelError)
        object.__setattr__(self, "tau_max", tau_max)
        object.__setattr__(self, "rho_max", rho_max)
        n_states = tau_max + rho_max + 1
        P = float_array(self.P, self.name, "a matrix of numbers", ChannelError)
        if P.shape != (n_states, n_states):
            raise ChannelError(
                f"{self.name} has shape {P.shape} but must be ({n_states}, {n_states}) "
                f"for tau_max = {tau_max}, rho_max = {rho_max} (states 0..{n_states - 1})"
            )
        problems = []
        mask = allowed_transitions(tau_max, rho_max)
        for i, j in np.argwhere(~np.isfinite(P)):
            problems.append(f"{self.name}[{i}, {j}] = {P[i, j]} is not finite")
        for i, j in np.argwhere(P < 0):
            problems.append(
                f"{self.name}[{i}, {j}] = {P[i, j]:g} is negative; transition probabilities must be >= 0"
            )
        for i, j in np.argwhere(~mask & (P != 0)):
            problems.append(f"{self.name}[{i}, {j}] = {P[i, j]:g} but {_forbidden_reason(i, j, tau_max)}")
        sums = P.sum(axis=1)
        for i in np.flatnonzero(~(np.abs(sums - 1.0) <= ROW_SUM_TOLERANCE)):
            problems.append(f"row {i} of {self.name} sums to {sums[i]:.12g}; each row must sum to 1")
        if problems:
            raise ChannelError("; ".join(problems))
        P.setflags(write=False)
        object.__setattr__(self, "P", P)
        cumulative = np.cumsum(P, axis=1)
        cumulative[:, -1] = 1.0  # rows summing to 1 - 1e-12 must not fall off the end
        object.__setattr__(self, "_cumulative", cumulative)

    @property
    def cumulative(self) -> np.ndarray:
        """Row-wise cumulative transition probabilities (the last column exactly 1): the
        successor of state ``i`` for a uniform draw ``v`` is the number of entries of row
        ``i`` that are ``<= v`` (what :meth:`sample` and the generated C compute)."""
        view = self._cumulative.view()
        view.setflags(write=False)
        return view

    @property
    def n_states(self) -> int:
        """Number of states, ``tau_max + rho_max + 1``."""
        return self.tau_max + self.rho_max + 1

    @property
    def bound(self) -> int:
        """Largest equivalent delay, ``tau_max + rho_max``."""
        return self.tau_max + self.rho_max

    def is_dropout(self, state: int | np.ndarray) -> np.ndarray | bool:
        """True for the states that stand for consecutive dropouts (``> tau_max``)."""
        return np.asarray(state) > self.tau_max

    def stationary_distribution(self) -> np.ndarray:
        """Return a stationary distribution ``pi`` with ``pi P = pi``, ``sum(pi) = 1``.

        Returns
        -------
        numpy.ndarray
            ``(n_states,)`` probabilities. For a reducible chain the least-norm
            solution is returned.
        """
        n = self.n_states
        system = np.vstack([self.P.T - np.eye(n), np.ones((1, n))])
        rhs = np.zeros(n + 1)
        rhs[-1] = 1.0
        pi = np.linalg.lstsq(system, rhs, rcond=None)[0]
        pi = np.clip(pi, 0.0, None)
        return pi / pi.sum()

    def sample(
        self, steps: int, rng: np.random.Generator | int | None = None, initial_state: int = 0
    ) -> np.ndarray:
        """Draw a delay trace of ``steps`` samples, starting at ``initial_state``.

        Parameters
        ----------
        steps : int
            Length of the trace.
        rng : numpy.random.Generator, int or None
            Random generator or seed (SPEC 7).
        initial_state : int, optional
            State at ``k = 0``; 0 by default, as in the paper.

        Returns
        -------
        numpy.ndarray
            ``(steps,)`` integer trace ``tau(0), .., tau(steps - 1)``.
        """
        steps = positive_int(steps, "steps")
        if not 0 <= initial_state < self.n_states:
            raise ChannelError(f"initial_state = {initial_state} but must be in 0..{self.n_states - 1}")
        rng = np.random.default_rng(rng)
        draws = rng.random(steps - 1)
        trace = np.empty(steps, dtype=np.int64)
        state = int(initial_state)
        trace[0] = state
        cumulative = self._cumulative
        for k in range(1, steps):
            # first state whose cumulative probability exceeds the draw
            state = int(np.searchsorted(cumulative[state], draws[k - 1], side="right"))
            trace[k] = state
        return trace

    def sample_from_draws(self, draws: np.ndarray) -> np.ndarray:
        """Advance ``R`` copies of the chain from state 0 with given uniform draws.

        Parameters
        ----------
        draws : numpy.ndarray
            ``(R, steps - 1)`` uniform numbers in ``[0, 1)``; row ``r`` holds what
            :meth:`sample` would draw from run ``r``'s generator, so the result equals
            :meth:`sample` run by run (the batched engines draw this way).

        Returns
        -------
        numpy.ndarray
            ``(R, steps)`` integer states.
        """
        draws = np.asarray(draws, dtype=float)
        if draws.ndim != 2:
            raise ChannelError(f"draws has shape {draws.shape} but must be (R, steps - 1)")
        runs, length = draws.shape
        by_step = np.ascontiguousarray(draws.T)  # one contiguous row of draws per step
        states = np.zeros((length + 1, runs), dtype=np.int64)
        cumulative = self._cumulative
        current = states[0]
        for k in range(length):
            # the number of cumulative entries <= the draw: searchsorted(side="right"),
            # counted column by column (cheaper than a reduction over a short axis)
            rows, u = cumulative[current], by_step[k]
            current = (rows[:, 0] <= u).astype(np.int64)
            for j in range(1, rows.shape[1]):
                current += rows[:, j] <= u
            states[k + 1] = current
        return np.ascontiguousarray(states.T)

    def check_trace(self, trace: np.ndarray, name: str = "trace") -> np.ndarray:
        """Return ``trace`` as an int array, or raise :class:`TraceError` at the first
        value out of ``0..bound`` or transition forbidden by the structure."""
        values = np.asarray(trace)
        if values.ndim != 1 or values.size == 0:
            raise TraceError(f"{name} must be a non-empty 1-D sequence of integers")
        if not np.all(np.isfinite(values)) or np.any(values != np.round(values)):
            raise TraceError(f"{name} must hold integers only")
        values = values.astype(np.int64)
        out = np.flatnonzero((values < 0) | (values > self.bound))
        if out.size:
            k = int(out[0])
            raise TraceError(f"{name}[{k}] = {values[k]} but states are 0..{self.bound}")
        mask = allowed_transitions(self.tau_max, self.rho_max)
        bad = np.flatnonzero(~mask[values[:-1], values[1:]])
        if bad.size:
            k = int(bad[0])
            raise TraceError(
                f"{name}[{k}] = {values[k]} -> {name}[{k + 1}] = {values[k + 1]} is not an "
                f"allowed transition: {_forbidden_reason(values[k], values[k + 1], self.tau_max)}"
            )
        return values


@dataclass(frozen=True, eq=False)
class ChainEstimate:
    """Maximum-likelihood estimate of a transition matrix from a trace.

    Attributes
    ----------
    counts : numpy.ndarray
        ``(n, n)`` observed transition counts ``n_ij``.
    P : numpy.ndarray
        ``n_ij / sum_j n_ij`` (with the pseudocount added on allowed entries); rows of
        never-visited states are filled with the uniform distribution over their
        allowed transitions and listed in ``unvisited``.
    standard_error : numpy.ndarray
        ``sqrt(p (1 - p) / n_i)`` per entry, NaN on unvisited rows.
    unvisited : tuple of int
        States never left in the trace: their rows carry no information.
    chain : DelayChain
        The estimate as a validated chain, ready to sample or simulate with.
    prior : float
        The Dirichlet prior's weight on every allowed entry of a row (1/2: Jeffreys').
    level : float
        The joint probability of the credible set ``lower`` .. ``upper``: every entry of
        the whole matrix lies in its interval at once with at least this posterior
        probability.
    few : int
        Rows left fewer times than this are listed in ``few_visits``.

    Notes
    -----
    The uncertainty is the Bayesian posterior of each row: with the prior
    ``Dirichlet(prior)`` on the row's allowed entries and multinomial counts, row ``i``
    is ``Dirichlet(n_i. + prior)`` over its allowed entries, independently of the other
    rows. Each entry's marginal is a Beta distribution. ``lower`` and ``upper`` are a
    simultaneous set: each of the ``K`` free entries (:attr:`free_entries`) gets its
    central interval at ``1 - (1 - level) / K`` (Bonferroni), so that the whole matrix
    lies in the box with posterior probability at least ``level``. The per-entry
    intervals at ``level`` (:meth:`marginal_interval`) hold each entry alone: their box
    has a far smaller joint probability (about 0.64 on the paper's chains at 0.95).
    :func:`joint_boxes` splits the level over several chains at once;
    :meth:`sample_posterior` draws whole matrices, so that a result can be stated over
    the chains the trace admits and not only at the point estimate. Structural zeros
    stay zero in every draw.
    """

    counts: np.ndarray
    P: np.ndarray
    standard_error: np.ndarray
    unvisited: tuple[int, ...]
    chain: DelayChain
    prior: float = 0.5
    level: float = 0.95
    few: int = 20

    @property
    def visits(self) -> np.ndarray:
        """How many times each state was left in the trace: ``sum_j n_ij``."""
        return self.counts.sum(axis=1)

    @property
    def few_visits(self) -> tuple[int, ...]:
        """States left fewer than ``few`` times (their rows are poorly known)."""
        return tuple(int(i) for i in np.flatnonzero(self.visits < self.few))

    @property
    def posterior(self) -> np.ndarray:
        """The posterior's Dirichlet parameters, row by row (0 on structural zeros)."""
        mask = allowed_transitions(self.chain.tau_max, self.chain.rho_max)
        return np.where(mask, self.counts + self.prior, 0.0)

    @property
    def free_entries(self) -> int:
        """The entries the posterior leaves uncertain: allowed, in a row with another
        allowed entry."""
        alpha = self.posterior
        rest = alpha.sum(axis=1, keepdims=True) - alpha
        return int(np.sum((alpha > 0) & (rest > 0)))

    @property
    def entry_level(self) -> float:
        """The level of each entry's interval in the simultaneous set at :attr:`level`."""
        return 1.0 - (1.0 - self.level) / max(self.free_entries, 1)

    @property
    def lower(self) -> np.ndarray:
        """Lower ends of the simultaneous credible set at :attr:`level`."""
        return self.marginal_interval(self.entry_level)[0]

    @property
    def upper(self) -> np.ndarray:
        """Upper ends of the simultaneous credible set at :attr:`level`."""
        return self.marginal_interval(self.entry_level)[1]

    def marginal_interval(self, level: float) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)``: each entry's own central credible interval at ``level``
        (structural zeros 0, an entry that is its row's only move 1).

        Parameters
        ----------
        level : float
            In ``(0, 1)``.
        """
        if not 0 < level < 1:
            raise ChannelError(f"level = {level} but must be in (0, 1)", parameter="level")
        return self._interval((1 - level) / 2), self._interval((1 + level) / 2)

    def joint_mass(self, lower: np.ndarray, upper: np.ndarray, draws: int = 4000, rng: int = 0) -> float:
        """The posterior probability that the whole matrix lies in ``lower .. upper``,
        estimated from ``draws`` posterior draws.

        Parameters
        ----------
        lower, upper : numpy.ndarray
            ``(n, n)`` the box.
        draws : int
            Posterior draws.
        rng : int
            Seed of the draws.
        """
        generator = np.random.default_rng(rng)
        alpha = self.posterior
        inside = np.ones(draws, dtype=bool)
        for i, row in enumerate(alpha):
            allowed = row > 0
            sample = (
                generator.dirichlet(row[allowed], size=draws) if allowed.sum() > 1 else np.ones((draws, 1))
            )
            inside &= np.all(
                (sample >= lower[i, allowed] - 1e-15) & (sample <= upper[i, allowed] + 1e-15), axis=1
            )
        return float(inside.mean())

    def _interval(self, q: float) -> np.ndarray:
        from scipy.stats import beta

        alpha = self.posterior
        rest = alpha.sum(axis=1, keepdims=True) - alpha
        out = np.zeros_like(alpha)
        free = (alpha > 0) & (rest > 0)
        out[free] = beta.ppf(q, alpha[free], rest[free])
        out[(alpha > 0) & (rest == 0)] = 1.0  # the only allowed move of its row
        return out

    def sample_posterior(self, count: int, rng: np.random.Generator | int | None = None) -> list[DelayChain]:
        """Draw ``count`` transition matrices from the posterior, as chains.

        Parameters
        ----------
        count : int
            How many.
        rng : numpy.random.Generator, int or None
            Random generator or seed (SPEC 7).

        Returns
        -------
        list of DelayChain
        """
        count = positive_int(count, "count")
        rng = np.random.default_rng(rng)
        alpha = self.posterior
        chains = []
        for number in range(count):
            P = np.zeros_like(alpha)
            for i, row in enumerate(alpha):
                allowed = row > 0
                P[i, allowed] = rng.dirichlet(row[allowed])
            chains.append(
                DelayChain(self.chain.tau_max, self.chain.rho_max, P, name=f"posterior draw {number}")
            )
        return chains


def joint_boxes(
    fits: dict[str, ChainEstimate], level: float | None = None
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """A simultaneous credible set over several fitted chains at once: each of the ``K``
    free entries of all of them (:attr:`ChainEstimate.free_entries`) gets its central
    interval at ``1 - (1 - level) / K`` (Bonferroni), so that every chain lies in its box
    at once with posterior probability at least ``level``.

    Parameters
    ----------
    fits : dict
        ``{name: ChainEstimate}``.
    level : float, optional
        The joint level (the first fit's ``level`` by default).

    Returns
    -------
    dict
        ``{name: (lower, upper)}``.
    """
    if not fits:
        raise ChannelError("fits is empty: give at least one fitted chain", parameter="fits")
    level = next(iter(fits.values())).level if level is None else float(level)
    if not 0 < level < 1:
        raise ChannelError(f"level = {level} but must be in (0, 1)", parameter="level")
    count = max(sum(fit.free_entries for fit in fits.values()), 1)
    entry = 1.0 - (1.0 - level) / count
    return {name: fit.marginal_interval(entry) for name, fit in fits.items()}


def fit_delay_chain(
    trace: np.ndarray,
    tau_max: int,
    rho_max: int,
    *,
    pseudocount: float = 0.0,
    name: str = "trace",
    prior: float = 0.5,
    level: float = 0.95,
) -> ChainEstimate:
    """Estimate the transition matrix of paper (5) from an observed delay trace.

    Parameters
    ----------
    trace : array_like of int
        Observed equivalent delays ``tau(0), tau(1), ..``, e.g. from time stamps.
    tau_max, rho_max : int
        Bounds of the link.
    pseudocount : float, optional
        Added to every *allowed* count (Laplace smoothing); 0 gives the plain MLE.
    name : str, optional
        Name of the trace in error messages.
    prior : float, optional
        Weight of the Dirichlet prior on each allowed entry, for the credible intervals
        and posterior draws (1/2, Jeffreys' prior, by default); the point estimate ``P``
        does not depend on it.
    level : float, optional
        Probability of the credible intervals (0.95).

    Returns
    -------
    ChainEstimate

    Raises
    ------
    TraceError
        If the trace holds a value out of range or a transition the structure forbids
        (such a trace was not produced by a logic-ZOH link with these bounds).

    Notes
    -----
    Only the free entries of paper (5) are estimated; the structural zeros are known,
    which is why fewer samples are needed than for the full matrix of paper (9).
    """
    mask = allowed_transitions(tau_max, rho_max)
    probe = DelayChain(tau_max, rho_max, np.where(mask, 1.0, 0.0) / mask.sum(axis=1, keepdims=True))
    values = probe.check_trace(trace, name)
    if values.size < 2:
        raise TraceError(f"{name} has {values.size} sample; at least 2 are needed to count a transition")
    if pseudocount < 0 or not np.isfinite(pseudocount):
        raise ChannelError(f"pseudocount = {pseudocount} but must be a finite number >= 0")
    if not (np.isfinite(prior) and prior > 0):
        raise ChannelError(f"prior = {prior} but must be a finite number > 0", parameter="prior")
    if not 0 < level < 1:
        raise ChannelError(f"level = {level} but must be in (0, 1)", parameter="level")
    n = probe.n_states
    counts = np.zeros((n, n))
    np.add.at(counts, (values[:-1], values[1:]), 1.0)
    smoothed = counts + pseudocount * mask
    totals = smoothed.sum(axis=1)
    unvisited = tuple(int(i) for i in np.flatnonzero(counts.sum(axis=1) == 0))
    P = np.empty_like(smoothed)
    visited = totals > 0
    P[visited] = smoothed[visited] / totals[visited, None]
    P[~visited] = mask[~visited] / mask[~visited].sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        stderr = np.sqrt(P * (1 - P) / counts.sum(axis=1, keepdims=True))
    stderr[~(counts.sum(axis=1) > 0)] = np.nan
    chain = DelayChain(tau_max, rho_max, P, name="estimate")
    return ChainEstimate(
        counts=counts,
        P=chain.P,
        standard_error=stderr,
        unvisited=unvisited,
        chain=chain,
        prior=prior,
        level=level,
    )


def fit_segments(
    trace: np.ndarray | list[np.ndarray], tau_max: int, rho_max: int
) -> tuple[ChainEstimate, int]:
    """:func:`fit_delay_chain` on measured traces, and the number of transitions the
    model forbids that they hold.

    A real network can do what the chain cannot, e.g. a relay late by a whole period
    shows a delay beyond ``tau_max``: such transitions (and values past the bound) are
    not counted; the fit sums the counts of the segments between them, and of every
    trace when several are given (independent runs of the same link).

    Parameters
    ----------
    trace : numpy.ndarray or list of numpy.ndarray
        A link's measured equivalent delay per step, or several such traces.
    tau_max, rho_max : int
        The chain's bounds.
    """
    mask = allowed_transitions(tau_max, rho_max)
    bound = tau_max + rho_max
    traces = trace if isinstance(trace, list) else [trace]
    counts = np.zeros(mask.shape)
    forbidden = 0
    for one in traces:
        values = np.asarray(one, dtype=np.int64)
        inside = values <= bound
        ok = inside[:-1] & inside[1:]
        ok[ok] = mask[values[:-1][ok], values[1:][ok]]
        forbidden += int(np.sum(~ok))
        start = 0
        for cut in [*np.flatnonzero(~ok), values.size - 1]:
            segment = values[start : cut + 1]
            if segment.size >= 2 and np.all(segment <= bound):
                counts += fit_delay_chain(segment, tau_max, rho_max).counts
            start = cut + 1
    totals = counts.sum(axis=1, keepdims=True)
    P = np.where(
        totals > 0, counts / np.where(totals > 0, totals, 1.0), mask / mask.sum(axis=1, keepdims=True)
    )
    chain = DelayChain(tau_max, rho_max, P, name="fit of a measured trace")
    with np.errstate(invalid="ignore", divide="ignore"):
        stderr = np.sqrt(P * (1 - P) / totals)
    stderr[totals[:, 0] == 0] = np.nan
    unvisited = tuple(int(i) for i in np.flatnonzero(totals[:, 0] == 0))
    return ChainEstimate(
        counts=counts, P=chain.P, standard_error=stderr, unvisited=unvisited, chain=chain
    ), forbidden


def compose_delays(tau_ca: np.ndarray, tau_sc: np.ndarray, mode: Composition = "sum") -> np.ndarray:
    """Compose the two links' equivalent delays into the lumped delay ``d(k)``.

    Parameters
    ----------
    tau_ca, tau_sc : array_like of int
        ``(steps,)`` equivalent delays of the controller-actuator and sensor-controller
        links.
    mode : {"sum", "timestamp"}
        ``"sum"``: ``d(k) = tau_ca(k) + tau_sc(k)``, as the paper writes after its ref.
        [9]. ``"timestamp"``: ``d(k) = tau_ca(k) + tau_sc(k - tau_ca(k))``, exact: the
        sequence held at ``k`` was sent at ``k - tau_ca(k)`` and computed from the state
        the controller held then.

    Returns
    -------
    numpy.ndarray
        ``(steps,)`` lumped delay, before the actuator's logic ZOH (:func:`logic_zoh`).
    """
    ca = np.asarray(tau_ca, dtype=np.int64)
    sc = np.asarray(tau_sc, dtype=np.int64)
    if ca.shape != sc.shape or ca.ndim != 1:
        raise TraceError(f"tau_ca has shape {ca.shape} and tau_sc {sc.shape}; both must be (steps,)")
    if mode == "sum":
        return ca + sc
    if mode == "timestamp":
        sent = np.arange(ca.size) - ca
        if np.any(sent < 0):
            k = int(np.flatnonzero(sent < 0)[0])
            raise TraceError(f"tau_ca[{k}] = {ca[k]} > k = {k}: a sequence cannot be sent before time 0")
        return ca + sc[sent]
    raise ChannelError(f"compose = {mode!r} but must be one of {COMPOSITIONS}")


def logic_zoh(lumped: np.ndarray) -> np.ndarray:
    """Apply the actuator's logic ZOH: ``d_a(k) = min(d(k), d_a(k-1) + 1, k)``.

    The ZOH keeps the sequence with the newest stamp, so the applied delay grows by at
    most one step per sample, and no sequence older than time 0 exists.

    Parameters
    ----------
    lumped : numpy.ndarray
        ``(steps,)`` lumped delays.

    Returns
    -------
    numpy.ndarray
        ``(steps,)`` applied delay.
    """
    lumped = np.asarray(lumped, dtype=np.int64)
    applied = np.empty_like(lumped)
    previous = -1
    for k, d in enumerate(lumped.tolist()):
        previous = min(d, previous + 1, k)
        applied[k] = previous
    return applied


def check_lumped_trace(trace: ArrayLike, name: str = "delays") -> np.ndarray:
    """Return ``trace`` as an int array, or raise :class:`TraceError` at the first
    sample that is negative, exceeds ``k`` or grows by more than one step.

    Parameters
    ----------
    trace : array_like
        Delays per step.
    name : str
        Its name in error messages.
    """
    values = np.asarray(trace)
    if values.ndim != 1 or values.size == 0:
        raise TraceError(f"{name} must be a non-empty 1-D sequence of integers; got shape {values.shape}")
    if values.dtype.kind not in "iuf":  # text, objects, booleans
        raise TraceError(f"{name} must hold integers; got {values[:1].tolist()[0]!r} ({values.dtype})")
    if not np.all(np.isfinite(values)) or np.any(values != np.round(values)):
        k = int(np.flatnonzero(~np.isfinite(values) | (values != np.round(values)))[0])
        raise TraceError(f"{name}[{k}] = {values[k]} is not an integer")
    values = values.astype(np.int64)
    for k, d in enumerate(values.tolist()):
        if d < 0:
            raise TraceError(f"{name}[{k}] = {d} is negative; delays must be >= 0")
        if d > k:
            raise TraceError(f"{name}[{k}] = {d} > k = {k}: no sequence was computed before time 0")
        if k and d > values[k - 1] + 1:
            raise TraceError(
                f"{name}[{k}] = {d} but {name}[{k - 1}] = {values[k - 1]}: the logic ZOH lets "
                "the delay grow by at most one step per sample"
            )
    return values


@dataclass(frozen=True, eq=False)
class DelayTrace:
    """One realization of the network: what the actuator and the controller received.

    Attributes
    ----------
    lumped : numpy.ndarray
        ``(steps,)`` lumped delay ``d(k)`` (paper's ``tau_hat(k)``).
    applied : numpy.ndarray
        ``(steps,)`` delay after the actuator's logic ZOH: the actuator at ``k`` holds
        the sequence computed from the state stamped ``k - applied[k]``.
    received : numpy.ndarray
        ``(steps,)`` booleans: ``received[j]`` when the state packet stamped ``j``
        reached the controller (used for error feedback, paper (18)-(20)).
    ca, sc : numpy.ndarray or None
        Per-link equivalent delays, when the trace was drawn from two chains.
    dropouts_ca, dropouts_sc : int
        Samples each link spent in a dropout state (``> tau_max``).
    """

    lumped: np.ndarray
    applied: np.ndarray
    received: np.ndarray
    ca: np.ndarray | None = None
    sc: np.ndarray | None = None
    dropouts_ca: int = 0
    dropouts_sc: int = 0

    @property
    def steps(self) -> int:
        """Number of samples."""
        return int(self.lumped.size)

    @classmethod
    def from_lumped(cls, delays: np.ndarray, name: str = "delays") -> DelayTrace:
        """Build a trace from lumped delays alone (``cpsmc simulate --delays``).

        The trace is checked with :func:`check_lumped_trace`. Without per-link data,
        the controller is taken to have received exactly the states whose sequences
        the actuator applied (the least information consistent with the trace).
        """
        values = check_lumped_trace(delays, name)
        received = np.zeros(values.size, dtype=bool)
        received[np.arange(values.size) - values] = True
        return cls(lumped=values, applied=values.copy(), received=received)

    @classmethod
    def from_links(
        cls,
        tau_ca: ArrayLike,
        tau_sc: ArrayLike,
        compose: Composition = "timestamp",
        tau_max: tuple[int, int] | None = None,
    ) -> DelayTrace:
        """Build a trace from the two links' observed equivalent delays, without chains
        (``cpsmc simulate --link-delays``, traces from ``cpsmc network``).

        Each link's trace is checked as a logic-ZOH trace (:func:`check_lumped_trace`:
        ``0 <= tau(k) <= k``, growing by at most one step); they are composed by
        :func:`compose_delays` and the actuator's :func:`logic_zoh`, and the controller
        received the states ``k - tau_sc(k)``.

        Parameters
        ----------
        tau_ca, tau_sc : array_like of int
            ``(steps,)`` equivalent delays of the controller-actuator and
            sensor-controller links.
        compose : {"sum", "timestamp"}
            How they compose (``"timestamp"``: as the packets do).
        tau_max : (int, int), optional
            ``(tau_max_ca, tau_max_sc)``, to count each link's dropout steps.
        """
        ca = check_lumped_trace(tau_ca, "tau_ca")
        sc = check_lumped_trace(tau_sc, "tau_sc")
        if ca.size != sc.size:
            raise TraceError(f"tau_ca has {ca.size} samples but tau_sc has {sc.size}; give equal lengths")
        lumped = compose_delays(ca, sc, compose)
        received = np.zeros(ca.size, dtype=bool)
        received[np.arange(sc.size) - sc] = True
        return cls(
            lumped=lumped,
            applied=logic_zoh(lumped),
            received=received,
            ca=ca,
            sc=sc,
            dropouts_ca=int(np.sum(ca > tau_max[0])) if tau_max else 0,
            dropouts_sc=int(np.sum(sc > tau_max[1])) if tau_max else 0,
        )

    @classmethod
    def delay_free(cls, steps: int) -> DelayTrace:
        """A trace with no delay and no dropout."""
        steps = positive_int(steps, "steps")
        zeros = np.zeros(steps, dtype=np.int64)
        return cls(
            lumped=zeros,
            applied=zeros.copy(),
            received=np.ones(steps, dtype=bool),
            ca=zeros.copy(),
            sc=zeros.copy(),
        )


@dataclass(frozen=True, eq=False)
class Network:
    """The two links of the loop (Fig. 1) and how their delays compose.

    Parameters
    ----------
    ca : DelayChain
        Controller-actuator link (``Pi`` in the paper).
    sc : DelayChain
        Sensor-controller link (``Delta``).
    compose : {"sum", "timestamp"}
        See :func:`compose_delays`.
    """

    ca: DelayChain
    sc: DelayChain
    compose: Composition = "sum"

    def __post_init__(self) -> None:
        for name in ("ca", "sc"):
            if not isinstance(getattr(self, name), DelayChain):
                raise ChannelError(
                    f"{name} must be a DelayChain; got {type(getattr(self, name)).__name__}", parameter=name
                )
        if self.compose not in COMPOSITIONS:
            raise ChannelError(f"compose = {self.compose!r} but must be one of {COMPOSITIONS}")

    @property
    def bound(self) -> int:
        """Upper bound of the lumped delay, ``tau_bar = tau_ca + rho_ca + tau_sc + rho_sc``
        (paper (24)); the paper sets ``M = bound + 1``."""
        return self.ca.bound + self.sc.bound

    def sample(self, steps: int, rng: np.random.Generator | int | None = None) -> DelayTrace:
        """Draw both links (C-A first, then S-C, from one generator) and compose them.

        Returns
        -------
        DelayTrace
        """
        rng = np.random.default_rng(rng)
        ca = self.ca.sample(steps, rng)
        sc = self.sc.sample(steps, rng)
        return self.trace_from_links(ca, sc)

    def trace_from_links(self, tau_ca: np.ndarray, tau_sc: np.ndarray) -> DelayTrace:
        """Compose observed or sampled per-link traces into a :class:`DelayTrace`: each
        checked against its chain's structure, then :meth:`DelayTrace.from_links`."""
        ca = self.ca.check_trace(tau_ca, "tau_ca")
        sc = self.sc.check_trace(tau_sc, "tau_sc")
        return DelayTrace.from_links(ca, sc, self.compose, tau_max=(self.ca.tau_max, self.sc.tau_max))
