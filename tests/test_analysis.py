"""The mean-square analysis of the linearized loop (work in progress of the analysis
issue): the MJLS recursion against enumeration, the loop against the simulator and
Monte Carlo, stability verdicts."""

import itertools
from fractions import Fraction

import numpy as np
import pytest

from cpsmc import DelayChain, Network, Plant, ProblemError, paper_controllers
from cpsmc.analysis import MarkovJumpSystem, analyze, linearized_loop, reachable_subspaces
from cpsmc.errors import CPSMCWarning
from cpsmc.network import lossy_link
from cpsmc.sim import LoopOptions
from cpsmc.sim.batch import simulate_batch

from .conftest import X0, A, B, make_law
from .reference.small_loop import small_loop


def test_the_recursion_equals_the_average_over_every_mode_path():
    F = [np.array([[0.9, 0.2], [0.0, 0.5]]), np.array([[1.1, 0.0], [0.3, -0.4]])]
    P = np.array([[0.7, 0.3], [0.4, 0.6]])
    system = MarkovJumpSystem(F, P)
    xi0 = np.array([1.0, -2.0])
    X0 = np.zeros((2, 2, 2))
    X0[0] = np.outer(xi0, xi0)
    moments = system.second_moments(X0, 6)
    for k in range(7):  # every path of k modes after theta(0) = 0, weighted by its probability
        expected = np.zeros((2, 2))
        for path in itertools.product((0, 1), repeat=k):
            modes = (0, *path)
            weight = np.prod([P[modes[i], modes[i + 1]] for i in range(k)])
            xi = xi0
            for i in range(k):
                xi = F[modes[i]] @ xi
            expected += weight * np.outer(xi, xi)
        np.testing.assert_allclose(moments[k], expected, rtol=1e-12, atol=1e-14)


def test_the_spectral_radius_decides_mean_square_stability():
    stable = MarkovJumpSystem([np.array([[0.5]]), np.array([[1.2]])], np.array([[0.5, 0.5], [0.5, 0.5]]))
    # E x^2 grows by 0.5 (0.25 + 1.44) = 0.845 per step on average from the mixed chain
    assert stable.spectral_radius() == pytest.approx(0.845, rel=1e-12)
    unstable = MarkovJumpSystem([np.array([[0.5]]), np.array([[1.2]])], np.array([[0.2, 0.8], [0.2, 0.8]]))
    assert unstable.spectral_radius() == pytest.approx(0.2 * 0.25 + 0.8 * 1.44, rel=1e-12)


def test_a_delay_free_channel_gives_the_nominal_loop(law):
    free = Network(DelayChain(0, 0, [[1.0]]), DelayChain(0, 0, [[1.0]]))
    controller = paper_controllers(law)["PSMC"]
    result = analyze(controller, free, X0, 20)
    closed = A - B @ (law.gain @ law.prediction.Phi)[:2]
    x = X0.copy()
    expected = [x @ x]
    for _ in range(20):
        x = closed @ x
        expected.append(x @ x)
    np.testing.assert_allclose(result.second_moment, expected, rtol=1e-10, atol=1e-300)
    assert result.modes == 1 and result.history == 0


def test_the_exact_second_moment_matches_monte_carlo_of_the_real_loop(law, network):
    """From a tiny x0 the loop stays deep in the boundary layer, where the reference is
    O(|s|^2): the real (nonlinear) loop and the linearized one agree to ~|s| / eta."""
    x0 = X0 * 1e-6
    controller = paper_controllers(law)["#1"]
    exact = analyze(controller, network, x0, 15).second_moment
    runs = 4000
    batch = simulate_batch(
        controller,
        x0,
        seeds=np.random.SeedSequence(5).spawn(runs),
        network=network,
        steps=15,
        metrics=False,
        options=LoopOptions(delay_free_reference=False),
    )
    squares = np.sum(batch.x**2, axis=2)  # (runs, steps + 1)
    mean, error = squares.mean(axis=0), squares.std(axis=0, ddof=1) / np.sqrt(runs)
    assert np.all(np.abs(mean - exact) <= 4 * error + 1e-3 * exact), np.c_[mean, exact, error]


def test_the_paper_channels_and_the_known_values(law, network):
    psmc = analyze(paper_controllers(law)["PSMC"], network, X0, 30)
    hold = analyze(paper_controllers(law)["#1"], network, X0, 30)
    assert psmc.mean_square_stable and psmc.spectral_radius == pytest.approx(0.5688, abs=1e-3)
    assert hold.second_moment[30] == pytest.approx(2.11, rel=0.01)  # Monte Carlo underestimates it
    assert psmc.modes == 50 and psmc.history == 6


