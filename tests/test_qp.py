"""Constraint data, the QP data and cpsmc's own residuals."""

import numpy as np
import pytest

from cpsmc import ProblemError
from cpsmc.qp.problem import InputConstraints, SequenceQP

INF = np.inf


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            dict(u_min=5, u_max=3),
            r"u_min\[0\] = 5 > u_max\[0\] = 3; each lower limit must be <= its upper limit",
        ),
        (dict(du_min=[-1, 2], du_max=[1, 1]), r"du_min\[1\] = 2 > du_max\[1\] = 1"),
        (dict(u_min=[0, 1, 2]), r"u_min has 3 entries but there are m = 2 inputs"),
        (dict(u_max=[1, np.nan]), r"u_max\[1\] is NaN; use a finite number, or \+-inf for no limit"),
        (dict(u_min=INF), r"u_min cannot be \+inf and u_max cannot be -inf"),
        (dict(du_max=-INF), r"du_min cannot be \+inf and du_max cannot be -inf"),
        (dict(du_min=0.5, du_max=1.0), r"the rate range must contain 0"),
        (dict(u_max="big"), r"u_max must be a number or 2 numbers"),
        (dict(u_max=True), r"u_max must be a number or 2 numbers"),
    ],
)
def test_bad_constraints(kwargs, message):
    with pytest.raises(ProblemError, match=message):
        InputConstraints(2, **kwargs)


def test_defaults_and_broadcasting():
    c = InputConstraints(2, u_max=[1, INF], du_min=-3)
    np.testing.assert_array_equal(c.u_min, [-INF, -INF])
    np.testing.assert_array_equal(c.u_max, [1, INF])
    np.testing.assert_array_equal(c.du_min, [-3, -3])
    assert c.active and c.has_rate_limits
    assert not InputConstraints(2).active


def test_feasibility_is_exact():
    c = InputConstraints(1, -1.0, 1.0, -0.5, 0.5)
    assert c.feasible(np.array([0.0]), 9)
    # from 2.0 the input can reach [1.5, 2.5] after one step: outside [-1, 1]
    assert not c.feasible(np.array([2.0]), 1)
    # from 1.4 it reaches 0.9 in one step: feasible
    assert c.feasible(np.array([1.4]), 5)
    # a rate limit alone never makes the problem infeasible
    assert InputConstraints(1, du_min=-0.1, du_max=0.1).feasible(np.array([100.0]), 9)


def test_clip_sequence_and_violation():
    c = InputConstraints(2, -40, 40, -20, 20)
    U = np.array([[77.0, -83.0], [70.0, -60.0], [10.0, 0.0]])
    clipped = c.clip_sequence(U, np.zeros(2))
    # the notes: clipping the closed form at x0 gives [+20, -20] first
    np.testing.assert_array_equal(clipped[0], [20, -20])
    np.testing.assert_array_equal(clipped[1], [40, -40])
    np.testing.assert_array_equal(clipped[2], [20, -20])
    assert c.violation(clipped, np.zeros(2)) == 0.0
    assert c.violation(U, np.zeros(2)) == pytest.approx(83 - 20)  # u2 drops by 83 > 20


def test_bounds_carry_u_prev_in_the_first_rate_rows():
    c = InputConstraints(2, -40, 40, -20, 20)
    qp = SequenceQP(np.eye(6), c, 3)
    lower, upper = qp.bounds(np.array([5.0, -5.0]))
    np.testing.assert_array_equal(lower[6:8], [-15, -25])
    np.testing.assert_array_equal(upper[6:8], [25, 15])
    np.testing.assert_array_equal(upper[8:], 20)
    U = np.arange(6.0)
    np.testing.assert_array_equal(qp.A @ U, np.concatenate([U, [0, 1, 2, 2, 2, 2]]))


def test_residuals_detect_a_non_optimal_point():
    c = InputConstraints(1, -1.0, 1.0)
    qp = SequenceQP(np.eye(2), c, 2)
    q = np.array([-3.0, 0.5])  # unconstrained minimizer [3, -0.5]; optimum [1, -0.5]
    lower, upper = qp.bounds(np.zeros(1))
    primal, kkt = qp.residuals(np.array([1.0, -0.5]), q, lower, upper)
    assert primal == 0 and kkt < 1e-12
    primal, kkt = qp.residuals(np.array([0.5, -0.5]), q, lower, upper)  # feasible, not optimal
    assert primal == 0 and kkt == pytest.approx(2.5 / 3)
    primal, _ = qp.residuals(np.array([3.0, -0.5]), q, lower, upper)
    assert primal == pytest.approx(2.0)
    assert all(np.isnan(qp.residuals(np.array([np.nan, 0.0]), q, lower, upper)))


def test_hessian_size_is_checked():
    with pytest.raises(ProblemError, match=r"hessian has shape \(3, 3\) but must be \(4, 4\)"):
        SequenceQP(np.eye(3), InputConstraints(2), 2)
