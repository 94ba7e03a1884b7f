"""Every QP backend on the same problems, with the tolerances of one registry (cpsmc.qp.backends.registry)."""

from pathlib import Path

import numpy as np
import pytest

from cpsmc import BackendNotFound, ProblemError
from cpsmc.qp.backends import make_backend, parse_backend, tolerance
from cpsmc.qp.backends.base import KEYWORDS, status_from_text
from cpsmc.qp.backends.casadi_ import PLUGINS
from cpsmc.qp.backends.registry import CASADI_STATUS as UNIFIED_STATUS
from cpsmc.qp.constrained import ConstrainedLaw, SolverConfig
from cpsmc.qp.probe import installed_backends
from cpsmc.qp.problem import InputConstraints, SequenceQP, Status

from .conftest import X0

REFERENCE = np.load(Path(__file__).parent / "reference" / "qp_reference.npz")
QPSOLVERS = ("clarabel", "daqp", "highs", "osqp", "piqp", "proxqp", "quadprog")
SOLVERS = (
    ["osqp", "daqp"]
    + [f"qpsolvers:{s}" for s in QPSOLVERS]
    + [f"casadi:{p}" for p in PLUGINS]
    + [f"casadi-opti:{p}" for p in PLUGINS]
)
PAPER_LIMITS = InputConstraints(2, -40, 40, -20, 20)


def constrained(law, constraints, backend, **config):
    """A ConstrainedLaw, or a clean skip naming what to install."""
    try:
        return ConstrainedLaw(law, constraints, SolverConfig(backend=backend, **config))
    except BackendNotFound as exc:
        pytest.skip(f"{backend} not installed: {exc}")


def reference_case(i):
    keys = ("u_min", "u_max", "du_min", "du_max")
    limits = InputConstraints(2, *(REFERENCE[k][i] for k in keys))
    return REFERENCE["x"][i], REFERENCE["u_prev"][i], limits, REFERENCE["U"][i]


@pytest.mark.parametrize("backend", SOLVERS)
def test_unconstrained_equals_the_closed_form(law, backend):
    tol = tolerance(backend)
    rng = np.random.default_rng(0)
    for limits in (InputConstraints(2), InputConstraints(2, -1e4, 1e4, -1e4, 1e4)):
        solver = constrained(law, limits, backend, fast_path=False)
        for x in (X0, *(X0 * rng.uniform(-1, 1, 3) for _ in range(3))):
            result = solver.solve(x)
            assert result.status is Status.SOLVED, result
            assert not result.fast_path
            np.testing.assert_allclose(result.U, law.sequence(x), rtol=0, atol=tol.exact)


@pytest.mark.parametrize("backend", SOLVERS)
def test_constrained_equals_the_active_set_reference(law, backend):
    tol = tolerance(backend)
    for i in range(REFERENCE["x"].shape[0]):
        x, u_prev, limits, U_ref = reference_case(i)
        result = constrained(law, limits, backend, fast_path=False).solve(x, u_prev=u_prev)
        assert result.status is Status.SOLVED, (i, result)
        assert result.primal_residual <= tol.primal and result.kkt_residual <= tol.kkt
        np.testing.assert_allclose(result.U, U_ref, rtol=0, atol=tol.exact, err_msg=f"case {i}")


def test_the_qp_is_not_the_clipped_closed_form(law):
    """PAPER_NOTES / issue: at x0 with u_prev = 0 the exact first input is [20, 20]."""
    exact = constrained(law, PAPER_LIMITS, "daqp").solve(X0)
    clipped = constrained(law, PAPER_LIMITS, "closed-form-clip").solve(X0)
    np.testing.assert_allclose(exact.U[0], [20, 20], atol=1e-9)
    np.testing.assert_allclose(clipped.U[0], [20, -20], atol=1e-12)
    assert clipped.primal_residual == 0.0  # feasible, but not optimal
    unconstrained = constrained(law, PAPER_LIMITS, "closed-form").solve(X0)
    np.testing.assert_allclose(unconstrained.U, law.sequence(X0))
    assert unconstrained.primal_residual > 40


#: options that stop each solver after one iteration, and what it must then report
ITERATION_LIMIT = {
    "osqp": ({"max_iter": 1, "polishing": False}, Status.MAX_ITER),
    "daqp": ({"iter_limit": 1}, Status.MAX_ITER),
    "qpsolvers:osqp": ({"max_iter": 1, "polishing": False}, Status.MAX_ITER),
    "qpsolvers:proxqp": ({"max_iter": 1}, Status.MAX_ITER),
    "qpsolvers:piqp": ({"max_iter": 1}, Status.MAX_ITER),
    "qpsolvers:clarabel": ({"max_iter": 1}, Status.MAX_ITER),
    "qpsolvers:highs": ({"qp_iteration_limit": 1}, None),  # qpsolvers passes no status: not SOLVED
    "qpsolvers:daqp": ({"iter_limit": 1}, None),
    "casadi:qpoases": ({"nWSR": 1}, Status.MAX_ITER),
    "casadi:osqp": ({"osqp": {"max_iter": 1, "polish": False}}, Status.MAX_ITER),
    "casadi:daqp": ({"daqp": {"iter_limit": 1}}, Status.MAX_ITER),
    "casadi:proxqp": ({"proxqp": {"max_iter": 1}}, Status.MAX_ITER),
    "casadi:highs": ({"highs": {"qp_iteration_limit": 1}}, Status.MAX_ITER),
    "casadi-opti:qpoases": ({"nWSR": 1}, None),  # the compiled Opti function gives no status
    "casadi-opti:osqp": ({"osqp": {"max_iter": 1, "polish": False}}, None),
    "casadi-opti:daqp": ({"daqp": {"iter_limit": 1}}, None),
    "casadi-opti:proxqp": ({"proxqp": {"max_iter": 1}}, None),
    "casadi-opti:highs": ({"highs": {"qp_iteration_limit": 1}}, None),
}