def test_an_unstable_loop_is_detected(law):
    lossy = Network(DelayChain(2, 2, lossy_link(2, 2, 0.6)), DelayChain(2, 2, lossy_link(2, 2, 0.6)))
    assert analyze(paper_controllers(law)["PSMC"], lossy, X0, 5).mean_square_stable
    with pytest.warns(
        CPSMCWarning, match="not mean-square stable from its start.*spectral radius 1.1.* >= 1"
    ):
        hold = analyze(paper_controllers(law)["#1"], lossy, X0, 5)
    assert not hold.mean_square_stable and hold.spectral_radius > 1.1
    assert not hold.reachable_mean_square_stable


def test_what_is_refused(law, surface, network):
    with pytest.raises(ProblemError, match="the classic reaching law \\(11\\) has no linearization"):
        linearized_loop(paper_controllers(law)["#2"], network)
    mismatched = Plant(A * 1.1, B * 0.9, 0.01)
    with pytest.raises(ProblemError, match="error feedback with a model that differs"):
        linearized_loop(paper_controllers(law)["PSMC"], network, mismatched)
    no_feedback = paper_controllers(make_law(surface, H=0.0))["PSMC"]
    assert linearized_loop(no_feedback, network, mismatched).system.spectral_radius() == pytest.approx(
        0.70, abs=0.01
    )


def test_the_stationary_second_moment_under_a_disturbance(surface, network):
    from cpsmc import Disturbance

    law = make_law(surface, H=0.0)
    disturbance = Disturbance("gaussian", 1e-6)
    controller = paper_controllers(law)["PSMC"]
    exact = np.trace(analyze(controller, network, X0, 10, disturbance=disturbance).stationary_second_moment)
    runs = 1000
    batch = simulate_batch(
        controller,
        np.zeros(3),
        seeds=np.random.SeedSequence(3).spawn(runs),
        network=network,
        steps=300,
        metrics=False,
        options=LoopOptions(disturbance=disturbance, delay_free_reference=False),
    )
    per_run = np.sum(batch.x[:, 100:] ** 2, axis=2).mean(axis=1)  # time average after the transient
    assert abs(per_run.mean() - exact) <= 4 * per_run.std(ddof=1) / np.sqrt(runs)
    with pytest.raises(
        ProblemError,
        match='error feedback under mismatch or a disturbance is analyzed for compose = "timestamp" only',
    ):
        analyze(paper_controllers(make_law(surface))["PSMC"], network, X0, 10, disturbance=disturbance)


def test_the_loop_from_its_real_start_needs_no_rank_tolerance(surface, law, network):
    """With N = M the invariance is exact (every residual exactly 0 in rational arithmetic):
    the loop is its delay-free trajectory and the reachable radius is rho(A - B G_0)^2.
    With the paper's N = 12 > M = 9 the residuals are small but real, the deviation they
    drive decays at the full operator's rate, and E|x(30)|^2 is about 9.2e-29 (an
    independent computation), not the 7.7e-60 a rank tolerance of 1e-7 gave."""
    from cpsmc.analysis.invariance import invariance_residuals

    exact = make_law(surface, N=9, M=9)
    closed = A - B @ (exact.gain @ exact.prediction.Phi)[:2]
    nominal = np.max(np.abs(np.linalg.eigvals(closed))) ** 2
    result = analyze(paper_controllers(exact)["PSMC"], network, X0, 40)
    assert set(result.invariance_residuals.values()) == {0.0}
    assert result.reachable_spectral_radius == pytest.approx(nominal, rel=1e-12)
    free = [X0]
    for _ in range(40):
        free.append(closed @ free[-1])
    np.testing.assert_allclose(result.second_moment, [x @ x for x in free], rtol=1e-12, atol=0)

    paper = analyze(paper_controllers(law)["PSMC"], network, X0, 40)
    residuals = paper.invariance_residuals
    assert residuals[0] == 0.0 and residuals[1] == pytest.approx(1.77e-13, rel=0.02)
    assert residuals[6] == pytest.approx(3.23e-8, rel=0.01)
    assert all(residuals[a] < residuals[a + 1] for a in range(1, 6))  # growing with the delay
    assert residuals == invariance_residuals(paper_controllers(law)["PSMC"], list(range(7)))
    assert paper.reachable_spectral_radius == pytest.approx(paper.spectral_radius, rel=1e-6)
    assert paper.second_moment[30] == pytest.approx(9.21e-29, rel=0.01)
    late = paper.second_moment[31:41] / paper.second_moment[30:40]
    assert np.all((late > 0.4) & (late < paper.spectral_radius * 1.01))  # towards 0.569 per step
    # the operator also covers histories the loop never produces from (0, 0, 0)
    hold = analyze(paper_controllers(law)["#1"], network, X0, 5)  # no invariance: every direction is reached
    assert hold.reachable_spectral_radius == pytest.approx(hold.spectral_radius, rel=1e-6)


