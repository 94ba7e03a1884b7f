"""Fitted chains with their uncertainty: Dirichlet credible intervals, posterior draws,
and the mean-square verdict over the draws."""

from __future__ import annotations

import numpy as np
import pytest

from cpsmc.analysis.posterior import posterior_radii
from cpsmc.cli.main import main
from cpsmc.io.scenario import load_scenario, paper_scenario_path
from cpsmc.network.channel import allowed_transitions, fit_delay_chain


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
    assert "90% credible interval" in text and "#   row 0 (" in text
    from cpsmc._validation import parse_toml

    table = parse_toml(text, "printed")["channel"]["ca"]
    assert table["tau_max"] == 2 and np.allclose(np.sum(table["P"], axis=1), 1)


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
    assert radii.as_dict()["stable_fraction_interval"][0] > 0.7
