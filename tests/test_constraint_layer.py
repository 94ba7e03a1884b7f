"""The constraint layer on every backend: state, output and linear bounds, hard and soft,
against an independent active-set solve of the full QP (tests/reference)."""

import numpy as np
import pytest

from cpsmc import BackendNotFound, ProblemError
from cpsmc.qp.backends import tolerance
from cpsmc.qp.backends.casadi_ import PLUGINS
from cpsmc.qp.constrained import ConstrainedLaw, SolverConfig
from cpsmc.qp.constraints import ConstraintSet, LinearConstraint, OutputBox, StateBox
from cpsmc.qp.problem import Status

from .conftest import X0, A, B
from .reference import constraint_problems

INF = np.inf
LIMITS = {
    "u_min": np.full(2, -40.0),
    "u_max": np.full(2, 40.0),
    "du_min": np.full(2, -20.0),
    "du_max": np.full(2, 20.0),
}
N, M = 12, 9
SELECT_X3_AT_4 = np.zeros((1, 3 * N))
SELECT_X3_AT_4[0, 3 * 3 + 2] = 1.0
SUM_U1 = np.zeros((1, 2 * M))
SUM_U1[0, ::2] = 1.0

#: name -> (cpsmc bounds and weights, the same problem for the reference)
PROBLEMS = {
    "hard state box": (
        dict(bounds=[StateBox(x_min=[-INF, -INF, -1.0], x_max=[INF, INF, 2.0])]),
        dict(bounds=[("state", dict(lower=[-INF, -INF, -1.0], upper=[INF, INF, 2.0], soft=False))]),
    ),
    "soft box that must be violated": (
        dict(bounds=[StateBox(x_max=[INF, INF, -6.0], soft=True)], soft_l1=10.0, soft_l2=100.0),
        dict(
            bounds=[("state", dict(lower=[-INF] * 3, upper=[INF, INF, -6.0], soft=True))],
            soft_l1=10.0,
            soft_l2=100.0,
        ),
    ),
    "output box": (
        dict(bounds=[OutputBox([[1.0, 1.0, 0.0]], y_min=-1.0, y_max=1.0)]),
        dict(bounds=[("output", dict(C=[[1.0, 1.0, 0.0]], lower=[-1.0], upper=[1.0], soft=False))]),
    ),
    "linear constraint": (
        dict(
            bounds=[
                LinearConstraint(h=[3.0], G_x=SELECT_X3_AT_4),
                LinearConstraint(h=[100.0], G_u=SUM_U1, name="sum_u1"),
            ]
        ),
        dict(
            bounds=[
                (
                    "linear",
                    dict(
                        G_x=SELECT_X3_AT_4,
                        G_u=np.zeros((1, 2 * M)),
                        F=np.zeros((1, 3)),
                        h=np.array([3.0]),
                        soft=False,
                    ),
                ),
                (
                    "linear",
                    dict(
                        G_x=np.zeros((1, 3 * N)),
                        G_u=SUM_U1,
                        F=np.zeros((1, 3)),
                        h=np.array([100.0]),
                        soft=False,
                    ),
                ),
            ]
        ),
    ),
    "soft and hard together": (
        dict(
            bounds=[StateBox(x_max=[INF, INF, 2.0]), OutputBox([[1.0, 1.0, 0.0]], y_max=0.5, soft=True)],
            soft_l1=50.0,
            soft_l2=500.0,
        ),
        dict(
            bounds=[
                ("state", dict(lower=[-INF] * 3, upper=[INF, INF, 2.0], soft=False)),
                ("output", dict(C=[[1.0, 1.0, 0.0]], lower=[-INF], upper=[0.5], soft=True)),
            ],
            soft_l1=50.0,
            soft_l2=500.0,
        ),
    ),
}
QPSOLVERS = ("clarabel", "daqp", "highs", "osqp", "piqp", "proxqp", "quadprog")
SOLVERS = (
    ["osqp", "daqp"]
    + [f"qpsolvers:{s}" for s in QPSOLVERS]
    + [f"casadi:{p}" for p in PLUGINS]
    + [f"casadi-opti:{p}" for p in PLUGINS]
)
STATES = (X0, np.array([0.4, -0.2, 0.9]))
#: measured: cpsmc reports these as status error (no crash, the fallback runs)
KNOWN_FAILURES = {
    (
        "casadi-opti:highs",
        "soft and hard together",
    ): "HiGHS called through CasADi Opti answers 'Unbounded' on this QP (casadi:highs solves it)",
}
U_PREV = (np.zeros(2), np.array([5.0, -3.0]))


def planner(law, problem, backend, **config):
    try:
        return ConstrainedLaw(
            law, ConstraintSet(2, -40, 40, -20, 20, **problem), SolverConfig(backend, **config)
        )
    except BackendNotFound as exc:
        pytest.skip(f"{backend} not installed: {exc}")


