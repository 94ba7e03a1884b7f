"""cpsmc design: its objective is the expected cost of the loop that runs (checked against
the per-run simulator), its search is global (checked against a fine grid), and its
record says what it chose against what, and why the rest was rejected."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cpsmc import load_scenario
from cpsmc.analysis.design import DesignSpace, best_on_grid, design
from cpsmc.analysis.objective import CommonRuns, CostEstimate, estimate, exact_applies, paired_difference
from cpsmc.cli.main import main
from cpsmc.errors import ProblemError
from cpsmc.io.scenario import parse_scenario
from cpsmc.sim.records import LoopOptions
from cpsmc.sim.simulate import simulate

WEIGHTS = (np.eye(2), np.zeros((1, 1)))


@pytest.fixture(scope="module")
def integrator(tmp_path_factory):
    """The double integrator of ``cpsmc init`` with the paper's channels."""
    path = tmp_path_factory.mktemp("di") / "di.toml"
    assert main(["init", str(path), "--plant", "double-integrator"]) == 0
    return load_scenario(path)


def _cost_by_simulate(scenario, seed, steps, trace=None):
    """One run's cost from the per-run loop, summed here."""
    run = simulate(
        scenario.controller(),
        scenario.x0,
        network=None if trace is not None else scenario.network,
        trace=trace,
        steps=None if trace is not None else steps,
        rng=seed,
        options=LoopOptions(plant=scenario.true_plant, delay_free_reference=False),
    )
    return float(np.sum(run.x[:steps] ** 2))


def test_the_exact_objective_is_every_run_of_the_real_loop(integrator):
    """With N = M and a perfect model the loop is deterministic: the exact objective (one
    delay-free run) equals the cost of every random run of the per-run simulator."""
    scenario = integrator.with_overrides(N=9, M=9)
    assert exact_applies(scenario) and not exact_applies(scenario.with_overrides(N=10))
    short = scenario.with_overrides(N=5, M=5)  # delays past M - 1: the last entry is held
    assert not exact_applies(short) and estimate(short, CommonRuns(3, 6, 60), WEIGHTS).half_width > 0
    common = CommonRuns(3, 6, 60)
    exact = estimate(scenario, common, WEIGHTS)
    assert exact.exact and exact.half_width == 0.0 and exact.runs == 1
    for seed in common.seeds:
        assert _cost_by_simulate(scenario, seed, 60) == pytest.approx(exact.mean, rel=1e-12)


def test_the_monte_carlo_objective_is_the_mean_of_the_per_run_loop(integrator):
    """N > M: the estimate is the mean over the common runs of the per-run simulator's costs
    (same seeds, same draws), with the normal 95 % interval of that mean."""
    scenario = integrator.with_overrides(N=12, M=9)
    common = CommonRuns(5, 12, 60)
    result = estimate(scenario, common, WEIGHTS)
    costs = np.array([_cost_by_simulate(scenario, seed, 60) for seed in common.seeds])
    assert not result.exact and result.runs == 12
    np.testing.assert_allclose(result.per_run, costs, rtol=1e-12)
    assert result.mean == pytest.approx(costs.mean(), rel=1e-12)
    assert result.half_width == pytest.approx(1.959963984540054 * costs.std(ddof=1) / math.sqrt(12), rel=1e-9)


def test_common_runs_make_the_comparison_sharper_than_either_cost(integrator):
    """Two nearby candidates on the same runs: the paired difference's interval is far
    narrower than either estimate's (on independent runs it would be about their sum)."""
    common = CommonRuns(0, 64, 60)
    a = estimate(integrator.with_overrides(N=12, M=9, q=8.0), common, WEIGHTS)
    b = estimate(integrator.with_overrides(N=12, M=9, q=9.0), common, WEIGHTS)
    mean, half = paired_difference(a, b)
    assert mean < 0 and half < 0.2 * (a.half_width + b.half_width)
    other = estimate(integrator.with_overrides(N=12, M=9, q=9.0), CommonRuns(1, 64, 60), WEIGHTS)
    assert paired_difference(a, other)[1] > 2 * half  # other runs: the noise comes back
    with pytest.raises(ProblemError, match="compare them on the same common runs"):
        paired_difference(a, estimate(integrator.with_overrides(N=12, M=9), common.first(8), WEIGHTS))


