"""Fitted chains with their uncertainty: Dirichlet credible intervals, posterior draws,
and the mean-square verdict over the draws."""

from __future__ import annotations

import numpy as np
import pytest

from cpsmc.analysis.posterior import posterior_radii
from cpsmc.cli.main import main
from cpsmc.io.scenario import load_scenario, paper_scenario_path
from cpsmc.network.channel import allowed_transitions, fit_delay_chain

from .reference.small_loop import small_loop


@pytest.fixture(scope="module")
def paper():
    return load_scenario(paper_scenario_path())


def test_credible_intervals_cover_the_true_matrix_and_shrink_with_data(paper):
    chain = paper.network.ca
    mask = allowed_transitions(2, 2)
    widths = []
    covered = []
    for steps in (300, 30_000):
        trace = chain.sample(steps, np.random.default_rng(steps))
        fit = fit_delay_chain(trace, 2, 2)
        inside = (fit.lower <= chain.P + 1e-12) & (chain.P <= fit.upper + 1e-12)
        covered.append(inside[mask].mean())
        widths.append(np.mean((fit.upper - fit.lower)[0, mask[0]]))  # row 0: the most visited
        assert np.all(fit.lower[~mask] == 0) and np.all(fit.upper[~mask] == 0)
    assert min(covered) >= 0.8  # 95 % intervals, 16 free entries per fit
    assert widths[1] < widths[0] / 5  # ~ 1 / sqrt(n): 100x the data, a tenth the width


def _inside(lower, upper, P):
    return bool(np.all((lower <= P + 1e-12) & (P <= upper + 1e-12)))


@pytest.mark.slow
def test_the_joint_credible_set_holds_both_true_chains_at_its_level(paper):
    """200 refits of the paper's two chains on fresh traces of 3000 steps each: both true
    matrices lie in the joint 95 % set (Bonferroni over the free entries of both) in at
    least 95 % of them, to the binomial error of 200 refits; the product of each entry's
    own 95 % interval, what the boxes were before, holds them far less often."""
    from cpsmc.network.channel import joint_boxes

    refits, joint, marginal, mass = 200, 0, 0, []
    for number, seed in enumerate(np.random.SeedSequence(11).spawn(refits)):
        a, b = (np.random.default_rng(child) for child in seed.spawn(2))
        fits = {"ca": fit_delay_chain(paper.network.ca.sample(3000, a), 2, 2),
                "sc": fit_delay_chain(paper.network.sc.sample(3000, b), 2, 2)}  # fmt: skip
        boxes = joint_boxes(fits, 0.95)
        truth = {"ca": paper.network.ca.P, "sc": paper.network.sc.P}
        joint += all(_inside(*boxes[link], truth[link]) for link in truth)
        marginal += all(_inside(*fits[link].marginal_interval(0.95), truth[link]) for link in truth)
        if number < 5:  # the set's posterior mass, estimated: at least its level
            mass.append(
                fits["ca"].joint_mass(*boxes["ca"], 2000, 1) * fits["sc"].joint_mass(*boxes["sc"], 2000, 2)
            )
    assert joint / refits >= 0.95 - 2 * np.sqrt(0.95 * 0.05 / refits)
    assert marginal / refits < 0.8
    assert min(mass) >= 0.95 - 0.01
    assert fits["ca"].free_entries == 16 and fits["ca"].entry_level == pytest.approx(1 - 0.05 / 16)


def test_posterior_draws_keep_the_structure_and_centre_on_the_posterior_mean(paper):
    trace = paper.network.sc.sample(2000, np.random.default_rng(1))
    fit = fit_delay_chain(trace, 2, 2)
    draws = fit.sample_posterior(400, np.random.default_rng(2))
    mask = allowed_transitions(2, 2)
    stack = np.stack([d.P for d in draws])
    assert np.all(stack[:, ~mask] == 0)
    mean = fit.posterior / fit.posterior.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(stack.mean(axis=0), mean, atol=0.02)
    # reproducible from the seed
    again = fit.sample_posterior(3, np.random.default_rng(2))
    np.testing.assert_array_equal(again[0].P, draws[0].P)


def test_rows_with_few_visits_are_marked(paper):
    fit = fit_delay_chain([0, 0, 0, 1, 0, 0, 0, 0, 1, 2, 3, 0], 2, 2, level=0.9)
    assert 0 in fit.visits.nonzero()[0] and fit.few_visits == (0, 1, 2, 3, 4)
    assert fit.unvisited == (4,)


def test_fit_channel_prints_the_intervals_as_comments_and_the_table_still_loads(tmp_path, capsys, paper):
    path = tmp_path / "trace.txt"
    path.write_text("\n".join(map(str, paper.network.ca.sample(500, np.random.default_rng(3)))))
    assert main(["fit-channel", str(path), "--tau-max", "2", "--rho-max", "2", "--level", "0.9"]) == 0
    text = capsys.readouterr().out
    assert "a simultaneous 90% credible set" in text and "#   row 0 (" in text
    assert "with posterior probability >= 0.9 (Bonferroni over its 16 free entries, each at 0.9938)" in text
    from cpsmc._validation import parse_toml

    table = parse_toml(text, "printed")["channel"]["ca"]
    assert table["tau_max"] == 2 and np.allclose(np.sum(table["P"], axis=1), 1)