@pytest.mark.slow
def test_the_integer_powers_give_the_rational_residuals_rounded_once(law):
    """R_a = G_e(a) - G_0 A_cl^a through integer powers Z^a / d^a equals, bit for bit, the
    same residual in rational arithmetic (FLINT fmpq products, rounded by Python's
    Fraction), for every delay up to 30 of the paper's law."""
    import flint

    from cpsmc.analysis.invariance import _exact, _rows, exact_gain, invariance_residuals

    controller = paper_controllers(law)["PSMC"]
    m, M = 2, law.prediction.M
    gain = exact_gain(controller)
    G0 = _rows(gain, 0, m)
    closed = _exact(A) - _exact(B) * G0
    power = flint.fmpq_mat(3, 3, [1 if i == j else 0 for i in range(3) for j in range(3)])
    expected = {}
    for a in range(31):
        entry = min(a, M - 1)  # the logic ZOH applies entry a of the sequence, its last past M
        residual = _rows(gain, entry * m, (entry + 1) * m) - G0 * power
        values = [
            float(Fraction(int(residual[i, j].p), int(residual[i, j].q))) for i in range(m) for j in range(3)
        ]
        expected[a] = max(abs(v) for v in values)
        power = power * closed
    assert invariance_residuals(controller, list(range(31))) == expected
    assert expected[0] == 0.0 and expected[30] > 0.0


@pytest.mark.slow
def test_exact_residuals_too_long_to_compute_are_refused_with_the_estimate(law, monkeypatch):
    from cpsmc.analysis import invariance

    controller = paper_controllers(law)["PSMC"]
    cost = invariance.exact_cost(controller, list(range(401)))
    assert "powers A_cl^a up to the largest applied delay a = 400" in cost["what"]
    monkeypatch.setattr(invariance, "EXACT_SECONDS", cost["seconds"] / 2)
    monkeypatch.setattr(invariance, "exact_gain", lambda _: pytest.fail("computed before the estimate"))
    with pytest.raises(
        ProblemError,
        match=r"a = 400, for the exact invariance residuals, would take about .* s of "
        r"rational arithmetic, more than the .* s cpsmc allows itself; analyze shorter delay",
    ):
        invariance.invariance_residuals(controller, list(range(401)))
    long = make_law(law.prediction.surface, N=400, M=400)
    assert (
        "the exact gain K Phi of N = 400, M = 400"
        in invariance.exact_cost(paper_controllers(long)["PSMC"], [0])["what"]
    )


def test_the_reachable_subspaces_of_a_hand_built_system():
    # mode 0 maps e1 to e1 + e2 (so it holds e1 and e2), mode 1 gets e1 + e2 and halves
    # it; e3, which grows in both modes, is never reached from e1
    F = [np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 0, 2.0]]), np.diag([0.5, 0.5, 3.0])]
    system = MarkovJumpSystem(F, np.array([[0.5, 0.5], [0.0, 1.0]]))
    bases = reachable_subspaces(system, {0: np.array([[1.0], [0.0], [0.0]])})
    assert bases[0].shape[1] == 2 and bases[1].shape[1] == 1
    assert np.allclose(bases[0][2], 0.0) and np.allclose(np.abs(bases[1][:, 0]), [2**-0.5, 2**-0.5, 0])
    assert system.spectral_radius() == pytest.approx(9.0)  # 3^2, from e3 in mode 1
    restricted = system.restricted(bases)
    assert restricted.spectral_radius() == pytest.approx(0.5)  # 0.5 * 1^2 in mode 0, 0.25 in mode 1
    with pytest.raises(ProblemError, match="the relevant masks are not exact"):
        reachable_subspaces(system, {0: np.eye(3, 1)}, relevant=np.array([[False, True, True]] * 2))


@pytest.mark.slow
def test_the_timestamp_composition_matches_monte_carlo(law, network):
    """Timestamped, the lumped delay is tau_ca(k) + tau_sc(k - tau_ca(k)): the mode also
    carries the S-C states back to k - tau_ca(k)."""
    timestamp = Network(network.ca, network.sc, "timestamp")
    controller = paper_controllers(law)["#1"]
    x0 = X0 * 1e-6
    result = analyze(controller, timestamp, x0, 12)
    assert result.modes > 50 and result.history == 8  # sum: 50 modes, D = 6
    runs = 4000
    batch = simulate_batch(
        controller,
        x0,
        seeds=np.random.SeedSequence(8).spawn(runs),
        network=timestamp,
        steps=12,
        metrics=False,
        options=LoopOptions(delay_free_reference=False),
    )
    squares = np.sum(batch.x**2, axis=2)
    mean, error = squares.mean(axis=0), squares.std(axis=0, ddof=1) / np.sqrt(runs)
    assert np.all(np.abs(mean - result.second_moment) <= 4 * error + 1e-3 * result.second_moment)
    summed = analyze(controller, network, x0, 12).second_moment
    assert np.max(np.abs(summed - result.second_moment) / result.second_moment) > 0.02  # the two differ


