"""The backend registry: one record per backend, read everywhere, open to a user's own."""

import numpy as np
import pytest

from cpsmc import ConstraintSet, Controller, ProblemError, SolverConfig, StateBox, Status, simulate
from cpsmc.qp import ConstrainedLaw
from cpsmc.qp.backends import (
    Backend,
    BackendRecord,
    RawSolution,
    SolverTraits,
    Tolerance,
    backend_traits,
    make_backend,
    parse_backend,
    register_backend,
    registered_backends,
    tolerance,
    unregister_backend,
)
from cpsmc.qp.probe import installed_backends

from .conftest import X0

LIMITS = dict(m=2, u_min=-40.0, u_max=40.0, du_min=-20.0, du_max=20.0)


class ProjectedGradient(Backend):
    """A toy backend: projected gradient on the input box, rate rows ignored.

    Exact when no rate limit binds; it exists to show the registry, not to be used.
    """

    name = "toy"

    def __init__(self, qp, options=None, *, solver="fixed"):
        super().__init__(qp, options)
        self.steps = int(self.options.get("steps", 500))
        self.solver = solver
        self.name = f"toy:{solver}"

    def solve(self, step):
        qp = self.qp
        n = qp.n_variables
        lower, upper = step.lower[:n], step.upper[:n]
        z = np.clip(step.closed_form, lower, upper)
        rate = 1.0 / np.linalg.norm(qp.P, 2)
        for _ in range(self.steps):
            z = np.clip(z - rate * (qp.P @ z + step.q), lower, upper)
        return RawSolution(z, Status.SOLVED, "done", self.steps)


@pytest.fixture
def toy():
    record = register_backend(
        BackendRecord(
            "toy",
            ProjectedGradient,
            takes_solver=True,
            strictly_convex=True,
            warm_start=False,
            tolerance=Tolerance(primal=1e-6, kkt=1e-3, exact=1e-6),
            solvers={"fast": SolverTraits(tolerance=Tolerance(primal=1.0, kkt=1.0, exact=1.0))},
            description="projected gradient (a test)",
        )
    )
    yield record
    unregister_backend("toy")


def test_a_registered_backend_is_known_by_name_everywhere(toy, law, network):
    assert parse_backend("toy:fixed") == ("toy", "fixed")
    assert backend_traits("toy:fixed").strictly_convex
    assert tolerance("toy:fixed").exact == 1e-6
    assert tolerance("toy:fast").exact == 1.0  # the per-solver refinement
    # the constrained law builds it through the registry
    planner = ConstrainedLaw(law, ConstraintSet(**LIMITS), SolverConfig("toy:fixed", fast_path=False))
    assert isinstance(planner.backend, ProjectedGradient)
    x = np.array([0.01, 0.02, -0.01])  # a small state: no limit binds
    solved = planner.solve(x)
    assert solved.status is Status.SOLVED
    np.testing.assert_allclose(solved.U, law.sequence(x), atol=1e-6)
    # and the closed loop runs it, counting its solves like any backend's
    controller = Controller(
        law,
        "psmc",
        constraints=ConstraintSet(**LIMITS),
        solver=SolverConfig("toy:fast", options={"steps": 50}),
    )
    result = simulate(controller, X0, network=network, steps=30, rng=1)
    assert result.solver.backend == "toy:fast"
    assert result.solver.statuses["solved"] + result.solver.fast_path > 0


def test_the_registry_decides_strict_convexity_for_a_users_backend(toy, law):
    soft = ConstraintSet(**LIMITS, bounds=[StateBox(x_max=[np.inf, np.inf, 2.0], soft=True)], soft_l1=10.0)
    with pytest.raises(
        ProblemError, match=r"^soft_l2 = 0 but backend 'toy:fixed' needs a strictly convex QP"
    ):
        ConstrainedLaw(law, soft, SolverConfig("toy:fixed"))


def test_the_probe_lists_a_registered_backend(toy):
    names = {row.name: row for row in installed_backends()}
    assert "toy:fast" in names
    assert names["toy:fast"].usable  # within its (loose) tolerance on the probe's problem


def test_a_family_is_registered_once_unless_replaced(toy):
    with pytest.raises(ProblemError, match=r"^backend 'toy' is already registered; pass replace=True"):
        register_backend(BackendRecord("toy", ProjectedGradient))
    register_backend(BackendRecord("toy", ProjectedGradient, takes_solver=True), replace=True)
    assert not backend_traits("toy:x").strictly_convex


