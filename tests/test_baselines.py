"""The NCS baselines (packetized and networked predictive control) against independent
derivations, in every engine, under limits and in the analysis."""

from __future__ import annotations

import numpy as np
import pytest

import cpsmc
from cpsmc.cli.main import main
from cpsmc.errors import ProblemError
from cpsmc.io.scenario import load_scenario, paper_scenario_path
from cpsmc.network.channel import DelayTrace
from cpsmc.sim.batch import simulate_batch
from tests.reference import paper_model as ref


@pytest.fixture(scope="module")
def paper():
    return load_scenario(paper_scenario_path())


def _predictions():
    """X = Phi_x x + Psi_x U written out from the model, inputs after M zero."""
    n, m, N, M = 3, 2, ref.N, ref.M
    Phi_x = np.vstack([np.linalg.matrix_power(ref.A, p) for p in range(1, N + 1)])
    Psi_x = np.zeros((n * N, m * M))
    for p in range(1, N + 1):
        for j in range(min(p, M)):
            Psi_x[(p - 1) * n : p * n, j * m : (j + 1) * m] = np.linalg.matrix_power(ref.A, p - 1 - j) @ ref.B
    return Phi_x, Psi_x


def test_ppc_is_the_least_squares_sequence_of_its_cost(paper):
    Phi_x, Psi_x = _predictions()
    r = 1e-4
    x = ref.x0
    # min |Phi_x x + Psi_x U|^2 + r |U|^2 as one least-squares problem
    stacked = np.vstack([Psi_x, np.sqrt(r) * np.eye(Psi_x.shape[1])])
    target = np.concatenate([-Phi_x @ x, np.zeros(Psi_x.shape[1])])
    U, *_ = np.linalg.lstsq(stacked, target, rcond=None)
    ppc = paper.baseline_controllers()["PPC"]
    np.testing.assert_allclose(ppc.law.sequence(x).reshape(-1), U, rtol=1e-8, atol=1e-8)


def test_npc_sends_the_lqr_inputs_of_the_predicted_states(paper):
    # the LQR gain by value iteration of the Riccati recursion, not scipy's solver
    A, B, Q, R = ref.A, ref.B, np.eye(3), 1e-4 * np.eye(2)
    X = Q.copy()
    for _ in range(5000):
        K = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
        X = Q + A.T @ X @ (A - B @ K)
    npc = paper.baseline_controllers()["NPC"]
    U = npc.law.sequence(ref.x0)
    state = ref.x0.copy()
    for j in range(ref.M):
        np.testing.assert_allclose(U[j], -K @ state, rtol=1e-7, atol=1e-7)
        state = (A - B @ K) @ state


def test_npc_is_delay_free_with_a_perfect_model_and_every_engine_agrees(paper):
    npc = paper.baseline_controllers()["NPC"]
    # a harsh admissible trace: delays up to M - 1 = 8
    delays = np.minimum(np.arange(300) % 11, 8)
    delays = np.array([min(d, k) for k, d in enumerate(delays)])
    applied = [0]
    for k in range(1, 300):
        applied.append(min(delays[k], applied[-1] + 1, k))
    trace = DelayTrace.from_lumped(np.array(applied))
    run = paper.simulate(npc, trace=trace, rng=0)
    assert run.metrics.delay_invariance < 1e-12  # the delay-free LQR loop, to rounding
    batch = simulate_batch(npc, paper.x0, traces=[trace])
    np.testing.assert_array_equal(batch.x[0], run.x)
    compiled = simulate_batch(npc, paper.x0, traces=[trace], engine="c")
    np.testing.assert_allclose(compiled.x[0], run.x, rtol=1e-12, atol=1e-12)


def test_the_baselines_analysis_matches_their_monte_carlo(paper):
    from cpsmc.analysis.loop import analyze

    ppc = paper.baseline_controllers()["PPC"]
    result = analyze(ppc, paper.network, paper.x0, 40)
    batch = simulate_batch(ppc, paper.x0, seeds=range(4000), network=paper.network, steps=40, metrics=False)
    mean = np.mean(np.sum(batch.x**2, axis=2), axis=0)
    # the loop is linear: the exact second moment is the mean of 4000 runs to sampling error
    np.testing.assert_allclose(result.second_moment[:10], mean[:10], rtol=0.05)
    assert result.spectral_radius < 1 and result.reaching_phase["decides"] == "layer"


