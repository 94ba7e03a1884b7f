"""The input latency within the period (``[plant] input_latency``): the sampled plant is
exact, and the scenario, the simulator, the analysis and ``network`` use it."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import tomllib
from scipy.integrate import solve_ivp
from scipy.signal import cont2discrete

from cpsmc.analysis import analyze
from cpsmc.errors import ProblemError, ScenarioError
from cpsmc.io.scenario import parse_scenario
from cpsmc.io.starter import starter_scenario
from cpsmc.model.latency import latency_blocks, latency_plant
from cpsmc.model.plant import Plant
from cpsmc.sim import LoopOptions
from cpsmc.sim.batch import simulate_batch
from cpsmc.studies.input_latency import latency_scenario, run_input_latency

RNG = np.random.default_rng(12)
A_C = RNG.normal(size=(3, 3)) - 0.5 * np.eye(3)
B_C = RNG.normal(size=(3, 2))
T = 0.05


def integrate(x: np.ndarray, u_held: np.ndarray, u: np.ndarray, latency: float, A=A_C, B=B_C, T=T):
    """x((k+1)T) of dx/dt = A x + B u from x(kT), u_held on [0, latency), u on [latency, T):
    an ODE solver, independent of the matrix exponentials under test."""

    def f(t, y):
        return A @ y + B @ (u_held if t < latency else u)

    y = x
    for start, stop in ((0.0, latency), (latency, T)):
        if stop > start:
            y = solve_ivp(f, (start, stop), y, rtol=1e-12, atol=1e-14, method="DOP853").y[:, -1]
    return y


@pytest.mark.parametrize("fraction", [0.0, 0.3, 0.7, 0.95])
def test_the_sampled_plant_is_the_continuous_plant_with_the_input_applied_late(fraction):
    Phi, Gamma_0, Gamma_1 = latency_blocks(A_C, B_C, T, fraction * T)
    x, u_held, u = RNG.normal(size=3), RNG.normal(size=2), RNG.normal(size=2)
    np.testing.assert_allclose(
        Phi @ x + Gamma_0 @ u + Gamma_1 @ u_held, integrate(x, u_held, u, fraction * T), atol=1e-10
    )
    # the zero-order hold is the sum of the two input matrices at every latency
    Ad, Bd, *_ = cont2discrete((A_C, B_C, np.eye(3), np.zeros((3, 2))), T, method="zoh")
    np.testing.assert_allclose(Phi, Ad, atol=1e-13)
    np.testing.assert_allclose(Gamma_0 + Gamma_1, Bd, atol=1e-13)
    if fraction == 0:
        assert np.all(Gamma_1 == 0)
    plant = latency_plant(A_C, B_C, T, fraction * T)
    z = np.concatenate([x, u_held])
    z_next = plant.A @ z + plant.B @ u
    np.testing.assert_allclose(z_next[:3], integrate(x, u_held, u, fraction * T), atol=1e-10)
    np.testing.assert_array_equal(z_next[3:], u)  # the held input is the one just applied
    assert (plant.n_states, plant.held_inputs, plant.x_states) == (5, 2, 3)


def test_a_latency_outside_the_period_is_refused():
    with pytest.raises(ProblemError, match=r"input_latency = 0.05 s but must be in \[0, T\)"):
        latency_blocks(A_C, B_C, T, T)
    with pytest.raises(ProblemError, match="held_inputs = 3 but must be an integer in"):
        Plant(np.eye(3), np.ones((3, 1)), 0.1, held_inputs=3)


def _scenario(**plant):
    data = tomllib.loads(starter_scenario("double-integrator"))
    data["plant"].update(A=[[0.0, 1.0], [0.0, 0.0]], B=[[0.0], [1.0]], continuous=True, **plant)
    data["channel"]["compose"] = "timestamp"
    return data


def test_the_scenario_builds_the_plant_of_x_and_the_held_input():
    data = _scenario(input_latency=0.007, state_names=["p", "v"], input_names=["a"])
    data["constraints"] = {"u_min": -50.0, "u_max": 50.0, "u_prev0": 3.0}
    data["plant"]["disturbance"] = {"kind": "gaussian", "scale": 0.01}
    scenario = parse_scenario(data)
    assert scenario.latency is not None and scenario.latency.seconds == 0.007
    assert scenario.plant.n_states == 3 and scenario.true_plant is None  # the model has the latency
    np.testing.assert_array_equal(scenario.x0, [1.0, 0.0, 3.0])  # the input held before k = 0
    assert scenario.signal_names.states == ("p", "v", "a(k-1)")
    np.testing.assert_array_equal(scenario.disturbance.scale, [0.01, 0.01, 0.0])  # on x only
    Q_x, _ = scenario.analysis_weights
    np.testing.assert_array_equal(Q_x, np.diag([1.0, 1.0, 0.0]))  # the cost weighs x, not u(k-1)
    # the surface: the starter's pole for x, the held input's at 0
    poles = np.sort(np.abs(scenario.surface.sliding_poles()))
    np.testing.assert_allclose(poles, [0.0, 0.9], atol=1e-6)  # a double zero: sqrt(eps)-sensitive

    ignored = parse_scenario(_scenario(input_latency=0.007, latency_in_model=False))
    zoh = parse_scenario(_scenario())
    assert ignored.true_plant is not None
    np.testing.assert_array_equal(ignored.plant.A[:2, :2], zoh.plant.A)
    np.testing.assert_array_equal(ignored.plant.A[:, 2], 0.0)  # the model: u(k-1) has no effect
    np.testing.assert_allclose(ignored.surface.C, np.hstack([zoh.surface.C, [[0.0]]]))


def test_the_law_that_ignores_the_latency_is_the_law_of_the_zero_order_hold_plant():
    ignored = parse_scenario(_scenario(input_latency=0.007, latency_in_model=False)).controller().law
    plain = parse_scenario(_scenario()).controller().law
    for _ in range(5):
        z = RNG.normal(size=3)
        np.testing.assert_allclose(ignored.sequence(z), plain.sequence(z[:2]), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("in_model", [True, False])
def test_the_simulator_runs_the_continuous_plant_with_the_late_input(in_model):
    scenario = parse_scenario(_scenario(input_latency=0.007, latency_in_model=in_model))
    result = scenario.simulate(rng=3)
    x, u = result.x, result.u
    A, B = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
    for k in (0, 1, 7, 40, 150):
        expected = integrate(x[k, :2], x[k, 2:], u[k], 0.007, A, B, 0.01)
        np.testing.assert_allclose(x[k + 1, :2], expected, rtol=1e-9, atol=1e-11)
        np.testing.assert_array_equal(x[k + 1, 2:], u[k])
    # the metrics are of x, not of the held input
    assert result.metrics.iae_x == pytest.approx(0.01 * np.abs(x[:, :2]).sum(), rel=1e-12)
    batch = simulate_batch(
        scenario.controller(), scenario.x0, seeds=[3], network=scenario.network, steps=scenario.steps,
        options=LoopOptions(plant=scenario.true_plant),
    )  # fmt: skip
    assert batch.metrics[0].iae_x == pytest.approx(result.metrics.iae_x, rel=1e-12)


def test_the_analysis_of_the_loop_with_the_latency_matches_its_monte_carlo():
    """The law that ignores the latency, in the boundary layer (a tiny x0) where the loop is
    the linearized one, against the paper's chains: exact moments and simulated runs agree."""
    scenario = latency_scenario(0.7, False, H=0.0, steps=15)
    x0 = scenario.x0 * 1e-6
    controller = scenario.controller()
    exact = analyze(controller, scenario.network, x0, 15, plant=scenario.true_plant).second_moment
    runs = 4000
    batch = simulate_batch(
        controller, x0, seeds=np.random.SeedSequence(5).spawn(runs), network=scenario.network, steps=15,
        metrics=False, options=LoopOptions(plant=scenario.true_plant, delay_free_reference=False),
    )  # fmt: skip
    squares = np.sum(batch.x**2, axis=2)
    mean, error = squares.mean(axis=0), squares.std(axis=0, ddof=1) / np.sqrt(runs)
    assert np.all(np.abs(mean - exact) <= 4 * error + 1e-3 * exact), np.c_[mean, exact, error]
    # and the latency is what the analysis saw: without it the loop decays faster
    plain = latency_scenario(0.0, True, H=0.0, steps=15)
    faster = analyze(plain.controller(), plain.network, x0[:2], 15).spectral_radius
    assert (
        analyze(controller, scenario.network, x0, 15, plant=scenario.true_plant).spectral_radius
        > faster + 0.05
    )