@pytest.mark.parametrize("backend", sorted(ITERATION_LIMIT))  # quadprog has no iteration limit
def test_a_forced_iteration_limit_is_never_taken_as_optimal(law, backend):
    options, expected = ITERATION_LIMIT[backend]
    result = constrained(law, PAPER_LIMITS, backend, fast_path=False, options=options).solve(X0)
    assert result.status is not Status.SOLVED
    if expected is not None:
        assert result.status is expected, result


@pytest.mark.parametrize("backend", SOLVERS)
def test_infeasible_gives_infeasible(law, backend):
    # the previous input 100 is outside |u| <= 40 and may move by 20 per step only
    result = constrained(law, PAPER_LIMITS, backend, fast_path=False).solve(X0, u_prev=np.array([100.0, 0.0]))
    assert result.status is Status.INFEASIBLE


@pytest.mark.parametrize("backend", SOLVERS)
@pytest.mark.slow
def test_warm_start_never_changes_the_answer(law, backend):
    tol = tolerance(backend)
    warm = constrained(law, PAPER_LIMITS, backend, fast_path=False)
    x, u_prev = X0.copy(), np.zeros(2)
    A, B = law.prediction.plant.A, law.prediction.plant.B
    for _ in range(15):  # a delay-free constrained loop: each problem warm-starts the next
        result = warm.solve(x, u_prev=u_prev)
        cold = constrained(law, PAPER_LIMITS, backend, fast_path=False).solve(x, u_prev=u_prev)
        assert result.status is cold.status is Status.SOLVED
        np.testing.assert_allclose(result.U, cold.U, rtol=0, atol=tol.exact)
        u_prev = result.U[0]
        x = A @ x + B @ u_prev


@pytest.mark.parametrize("backend", SOLVERS)
def test_fast_path_equals_the_solver(law, backend):
    tol = tolerance(backend)
    loose = InputConstraints(2, -1000, 1000, -1000, 1000)
    fast = constrained(law, loose, backend)
    slow = constrained(law, loose, backend, fast_path=False)
    x = 0.5 * X0
    a, b = fast.solve(x), slow.solve(x)
    assert a.fast_path and not b.fast_path and fast.counts["fast_path"] == 1
    np.testing.assert_allclose(a.U, b.U, rtol=0, atol=tol.exact)
    # with an active limit the fast path does not apply
    assert not constrained(law, PAPER_LIMITS, backend).solve(X0).fast_path


def test_cpsmc_backends_lists_every_installed_solver():
    from .conftest import installed

    rows = {info.name: info for info in installed_backends()}
    assert rows["closed-form"].usable and rows["closed-form-clip"].usable
    packages = {"proxqp": "proxsuite", "highs": "highspy"}
    for name in SOLVERS:
        family, _, solver = name.partition(":")
        needed = [family.split("-")[0]] + ([packages.get(solver, solver)] if family == "qpsolvers" else [])
        if name in rows and installed(*needed):  # every solver whose packages are there works
            assert rows[name].usable, rows[name]


# ---- status tables -------------------------------------------------------------------


def test_osqp_table_covers_every_osqp_status():
    osqp = pytest.importorskip("osqp", reason="osqp is an optional dependency")
    from cpsmc.qp.backends.registry import OSQP_STATUS as STATUS_MAP

    expected = {
        "OSQP_SOLVED": Status.SOLVED,
        "OSQP_SOLVED_INACCURATE": Status.INACCURATE,
        "OSQP_PRIMAL_INFEASIBLE": Status.INFEASIBLE,
        "OSQP_PRIMAL_INFEASIBLE_INACCURATE": Status.INFEASIBLE,
        "OSQP_DUAL_INFEASIBLE": Status.ERROR,
        "OSQP_DUAL_INFEASIBLE_INACCURATE": Status.ERROR,
        "OSQP_MAX_ITER_REACHED": Status.MAX_ITER,
        "OSQP_TIME_LIMIT_REACHED": Status.MAX_ITER,
        "OSQP_NON_CVX": Status.ERROR,
        "OSQP_SIGINT": Status.ERROR,
        "OSQP_UNSOLVED": Status.ERROR,
    }
    for member in osqp.SolverStatus:
        assert STATUS_MAP[int(member.value)] is expected[member.name], member


