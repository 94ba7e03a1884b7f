import numpy as np
import pytest

from cpsmc import (
    DelayTrace,
    Disturbance,
    Plant,
    ProblemError,
    paper_controllers,
    reaching_step_bound,
    simulate,
)
from cpsmc.sim import LoopOptions

from .conftest import X0, A, B, make_law, random_admissible_trace


def test_result_shapes_and_time_axis(law, network):
    result = simulate(paper_controllers(law)["PSMC"], X0, steps=50, network=network, rng=1)
    assert result.t.shape == (51,) and result.x.shape == (51, 3)
    assert result.u.shape == (50, 2) and result.s.shape == (51, 2)
    assert result.delay_lumped.shape == result.delay_applied.shape == (50,)
    np.testing.assert_allclose(result.t[-1], 0.5)
    np.testing.assert_allclose(result.s, result.x @ law.prediction.C.T)


@pytest.mark.parametrize("seed", range(8))
def test_delay_invariance_is_exact_when_N_equals_M(surface, seed):
    """Paper Sec. III-C: perfect model, N = M, delays <= M - 1 -> u equals the delay-free u."""
    rng = np.random.default_rng(seed)
    M = int(rng.integers(3, 10))
    controller = paper_controllers(make_law(surface, N=M, M=M))["PSMC"]
    trace = DelayTrace.from_lumped(random_admissible_trace(rng, 150, M - 1))
    x0 = rng.normal(size=3)
    result = simulate(controller, x0, trace=trace)
    free = simulate(
        controller, x0, trace=DelayTrace.delay_free(150), options=LoopOptions(delay_free_reference=False)
    )
    np.testing.assert_allclose(result.u, free.u, rtol=0, atol=1e-9)
    assert result.metrics.delay_invariance <= 1e-9
    assert result.events.hold_last == 0


def test_delay_invariance_fails_when_N_exceeds_M(surface):
    """PAPER_NOTES 4: with the paper's N = 12, M = 9 the compensation is not exact."""
    controller = paper_controllers(make_law(surface, N=12, M=9))["PSMC"]
    trace = DelayTrace.from_lumped(np.arange(300) % 9)
    assert simulate(controller, X0, trace=trace).metrics.delay_invariance > 1.0


def test_delay_free_closed_loop_follows_the_reaching_law(surface):
    """With N = M and no delay, s(k+1) = law(s(k)): Theorems 1 and 2 hold in the loop."""
    law = make_law(surface, N=6, M=6)
    controller = paper_controllers(law)["PSMC"]
    rng = np.random.default_rng(11)
    for _ in range(10):
        x0 = rng.normal(size=3)
        result = simulate(controller, x0, steps=200, options=LoopOptions(delay_free_reference=False))
        s = result.s
        for k in range(200):
            np.testing.assert_allclose(s[k + 1], law.reaching.step(s[k]), atol=1e-9)
        eta = law.reaching.eta
        bound = reaching_step_bound(s[0], eta)
        for i in range(2):
            entered = int(np.flatnonzero(np.abs(s[:, i]) <= eta)[0])
            assert entered <= bound[i]
            assert np.all(np.abs(s[entered:, i]) <= eta * (1 + 1e-9))


def test_hold_controller_uses_the_first_entry(law):
    controller = paper_controllers(law)["#1"]
    trace = DelayTrace.from_lumped([0, 1, 2, 0, 1])
    result = simulate(controller, X0, trace=trace)
    # at k = 1, 2 the ZOH still holds the sequence of time 0: its first entry is repeated
    np.testing.assert_array_equal(result.u[1], result.u[0])
    np.testing.assert_array_equal(result.u[2], result.u[0])
    np.testing.assert_allclose(result.u[0], law.sequence(X0)[0])


def test_compensator_running_out_of_entries_is_counted(surface):
    controller = paper_controllers(make_law(surface, N=4, M=2))["PSMC"]
    result = simulate(controller, X0, trace=DelayTrace.from_lumped([0, 1, 2, 3, 0]))
    assert result.events.hold_last == 2


def test_same_seed_same_result_different_seed_differs(law, network):
    controller = paper_controllers(law)["PSMC"]
    dist = Disturbance("gaussian", 1e-3)
    a = simulate(controller, X0, steps=120, network=network, rng=42, options=LoopOptions(disturbance=dist))
    b = simulate(controller, X0, steps=120, network=network, rng=42, options=LoopOptions(disturbance=dist))
    c = simulate(controller, X0, steps=120, network=network, rng=43, options=LoopOptions(disturbance=dist))
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)
    assert not np.array_equal(a.x, c.x)