@pytest.mark.slow
def test_cpsmc_analyze_writes_the_analysis_and_its_figure(tmp_path, capsys):
    import json

    from cpsmc import paper_scenario_path
    from cpsmc.cli.main import main

    out = tmp_path / "an"
    assert (
        main(
            [
                "analyze",
                str(paper_scenario_path()),
                "--controller",
                "hold",
                "--steps",
                "30",
                "--runs",
                "50",
                "--out",
                str(out),
                "--format",
                "svg",
            ]
        )
        == 0
    )
    data = json.loads((out / "analysis.json").read_text())
    assert len(data["second_moment"]) == 31 and data["second_moment"][30] == pytest.approx(2.11, rel=0.01)
    assert data["mean_square_stable"] and data["modes"] == 50
    assert len(data["monte_carlo"]["mean"]) == 31 and (out / "second_moment.svg").exists()
    assert "spectral radius 0.889" in capsys.readouterr().out
    assert main(["analyze", str(paper_scenario_path()), "--runs", "1", "--out", str(tmp_path / "x")]) == 2


@pytest.mark.slow
def test_the_stability_map_and_the_invariance_sweep(tmp_path):
    import csv

    from cpsmc import load_scenario, paper_scenario_path
    from cpsmc.analysis.study import write_stability_study

    scenario = load_scenario(paper_scenario_path())
    done = write_stability_study(
        scenario, tmp_path, [0.0, 0.3], [0.0, 0.4], runs=20, steps=40, horizons=((9, 9), (12, 9), (12, 6))
    )
    rows = {
        (r["controller"], r["mismatch"], r["dropout"]): r
        for r in csv.DictReader((tmp_path / "stability.csv").open())
    }
    assert len(rows) == 8
    assert float(rows[("PSMC", "0.0", "0.4")]["reachable_spectral_radius"]) < 1.0  # PSMC compensates dropouts
    assert float(rows[("#1", "0.0", "0.4")]["reachable_spectral_radius"]) > 1.0  # the hold does not
    assert float(rows[("PSMC", "0.3", "0.4")]["reachable_spectral_radius"]) > 1.0  # mismatch on top breaks it
    # delays up to 6: N = M >= 7 is exactly invariant; N > M is not, however small the residual
    invariant, longer, short = done["horizons"]
    assert invariant["invariance_residual"] == 0.0 and 0 < longer["invariance_residual"] < 1e-8
    assert short["invariance_residual"] > 1e-6
    assert invariant["reachable_spectral_radius"] == pytest.approx(invariant["nominal_radius"], rel=1e-12)
    for row in (longer, short):
        assert row["reachable_spectral_radius"] == pytest.approx(row["spectral_radius"], rel=1e-6)
    summary = __import__("json").loads((tmp_path / "summary.json").read_text())["reaching_phase"]
    assert (
        summary["delay_free_radius_of_the_reaching_phase"] > 1.0 > summary["delay_free_radius_in_the_layer"]
    )
    assert summary["x_inf_at_end_from_x0"] > 10 and summary["x_inf_at_end_from_1e-6_x0"] < 1e-20
    assert (tmp_path / "boundary.png").exists() and (tmp_path / "reaching_phase.png").exists()
    assert (
        len(list(csv.DictReader((tmp_path / "monte_carlo.csv").open()))) == 8
    )  # 2 x 2 points, 2 controllers


def test_cpsmc_stability_map_rejects_a_bad_grid(tmp_path, capsys):
    from cpsmc import paper_scenario_path
    from cpsmc.cli.main import main

    assert (
        main(["stability-map", str(paper_scenario_path()), "--mismatch", "0:a:3", "--out", str(tmp_path)])
        == 2
    )
    assert "--mismatch = '0:a:3': give start:stop:count" in capsys.readouterr().err
    assert (
        main(["stability-map", str(paper_scenario_path()), "--dropout", "0,1.2", "--out", str(tmp_path)]) == 2
    )
    assert "dropouts must hold at least two probabilities in [0, 1)" in capsys.readouterr().err