def test_more_common_runs_keep_the_first_ones():
    assert [s.spawn_key for s in CommonRuns(0, 4, 10).first(2).seeds] == [(0,), (1,)]
    with pytest.raises(ProblemError, match=r"seed = -1 but must be an integer >= 0"):
        CommonRuns(-1, 4, 10)


def test_a_diverging_loop_has_an_infinite_objective(integrator):
    """A plant whose input acts the other way: every run leaves the floats; the objective
    is inf and counts them."""
    from cpsmc import Plant

    flipped = Plant(integrator.plant.A, -integrator.plant.B, integrator.plant.T)
    unstable = integrator.with_overrides(true_plant=flipped, H=0.0, N=12, M=9)
    result = estimate(unstable, CommonRuns(0, 4, 3000), WEIGHTS)
    assert result.mean == math.inf and result.diverged == 4


def test_bad_arguments_are_refused_before_any_work(integrator):
    for kwargs, message in (
        ({"margin": 1.5}, r"margin = 1.5 but must lie in \(0, 1\)"),
        ({"runs": 1}, r"runs = 1 but must be at least 2"),
        ({"runs": 64, "max_runs": 10}, r"max_runs = 10 but must be at least runs = 64"),
        ({"violation": 2.0}, r"violation = 2.0 but must lie in \[0, 1\]"),
        ({"space": {"grid": 3}}, r"space is a dict; give a DesignSpace"),
    ):
        with pytest.raises(ProblemError, match=message):
            design(integrator, **kwargs)
    with pytest.raises(ProblemError, match=r"qT = \(0.5, 0.2\) but must be \(low, high\)"):
        DesignSpace(qT=(0.5, 0.2))
    with pytest.raises(ProblemError, match=r"grid = 1 but must be an integer in 2 .. 50"):
        DesignSpace(grid=1)
    tracking = integrator.to_dict() | {"reference": {"value": [1.0, 0.0]}}
    with pytest.raises(ProblemError, match="remove the \\[reference\\] table"):
        design(parse_scenario(tracking))