def test_ppc_under_limits_is_the_qp_of_its_cost(tmp_path):
    from cpsmc.io.scenario import parse_scenario

    constrained = load_scenario(paper_scenario_path(constrained=True))
    ppc = constrained.baseline_controllers()["PPC"]
    run = constrained.simulate(ppc, rng=1)
    limits = constrained.constraints
    assert np.all(run.u <= np.asarray(limits.u_max) + 1e-9) and np.all(
        run.u >= np.asarray(limits.u_min) - 1e-9
    )
    # PPC and NPC coincide without limits here, and part under them
    npc = constrained.simulate(constrained.baseline_controllers()["NPC"], rng=1)
    assert np.max(np.abs(npc.x - run.x)) > 1e-3
    # limits far away: the QP's answer is the closed form
    data = constrained.to_dict()
    data["constraints"] = {"u_min": [-1e6, -1e6], "u_max": [1e6, 1e6]}
    loose = parse_scenario(data)
    planned, result, fell_back = (
        loose.baseline_controllers()["PPC"].planner().plan(loose.x0, None, np.zeros(2))
    )
    closed = loose.baseline_controllers()["PPC"].law.sequence(loose.x0)
    assert not fell_back
    np.testing.assert_allclose(planned, closed, rtol=1e-6, atol=1e-6)


@pytest.mark.slow
def test_the_command_line_runs_the_baselines(tmp_path, capsys):
    scenario = str(paper_scenario_path())
    assert main(["simulate", scenario, "--baseline", "NPC", "--out", str(tmp_path / "sim")]) == 0
    assert "NPC: settling" in capsys.readouterr().out
    assert (
        main(
            ["simulate", scenario, "--baseline", "PPC", "--controller", "hold", "--out", str(tmp_path / "x")]
        )
        == 2
    )
    assert "--baseline replaces the controller" in capsys.readouterr().err
    out = tmp_path / "an"
    assert (
        main(["analyze", scenario, "--baseline", "PPC", "--runs", "20", "--steps", "20", "--out", str(out)])
        == 0
    )
    assert capsys.readouterr().out.startswith("PPC: spectral radius 0.415584")


def test_a_campaign_runs_the_baselines(tmp_path):
    from cpsmc.studies.campaign import parse_spec, run_chunk

    spec = parse_spec(
        {"campaign": {"scenario": "paper", "runs": 3, "seed": 2, "steps": 100, "controllers": ["PPC", "NPC"]}}
    )
    rows = run_chunk(spec, 0, "NPC", "closed-form", 0)
    assert np.all(rows["converged"]) and np.all(rows["delay_invariance"] < 1e-12)


@pytest.mark.slow
def test_a_campaign_writes_each_points_mean_square_radii(tmp_path):
    """[campaign] analysis = true: analysis.csv holds, for every point and controller, the
    radii of analyze on the point's scenario, or why the loop is not analysed."""
    import csv

    from cpsmc.analysis import analyze
    from cpsmc.studies.campaign import parse_spec, run_campaign

    data = {
        "campaign": {
            "scenario": "paper",
            "runs": 2,
            "seed": 2,
            "steps": 20,
            "controllers": ["PSMC", "#2", "PPC"],
            "analysis": True,
        },
        "sweep": {"mode": "grid", "axes": {"controller.H": [0.0], "mismatch": [0.0, 0.05]}},
    }
    spec = parse_spec(data)
    run_campaign(spec, tmp_path / "c", workers=1)
    rows = list(csv.DictReader((tmp_path / "c" / "analysis.csv").open()))
    assert len(rows) == 6
    for row in rows:
        if row["controller"] == "#2":
            assert "classic reaching law (11) has no linearization" in row["why_not"]
            continue
        scenario = spec.scenario(int(row["point"]))
        result = analyze(scenario.named_controllers()[row["controller"]], scenario.network, scenario.x0, 1,
                         plant=scenario.true_plant)  # fmt: skip
        assert float(row["spectral_radius"]) == pytest.approx(result.spectral_radius, rel=1e-12)
        assert float(row["reaching_radius"]) == pytest.approx(
            result.reaching_phase["spectral_radius"], rel=1e-12
        )
    with pytest.raises(cpsmc.CPSMCError, match="analysis = 'yes' but must be true or false"):
        parse_spec({**data, "campaign": {**data["campaign"], "analysis": "yes"}})


def test_a_baseline_law_refuses_bad_weights(paper):
    from cpsmc.model.baselines import networked_predictive_law

    law = paper.controller().law
    with pytest.raises(ProblemError, match="R_u positive definite"):
        networked_predictive_law(law.prediction, law.reaching, 1.0, 0.0)
    with pytest.raises(ProblemError, match=r"Q_x must be \(3, 3\)"):
        networked_predictive_law(law.prediction, law.reaching, np.eye(2), 1.0)