@pytest.mark.slow
def test_the_exact_expected_cost_matches_monte_carlo_and_the_delay_free_sum(law, network):
    """E sum_k x'Q_x x + u'R_u u by the moment recursions: against 4000 runs of the real
    loop from a start in the boundary layer, against the delay-free loop's own sum, and
    per step under a disturbance against the time average of 1000 runs."""
    from cpsmc import Disturbance
    from cpsmc.analysis.loop import layer_scale
    from cpsmc.sim import simulate_batch
    from cpsmc.sim.records import LoopOptions

    controller = paper_controllers(law)["PSMC"]
    Q_x, R_u = np.diag([1.0, 2.0, 0.5]), 0.01 * np.eye(2)
    steps = 30
    cost = analyze(controller, network, X0, steps, weights=(Q_x, R_u)).expected_cost
    assert cost["steps"] == steps and cost["stationary_per_step"] is None
    scale = layer_scale(law, X0, 1e-3)
    runs = 4000
    batch = simulate_batch(
        controller,
        X0 * scale,
        seeds=np.random.SeedSequence(5).spawn(runs),
        network=network,
        steps=steps,
        metrics=False,
        options=LoopOptions(delay_free_reference=False),
    )
    x, u = batch.x[:, :steps] / scale, batch.u / scale
    sampled = np.einsum("rki,ij,rkj->r", x, Q_x, x) + np.einsum("rki,ij,rkj->r", u, R_u, u)
    # the real loop's reference adds O(|s| / eta) = 1e-3 of the layer to u: about 1e-5 here
    assert cost["horizon"] == pytest.approx(sampled.mean(), rel=1e-4)

    free_network = Network(DelayChain(0, 0, [[1.0]]), DelayChain(0, 0, [[1.0]]))
    G0 = (law.gain @ law.prediction.Phi)[:2]
    xk, total = X0.copy(), 0.0
    for _ in range(steps):
        uk = -G0 @ xk
        total += xk @ Q_x @ xk + uk @ R_u @ uk
        xk = A @ xk + B @ uk
    free = analyze(controller, free_network, X0, steps, weights=(Q_x, R_u)).expected_cost
    assert free["horizon"] == pytest.approx(total, rel=1e-12)

    unweighted = make_law(law.prediction.surface, H=0.0)
    disturbance = Disturbance("gaussian", 1e-6)
    held = paper_controllers(unweighted)["PSMC"]
    stationary = analyze(held, network, np.zeros(3), 10, disturbance=disturbance, weights=(Q_x, R_u))
    per_step = stationary.expected_cost["stationary_per_step"]
    batch = simulate_batch(
        held,
        np.zeros(3),
        seeds=np.random.SeedSequence(3).spawn(1000),
        network=network,
        steps=300,
        metrics=False,
        options=LoopOptions(disturbance=disturbance, delay_free_reference=False),
    )
    xs, us = batch.x[:, 100:300], batch.u[:, 100:]
    sampled = (np.einsum("rki,ij,rkj->rk", xs, Q_x, xs) + np.einsum("rki,ij,rkj->rk", us, R_u, us)).mean(
        axis=1
    )
    assert abs(sampled.mean() - per_step) <= 4 * sampled.std(ddof=1) / np.sqrt(sampled.size)


def test_the_analysis_table_of_a_scenario(tmp_path):
    from cpsmc import load_scenario, paper_scenario_path
    from cpsmc.errors import ScenarioError

    text = paper_scenario_path().read_text()
    path = tmp_path / "s.toml"
    path.write_text(text + "\n[analysis]\nQ_x = 2.0\nR_u = [[0.1, 0.0], [0.0, 0.2]]\n")
    Q_x, R_u = load_scenario(path).analysis_weights
    np.testing.assert_array_equal(Q_x, 2.0 * np.eye(3))
    np.testing.assert_array_equal(R_u, np.diag([0.1, 0.2]))
    path.write_text(text + "\n[analysis]\nR_u = [[0.1, 0.0], [0.0, -0.2]]\n")
    with pytest.raises(ScenarioError, match=r"\[analysis\] R_u: R_u must be symmetric positive semidefinite"):
        load_scenario(path)
    path.write_text(text + "\n[analysis]\nQ_x = [[1.0, 0.0], [0.0, 1.0]]\n")
    with pytest.raises(ScenarioError, match=r"\[analysis\] Q_x"):
        load_scenario(path)


@pytest.mark.slow
def test_the_reaching_phase_decides_at_ten_percent_mismatch():
    """Outside the boundary layer the law is another jump system; its mean-square radius
    is 0.846 (= (1 - qT)^2), 0.940 and 1.037 at 0, 5 and 10 % mismatch with H = 0 (an
    independent computation), and at 10 % it is the phase that decides."""
    import warnings

    from cpsmc import load_scenario, paper_scenario_path
    from cpsmc.analysis.study import mismatched_plant

    scenario = load_scenario(paper_scenario_path()).with_overrides(H=0.0)
    controller = scenario.controller()
    radii = []
    for mismatch in (0.0, 0.05, 0.1):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CPSMCWarning)
            result = analyze(
                controller,
                scenario.network,
                scenario.x0,
                10,
                plant=mismatched_plant(scenario.plant, mismatch),
            )
        radii.append(result.reaching_phase["spectral_radius"])
        assert result.reaching_phase["decides"] == ("reaching" if mismatch == 0.1 else "layer")
        assert result.spectral_radius < 1.0  # the layer's loop is stable at every one
    assert radii == pytest.approx([0.8464, 0.9397, 1.0374], abs=5e-4)
    assert radii[0] == pytest.approx((1 - 8.0 * 0.01) ** 2, rel=1e-9)