@pytest.mark.parametrize(
    "plant, match",
    [
        ({"input_latency": 0.01}, r"input_latency = 0.01 but must be a number of seconds in \[0, T\)"),
        ({"input_latency": -0.001}, r"input_latency = -0.001 but must be"),
        ({"input_latency": "7 ms"}, r"input_latency = '7 ms' but must be"),
        ({"latency_in_model": False}, "latency_in_model needs input_latency > 0"),
        ({"input_latency": 0.007, "latency_in_model": 1}, "latency_in_model must be true or false"),
        ({"input_latency": 0.007, "continuous": False}, "input_latency needs the continuous-time plant"),
    ],
)
def test_bad_latency_keys_are_refused_with_the_fix(plant, match):
    data = _scenario()
    data["plant"].update(plant)
    if plant.get("continuous") is False:  # a discrete plant, as the starter has it
        data["plant"].update(A=[[1.0, 0.01], [0.0, 1.0]], B=[[5e-5], [0.01]])
    with pytest.raises(ScenarioError, match=match):
        parse_scenario(data)


def test_what_does_not_combine_with_a_latency_yet_is_refused_by_name():
    data = _scenario(input_latency=0.007)
    data["analysis"] = {"plants": [{"A": [[1.0, 0.0], [0.0, 1.0]], "B": [[0.0], [1.0]]}]}
    with pytest.raises(
        ScenarioError, match=r"\[analysis\] plants is not supported with \[plant\] input_latency yet"
    ):
        parse_scenario(data)