@pytest.mark.slow
def test_the_verdict_over_the_posterior_brackets_the_true_chains(paper):
    controller = paper.controller()
    fits = {
        link: fit_delay_chain(getattr(paper.network, link).sample(20_000, np.random.default_rng(i)), 2, 2)
        for i, link in enumerate(("ca", "sc"))
    }
    radii = posterior_radii(controller, fits, draws=12, rng=5, compose=paper.network.compose)
    true = 0.5687681327  # the paper's channels (analyze, and an independent implementation)
    assert abs(radii.point - true) < 0.01
    assert radii.radii.min() < true + 0.01 and radii.radii.max() > true - 0.01
    assert radii.stable_fraction == 1.0
    assert radii.to_dict()["stable_fraction_interval"][0] > 0.7


def test_row_vertices_are_the_corners_of_a_box_on_the_simplex():
    from cpsmc.analysis.certificate import row_vertices

    assert sorted(map(tuple, row_vertices(np.zeros(2), np.ones(2)).tolist())) == [(0.0, 1.0), (1.0, 0.0)]
    lower, upper = np.array([0.1, 0.2, 0.0, 0.0]), np.array([0.5, 0.6, 0.3, 0.0])
    vertices = row_vertices(lower, upper)
    assert len(vertices) >= 3
    for v in vertices:
        assert np.isclose(v.sum(), 1.0) and np.all(v >= lower - 1e-12) and np.all(v <= upper + 1e-12)
        assert np.sum((v > lower + 1e-12) & (v < upper - 1e-12)) <= 1  # a corner: at most one free
    # a point of the polytope is a convex combination of them: the middle of the box's slice
    assert np.all(vertices.min(axis=0) <= [0.3, 0.45, 0.25, 0.0])


@pytest.mark.slow
def test_a_certificate_over_the_credible_boxes_holds_at_every_pair_inside_them():
    pytest.importorskip("cvxpy")
    from cpsmc import DelayChain, Network
    from cpsmc.analysis.certificate import certify_links, check, row_vertices
    from cpsmc.analysis.loop import linearized_loop

    _, controller, network = small_loop()
    chain = network.ca
    fits = {link: fit_delay_chain(chain.sample(3000, i), 1, 1) for i, link in enumerate(("ca", "sc"))}
    proof = certify_links(controller, fits, "sum", samples=5)
    assert proof.verified and proof.sampled_radius < proof.certificate.gamma < 1.0
    assert proof.certificate.vertices > 13  # several vertex pairs per mode
    rng = np.random.default_rng(9)
    for _ in range(4):  # physical pairs of matrices in the boxes, drawn here
        rows = {}
        for link in ("ca", "sc"):
            fit = fits[link]
            corners = [row_vertices(fit.lower[i], fit.upper[i]) for i in range(3)]
            rows[link] = DelayChain(1, 1, np.array([rng.dirichlet(np.ones(len(c))) @ c for c in corners]))
        system = linearized_loop(controller, Network(rows["ca"], rows["sc"], "sum")).system
        smallest_P, smallest_decrease = check(system, proof.certificate.P, proof.certificate.gamma)
        assert smallest_P > 0 and smallest_decrease >= -1e-9
        assert system.spectral_radius() < proof.certificate.gamma


@pytest.mark.slow
def test_analyze_certifies_the_confidence_set_of_fitted_chains(tmp_path, capsys, paper):
    pytest.importorskip("cvxpy")
    import json

    from cpsmc.io.scenario import to_toml

    chain = small_loop()[2].ca
    folder = tmp_path / "traces"
    folder.mkdir()
    for i, link in enumerate(("ca", "sc")):
        (folder / f"delays_{link}.txt").write_text("\n".join(map(str, chain.sample(2000, i))))
    (folder / "channel.toml").write_text(
        "[channel.ca]\ntau_max = 1\nrho_max = 1\n[channel.sc]\ntau_max = 1\nrho_max = 1\n"
    )
    data = paper.to_dict()
    data["plant"] = {"A": [[1.0, 0.01], [0.0, 1.0]], "B": [[5e-5], [0.01]], "x0": [1.0, 0.0], "T": 0.01}
    data["surface"] = {"poles": [0.9]}
    data["controller"] = {"kind": "psmc", "N": 6, "M": 4, "H": 0.0}
    table = {"tau_max": 1, "rho_max": 1, "P": chain.P.tolist()}
    data["channel"] = {"compose": "sum", "ca": table, "sc": table}
    path = tmp_path / "small.toml"
    path.write_text(to_toml(data))
    out = tmp_path / "out"
    argv = ["analyze", str(path), "--posterior", str(folder), "--draws", "5", "--robust-links"]
    assert main([*argv, "--steps", "20", "--runs", "20", "--out", str(out)]) == 0
    summary = json.loads((out / "analysis.json").read_text())
    assert (
        summary["robust_links_certificate"]["certified"] and (out / "robust_links_certificate.npz").exists()
    )
    assert summary["posterior"]["draws"] == 5 and (out / "posterior.csv").exists()
    assert "robust certificate over the chains' joint credible set: proven decay" in capsys.readouterr().out
    assert main(["analyze", str(path), "--robust-links", "--out", str(tmp_path / "bad")]) == 2
    assert "give posterior" in capsys.readouterr().err
