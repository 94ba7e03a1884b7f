"""The batched engine equals the per-run loop bit for bit."""

import numpy as np
import pytest

from cpsmc import Disturbance, Network, Plant, ProblemError, paper_controllers, simulate
from cpsmc.qp.problem import InputConstraints
from cpsmc.sim import LoopOptions
from cpsmc.sim.batch import simulate_batch

from .conftest import X0, A, B, make_law

SEEDS = list(range(100, 112))


def per_run(controller, seeds, **kwargs):
    return [simulate(controller, X0, rng=seed, **kwargs) for seed in seeds]


def assert_same(batch, runs):
    for r, run in enumerate(runs):
        np.testing.assert_array_equal(batch.x[r], run.x)
        np.testing.assert_array_equal(batch.u[r], run.u)
        np.testing.assert_array_equal(batch.s[r], run.s)
        np.testing.assert_array_equal(batch.delay_applied[r], run.delay_applied)
        if run.u_delay_free is not None:
            np.testing.assert_array_equal(batch.u_delay_free[r], run.u_delay_free)
        assert batch.events.run(r) == run.events
        assert batch.metrics[r] == run.metrics or all(
            (a == b) or (np.isnan(a) and np.isnan(b))
            for a, b in zip(batch.metrics[r].as_dict().values(), run.metrics.as_dict().values(), strict=True)
        )


def test_chain_sampling_equals_per_run_sampling(network):
    draws = np.stack([np.random.default_rng(s).random(299) for s in SEEDS])
    states = network.ca.sample_from_draws(draws)
    for r, seed in enumerate(SEEDS):
        np.testing.assert_array_equal(states[r], network.ca.sample(300, np.random.default_rng(seed)))


@pytest.mark.parametrize("name", ["PSMC", "#1", "#2"])
def test_paper_controllers_bit_for_bit(law, network, name):
    controller = paper_controllers(law)[name]
    batch = simulate_batch(controller, X0, seeds=SEEDS, network=network, steps=300)
    assert_same(batch, per_run(controller, SEEDS, steps=300, network=network))


def test_mismatch_disturbance_timestamp_and_saturation_bit_for_bit(surface, network):
    controller = paper_controllers(make_law(surface, N=9, M=9))["PSMC"]
    true = Plant(A * 1.02, B * 0.97, 0.01)
    network = Network(network.ca, network.sc, "timestamp")
    disturbance = Disturbance("gaussian", 1e-3)
    limits = InputConstraints(2, -60, 60, -30, 30)
    options = LoopOptions(plant=true, disturbance=disturbance, actuator=limits)
    batch = simulate_batch(controller, X0, seeds=SEEDS, network=network, steps=200, options=options)
    runs = per_run(controller, SEEDS, network=network, steps=200, options=options)
    assert_same(batch, runs)
    assert batch.events.actuator_clipped.sum() > 0  # the limits were active


def test_divergence_bit_for_bit(surface, network):
    controller = paper_controllers(make_law(surface))["#1"]
    unstable = Plant(A * 40, B, 0.01)
    batch = simulate_batch(
        controller, X0, seeds=SEEDS[:4], network=network, steps=200, options=LoopOptions(plant=unstable)
    )
    runs = per_run(controller, SEEDS[:4], steps=200, network=network, options=LoopOptions(plant=unstable))
    assert all(run.events.diverged_at > 0 for run in runs)
    assert_same(batch, runs)


def test_per_run_initial_states_and_run_view(law, network):
    controller = paper_controllers(law)["PSMC"]
    x0 = np.stack([X0, -X0, 0.5 * X0])
    batch = simulate_batch(controller, x0, seeds=SEEDS[:3], network=network, steps=50)
    for r in range(3):
        single = simulate(controller, x0[r], rng=SEEDS[r], steps=50, network=network)
        np.testing.assert_array_equal(batch.run(r).u, single.u)


def test_bad_batch_arguments(law, network):
    controller = paper_controllers(law)["PSMC"]
    with pytest.raises(ProblemError, match="needs traces, or seeds with network and steps"):
        simulate_batch(controller, X0, seeds=[1, 2])
    with pytest.raises(ProblemError, match=r"x0 has shape \(2, 3\) but must be"):
        simulate_batch(controller, np.ones((2, 3)), seeds=[1, 2, 3], network=network, steps=5)
    constrained = paper_controllers(law, constraints=InputConstraints(2, -1, 1))["PSMC"]
    with pytest.raises(ProblemError, match="runs the unconstrained law"):
        simulate_batch(constrained, X0, seeds=[1], network=network, steps=5)
