import numpy as np
import pytest

from cpsmc import (
    ChannelError,
    DelayChain,
    DelayTrace,
    Network,
    TraceError,
    allowed_transitions,
    compose_delays,
    count_free_entries,
    fit_delay_chain,
    logic_zoh,
)
from cpsmc.network.channel import check_lumped_trace

from .conftest import DELTA, PI


def test_free_entries_match_the_paper():
    assert count_free_entries(5, 0) == (26, 36)
    # tau_max = rho_max = 2: rows allow {0,1}, {0,1,2}, {0,1,2,3}, {0,1,2,4}, {0,1,2}
    assert count_free_entries(2, 2) == (16, 25)


def test_allowed_structure_of_fig2_example():
    mask = allowed_transitions(2, 2)
    expected = np.array(
        [[1, 1, 0, 0, 0], [1, 1, 1, 0, 0], [1, 1, 1, 1, 0], [1, 1, 1, 0, 1], [1, 1, 1, 0, 0]], dtype=bool
    )
    np.testing.assert_array_equal(mask, expected)


def test_paper_matrices_are_valid():
    for P in (PI, DELTA):
        chain = DelayChain(2, 2, P)
        assert chain.n_states == 5 and chain.bound == 4


def _with(P, i, j, value, fix=None):
    P = np.array(P, dtype=float)
    P[i, j] = value
    if fix is not None:
        P[i, fix] -= value
    return P


BAD_MATRICES = [
    (_with(PI, 3, 3, 0.2, fix=0), r"P\[3, 3\] = 0.2 but a chain in state 3 \(a dropout\) cannot stay at 3"),
    (
        _with(PI, 0, 2, 0.1, fix=0),
        r"P\[0, 2\] = 0.1 but the delay grows by at most one step per sample, "
        r"so state 0 reaches states <= 1 only",
    ),
    (
        _with(PI, 4, 3, 0.1, fix=0),
        r"P\[4, 3\] = 0.1 but state 3 > tau_max = 2 counts consecutive dropouts "
        r"and is reached only from state 2",
    ),
    (_with(PI, 1, 0, -0.1, fix=1), r"P\[1, 0\] = -0.1 is negative; transition probabilities must be >= 0"),
    (_with(PI, 2, 0, 0.3), r"row 2 of P sums to 0.9; each row must sum to 1"),
    (
        np.array(PI)[:4],
        r"P has shape \(4, 5\) but must be \(5, 5\) for tau_max = 2, rho_max = 2 \(states 0..4\)",
    ),
    (_with(PI, 0, 0, np.nan), r"P\[0, 0\] = nan is not finite"),
]


@pytest.mark.parametrize(("P", "message"), BAD_MATRICES)
def test_bad_matrix_raises_the_right_error(P, message):
    with pytest.raises(ChannelError, match=message):
        DelayChain(2, 2, P)


def test_every_bad_entry_is_reported_at_once():
    P = _with(_with(PI, 3, 3, 0.2, fix=0), 0, 3, 0.1, fix=0)
    with pytest.raises(ChannelError) as info:
        DelayChain(2, 2, P, name="Pi")
    assert "Pi[3, 3]" in str(info.value) and "Pi[0, 3]" in str(info.value)


def test_bad_bounds():
    with pytest.raises(ChannelError, match="tau_max = -1 but must be >= 0"):
        DelayChain(-1, 0, [[1.0]])
    with pytest.raises(ChannelError, match="rho_max must be an integer"):
        DelayChain(0, 1.5, [[1.0]])


def test_sample_starts_at_zero_and_respects_structure():
    chain = DelayChain(2, 2, PI)
    trace = chain.sample(5000, rng=1)
    assert trace[0] == 0
    mask = allowed_transitions(2, 2)
    assert mask[trace[:-1], trace[1:]].all()


def test_empirical_frequencies_and_stationary_distribution_match_the_matrix():
    chain = DelayChain(2, 2, DELTA)
    trace = chain.sample(200_000, rng=7)
    fit = fit_delay_chain(trace, 2, 2)
    # each row is estimated from >= ~3000 transitions: 4 standard errors at most
    visits = fit.counts.sum(axis=1, keepdims=True)
    sigma = np.sqrt(chain.P * (1 - chain.P) / visits)
    assert np.all(np.abs(fit.P - chain.P) <= 4 * sigma + 1e-12)
    pi = chain.stationary_distribution()
    np.testing.assert_allclose(pi @ chain.P, pi, atol=1e-12)
    occupancy = np.bincount(trace, minlength=5) / trace.size
    np.testing.assert_allclose(occupancy, pi, atol=0.01)


