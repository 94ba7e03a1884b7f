"""Whatever a backend answers, the loop goes on: malformed answers are failed solves,
counted and fallen back from; reports keep accepted and rejected answers apart."""

import sys

import numpy as np
import pytest

from cpsmc import Controller, DelayTrace, paper_scenario_path, simulate
from cpsmc.cli.main import main
from cpsmc.qp.backends.base import RawSolution
from cpsmc.qp.backends.daqp_ import DAQPBackend
from cpsmc.qp.constrained import SolverConfig
from cpsmc.qp.problem import InputConstraints, Status

from .conftest import X0

LIMITS = InputConstraints(2, -40, 40, -20, 20)
TRACE = DelayTrace.from_lumped(np.arange(60) % 9)


def run(law, answer, fallback="previous"):
    controller = Controller(
        law,
        "psmc",
        "PSMC",
        constraints=LIMITS,
        solver=SolverConfig(backend="daqp", fast_path=False, fallback=fallback),
    )
    original = DAQPBackend.solve
    DAQPBackend.solve = lambda self, step: answer(self, step, original)
    try:
        return simulate(controller, X0, trace=TRACE)
    finally:
        DAQPBackend.solve = original


@pytest.mark.parametrize(
    ("answer", "raw"),
    [
        (lambda self, step, solve: None, "malformed answer: NoneType, not a RawSolution"),
        (
            lambda self, step, solve: RawSolution(np.zeros(5), Status.SOLVED),
            "x has 5 entries but the QP has 18",
        ),
        (lambda self, step, solve: RawSolution(["a"] * 18, Status.SOLVED), "is not a vector of numbers"),
        (lambda self, step, solve: RawSolution(np.zeros(18), "solved"), "status 'solved' is not a Status"),
        (lambda self, step, solve: [0.0] * 18, "malformed answer: list, not a RawSolution"),
    ],
)
def test_malformed_answers_are_errors_with_a_fallback(law, answer, raw):
    result = run(law, answer)
    solver = result.solver
    assert solver.statuses["error"] == solver.sequences > 0
    assert solver.fallbacks == solver.sequences
    assert np.all(np.isfinite(result.u))  # "previous": nothing sent, the actuator holds 0
    assert solver.max_primal_residual is None  # no answer was accepted


def test_the_planner_names_what_was_malformed(law):
    from cpsmc.qp.constrained import ConstrainedLaw

    planner = ConstrainedLaw(law, LIMITS, SolverConfig(backend="daqp", fast_path=False))
    planner.backend.solve = lambda step: RawSolution(np.zeros(5), Status.SOLVED)
    result = planner.solve(X0)
    assert result.status is Status.ERROR
    assert result.raw_status == "malformed answer: x has 5 entries but the QP has 18 variables"


def test_residuals_of_rejected_answers_are_reported_apart(law):
    def garbage_every_other(self, step, solve):
        self.calls = getattr(self, "calls", 0) + 1
        return RawSolution(np.full(18, 1e300), Status.SOLVED) if self.calls % 2 else solve(self, step)

    result = run(law, garbage_every_other, fallback="clip")
    solver = result.solver
    assert solver.fallbacks > 0
    assert solver.max_primal_residual < 1e-9  # the answers the loop used
    assert solver.max_primal_residual_rejected > 1e299  # the garbage, named as such


@pytest.mark.requires("daqp")
def test_a_run_whose_solves_all_fail_says_so(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(DAQPBackend, "solve", lambda self, step: RawSolution(None, Status.ERROR, "broken"))
    out = tmp_path / "run"
    assert (
        main(["simulate", str(paper_scenario_path(constrained=True)), "--steps", "40", "--out", str(out)])
        == 0
    )
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if line.startswith("cpsmc: warning: ")]
    assert len(warnings) == 1, err
    assert "solves did not succeed" in warnings[0] and "error)" in warnings[0]
    assert "the fallback was taken" in warnings[0]


@pytest.mark.requires("osqp")
def test_backends_are_probed_each_on_its_own(monkeypatch):
    from cpsmc.qp.probe import installed_backends

    monkeypatch.setitem(sys.modules, "daqp", None)  # as in an install without daqp
    rows = {row.name: row for row in installed_backends()}
    assert rows["closed-form"].usable and rows["closed-form-clip"].usable
    assert rows["osqp"].usable, rows["osqp"].detail  # no longer blamed on daqp
    assert not rows["daqp"].usable and "the daqp package is not installed" in rows["daqp"].detail


def test_the_probe_reference_is_the_exact_optimum():
    from cpsmc.qp.probe import exact_small_qp

    # min (x - 2)^2 + (y + 1)^2 s.t. 0 <= x <= 1, x + y >= 0: optimum (1, -1) on two bounds
    P = 2 * np.eye(2)
    q = np.array([-4.0, 2.0])
    A = np.array([[1.0, 0.0], [1.0, 1.0]])
    x = exact_small_qp(P, q, A, np.array([0.0, 0.0]), np.array([1.0, np.inf]))
    np.testing.assert_allclose(x, [1.0, -1.0], atol=1e-14)
