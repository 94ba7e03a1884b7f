"""An independent primal active-set QP solver, for the tests of the constraint layer.

Solves ``min 1/2 z' P z + q' z`` s.t. ``lower <= A z <= upper`` with ``P`` positive
definite (Nocedal & Wright, Numerical Optimization, Algorithm 16.3): a feasible start
from a phase-1 linear program (scipy's HiGHS), then equality-constrained steps on a
working set, adding the blocking constraint or dropping the one with the most negative
multiplier, until the multipliers are all nonnegative. The start is a point deep inside
the feasible set (a phase-1 LP), so the working set starts empty. It shares no code with cpsmc's
backends: only numpy's linear solves and the phase-1 LP.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize


def inequalities(A, lower, upper):
    """``G z <= h`` from two-sided rows (the finite sides only)."""
    up, lo = np.isfinite(upper), np.isfinite(lower)
    return np.vstack([A[up], -A[lo]]), np.concatenate([upper[up], -lower[lo]])


def feasible_start(G, h, n):
    """A point deep inside ``G z <= h``: maximize the smallest slack ``t <= 1`` (an LP)."""
    c = np.zeros(n + 1)
    c[-1] = -1.0
    A_ub = np.hstack([G, np.ones((G.shape[0], 1))])
    result = scipy.optimize.linprog(
        c, A_ub=A_ub, b_ub=h, bounds=[(None, None)] * n + [(None, 1.0)], method="highs"
    )
    if result.status != 0 or result.x[-1] < 0:
        raise ValueError("infeasible")
    return result.x[:n]


def solve(P, q, A, lower, upper, tol=1e-10, max_iter=2000):
    """The exact minimizer (to rounding) and the number of iterations."""
    G, h = inequalities(A, lower, upper)
    n = P.shape[0]
    z = feasible_start(G, h, n)
    working: list[int] = []  # z is interior: nothing is active yet
    for iteration in range(max_iter):
        g = P @ z + q
        W = G[working]
        k = len(working)
        kkt = np.block([[P, W.T], [W, np.zeros((k, k))]])
        solution = np.linalg.solve(kkt, np.concatenate([-g, np.zeros(k)]))
        p, multipliers = solution[:n], solution[n:]
        if np.max(np.abs(p)) <= tol * max(1.0, np.max(np.abs(z))):
            if k == 0 or multipliers.min() >= -tol * max(1.0, np.abs(multipliers).max()):
                return z, iteration
            working.pop(int(np.argmin(multipliers)))
            continue
        Gp = G @ p
        slack = h - G @ z
        step, blocking = 1.0, None
        for i in np.flatnonzero(Gp > 1e-14):
            if i in working:
                continue
            ratio = max(slack[i], 0.0) / Gp[i]
            if ratio < step:
                step, blocking = ratio, int(i)
        z = z + step * p
        if blocking is not None:
            working.append(blocking)
    raise RuntimeError(f"the active-set method did not converge in {max_iter} iterations")