@pytest.mark.slow
def test_a_lyapunov_certificate_proves_what_the_radius_says(law, network, tmp_path):
    """Coupled Lyapunov matrices for gamma between the radius and 1 are built and pass an
    eigenvalue check written apart from their construction; the same matrices fail it
    below the radius (no matrices can pass there); an unstable loop has none."""
    from cpsmc.analysis.certificate import certify, check

    loop = linearized_loop(paper_controllers(law)["PSMC"], network)
    radius = loop.system.spectral_radius()
    proof = certify(loop.system, radius=radius)
    assert (
        proof.verified
        and radius < proof.gamma < 1.0
        and proof.margin == pytest.approx(1 - proof.proven_decay)
    )
    # the decay the matrices prove lies between the radius (no matrices prove less) and gamma
    assert radius * (1 - 1e-9) <= proof.proven_decay <= proof.gamma
    assert proof.smallest_P >= 1.0 - 1e-9
    proof.write(tmp_path / "certificate.npz")
    saved = np.load(tmp_path / "certificate.npz")
    # an independent check of the written matrices: every P_i > 0 and every decrease >= 0
    F, P = loop.system.F, loop.system.P
    decays = []
    for i in range(len(F)):
        Pi = saved["P"][i]
        E = sum(P[i, j] * saved["P"][j] for j in range(len(F)))
        assert np.linalg.eigvalsh(Pi).min() > 0
        assert (
            np.linalg.eigvalsh(float(saved["gamma"]) * Pi - F[i].T @ E @ F[i]).min()
            > -1e-9 * np.abs(Pi).max()
        )
        # the proven decay: the largest generalized eigenvalue of (F' E F, P_i) over the modes
        L = np.linalg.cholesky(Pi)
        decays.append(
            np.linalg.eigvalsh(np.linalg.solve(L, np.linalg.solve(L, (F[i].T @ E @ F[i]).T).T)).max()
        )
    assert max(decays) == pytest.approx(float(saved["proven_decay"]), rel=1e-9)
    assert check(loop.system, saved["P"], 0.99 * radius)[1] < 0  # below the radius: no certificate
    tight = certify(loop.system, gamma=1.05 * radius, radius=radius)
    assert tight.verified
    with pytest.raises(ProblemError, match="must lie between the spectral radius"):
        certify(loop.system, gamma=0.5 * radius, radius=radius)
    lossy = Network(*(DelayChain(2, 2, lossy_link(2, 2, 0.6)) for _ in range(2)))
    unstable = linearized_loop(paper_controllers(law)["#1"], lossy)
    with pytest.raises(ProblemError, match=r"not mean-square stable \(spectral radius 1.1"):
        certify(unstable.system)


def _decay_of(system, P):
    """The decay ``P`` proves for ``system``, computed here apart from the package: the
    largest eigenvalue of ``L^-1 F' E F L^-T`` (``P_i = L L'``) over the modes."""
    F = [np.asarray(f) for f in system.F]
    Pm = np.asarray(system.P.toarray() if hasattr(system.P, "toarray") else system.P)
    worst = 0.0
    for i in range(len(F)):
        E = sum(Pm[i, j] * P[j] for j in range(len(F)))
        L = np.linalg.cholesky(P[i])
        image = np.linalg.solve(L, np.linalg.solve(L, (F[i].T @ E @ F[i]).T).T)
        worst = max(worst, np.linalg.eigvalsh((image + image.T) / 2).max())
    return worst