def test_fit_recovers_a_known_matrix_and_reports_unvisited_states():
    chain = DelayChain(
        5, 0, np.array(allowed_transitions(5, 0), float) / allowed_transitions(5, 0).sum(1, keepdims=True)
    )
    fit = fit_delay_chain(chain.sample(100_000, rng=3), 5, 0)
    np.testing.assert_allclose(fit.P, chain.P, atol=0.02)
    assert fit.unvisited == ()
    assert np.all(fit.standard_error[allowed_transitions(5, 0)] > 0)
    short = fit_delay_chain([0, 1, 0, 0, 1, 2, 0], 2, 2)
    assert short.unvisited == (3, 4)
    np.testing.assert_allclose(short.P[0], [1 / 3, 2 / 3, 0, 0, 0])
    np.testing.assert_allclose(short.P[3], [0.25, 0.25, 0.25, 0, 0.25])  # uniform on allowed moves
    assert np.isnan(short.standard_error[3]).all()
    smoothed = fit_delay_chain([0, 1, 0, 0, 1, 2, 0], 2, 2, pseudocount=1.0)
    np.testing.assert_allclose(smoothed.P[0], [2 / 5, 3 / 5, 0, 0, 0])


def test_fit_rejects_an_impossible_trace():
    with pytest.raises(TraceError, match=r"trace\[1\] = 0 -> trace\[2\] = 3 is not an allowed transition"):
        fit_delay_chain([0, 0, 3, 4], 2, 2)
    with pytest.raises(TraceError, match=r"trace\[2\] = 7 but states are 0..4"):
        fit_delay_chain([0, 1, 7], 2, 2)


def test_compositions():
    ca = np.array([0, 1, 2, 0, 1, 2])
    sc = np.array([0, 1, 0, 1, 2, 3])
    np.testing.assert_array_equal(compose_delays(ca, sc, "sum"), ca + sc)
    # timestamp: d(k) = ca(k) + sc(k - ca(k))
    np.testing.assert_array_equal(compose_delays(ca, sc, "timestamp"), [0, 1, 2, 1, 2, 3])
    with pytest.raises(ChannelError, match="compose = 'max' but must be one of"):
        compose_delays(ca, sc, "max")


@pytest.mark.parametrize("compose", ["sum", "timestamp"])
def test_both_compositions_respect_the_logic_zoh(compose, network):
    network = Network(network.ca, network.sc, compose)
    for seed in range(20):
        trace = network.sample(400, rng=seed)
        d = trace.applied
        k = np.arange(d.size)
        assert np.all(d <= trace.lumped) and np.all(d <= k) and np.all(d >= 0)
        assert np.all(np.diff(d) <= 1)
        assert d.max() <= network.bound
        # the held stamp k - d(k) never goes back
        assert np.all(np.diff(k - d) >= 0)


def test_timestamp_composition_is_the_packet_delay():
    """Following the packets by hand gives the timestamp composition."""
    ca = np.array([0, 1, 1, 2, 0])
    sc = np.array([0, 0, 1, 2, 1])
    # at k = 3 the actuator holds the sequence sent at 3 - 2 = 1, computed from the
    # state the controller held at 1, stamped 1 - sc(1) = 1: lumped delay 2
    assert compose_delays(ca, sc, "timestamp")[3] == 2
    assert compose_delays(ca, sc, "sum")[3] == 4


def test_logic_zoh_rule():
    np.testing.assert_array_equal(logic_zoh([0, 3, 3, 0, 5, 5, 5]), [0, 1, 2, 0, 1, 2, 3])


@pytest.mark.parametrize(
    ("trace", "message"),
    [
        ([0, -1], r"delays\[1\] = -1 is negative"),
        ([1, 0], r"delays\[0\] = 1 > k = 0"),
        (
            [0, 1, 0, 2],
            r"delays\[3\] = 2 but delays\[2\] = 0: the logic ZOH lets the delay grow by at most one step",
        ),
        ([0, 0.5], r"delays\[1\] = 0.5 is not an integer"),
        ([], r"delays must be a non-empty 1-D sequence"),
    ],
)
def test_lumped_trace_checks(trace, message):
    with pytest.raises(TraceError, match=message):
        check_lumped_trace(np.array(trace))


def test_trace_from_lumped_marks_the_used_states_as_received():
    trace = DelayTrace.from_lumped([0, 1, 2, 0])
    np.testing.assert_array_equal(trace.received, [True, False, False, True])


def test_sampling_is_deterministic_under_a_seed(network):
    a, b, c = network.sample(300, 5), network.sample(300, 5), network.sample(300, 6)
    np.testing.assert_array_equal(a.lumped, b.lumped)
    np.testing.assert_array_equal(a.ca, b.ca)
    assert not np.array_equal(a.lumped, c.lumped)


def test_dropouts_are_counted(network):
    trace = network.trace_from_links(np.array([0, 1, 2, 3, 4, 0]), np.array([0, 1, 2, 3, 0, 0]))
    assert (trace.dropouts_ca, trace.dropouts_sc) == (2, 1)