@pytest.fixture(scope="module")
def references():
    from cpsmc import Plant, SlidingSurface

    from .conftest import (
        C,
        make_law,  # noqa: F401 - the law is rebuilt below for module scope
    )

    law = make_law(SlidingSurface(C, Plant(A, B, 0.01)))
    out = {}
    for name, (_, reference) in PROBLEMS.items():
        for i, (x, u_prev) in enumerate(zip(STATES, U_PREV, strict=True)):
            problem = {**LIMITS, **reference}
            out[name, i] = constraint_problems.solve(
                problem, law.hessian, law.sequence(x), x, u_prev, A, B, N, M
            )
    return out


@pytest.mark.parametrize("backend", SOLVERS)
@pytest.mark.parametrize("name", list(PROBLEMS))
@pytest.mark.slow
def test_every_backend_solves_every_constraint_type(law, references, backend, name):
    if (backend, name) in KNOWN_FAILURES:
        pytest.xfail(KNOWN_FAILURES[backend, name])
    tol = tolerance(backend)
    solver = planner(law, PROBLEMS[name][0], backend, fast_path=False)
    for i, (x, u_prev) in enumerate(zip(STATES, U_PREV, strict=True)):
        U_ref, slack_ref = references[name, i]
        result = solver.solve(x, u_prev=u_prev)
        assert result.status is Status.SOLVED, (name, i, result.status, result.raw_status)
        assert result.primal_residual <= tol.primal
        scale = max(1.0, float(np.max(np.abs(U_ref))))
        np.testing.assert_allclose(
            result.U, U_ref, rtol=0, atol=tol.exact * scale, err_msg=f"{name}, state {i}"
        )
        if slack_ref.size:
            np.testing.assert_allclose(result.slack, slack_ref, rtol=0, atol=tol.exact * scale)


def test_the_reference_problems_have_active_bounds(law, references):
    for name in PROBLEMS:
        U_ref, _ = references[name, 0]
        assert np.max(np.abs(U_ref - law.sequence(X0))) > 1.0, name  # else the test would prove nothing
    _, slack = references["soft box that must be violated", 0]
    assert slack.max() > 1.0


def test_soft_with_huge_weights_equals_hard_when_hard_is_feasible(law):
    hard = planner(law, PROBLEMS["hard state box"][0], "daqp", fast_path=False).solve(X0)
    soft = planner(
        law,
        dict(
            bounds=[StateBox(x_min=[-INF, -INF, -1.0], x_max=[INF, INF, 2.0], soft=True)],
            soft_l1=1e6,
            soft_l2=1e3,
        ),
        "daqp",
        fast_path=False,
    ).solve(X0)
    assert soft.status is Status.SOLVED
    np.testing.assert_allclose(soft.U, hard.U, rtol=0, atol=1e-6)
    assert np.max(soft.slack) < 1e-9  # an exact penalty: no slack is used


def test_infeasible_hard_bounds_are_a_status_and_soft_removes_it(law):
    # x3(k+1|k) = 0.039 + B[2] u(k) >= 0.039 - 5.6 with |u(k)| <= 20 (rate limit from 0)
    impossible = dict(bounds=[StateBox(x_max=[INF, INF, -6.0])])
    for backend in ("daqp", "osqp"):
        result = planner(law, impossible, backend, fast_path=False).solve(X0)
        assert result.status is Status.INFEASIBLE, (backend, result.status)
        U, result, fell_back = planner(law, impossible, backend, fallback="clip").plan(X0, None, np.zeros(2))
        assert fell_back and U is not None
    soft = planner(law, PROBLEMS["soft box that must be violated"][0], "daqp").solve(X0)
    assert soft.status is Status.SOLVED


def test_loose_bounds_give_the_closed_form_on_every_backend(law):
    loose = dict(
        bounds=[StateBox(x_min=-1e4, x_max=1e4), OutputBox([[1.0, 0.0, 0.0]], y_max=1e4, soft=True)],
        soft_l1=1.0,
        soft_l2=1.0,
    )
    loose_limits = ConstraintSet(2, -1e4, 1e4, -1e4, 1e4, **loose)
    for backend in ("daqp", "osqp", "qpsolvers:proxqp", "casadi:qpoases"):
        result = ConstrainedLaw(law, loose_limits, SolverConfig(backend, fast_path=False)).solve(X0)
        np.testing.assert_allclose(result.U, law.sequence(X0), rtol=0, atol=tolerance(backend).exact * 100)
    fast = ConstrainedLaw(law, loose_limits, SolverConfig("daqp")).solve(X0)
    assert fast.fast_path and np.array_equal(fast.U, law.sequence(X0))