@pytest.mark.parametrize("in_model", [True, False])
def test_a_reference_over_x_is_tracked_on_the_plant_with_the_latency(in_model):
    data = _scenario(input_latency=0.007, latency_in_model=in_model)
    data["reference"] = {"value": [0.5], "C_r": [[1.0, 0.0]]}  # the position, a C_r over x
    data["simulation"]["steps"] = 400
    scenario = parse_scenario(data)
    np.testing.assert_array_equal(scenario.reference.C_r, [[1.0, 0.0, 0.0]])  # the held input is not tracked
    result = scenario.simulate(rng=1)
    # the steady state of z = [x; u(k-1)]: the position at 0.5, at rest, holding u = 0 (the
    # zero-order-hold steady state is the same, so the law that ignores the latency gets
    # there too, more slowly)
    np.testing.assert_allclose(result.x[-1], [0.5, 0.0, 0.0], atol=1e-9 if in_model else 1e-4)
    assert np.isfinite(result.metrics.settling_time)
    again = parse_scenario(scenario.to_dict())  # written as the sampled plant and C_r over z
    np.testing.assert_array_equal(again.simulate(rng=1).x, result.x)
    # without C_r every state of x is tracked, not the held input
    data["reference"] = {"value": [0.5, 0.0]}
    np.testing.assert_array_equal(parse_scenario(data).reference.C_r, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def test_state_bounds_over_x_bound_x_and_leave_the_held_input_to_the_input_limits():
    data = _scenario(input_latency=0.007)
    data["constraints"] = {"u_min": [-20.0], "u_max": [20.0], "x_min": [-2.0, -0.8]}
    data["solver"] = {"backend": "osqp"}
    scenario = parse_scenario(data)
    box = scenario.constraints.bounds[0]
    np.testing.assert_array_equal(box.x_min, [-2.0, -0.8, -np.inf])
    free = _scenario(input_latency=0.007)
    free["constraints"] = {"u_min": [-20.0], "u_max": [20.0]}
    free["solver"] = {"backend": "osqp"}
    unbounded = parse_scenario(free).simulate(rng=1).x[:, 1].min()
    bounded = scenario.simulate(rng=1).x[:, 1].min()
    assert unbounded < -0.9 and bounded >= -0.8 - 1e-3  # the bound acts (within the delay's slip)
    # an output bound over x: y_C of n columns
    data["constraints"] = {"u_min": [-20.0], "u_max": [20.0], "y_C": [[0.0, 1.0]], "y_min": [-0.8]}
    output = parse_scenario(data).constraints.bounds[0]
    np.testing.assert_array_equal(output.C, [[0.0, 1.0, 0.0]])


def test_network_refuses_an_actuator_that_reads_at_another_instant():
    from cpsmc.realloop.ns3.run import simulate_network, unmodelled_latency
    from cpsmc.realloop.ns3.spec import parse_netspec

    spec = parse_netspec({"kind": "p2p"}, "net")  # the actuator reads at 0.7 T
    plain = parse_scenario(_scenario())
    assert unmodelled_latency(plain, spec) == pytest.approx(0.007)
    modelled = parse_scenario(_scenario(input_latency=0.007))
    assert unmodelled_latency(modelled, spec) == 0.0
    other = parse_scenario(_scenario(input_latency=0.005))
    with pytest.raises(ProblemError, match=r"input_latency = 0.005 s but the NETSPEC's actuator reads at "):
        simulate_network(other, spec, 10)  # before ns-3 is looked for


def test_the_study_measures_the_cost_of_ignoring_the_latency(tmp_path):
    summary = run_input_latency(tmp_path, runs=6, fractions=(0.0, 0.7), gains=(0.0,), steps=100)
    zero, late = summary["loops"]
    assert zero["cost_of_ignoring"] == [0.0, 0.0, 0.0]  # no latency: the two laws are one
    assert late["ignored"]["spectral_radius"] > late["modelled"]["spectral_radius"]
    assert late["cost_of_ignoring"][1] > 0  # ignoring it costs, on these runs
    assert (tmp_path / "results.csv").read_text().count("\n") == 5 and (tmp_path / "cost.png").stat().st_size


def test_the_study_draws_in_the_format_asked_and_refuses_options_it_does_not_take(tmp_path):
    run_input_latency(tmp_path, runs=3, fractions=(0.5,), gains=(0.0,), steps=20, fmt="svg")
    assert (tmp_path / "cost.svg").read_text().lstrip().startswith("<?xml")
    with pytest.raises(ProblemError, match="format 'jpg' is not one of"):
        run_input_latency(tmp_path / "never", runs=3, fmt="jpg")
    assert not (tmp_path / "never").exists()  # refused before any work
    for extra in (["--workers", "2"], ["--steps", "10"], ["--resume"]):
        done = subprocess.run(
            [sys.executable, "-m", "cpsmc", "study", "input-latency", "--out", str(tmp_path / "cli"), *extra],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode != 0
        assert "input-latency runs in this process: it takes --out, --runs, --format" in done.stderr


def test_a_scenario_with_a_latency_writes_itself_as_the_sampled_plant_and_reads_back_the_same():
    scenario = parse_scenario(_scenario(input_latency=0.007))
    again = parse_scenario(scenario.to_dict())  # a discrete plant of z, its held input declared
    assert again.plant.held_inputs == 1 and again.latency is None
    np.testing.assert_array_equal(again.plant.A, scenario.plant.A)
    np.testing.assert_array_equal(again.surface.C, scenario.surface.C)
    first, second = scenario.simulate(rng=4), again.simulate(rng=4)
    np.testing.assert_array_equal(first.x, second.x)
    assert first.metrics == second.metrics  # of x, both times
    with pytest.raises(ScenarioError, match="held_inputs is for a discrete plant"):
        parse_scenario(_scenario(input_latency=0.007, held_inputs=1))