@pytest.mark.parametrize("method", ["iteration", "sdp"])
@pytest.mark.parametrize("phase", ["layer", "reaching"])
@pytest.mark.slow
def test_a_robust_certificate_holds_for_every_plant_of_the_box(method, phase):
    """Coupled Lyapunov matrices common to the four vertices of a box of independent errors
    of A and B: their proven decay, computed here apart, is below 1 at the vertices and,
    by convexity, at plants inside the box (checked at random ones); none for a box with
    an unstable vertex, and none for a decay below a vertex's radius."""
    if method == "sdp":
        pytest.importorskip("cvxpy")
    from cpsmc import Plant
    from cpsmc.analysis.certificate import certify_robust, plant_box
    from cpsmc.analysis.loop import linearized_loop

    plant, controller, network = small_loop()

    def loop(vertex):
        return linearized_loop(controller, network, vertex, phase).system

    vertices = [loop(vertex) for vertex in plant_box(plant, 0.03, 0.02)]
    assert len(vertices) == 4
    proof = certify_robust(vertices, method=method)
    assert proof.verified and proof.vertices == 4 and proof.method == method
    radii = [v.spectral_radius() for v in vertices]
    assert max(radii) <= proof.proven_decay < 1.0
    assert max(_decay_of(v, proof.P) for v in vertices) == pytest.approx(proof.proven_decay, rel=1e-7)
    rng = np.random.default_rng(4)
    for s, t in rng.uniform(-1, 1, size=(4, 2)):  # inside the box: below the vertices' proven decay
        inside = loop(Plant(plant.A * (1 + 0.03 * s), plant.B * (1 + 0.02 * t), plant.T))
        assert _decay_of(inside, proof.P) <= proof.proven_decay * (1 + 1e-9)
        assert inside.spectral_radius() <= proof.proven_decay
    with pytest.raises(ProblemError, match=r"vertex \d is not mean-square stable"):
        certify_robust([loop(vertex) for vertex in plant_box(plant, 0.5)], method=method)
    with pytest.raises(ProblemError, match="must lie between the largest vertex radius"):
        certify_robust(vertices, gamma=0.5, method=method)
    with pytest.raises(ProblemError, match="a relative error must lie in"):
        plant_box(plant, 1e300)


@pytest.mark.parametrize("method", ["iteration", "sdp"])
@pytest.mark.slow
def test_the_robust_memory_estimate_covers_what_the_certificate_allocates(method, monkeypatch):
    """numpy's and the solver's Python-side allocations, traced: the peak of a robust
    certificate is within :func:`robust_memory` (and not far below it); the program is
    refused before any work when its estimate exceeds the memory cpsmc allows itself."""
    import tracemalloc

    if method == "sdp":
        pytest.importorskip("cvxpy")
    from cpsmc.analysis import certificate
    from cpsmc.analysis.certificate import certify_robust, plant_box, robust_memory
    from cpsmc.analysis.loop import linearized_loop

    plant, controller, network = small_loop()
    vertices = [linearized_loop(controller, network, v).system for v in plant_box(plant, 0.03, 0.02)]
    estimate = robust_memory(vertices, method)
    for system in vertices:
        system.prefix_operator()  # built once, outside the measurement
    tracemalloc.start()
    try:
        certify_robust(vertices, method=method)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak <= estimate and peak >= estimate / 40, (peak, estimate)
    import cpsmc._validation

    monkeypatch.setattr(cpsmc._validation, "memory_limit", lambda: int(certificate._sdp_memory(vertices) / 2))
    with pytest.raises(ProblemError, match='the semidefinite program of .* use method="iteration"'):
        certify_robust(vertices, method="sdp")


@pytest.mark.slow
def test_cpsmc_analyze_writes_the_robust_certificate_or_says_why_not(tmp_path, capsys):
    """--robust-mismatch M[,MB]: one certificate per phase over the box (four vertices),
    written and recorded, or why not; --robust-plants: over the scenario's
    [[analysis.plants]]; a bad polytope is refused before any work."""
    import json

    import cpsmc
    from cpsmc.cli.main import main
    from cpsmc.io.scenario import to_toml

    data = cpsmc.load_scenario(cpsmc.paper_scenario_path()).to_dict()
    data["plant"] = {"A": [[1.0, 0.01], [0.0, 1.0]], "B": [[5e-5], [0.01]], "x0": [1.0, 0.0], "T": 0.01}
    data["surface"] = {"poles": [0.9]}
    data["reaching"] = {"law": "chattering-free", "q": 8.0, "eps": 0.5}
    data["controller"] = {"kind": "psmc", "N": 6, "M": 4, "H": 0.0}
    chain = {"tau_max": 1, "rho_max": 1, "P": [[0.7, 0.3, 0.0], [0.6, 0.3, 0.1], [0.8, 0.2, 0.0]]}
    data["channel"] = {"compose": "sum", "ca": chain, "sc": chain}
    path = tmp_path / "small.toml"
    path.write_text(to_toml(data))
    base = ["analyze", str(path), "--steps", "20", "--runs", "50"]
    out = tmp_path / "ok"
    assert main([*base, "--robust-mismatch", "0.03,0.02", "--out", str(out)]) == 0
    robust = json.loads((out / "analysis.json").read_text())["robust_certificate"]
    assert robust["certified"] and robust["polytope"] == {
        "kind": "box",
        "A_error": 0.03,
        "B_error": 0.02,
        "vertices": 4,
    }
    for phase in ("layer", "reaching"):
        assert robust[phase]["verified"] and robust[phase]["proven_decay"] < 1.0
        assert (out / f"robust_certificate_{phase}.npz").exists()
    printed = capsys.readouterr().out
    assert "robust certificate (reaching) for |A error| <= 0.03, |B error| <= 0.02: proven decay" in printed
    out = tmp_path / "none"
    assert main([*base, "--robust-mismatch", "0.3", "--out", str(out)]) == 0
    robust = json.loads((out / "analysis.json").read_text())["robust_certificate"]
    assert not robust["certified"] and "not mean-square stable" in robust["layer"]["why"]
    for bad, message in (
        ("1e300", "robust_mismatch = 1e+300 but must be a relative error m"),
        ("0,0", "not both 0"),
        ("a", "--robust-mismatch = 'a': give M or M,MB"),
    ):
        assert main([*base, "--robust-mismatch", bad, "--out", str(tmp_path / "bad")]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "bad" / "analysis.json").exists()
    assert main([*base, "--robust-plants", "--out", str(tmp_path / "bad")]) == 2
    assert "robust_plants needs [[analysis.plants]]" in capsys.readouterr().err
    # the scenario's own vertices: a triangle of plants
    A, B = np.array(data["plant"]["A"]), np.array(data["plant"]["B"])
    data["analysis"] = {
        "plants": [
            {"A": (A * f).tolist(), "B": (B * g).tolist()}
            for f, g in ((1.0, 1.0), (1.01, 0.98), (0.99, 1.02))
        ]
    }
    path.write_text(to_toml(data))
    out = tmp_path / "plants"
    assert main([*base, "--robust-plants", "--out", str(out)]) == 0
    robust = json.loads((out / "analysis.json").read_text())["robust_certificate"]
    assert (
        robust["polytope"]["kind"] == "plants" and robust["polytope"]["vertices"] == 3 and robust["certified"]
    )