def test_mismatch_and_disturbance_reach_the_plant_not_the_model(law):
    controller = paper_controllers(law)["PSMC"]
    true = Plant(A * 1.05, B * 0.9, 0.01)
    w = np.zeros((40, 3))
    w[10] = [0.1, 0.0, 0.0]
    result = simulate(
        controller, X0, trace=DelayTrace.delay_free(40), options=LoopOptions(plant=true, disturbance=w)
    )
    # the state follows the true plant with the applied inputs
    for k in range(40):
        np.testing.assert_allclose(
            result.x[k + 1], true.A @ result.x[k] + true.B @ result.u[k] + w[k], atol=1e-12
        )
    nominal = simulate(controller, X0, trace=DelayTrace.delay_free(40))
    assert not np.allclose(result.u, nominal.u)


def test_error_feedback_changes_the_inputs_only_under_mismatch(surface):
    true = Plant(A * 1.05, B, 0.01)
    with_h = paper_controllers(make_law(surface, H=1.0))["PSMC"]
    without_h = paper_controllers(make_law(surface, H=0.0))["PSMC"]
    # E needs consecutive state packets: here every packet reaches the controller
    trace = DelayTrace.delay_free(60)
    a = simulate(with_h, X0, trace=trace, options=LoopOptions(plant=true))
    b = simulate(without_h, X0, trace=trace, options=LoopOptions(plant=true))
    assert np.abs(a.u - b.u).max() > 1e-3
    trace = DelayTrace.from_lumped(np.arange(60) % 4)
    c = simulate(with_h, X0, trace=trace)
    d = simulate(without_h, X0, trace=trace)
    np.testing.assert_allclose(c.u, d.u, atol=1e-9)


def test_error_feedback_needs_consecutive_packets(surface):
    """Packets 0, 4, 8, .. alone cannot tell the inputs in between: E is 0, as with H = 0."""
    true = Plant(A * 1.05, B, 0.01)
    trace = DelayTrace.from_lumped(np.arange(60) % 4)
    a = simulate(
        paper_controllers(make_law(surface, H=1.0))["PSMC"], X0, trace=trace, options=LoopOptions(plant=true)
    )
    b = simulate(
        paper_controllers(make_law(surface, H=0.0))["PSMC"], X0, trace=trace, options=LoopOptions(plant=true)
    )
    np.testing.assert_array_equal(a.u, b.u)


def test_divergence_is_cut_and_reported(surface):
    unstable = Plant(A * 40, B, 0.01)
    controller = paper_controllers(make_law(surface))["#1"]
    result = simulate(
        controller, X0, trace=DelayTrace.from_lumped(np.arange(400) % 9), options=LoopOptions(plant=unstable)
    )
    k = result.events.diverged_at
    assert k > 0 and np.all(np.isnan(result.x[k:])) and np.all(np.isfinite(result.x[:k]))
    assert np.isnan(result.metrics.settling_time)


def test_bad_arguments(law, network):
    controller = paper_controllers(law)["PSMC"]
    with pytest.raises(ProblemError, match="x0 has length 2 but must have length 3"):
        simulate(controller, [1, 2], steps=5)
    with pytest.raises(ProblemError, match="steps is required"):
        simulate(controller, X0)
    with pytest.raises(
        ProblemError, match=r"disturbance has shape \(4, 3\) but must be \(steps, n\) = \(5, 3\)"
    ):
        simulate(controller, X0, steps=5, options=LoopOptions(disturbance=np.zeros((4, 3))))
    with pytest.raises(ProblemError, match="steps = 4 but the delay trace has 5 samples"):
        simulate(controller, X0, steps=4, trace=DelayTrace.delay_free(5))
    with pytest.raises(ProblemError, match=r"plant has T = 0.02 but the controller's model has T = 0.01"):
        simulate(controller, X0, steps=5, options=LoopOptions(plant=Plant(A, B, 0.02)))


def test_metrics_on_the_paper_example(law, network):
    results = {
        name: simulate(c, X0, steps=300, network=network, rng=2019)
        for name, c in paper_controllers(law).items()
    }
    psmc, c2 = results["PSMC"].metrics, results["#2"].metrics
    assert psmc.settling_time < 1.0 and psmc.final_x_norm < 1e-6
    assert psmc.tv_u < c2.tv_u
    # the classic law keeps its band eps T / (2 - qT); the chattering-free one decays
    band = law.reaching.classic_band
    assert c2.s_tail_amplitude == pytest.approx(band, rel=0.05)
    assert psmc.s_tail_amplitude < 1e-6