def test_after_unregistering_the_name_is_unknown(toy):
    unregister_backend("toy")
    with pytest.raises(ProblemError, match=r"^backend = 'toy:fixed': unknown family 'toy'"):
        parse_backend("toy:fixed")
    register_backend(toy)  # the fixture removes it again


def test_bad_records_are_refused():
    with pytest.raises(ProblemError, match=r"^family = 'a:b' must be a non-empty name without ':'"):
        BackendRecord("a:b", ProjectedGradient)
    with pytest.raises(ProblemError, match=r"^factory = 'nothing' must be a Backend class or 'module:Class'"):
        BackendRecord("x", "nothing")
    with pytest.raises(ProblemError, match=r"^backend 'x': solvers are given but takes_solver is False"):
        BackendRecord("x", ProjectedGradient, solvers={"a": SolverTraits()})
    with pytest.raises(ProblemError, match=r"^record must be a BackendRecord; got dict"):
        register_backend({"family": "x"})


def test_a_factory_that_returns_no_backend_is_refused(law):
    register_backend(BackendRecord("broken", lambda qp, options: object()))
    try:
        planner_qp = ConstrainedLaw(law, ConstraintSet(**LIMITS), SolverConfig("osqp")).qp
        with pytest.raises(
            ProblemError, match=r"^backend 'broken': its factory returned a object, not a Backend"
        ):
            make_backend("broken", planner_qp)
    finally:
        unregister_backend("broken")


def test_the_builtin_records_carry_what_the_code_used_to_spread_out():
    families = {record.family: record for record in registered_backends()}
    assert list(families)[:7] == [
        "closed-form",
        "closed-form-clip",
        "osqp",
        "daqp",
        "qpsolvers",
        "casadi",
        "casadi-opti",
    ]
    strict = {
        name
        for name in (
            "daqp",
            "qpsolvers:daqp",
            "qpsolvers:quadprog",
            "casadi:daqp",
            "casadi-opti:daqp",
            "osqp",
            "qpsolvers:highs",
            "casadi:qpoases",
        )
        if backend_traits(name).strictly_convex
    }
    assert strict == {"daqp", "qpsolvers:daqp", "qpsolvers:quadprog", "casadi:daqp", "casadi-opti:daqp"}
    warm = {
        name
        for name in (
            "osqp",
            "daqp",
            "qpsolvers:osqp",
            "qpsolvers:proxqp",
            "qpsolvers:daqp",
            "qpsolvers:quadprog",
            "casadi:qpoases",
            "casadi-opti:osqp",
        )
        if backend_traits(name).warm_start
    }
    assert warm == {
        "osqp",
        "qpsolvers:osqp",
        "qpsolvers:proxqp",
        "qpsolvers:daqp",
        "casadi:qpoases",
        "casadi-opti:osqp",
    }
    assert [r.family for r in registered_backends() if r.hooks] == ["casadi-opti"]
    assert not families["closed-form"].solves_qp and families["osqp"].solves_qp
    assert families["osqp"].status_map[7] is Status.MAX_ITER


@pytest.mark.parametrize("family", ["osqp", "daqp"])
def test_the_backends_read_their_codes_through_the_registered_status_map(law, family):
    """Replace a built-in family's record with one whose map says every code is
    MAX_ITER: the backend reports what the registry says, not a constant of its own."""
    pytest.importorskip(family)
    import dataclasses

    from cpsmc.qp.backends import backend_record

    original = backend_record(family)
    x = np.array([1.2, 0.6, -0.8])  # far out: the limits bind, so the solver runs
    planner = ConstrainedLaw(law, ConstraintSet(**LIMITS), SolverConfig(family, fast_path=False))
    assert planner.solve(x).status is Status.SOLVED
    register_backend(dataclasses.replace(original, status_map={}), replace=True)
    try:
        planner = ConstrainedLaw(law, ConstraintSet(**LIMITS), SolverConfig(family, fast_path=False))
        assert planner.solve(x).status is Status.ERROR  # an unknown code is an error, by the map
    finally:
        register_backend(original, replace=True)


def test_the_backend_registry_is_exported_from_cpsmc_qp():
    import cpsmc.qp
    import cpsmc.qp.backends

    for name in ("register_backend", "unregister_backend", "BackendRecord", "registered_backends"):
        assert getattr(cpsmc.qp, name) is getattr(cpsmc.qp.backends, name)
    assert set(cpsmc.qp.__all__) <= set(dir(cpsmc.qp))  # every listed name is there
