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
            for a, b in zip(batch.metrics[r].to_dict().values(), run.metrics.to_dict().values(), strict=True)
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


def test_links_sampled_in_c_follow_the_chains_and_the_numpy_engine_replays_them():
    import cpsmc
    from cpsmc import DelayTrace, load_scenario, paper_scenario_path, simulate_batch
    from cpsmc.errors import ProblemError

    scenario = load_scenario(paper_scenario_path())
    controller = scenario.controller()
    seeds = list(range(400))
    options = cpsmc.LoopOptions(delay_free_reference=False)
    run = lambda seeds, network=scenario.network: simulate_batch(  # noqa: E731
        controller, scenario.x0, seeds=seeds, network=network, steps=300, engine="c", sampling="c",
        options=options,
    )  # fmt: skip
    batch = run(seeds)
    np.testing.assert_array_equal(run(seeds).x, batch.x)  # the same seeds, the same runs
    assert not np.array_equal(run(list(range(400, 800))).delay_ca, batch.delay_ca)
    for link, chain in (("delay_ca", scenario.network.ca), ("delay_sc", scenario.network.sc)):
        states = getattr(batch, link)
        for row in states[:20]:
            chain.check_trace(row)  # only allowed transitions, from state 0
        counts = np.zeros_like(chain.P)
        np.add.at(counts, (states[:, :-1].ravel(), states[:, 1:].ravel()), 1)
        visits = counts.sum(axis=1)
        for i in np.flatnonzero(visits >= 2000):  # each row's frequencies within 5 sigma
            sigma = np.sqrt(chain.P[i] * (1 - chain.P[i]) / visits[i])
            assert np.all(np.abs(counts[i] / visits[i] - chain.P[i]) <= 5 * sigma + 1e-12), (link, i)
    np.testing.assert_array_equal(batch.events.dropouts_ca, np.sum(batch.delay_ca > 2, axis=1))
    # the numpy engine on the same traces gives the same loops
    for r in range(50):  # the actuator's logic ZOH, as the Python side computes it
        np.testing.assert_array_equal(cpsmc.logic_zoh(batch.delay_lumped[r]), batch.delay_applied[r])
    traces = [DelayTrace.from_lumped(batch.delay_applied[r]) for r in range(50)]
    numpy = simulate_batch(controller, scenario.x0, traces=traces, options=options)
    scale = np.abs(batch.x[:50]).max()
    np.testing.assert_allclose(numpy.x, batch.x[:50], rtol=0, atol=1e-12 * scale)
    assert np.array_equal(numpy.events.sequences_used, batch.events.sequences_used[:50])
    # the timestamp composition: d = tau_ca(k) + tau_sc(k - tau_ca(k))
    stamped = run(seeds[:30], cpsmc.Network(scenario.network.ca, scenario.network.sc, "timestamp"))
    k = np.arange(300)
    expected = stamped.delay_ca + np.take_along_axis(stamped.delay_sc, k - stamped.delay_ca, axis=1)
    np.testing.assert_array_equal(stamped.delay_lumped, expected)
    with pytest.raises(ProblemError, match="sampling='c' draws the links in the generated C"):
        simulate_batch(controller, scenario.x0, seeds=seeds, network=scenario.network, steps=10, sampling="c")
    with pytest.raises(ProblemError, match="sampling=.c. takes no disturbance"):
        simulate_batch(
            controller, scenario.x0, seeds=seeds, network=scenario.network, steps=10, engine="c", sampling="c",
            options=cpsmc.LoopOptions(disturbance=cpsmc.Disturbance("gaussian", 0.1)),
        )  # fmt: skip
    with pytest.raises(ProblemError, match=r"seeds\[0\] is a Generator"):
        run([np.random.default_rng(1)])


@pytest.mark.parametrize("engine", ["simulate", "numpy", "c"])
def test_every_engine_refuses_a_plant_with_another_sampling_time(engine):
    """simulate_batch ran such a plant at the model's T and returned t[-1] = 0.4; every
    engine now refuses it with simulate's message."""
    import cpsmc
    from cpsmc.sim import LoopOptions, simulate, simulate_batch

    scenario = cpsmc.load_scenario(cpsmc.paper_scenario_path())
    other = cpsmc.Plant(scenario.plant.A, scenario.plant.B, 0.02)
    options = LoopOptions(plant=other)
    with pytest.raises(
        cpsmc.ProblemError, match=r"plant has T = 0.02 but the controller's model has T = 0.01"
    ):
        if engine == "simulate":
            simulate(
                scenario.controller(), scenario.x0, network=scenario.network, steps=40, rng=1, options=options
            )
        else:
            simulate_batch(scenario.controller(), scenario.x0, seeds=[1, 2], network=scenario.network, steps=40,
                           engine=engine, options=options)  # fmt: skip


