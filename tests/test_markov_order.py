"""The Markov-order test and the equivalence tests of the Markov-validity study, against
independent computations and on processes whose order (or difference) is known."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest
from scipy.stats import chi2

from cpsmc import DelayChain
from cpsmc.errors import ProblemError
from cpsmc.network.order import markov_order_test
from cpsmc.studies.equivalence import median_equivalence, proportion_equivalence

PI = [
    [0.8, 0.2, 0, 0, 0],
    [0.6, 0.3, 0.1, 0, 0],
    [0.4, 0.3, 0.2, 0.1, 0],
    [0.3, 0.3, 0.3, 0, 0.1],
    [0.5, 0.4, 0.1, 0, 0],
]


def _first_order(seed, steps=2000):
    return DelayChain(2, 2, np.array(PI)).sample(steps, np.random.default_rng(seed))


def _second_order(seed, steps=2000):
    """A delay process whose next state depends on the last two: after two equal states
    it resets to 0, else it steps up by one (kept within 0 .. 4) with noise."""
    rng = np.random.default_rng(seed)
    x = [0, 1]
    for _ in range(steps - 2):
        if x[-1] == x[-2]:
            x.append(0 if rng.random() < 0.9 else min(x[-1] + 1, 4))
        else:
            x.append(min(x[-1] + 1, 4) if rng.random() < 0.7 else x[-1])
    return np.array(x)


def _g_by_hand(traces):
    """G and its degrees of freedom from counted dictionaries."""
    triple, pair = Counter(), Counter()
    for t in traces:
        for h, i, j in zip(t[:-2], t[1:-1], t[2:], strict=True):
            triple[(h, i, j)] += 1
            pair[(i, j)] += 1
    context = Counter()
    for (h, i, _), n in triple.items():
        context[(h, i)] += n
    state = Counter()
    for (i, _), n in pair.items():
        state[i] += n
    g = sum(
        2 * n * math.log((n / context[(h, i)]) / (pair[(i, j)] / state[i])) for (h, i, j), n in triple.items()
    )
    before = Counter(i for (_, i) in context)  # the contexts (h, i) seen, per i
    after = Counter(i for (i, _) in pair)  # the successors seen, per i
    df = sum((before[i] - 1) * (after[i] - 1) for i in state)
    return g, df


def test_the_statistic_is_the_counted_likelihood_ratio():
    traces = [_first_order(s, 500) for s in range(4)]
    result = markov_order_test(traces)
    g, df = _g_by_hand(traces)
    assert result.statistic == pytest.approx(g, rel=1e-10) and result.df == df
    assert result.p_value == pytest.approx(chi2.sf(g, df), rel=1e-10)
    assert result.transitions == sum(t.size - 2 for t in traces)  # never across two runs


def test_a_first_order_chain_is_rejected_at_about_the_level():
    rejections = sum(markov_order_test([_first_order(s)]).p_value < 0.05 for s in range(200))
    assert 2 <= rejections <= 24  # 5 % of 200 is 10; the chi-square law is asymptotic


def test_a_second_order_process_is_rejected():
    assert markov_order_test([_second_order(s) for s in range(3)]).p_value < 1e-20


def test_bad_traces_are_refused():
    with pytest.raises(ProblemError, match=r"traces\[0\] must be a 1-D array of integers >= 0"):
        markov_order_test([np.array([0.5, 1.0, 2.0])])
    with pytest.raises(ProblemError, match="at least three samples"):
        markov_order_test([np.array([0, 1])])


def test_medians_equal_within_the_margin_are_equivalent_and_far_ones_are_not():
    rng = np.random.default_rng(0)
    a = rng.lognormal(0.0, 0.3, 400)
    same = rng.lognormal(0.0, 0.3, 400)
    double = rng.lognormal(math.log(2.0), 0.3, 400)
    assert median_equivalence(a, same, 0.1)["equivalent"]
    far = median_equivalence(a, double, 0.1)
    assert not far["equivalent"] and far["log_ratio"] == pytest.approx(math.log(2.0), abs=0.1)
    few = median_equivalence(a[:10], same[:10], 0.1)  # 10 runs cannot show 10 %
    assert not few["equivalent"]
    never = np.full(20, np.inf)
    assert median_equivalence(never, never, 0.1)["equivalent"]
    assert not median_equivalence(never, a[:20], 0.1)["equivalent"]


def test_the_proportion_interval_is_newcombes_and_decides_equivalence():
    result = proportion_equivalence(10, 200, 12, 200, 0.1)
    assert result["difference"] == pytest.approx(0.01)
    low, high = result["interval"]
    assert low < 0.01 < high and result["equivalent"]
    assert not proportion_equivalence(0, 20, 8, 20, 0.1)["equivalent"]
    with pytest.raises(ProblemError, match="must be > 0"):
        proportion_equivalence(1, 2, 1, 2, 0.0)


def test_a_network_verdict_says_equivalent_different_or_undecided():
    """Equivalent when every metric is within its margin; different when a test of
    difference rejects (Holm) a metric that is not; undecided otherwise."""
    from cpsmc.studies.markov_validity import _verdict

    def result(entries):
        return {"loops": {"PSMC, closed form": entries}}

    same = {"equivalence": {"equivalent": True}, "p_value": 0.5}
    apart = {"equivalence": {"equivalent": False}, "p_value": 1e-6}
    open_ = {"equivalence": {"equivalent": False}, "p_value": 0.3}
    tiny = {"equivalence": {"equivalent": True}, "p_value": 1e-6}  # told apart, yet within the margin
    assert _verdict(result({"iae_x": same, "tv_u": tiny})).startswith("equivalent (all 2")
    assert _verdict(result({"iae_x": same, "tv_u": apart})).startswith("different on 1 of 2 (tv_u of PSMC")
    assert _verdict(result({"iae_x": same, "tv_u": open_})).startswith("undecided on 1 of 2")