def test_daqp_table():
    from cpsmc.qp.backends.registry import DAQP_STATUS as STATUS_MAP

    assert STATUS_MAP == {
        2: Status.SOLVED,
        1: Status.SOLVED,
        -1: Status.INFEASIBLE,
        -2: Status.ERROR,
        -3: Status.ERROR,
        -4: Status.MAX_ITER,
        -5: Status.ERROR,
        -6: Status.ERROR,
        -7: Status.MAX_ITER,
        -8: Status.ERROR,
    }


def test_casadi_unified_table():
    assert UNIFIED_STATUS["SOLVER_RET_SUCCESS"] is Status.SOLVED
    assert UNIFIED_STATUS["SOLVER_RET_LIMITED"] is Status.MAX_ITER
    assert UNIFIED_STATUS["SOLVER_RET_INFEASIBLE"] is Status.INFEASIBLE
    assert UNIFIED_STATUS["SOLVER_RET_NAN"] is Status.ERROR


@pytest.mark.parametrize(
    ("text", "status"),
    [
        ("Solved", Status.SOLVED),
        ("PIQP_SOLVED", Status.SOLVED),
        ("Optimal", Status.SOLVED),
        ("MaxIterations", Status.MAX_ITER),
        ("QPSolverOutput.PROXQP_MAX_ITER_REACHED", Status.MAX_ITER),
        ("Iteration limit reached", Status.MAX_ITER),
        ("MaxTime", Status.MAX_ITER),
        ("PrimalInfeasible", Status.INFEASIBLE),
        ("PROXQP_PRIMAL_INFEASIBLE", Status.INFEASIBLE),
        ("AlmostSolved", Status.INACCURATE),
        ("solved inaccurate", Status.INACCURATE),
        ("InsufficientProgress", None),
        (None, None),
    ],
)
def test_status_words(text, status):
    assert status_from_text(text) is status
    assert all(isinstance(word, str) for word, _ in KEYWORDS)


def test_qpsolvers_status_from_extras():
    from types import SimpleNamespace

    from cpsmc.qp.backends.qpsolvers_ import status_from_extras

    assert (
        status_from_extras(True, {"info": SimpleNamespace(status_val=1, status="solved")})[0] is Status.SOLVED
    )
    assert status_from_extras(True, {"info": SimpleNamespace(status_val=7)})[0] is Status.MAX_ITER
    assert status_from_extras(False, {"status": "MaxIterations"})[0] is Status.MAX_ITER
    assert status_from_extras(False, {"status": "Solved"})[0] is Status.ERROR  # not found: never solved
    assert status_from_extras(True, {})[0] is Status.SOLVED
    assert status_from_extras(False, None)[0] is Status.ERROR


# ---- names and configuration -----------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "error", "message"),
    [
        ("gurobi", ProblemError, r"backend = 'gurobi': unknown family 'gurobi'; known: closed-form"),
        (
            "qpsolvers",
            ProblemError,
            r"backend = 'qpsolvers' needs a solver after the colon, e.g. 'qpsolvers:daqp'",
        ),
        ("casadi", ProblemError, r"needs a solver after the colon, e.g. 'casadi:qpoases'"),
        ("osqp:fast", ProblemError, r"backend = 'osqp:fast': 'osqp' takes no ':fast'"),
        ("", ProblemError, r"backend must be a name such as 'osqp'"),
    ],
)
def test_bad_backend_names(name, error, message):
    with pytest.raises(error, match=message):
        parse_backend(name)


def test_a_missing_solver_names_the_extra(monkeypatch, law):
    import sys

    monkeypatch.setitem(sys.modules, "osqp", None)  # as if it were not installed
    qp = SequenceQP(law.hessian, PAPER_LIMITS, 9)
    with pytest.raises(
        BackendNotFound, match=r'the osqp package is not installed: pip install "cpsmc\[osqp\]"'
    ):
        make_backend("osqp", qp)


def test_unknown_qpsolvers_solver(law):
    pytest.importorskip("qpsolvers", reason="qpsolvers is an optional dependency")
    qp = SequenceQP(law.hessian, PAPER_LIMITS, 9)
    with pytest.raises(BackendNotFound, match=r"qpsolvers has no solver 'nosuch' installed"):
        make_backend("qpsolvers:nosuch", qp)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(fallback="retry"), r"fallback = 'retry' but must be one of \('previous', 'clip', 'hold'\)"),
        (dict(options=[1, 2]), r"options must be a table of solver settings"),
        (dict(fast_path="yes"), r"fast_path must be true or false"),
        (dict(backend="cvxpy"), r"unknown family 'cvxpy'"),
    ],
)
def test_bad_solver_config(kwargs, message):
    with pytest.raises(ProblemError, match=message):
        SolverConfig(**kwargs)


def test_constraints_must_match_the_law(law):
    with pytest.raises(ProblemError, match="constraints have m = 1 but the law has m = 2"):
        ConstrainedLaw(law, InputConstraints(1), SolverConfig())