def test_the_batch_metrics_equal_the_per_run_metrics_exactly():
    """batch_metrics is compute_metrics of every run at once: the same floats, bit for
    bit, on runs that settle, that never reach the band, that diverge (NaN), with and
    without a delay-free reference."""
    from cpsmc.sim.metrics import batch_metrics, compute_metrics

    rng = np.random.default_rng(7)
    runs, steps, n, m = 40, 120, 3, 2
    decay = np.exp(-np.linspace(0.0, 1.0, steps + 1)[None, :] * rng.uniform(0.5, 8, runs)[:, None])
    x = rng.normal(size=(runs, steps + 1, n)) * decay[..., None]
    s = rng.normal(size=(runs, steps + 1, m)) * decay[..., None] ** 2
    u = rng.normal(size=(runs, steps, m))
    u_free = u + 1e-3 * rng.normal(size=u.shape)
    x[3, 60:] = np.nan  # diverged
    s[3, 60:] = np.nan
    s[5] = 1.0  # never in the band
    x[6, -1] = 10.0  # leaves the tolerance at the last step
    for free in (None, u_free):
        batch = batch_metrics(x, u, s, 0.01, 0.05, 0.01, free)
        for r in range(runs):
            single = compute_metrics(x[r], u[r], s[r], 0.01, 0.05, 0.01, None if free is None else free[r])
            assert batch[r].to_dict() == pytest.approx(single.to_dict(), rel=0, abs=0, nan_ok=True), r
    assert (
        np.isnan(batch[3].settling_time)
        and np.isnan(batch[5].reach_time)
        and np.isnan(batch[6].settling_time)
    )


def test_the_compiled_batch_gives_the_same_numbers_on_any_number_of_threads(tmp_path, monkeypatch):
    """The runs are split over threads, each writing its own rows: 1, 2 and 3 threads
    (uneven slices) give identical arrays, with the links drawn in C and on given traces."""
    pytest.importorskip("cpsmc.codegen.build").compiler()
    from cpsmc import load_scenario, paper_scenario_path
    from cpsmc._threads import RUNS_PER_THREAD, run_threads
    from cpsmc.codegen.c_loop import generate
    from cpsmc.codegen.compiled import build

    monkeypatch.setenv("CPSMC_CACHE", str(tmp_path))
    scenario = load_scenario(paper_scenario_path())
    controller = scenario.controller()
    runs = 3 * RUNS_PER_THREAD + 5
    X0 = np.ascontiguousarray(np.broadcast_to(scenario.x0, (runs, 3)))
    sampled = build(generate(controller, network=scenario.network), 3, 2)
    keys = np.arange(runs, dtype=np.uint64) * 7919
    one = sampled.run_sampled(X0, keys, 120, threads=1)
    for threads in (2, 3):
        other = sampled.run_sampled(X0, keys, 120, threads=threads)
        for a, b in zip(one[:3], other[:3], strict=True):
            np.testing.assert_array_equal(a, b)
        for a, b in zip(one[3], other[3], strict=True):
            np.testing.assert_array_equal(a, b)
    plain = build(generate(controller), 3, 2)
    applied = one[3][1]
    base = plain.run(X0, applied, threads=1)
    for a, b in zip(base, plain.run(X0, applied, threads=3), strict=True):
        np.testing.assert_array_equal(a, b)
    assert run_threads(8, RUNS_PER_THREAD - 1) == 1 and run_threads(2, 10 * RUNS_PER_THREAD) == 2
    monkeypatch.setenv("CPSMC_THREADS", "1")
    assert run_threads(None, 10 * RUNS_PER_THREAD) == 1
    monkeypatch.setenv("CPSMC_THREADS", "two")
    with pytest.raises(ProblemError, match="CPSMC_THREADS = 'two' but must be an integer >= 1"):
        run_threads(None, 100)
    with pytest.raises(ProblemError, match="threads = 0 but must be an integer >= 1"):
        run_threads(0, 100)


def test_the_keys_of_the_c_sampling_are_the_seed_sequences_first_words():
    """cpsmc._seeds.first_words is SeedSequence(seed).generate_state(1, uint64) of each
    seed, for one-word integers done all at once, and for the rest by numpy itself."""
    from cpsmc._seeds import first_words

    rng = np.random.default_rng(11)
    seeds = [0, 1, 2**32 - 1, 2**32, 2**64 + 3, np.int64(5), *rng.integers(0, 2**32, 3000).tolist()]
    seeds += np.random.SeedSequence(4).spawn(3)
    expected = [
        (s if isinstance(s, np.random.SeedSequence) else np.random.SeedSequence(s)).generate_state(
            1, np.uint64
        )[0]
        for s in seeds
    ]
    np.testing.assert_array_equal(first_words(seeds), np.array(expected, dtype=np.uint64))
