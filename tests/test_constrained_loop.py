"""The constrained controllers in the closed loop: fallbacks, actuator, bookkeeping."""

import numpy as np
import pytest

from cpsmc import Controller, DelayTrace, paper_controllers, simulate
from cpsmc.qp.constrained import SolverConfig
from cpsmc.qp.problem import InputConstraints, Status
from cpsmc.sim import LoopOptions

from .conftest import X0

LIMITS = InputConstraints(2, -40, 40, -20, 20)
SAWTOOTH = DelayTrace.from_lumped(np.arange(150) % 9)


def controller(law, backend="daqp", limits=LIMITS, **config):
    return Controller(law, "psmc", "PSMC", constraints=limits, solver=SolverConfig(backend=backend, **config))


def test_qp_loop_equals_the_closed_form_loop_when_no_limit_is_active(law):
    loose = InputConstraints(2, -1e4, 1e4, -1e4, 1e4)
    plain = simulate(paper_controllers(law)["PSMC"], X0, trace=SAWTOOTH)
    for fast_path in (True, False):
        qp = simulate(controller(law, limits=loose, fast_path=fast_path), X0, trace=SAWTOOTH)
        np.testing.assert_allclose(qp.u, plain.u, rtol=0, atol=1e-8)
        assert qp.solver.fast_path == (qp.solver.sequences if fast_path else 0)
        assert qp.events.actuator_clipped == 0


def test_the_actuator_saturates_whatever_was_planned(law, network):
    result = simulate(controller(law, "closed-form"), X0, steps=200, network=network, rng=3)
    assert np.all(np.abs(result.u) <= 40)
    assert result.events.actuator_clipped > 0  # the closed form plans |u| up to 83
    # rate violations are recounted from the applied inputs
    moves = np.abs(np.diff(np.vstack([np.zeros(2), result.u]), axis=0))
    assert result.events.rate_violations == int(np.sum(np.any(moves > 20 + 1e-9, axis=1)))
    assert result.events.rate_violations > 0


def test_qp_sequences_obey_the_limits_and_switching_is_measured(law, network):
    result = simulate(controller(law), X0, steps=300, network=network, rng=2019)
    assert result.solver.statuses["solved"] == result.solver.sequences
    assert result.solver.fallbacks == 0 and result.events.actuator_clipped == 0
    assert result.solver.max_primal_residual < 1e-9
    moves = np.abs(np.diff(np.vstack([np.zeros(2), result.u]), axis=0))
    assert result.events.rate_violations == int(np.sum(np.any(moves > 20 + 1e-9, axis=1)))
    # without delay the applied inputs are entries of consecutive sequences: rates hold
    free = simulate(controller(law), X0, trace=DelayTrace.delay_free(150))
    assert free.events.rate_violations == 0


@pytest.mark.parametrize("fallback", ["previous", "clip", "hold"])
def test_infeasibility_is_handled_by_the_fallback(law, fallback):
    """u_prev0 = 100 lies outside |u| <= 40 and may move by 5 per step: the first
    problems are infeasible; the loop goes on with the fallback and counts it."""
    tight = InputConstraints(2, -40, 40, -5, 5)
    result = simulate(
        controller(law, limits=tight, fallback=fallback),
        X0,
        trace=DelayTrace.delay_free(60),
        options=LoopOptions(u_prev0=[100.0, 0.0]),
    )
    log = result.solver_log
    infeasible = log.status == list(Status).index(Status.INFEASIBLE)
    assert infeasible[0] and result.solver.statuses["infeasible"] == int(infeasible.sum())
    assert result.solver.fallbacks == int(infeasible.sum())
    np.testing.assert_array_equal(log.fallback, infeasible)
    assert np.all(np.isfinite(result.u)) and np.all(np.abs(result.u) <= 40)
    if fallback == "previous":
        assert result.events.zero_input > 0  # nothing was ever sent before the first success
    if fallback == "hold":
        np.testing.assert_array_equal(result.u[0], [40.0, 0.0])  # 100 held, saturated


def test_a_forced_iteration_limit_falls_back_in_the_loop(law):
    result = simulate(
        controller(
            law, "osqp", options={"max_iter": 1, "polishing": False}, fast_path=False, fallback="clip"
        ),
        X0,
        trace=DelayTrace.delay_free(30),
    )
    assert result.solver.statuses["max_iter"] == result.solver.fallbacks > 0
    assert np.all(np.isfinite(result.u)) and np.all(np.abs(result.u) <= 40)


def test_solver_bookkeeping(law, network):
    result = simulate(controller(law, "osqp"), X0, steps=100, network=network, rng=1)
    s = result.solver
    assert s.backend == "osqp" and s.sequences == s.solver_calls + s.fast_path
    assert s.solve_time_median > 0 and s.iterations_max >= 1
    assert result.solver_log.status.shape == (100,)
    assert set(result.solver_log.arrays()) >= {"status", "solve_time", "iterations", "fast_path", "fallback"}


def test_exact_first_input_in_the_loop(law):
    qp = simulate(controller(law), X0, trace=DelayTrace.delay_free(5))
    clip = simulate(controller(law, "closed-form-clip"), X0, trace=DelayTrace.delay_free(5))
    np.testing.assert_allclose(qp.u[0], [20, 20], atol=1e-9)
    np.testing.assert_allclose(clip.u[0], [20, -20], atol=1e-12)