def _boundary_corners():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_design.py"
    spec = importlib.util.spec_from_file_location("bench_design", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.boundary_corners


@pytest.mark.slow
def test_the_design_is_within_half_a_percent_of_a_fine_grid(integrator, tmp_path):
    """The joint search (a coarse grid, then local searches) against a fine grid of every
    parameter on the same objective and common runs (no admissible point of it costs 0.5 %
    less), and against the constrained optimum found apart by bisection on the radius
    bounds for every N (the corners of benchmarks/bench_design.py). Both radii are within
    the margin, the certificate holds, and the record names the runner-up, the comparison
    and the rejected regions."""
    chosen = design(integrator, margin=0.1, steps=60)
    assert chosen.spectral_radius <= 0.9 and chosen.reaching_radius <= 0.9 and chosen.verified
    fine = best_on_grid(integrator, margin=0.1, steps=60, space=DesignSpace(grid=8, horizon_step=1))
    assert chosen.cost <= 1.005 * fine["objective"].mean, (chosen.cost, fine)
    corner = min(_boundary_corners()(integrator, steps=60), key=lambda c: c["cost"])
    assert chosen.cost <= 1.005 * corner["cost"], (chosen.cost, corner)
    record = chosen.to_dict()
    assert record["objective"]["interval"][0] <= chosen.cost <= record["objective"]["interval"][1]
    runner = record["runner_up"]
    assert runner and runner["objective"]["value"] >= chosen.cost
    low, high = runner["difference_interval"]
    assert record["distinguishable"] == (high < 0)
    reasons = {region["reason"]: region for region in record["rejected"]}
    layer = reasons["layer radius above 1 - margin"]
    assert layer["radii"]["spectral_radius"][0] > 0.9  # rejected for the reason it names
    assert layer["alone"]["pole_radius"][0][0] == pytest.approx(0.05)  # small poles: the delays
    assert reasons["reaching-phase radius above 1 - margin"]["radii"]["reaching_radius"][0] > 0.9
    assert all(c["verdict"] == "admissible" for c in record["candidates"] if c["admissible"])


@pytest.mark.slow
def test_cpsmc_design_writes_a_scenario_that_runs_and_a_record(tmp_path, capsys):
    path = tmp_path / "di.toml"
    assert main(["init", str(path), "--plant", "double-integrator"]) == 0
    out = tmp_path / "out"
    capsys.readouterr()
    assert main(["design", str(path), "--steps", "40", "--runs", "16", "--out", str(out), "--json"]) == 0
    captured = capsys.readouterr()
    recorded = json.loads(captured.out)
    assert recorded["certificate"]["verified"] and (out / "tradeoffs.png").exists()
    assert recorded["search_runs"] == 16 and len(recorded["dropout_tradeoff"]) == 4
    assert json.loads((out / "design.json").read_text())["objective"] == recorded["objective"]
    assert main(["simulate", str(out / "design.toml"), "--out", str(tmp_path / "sim")]) == 0


def test_the_estimate_record_has_its_interval():
    estimate_ = CostEstimate(10.0, 0.5, 64, False)
    assert estimate_.to_dict() == {
        "value": 10.0,
        "interval": [9.5, 10.5],
        "runs": 64,
        "exact": False,
        "diverged": 0,
        "violating": 0,
    }


@pytest.mark.slow
def test_with_limits_the_input_weight_is_searched_and_the_loop_runs_through_the_qp(integrator):
    """With [constraints] the QP's input weight is one of the searched parameters, the
    objective runs the QP loop (one workspace per run, as simulate runs it), and a state
    bound the runs leave too often rejects a candidate, with that reason."""
    data = integrator.to_dict()
    data["constraints"] = {"u_min": -30.0, "u_max": 30.0, "x_min": [-2.0, -5.0], "x_max": [2.0, 5.0]}
    scenario = parse_scenario(data)
    space = DesignSpace(
        pole_radius=(0.86, 0.94),
        qT=(0.06, 0.2),
        grid=2,
        extra_horizons=0,
        local_evaluations=4,
        starts=1,
        input_weights=(0.0, 0.01),
    )
    chosen = design(scenario, margin=0.1, steps=30, runs=4, max_runs=4, violation=0.5, space=space)
    grid = [c for c in chosen.candidates if c["stage"] == "grid"]
    assert {c["input_weight"] for c in grid} == {0.0, 0.01} and chosen.input_weight in (0.0, 0.01)
    assert chosen.scenario.constraints is not None
    assert float(np.max(chosen.scenario.R)) == chosen.input_weight
    for c in chosen.candidates:
        if c["objective"] is not None and c["verdict"] == "admissible":
            assert c["objective"]["violating"] <= 0.5 * c["objective"]["runs"]
    # the objective of the choice, again, from the per-run simulator with its QP
    common = CommonRuns(0, 4, 30)
    weights = (np.eye(2), np.zeros((1, 1)))
    again = estimate(chosen.scenario, common, weights)
    by_hand = []
    for seed in common.seeds:
        run = simulate(chosen.scenario.controller(), chosen.scenario.x0, network=chosen.scenario.network,
                       steps=30, rng=seed, options=LoopOptions(delay_free_reference=False))  # fmt: skip
        by_hand.append(float(np.sum(run.x[:30] ** 2)))
    assert again.mean == pytest.approx(np.mean(by_hand), rel=1e-12)
    data["constraints"] |= {"x_min": [-2.0, -0.05], "x_max": [2.0, 0.05]}  # a speed no run keeps
    with pytest.raises(ProblemError, match=r"\d+ runs left a state or output bound"):
        design(parse_scenario(data), margin=0.1, steps=30, runs=4, max_runs=4, violation=0.0, space=space)


def test_the_tuned_baselines_conditions_are_what_they_say():
    """The study's disturbances: the matched one acts through B, the unmatched one where
    B cannot act (B' w = 0), the sinusoid at its frequency; a mismatch changes every
    nonzero entry within its level; the lossier channels enter dropouts more often."""
    from cpsmc.studies import tuned_baselines as tb

    base = tb._base(120)
    B = base.plant.B
    matched = tb._condition(base, {"disturbance": "matched-constant"}, 3, 0)["disturbance"]
    np.testing.assert_allclose(matched[0, 0], B @ np.full(2, tb.DISTURBANCE["matched"]))
    unmatched = tb._condition(base, {"disturbance": "unmatched-constant"}, 3, 0)["disturbance"]
    assert np.linalg.norm(unmatched[0, 0]) == pytest.approx(tb.DISTURBANCE["unmatched"])
    np.testing.assert_allclose(B.T @ unmatched[0, 0], 0.0, atol=1e-15)
    for kind in ("unmatched-random", "unmatched-sinusoidal"):  # where B cannot act, varying in time
        w = tb._condition(base, {"disturbance": kind}, 3, 0)["disturbance"]
        np.testing.assert_allclose(np.einsum("ij,rki->rkj", B, w), 0.0, atol=1e-15)
        assert np.ptp(w[0, :, 0]) > tb.DISTURBANCE["unmatched"]  # not a constant
    wave = tb._condition(base, {"disturbance": "sinusoidal"}, 3, 0)["disturbance"]
    period = round(1.0 / (tb.DISTURBANCE["frequency"] * base.plant.T))
    np.testing.assert_allclose(wave[0, period], wave[0, 0], atol=1e-12)
    plant = tb._condition(base, {"mismatch": 0.3}, 3, 0)["plant"]
    ratio = plant.A[base.plant.A != 0] / base.plant.A[base.plant.A != 0]
    assert np.all(np.abs(ratio - 1.0) <= 0.3) and np.any(np.abs(ratio - 1.0) > 0.05)
    lossy = tb._condition(base, {"dropout_scale": 3.0}, 3, 0)["network"]
    assert lossy.ca.P[0, 3:].sum() >= base.network.ca.P[0, 3:].sum()


def test_under_an_actuator_lag_every_controller_computes_what_it_computes_from_x():
    """The study's controllers written on z = [x; a] (the actuator's states they do not
    model) give the inputs they give from x, PSMC and the baselines alike; a vanishing lag
    gives the nominal loop back."""
    from cpsmc.studies import tuned_baselines as tb

    base = tb._base(60)
    rng = np.random.default_rng(4)
    for label in ("PSMC", "PPC", "NPC"):
        scenario = (
            base if label == "PSMC" else base.with_overrides(analysis_weights=(np.eye(3), 1e-4 * np.eye(2)))
        )
        plain = scenario.controller() if label == "PSMC" else scenario.baseline_controllers()[label]
        on_z = tb._on_actuator_state(scenario, label)
        for _ in range(3):
            z = rng.normal(size=5)
            expected = plain.law.sequence(z[:3])
            np.testing.assert_allclose(
                on_z.law.sequence(z), expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max()
            )
    traces = tb._traces(base.network, 60, [np.random.SeedSequence(1, spawn_key=(i,)) for i in range(3)])
    nominal = tb._runs(base.controller(), base, traces, None, None, None, metrics=True)
    plant = tb._condition(base, {"actuator_tau": 1e-12}, 3, 0)["plant"]
    start = np.concatenate([base.x0, np.zeros(2)])
    lagged = tb._runs(
        tb._on_actuator_state(base, "PSMC"), base, traces, plant, None, None, metrics=True, x0=start
    )
    np.testing.assert_allclose(lagged.x[:, :, :3], nominal.x, rtol=1e-6, atol=1e-9)
    assert lagged.metrics[0].iae_x == pytest.approx(nominal.metrics[0].iae_x, rel=1e-6)  # of x only


def test_the_actuator_lag_is_the_sampled_first_order_actuator():
    from scipy.integrate import quad

    from cpsmc.model.actuator_lag import actuator_lag_plant, lag_coefficients
    from cpsmc.model.plant import Plant

    T, tau = 0.01, 0.03
    alpha, beta = lag_coefficients(T, tau)
    a0, u = 0.4, -1.3

    def output(t):  # da/dt = (u - a) / tau from a0
        return u + (a0 - u) * np.exp(-t / tau)

    assert alpha * a0 + (1 - alpha) * u == pytest.approx(output(T), rel=1e-14)
    assert beta * a0 + (1 - beta) * u == pytest.approx(quad(output, 0, T)[0] / T, rel=1e-12)
    plant = Plant([[1.0, 0.01], [0.0, 1.0]], [[5e-5], [0.01]], T)
    lagged = actuator_lag_plant(plant, tau)
    z = np.array([0.3, -0.2, a0])
    z_next = lagged.A @ z + lagged.B @ [u]
    np.testing.assert_allclose(z_next[:2], plant.A @ z[:2] + plant.B[:, 0] * (quad(output, 0, T)[0] / T))
    assert z_next[2] == pytest.approx(output(T)) and lagged.held_inputs == 1


def test_a_win_is_clear_only_beyond_noise_and_the_practical_margin():
    from cpsmc.studies.tuned_baselines import CONTROLLERS, _winner

    rng = np.random.default_rng(0)
    base = rng.normal(10.0, 1.0, 200)
    values = {name: base + 1.0 + i for i, name in enumerate(CONTROLLERS)}
    values["NPC (tuned)"] = base  # better on every run by 1: clear
    won = _winner("cost", values, np.random.default_rng(1))
    assert won["winner"] == "NPC (tuned)" and won["runner_up"] == "PSMC (paper)" and won["clear"]
    assert won["high"] < 0 and won["difference"] == pytest.approx(-1.0)
    values["PSMC (paper)"] = base * (1 + 1e-5)  # better by 1e-5 relative: no win worth the name
    assert not _winner("cost", values, np.random.default_rng(1))["clear"]
    values["PSMC (paper)"] = base + rng.normal(0.0, 1.0, 200)  # the same mean, noisy: not clear
    assert not _winner("cost", values, np.random.default_rng(1))["clear"]


@pytest.mark.slow
def test_the_tuned_baselines_study_tunes_every_controller_and_writes_its_map(tmp_path):
    """A small run: every controller tuned (the baselines' weight of least cost among the
    admissible ones), every condition and metric with a winner, the files written."""
    import csv

    from cpsmc.studies import tuned_baselines as tb

    space = DesignSpace(extra_horizons=0, grid=3, local_evaluations=6, starts=1)
    lines = []
    tb.run_tuned_baselines(
        tmp_path,
        runs=8,
        tuning_runs=8,
        space=space,
        conditions=("nominal", "mismatch 20 %", "actuator lag 30 ms"),
        say=lines.append,
    )
    tuning = json.loads((tmp_path / "tuning.json").read_text())["controllers"]
    assert set(tuning) == set(tb.CONTROLLERS) and len(lines) == 3
    for label in ("PPC (tuned)", "NPC (tuned)"):
        tried = [t for t in tuning[label]["tried"] if t["spectral_radius"] <= 0.9]
        assert tuning[label]["objective"] == min(t["objective"] for t in tried)
    with (tmp_path / "winners.csv").open() as handle:
        winners = list(csv.DictReader(handle))
    assert {(w["condition"], w["metric"]) for w in winners} == {
        (c, m) for c in ("nominal", "mismatch 20 %", "actuator lag 30 ms") for m in tb.METRICS
    }
    assert (tmp_path / "winners.png").exists() and "| mismatch 20 % |" in (
        tmp_path / "winners.md"
    ).read_text()
    with pytest.raises(ProblemError, match="'windy' is not a condition"):
        tb.run_tuned_baselines(tmp_path, conditions=("windy",))