def test_soft_l2_zero_is_refused_where_strict_convexity_is_needed(law):
    problem = dict(bounds=[StateBox(x_max=[INF, INF, 2.0], soft=True)], soft_l1=10.0, soft_l2=0.0)
    with pytest.raises(
        ProblemError, match=r"^soft_l2 = 0 but backend 'daqp' needs a strictly convex QP: set soft_l2 > 0"
    ):
        ConstrainedLaw(law, ConstraintSet(2, -40, 40, -20, 20, **problem), SolverConfig("daqp"))
    result = planner(law, problem, "osqp", fast_path=False).solve(X0)  # OSQP takes it
    assert result.status is Status.SOLVED


def test_a_casadi_hook_adds_a_nonlinear_constraint(law):
    pytest.importorskip("casadi")
    radius = 25.0

    def disk(opti, U, X, x, u_prev):  # |u(k+j)|_2 <= 25: a round limit no box can state
        for j in range(M):
            opti.subject_to(U[2 * j] ** 2 + U[2 * j + 1] ** 2 <= radius**2)

    boxed = planner(law, {}, "daqp", fast_path=False).solve(X0)
    assert np.max(np.hypot(boxed.U[:, 0], boxed.U[:, 1])) > radius + 1  # the box alone breaks the disk
    hooked = planner(law, {}, "casadi-opti:ipopt", hook=disk).solve(X0)
    assert hooked.status is Status.SOLVED, hooked.raw_status
    assert np.all(np.hypot(hooked.U[:, 0], hooked.U[:, 1]) <= radius + 1e-6)
    assert hooked.primal_residual <= tolerance("casadi-opti:ipopt").primal  # and the QP rows still hold
    with pytest.raises(ProblemError, match="a hook needs a casadi-opti backend"):
        planner(law, {}, "daqp", hook=disk)


def test_the_hook_sees_the_predicted_states(law):
    pytest.importorskip("casadi")

    def cap_x3(opti, U, X, x, u_prev):
        opti.subject_to(X[2::3] <= 2.0)  # the same as StateBox(x_max=[inf, inf, 2])

    hooked = planner(law, {}, "casadi-opti:ipopt", hook=cap_x3).solve(X0)
    boxed = planner(
        law,
        PROBLEMS["hard state box"][0] | {"bounds": [StateBox(x_max=[INF, INF, 2.0])]},
        "daqp",
        fast_path=False,
    ).solve(X0)
    np.testing.assert_allclose(hooked.U, boxed.U, rtol=0, atol=1e-5)


BAD = [
    (lambda: StateBox(x_min=[0, 1], x_max=[1, 0]), r"x_min\[1\] = 1 > x_max\[1\] = 0"),
    (lambda: StateBox(x_max=[np.nan, 1]), r"x_max\[0\] is NaN"),
    (lambda: StateBox(x_min=[0, 0], x_max=[1, 1, 1]), r"x_min has 2 entries but x_max has 3"),
    (lambda: StateBox(), r"give x_min or x_max"),
    (lambda: StateBox(x_max=[-np.inf]), r"x_max cannot hold -inf"),
    (lambda: StateBox(x_max=1, soft="yes"), r"soft must be true or false"),
    (lambda: OutputBox(y_max=1), r"y_C \(the output matrix\) is required"),
    (lambda: LinearConstraint(h=[1.0]), r"needs G_x or G_u"),
    (lambda: LinearConstraint(h=[1.0, 2.0], G_u=np.ones((1, 18))), r"G_u has 1 rows but h has 2 entries"),
    (
        lambda: ConstraintSet(2, bounds=[StateBox(x_max=1, soft=True)]),
        r"soft bounds need soft_l1 > 0 or soft_l2 > 0",
    ),
    (
        lambda: ConstraintSet(2, bounds=[StateBox(x_max=1)], soft_l1=-1.0),
        r"soft_l1 = -1.0 but must be a finite number >= 0",
    ),
    (lambda: ConstraintSet(2, bounds=[(1, 2)]), r"bounds\[0\] is a tuple"),
]


@pytest.mark.parametrize(("make", "message"), BAD)
def test_bad_bounds(make, message):
    with pytest.raises(ProblemError, match=message):
        make()


def test_bounds_are_checked_against_the_model(law):
    with pytest.raises(ProblemError, match=r"x_max has 2 entries but must have 1 or 3"):
        ConstrainedLaw(law, ConstraintSet(2, bounds=[StateBox(x_max=[1.0, 2.0])]))
    with pytest.raises(ProblemError, match=r"y_C has shape \(1, 2\) but must be \(p, n\) with n = 3"):
        ConstrainedLaw(law, ConstraintSet(2, bounds=[OutputBox([[1.0, 0.0]], y_max=1.0)]))
    with pytest.raises(ProblemError, match=r"G_x has shape \(1, 30\) but must be \(1, 36\)"):
        ConstrainedLaw(law, ConstraintSet(2, bounds=[LinearConstraint(h=[1.0], G_x=np.ones((1, 30)))]))
