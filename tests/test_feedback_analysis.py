"""The mean-square analysis with error feedback under mismatch and a disturbance, against
Monte Carlo of the real loop inside the boundary layer."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import cpsmc
from cpsmc.analysis.feedback import feedback_loop
from cpsmc.analysis.loop import analyze, layer_scale, linearized_loop
from cpsmc.analysis.study import mismatched_plant
from cpsmc.errors import CPSMCWarning, ProblemError
from cpsmc.sim.batch import simulate_batch
from cpsmc.sim.records import LoopOptions

T = 0.01
PLANT = cpsmc.Plant.from_continuous([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], T)
CHAIN = cpsmc.DelayChain(1, 1, [[0.7, 0.3, 0.0], [0.6, 0.3, 0.1], [0.8, 0.2, 0.0]])
NETWORK = cpsmc.Network(CHAIN, CHAIN, "timestamp")


def _controller(H):
    law = cpsmc.PSMCLaw(
        cpsmc.PredictionModel(cpsmc.design_surface(PLANT, [0.9]), 6, 4),
        cpsmc.make_reaching_law("chattering-free", 8.0, 0.5, T),
        H=H,
    )
    return cpsmc.Controller(law)


def _monte_carlo(controller, x0, plant, steps, runs, disturbance=None):
    batch = simulate_batch(
        controller,
        x0,
        seeds=range(runs),
        network=NETWORK,
        steps=steps,
        metrics=False,
        options=LoopOptions(plant=plant, disturbance=disturbance, delay_free_reference=False),
    )
    squares = np.sum(batch.x**2, axis=2)
    return squares.mean(axis=0), 1.959963984540054 * squares.std(axis=0, ddof=1) / np.sqrt(runs), batch


@pytest.mark.parametrize(("H", "mismatch"), [(1.0, 0.3), (0.5, 0.05), (np.diag([1.0, 0.5] * 3), 0.1)])
@pytest.mark.slow
def test_error_feedback_under_mismatch_matches_monte_carlo(H, mismatch):
    controller = _controller(H)
    plant = mismatched_plant(PLANT, mismatch)
    x0 = np.array([1.0, 0.0]) * layer_scale(controller.law, np.array([1.0, 0.0]), 1e-4)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = analyze(controller, NETWORK, x0, 40, plant=plant)
    unstable = result.spectral_radius >= 1.0
    assert unstable == (mismatch == 0.3)
    assert unstable == any(issubclass(w.category, CPSMCWarning) for w in caught)  # said when unstable
    mean, half, _ = _monte_carlo(controller, x0, plant, 40, 6000)
    # sampling error, and the real loop's departure from the linearized one (~ |s| / eta = 1e-4)
    gap = np.abs(result.second_moment[1:] - mean[1:])
    assert np.all(gap <= 4 * half[1:] + 1e-3 * mean[1:]), np.max(gap / (half[1:] + 1e-3 * mean[1:]))
    assert result.invariance_residuals == {} and result.modes > 13


@pytest.mark.slow
def test_error_feedback_with_a_disturbance_gives_the_stationary_moment_and_cost():
    controller = _controller(1.0)
    plant = mismatched_plant(PLANT, 0.05)
    disturbance = cpsmc.Disturbance("gaussian", 1e-6)
    x0 = np.array([1.0, 0.0]) * layer_scale(controller.law, np.array([1.0, 0.0]), 1e-4)
    result = analyze(controller, NETWORK, x0, 200, plant=plant, disturbance=disturbance)
    mean, half, batch = _monte_carlo(controller, x0, plant, 200, 4000, disturbance)
    assert np.all(np.abs(result.second_moment[1:] - mean[1:]) <= 4 * half[1:] + 1e-3 * mean[1:])
    # long after the start, E|x|^2 is the stationary moment
    stationary = float(np.trace(result.stationary_second_moment))
    assert result.second_moment[-1] == pytest.approx(stationary, rel=0.02)
    # the expected cost with Q_x = I, R_u = 0: E sum_k |x(k)|^2 over the horizon
    cost = np.sum(np.sum(batch.x[:, :200] ** 2, axis=2), axis=1)
    assert result.expected_cost["horizon"] == pytest.approx(
        cost.mean(), rel=4 * cost.std() / cost.mean() / 63
    )
    assert result.expected_cost["stationary_per_step"] == pytest.approx(stationary)


def test_without_error_feedback_the_augmented_loop_is_the_plain_one():
    controller = _controller(0.0)
    for mismatch in (0.0, 0.1):
        plant = mismatched_plant(PLANT, mismatch)
        plain = linearized_loop(controller, NETWORK, plant).system.spectral_radius()
        augmented = feedback_loop(controller, NETWORK, plant).system.spectral_radius()
        assert augmented == pytest.approx(plain, rel=1e-9)


def test_the_sum_composition_is_refused_with_the_reason():
    controller = _controller(1.0)
    with pytest.raises(ProblemError, match='compose = "timestamp" only'):
        analyze(
            controller,
            cpsmc.Network(CHAIN, CHAIN, "sum"),
            np.array([1.0, 0.0]),
            5,
            plant=mismatched_plant(PLANT, 0.05),
        )


@pytest.mark.slow
def test_design_chooses_the_error_feedback_gain_under_a_declared_mismatch(tmp_path):
    """Under a mismatch with the "timestamp" composition H is one of the searched
    parameters (every gain of the space tried on the grid, the choice among them, its
    scenario carrying it); under "sum" E(k) is not analysed, so H = 0 throughout."""
    from cpsmc.analysis.design import DesignSpace, design
    from cpsmc.cli.main import main
    from cpsmc.io.scenario import load_scenario, parse_scenario

    path = tmp_path / "di.toml"
    assert main(["init", str(path), "--plant", "double-integrator"]) == 0
    data = load_scenario(path).to_dict()
    chain = {"tau_max": 1, "rho_max": 1, "P": CHAIN.P.tolist()}
    data["channel"] = {"compose": "timestamp", "ca": chain, "sc": dict(chain)}
    data["plant"]["A_true"] = data["plant"]["A"]
    data["plant"]["B_true"] = (np.array(data["plant"]["B"]) * 0.8).tolist()
    space = DesignSpace(extra_horizons=1, grid=4, local_evaluations=20, starts=1)
    chosen = design(parse_scenario(data), margin=0.1, steps=40, runs=16, space=space)
    assert {c["H"] for c in chosen.candidates if c["stage"] == "grid"} == {0.0, 0.5, 1.0}
    assert chosen.H in (0.0, 0.5, 1.0) and float(np.max(chosen.scenario.H)) == chosen.H
    admissible = [c for c in chosen.candidates if c["admissible"] and c["stage"] == "grid"]
    assert chosen.verified and all(chosen.cost <= c["objective"]["value"] * (1 + 0.05) for c in admissible)
    data["channel"]["compose"] = "sum"  # not analysed there: no error feedback is chosen
    plain = design(parse_scenario(data), margin=0.1, steps=40, runs=16, space=space)
    assert plain.H == 0.0 and {c["H"] for c in plain.candidates} == {0.0}


@pytest.mark.slow
def test_a_robust_certificate_falls_back_to_any_feasible_point_when_the_solver_fails(monkeypatch):
    """The least-trace program can defeat the interior-point solver on long delay lines
    (it did on the loop with error feedback) while the feasibility one solves: the
    certificate then comes from the latter, and is checked all the same."""
    cp = pytest.importorskip("cvxpy")
    from cpsmc.analysis.certificate import certify_robust, check

    controller = _controller(0.0)
    systems = [linearized_loop(controller, NETWORK, mismatched_plant(PLANT, t)).system for t in (-0.05, 0.05)]
    real_solve = cp.Problem.solve
    calls = []

    def failing_first(problem, *args, **kwargs):
        calls.append(problem.objective.args[0].is_constant())
        if not calls[-1]:  # the least-trace objective: fail as the solver did
            raise cp.error.SolverError("numerical trouble")
        return real_solve(problem, *args, **kwargs)

    monkeypatch.setattr(cp.Problem, "solve", failing_first)
    proof = certify_robust(systems, method="sdp")
    assert calls == [False, True] and proof.verified
    for system in systems:
        smallest_P, smallest_decrease = check(system, proof.P, proof.gamma)
        assert smallest_P > 0 and smallest_decrease >= -1e-9


@pytest.mark.slow
def test_analyze_certifies_the_loop_with_error_feedback_under_a_mismatch(tmp_path, capsys):
    import json

    from cpsmc.cli.main import main
    from cpsmc.io.scenario import load_scenario, paper_scenario_path, to_toml

    data = load_scenario(paper_scenario_path()).to_dict()
    data["plant"] = {
        "A": PLANT.A.tolist(),
        "B": PLANT.B.tolist(),
        "A_true": PLANT.A.tolist(),
        "B_true": (PLANT.B * 0.95).tolist(),
        "x0": [1.0, 0.0],
        "T": T,
    }
    data["surface"] = {"poles": [0.9]}
    data["controller"] = {"kind": "psmc", "N": 6, "M": 4, "H": 1.0}
    chain = {"tau_max": 1, "rho_max": 1, "P": CHAIN.P.tolist()}
    data["channel"] = {"compose": "timestamp", "ca": chain, "sc": dict(chain)}
    path = tmp_path / "ef.toml"
    path.write_text(to_toml(data))
    out = tmp_path / "out"
    argv = ["analyze", str(path), "--certificate", "--steps", "20", "--runs", "20", "--out", str(out)]
    assert main(argv) == 0
    summary = json.loads((out / "analysis.json").read_text())
    assert summary["modes"] == 189 and summary["certificate"]["verified"]
    assert summary["certificate"]["gamma"] > summary["spectral_radius"]