def test_the_monte_carlo_moment_says_above_or_below_and_stops_at_the_precision_floor(tmp_path):
    """MonteCarloMoment: where the mean departs from the exact curve it says on which
    side, and steps where either curve is below FLOOR (a double's full precision) are
    not compared."""
    from cpsmc.analysis.figures import FLOOR, MonteCarloMoment

    exact = 10.0 ** -np.arange(0.0, 400.0, 10.0)  # reaches the floor at 1e-300
    above = np.tile(exact * np.where(np.arange(exact.size) < 5, 1.0, 1e3), (4, 1))
    moment = MonteCarloMoment.of(exact, above, seed=0, x0_scale=1.0)
    assert moment.departs_at_step == 5 and moment.departs_above is True
    assert moment.comparable_until_step == int(np.flatnonzero(exact <= FLOOR)[0]) - 1
    assert moment.max_log10_gap == pytest.approx(3.0)
    below = MonteCarloMoment.of(exact, above * 1e-6, seed=0, x0_scale=1.0)
    assert below.departs_at_step == 0 and below.departs_above is False
    agree = MonteCarloMoment.of(exact[:5], np.tile(exact[:5], (3, 1)), seed=0, x0_scale=1.0)
    assert (
        agree.departs_at_step is None and agree.departs_above is None and agree.comparable_until_step is None
    )


def test_the_tradeoffs_figure_labels_every_panel_and_flattens_rounding(tmp_path, monkeypatch):
    """plot_cost_curves: costs that differ only by rounding are one flat line said to be
    equal (no zigzag of 1e-14), a range within a decade is on a linear axis, and every
    panel has tick labels."""
    from cpsmc.analysis import figures

    drawn = {}

    def keep(fig, path):
        drawn["fig"] = fig
        return path

    monkeypatch.setattr(figures, "save_figure", keep)
    panels = [
        ([(0.1, 1000.0), (0.5, 10.0), (0.9, 1.0)], "radius", 0.9),  # three decades: log
        ([(9, 275.4), (10, 275.4 * (1 + 3e-15)), (11, 275.4 * (1 - 2e-15))], "N", 10),  # rounding
        ([(0.5, 168.91), (1.0, 168.94), (2.0, 169.01)], "dropouts", 1.0),  # within a decade
    ]
    figures.plot_cost_curves(panels, tmp_path / "t.png")
    fig = drawn["fig"]
    fig.canvas.draw()
    log, flat, linear = fig.axes
    assert log.get_yscale() == "log" and flat.get_yscale() == "linear" and linear.get_yscale() == "linear"
    assert any("the same cost, 275.4, at every point" in t.get_text() for t in flat.texts)
    assert np.ptp(flat.lines[-1].get_ydata()) == 0.0  # one flat line, not the rounding noise
    for ax in fig.axes:
        assert [t.get_text() for t in ax.get_yticklabels() if t.get_text()], ax.get_xlabel()
