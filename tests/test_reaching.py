import math

import numpy as np
import pytest

from cpsmc import (
    ChatteringFreeReachingLaw,
    ClassicReachingLaw,
    ProblemError,
    make_reaching_law,
    reaching_step_bound,
)


def test_paper_eta():
    law = ChatteringFreeReachingLaw(8.0, 0.5, 0.01)
    assert law.eta == pytest.approx(0.005434782608695652, rel=1e-15)
    assert law.classic_band == pytest.approx(0.005 / 1.92, rel=1e-15)


@pytest.mark.parametrize(
    ("cls", "q", "eps", "T", "message"),
    [
        (
            ClassicReachingLaw,
            200.0,
            0.5,
            0.01,
            r"1 - q T = -1 .* needs 0 < 1 - q T < 1, i.e. 0 < q < 1/T = 100",
        ),
        (ClassicReachingLaw, 100.0, 0.5, 0.01, r"1 - q T = 0 "),
        (ClassicReachingLaw, -1.0, 0.5, 0.01, r"q = -1.0 but must be a finite number > 0"),
        (ClassicReachingLaw, 8.0, 0.0, 0.01, r"eps = 0.0 but must be a finite number > 0"),
        (
            ChatteringFreeReachingLaw,
            8.0,
            150.0,
            0.01,
            r"eps T = 1.5 .* the chattering-free law needs 0 < eps T < 1",
        ),
    ],
)
def test_parameter_conditions(cls, q, eps, T, message):
    with pytest.raises(ProblemError, match=message):
        cls(q, eps, T)


def test_unknown_law():
    with pytest.raises(ProblemError, match="law = 'gao' but must be one of"):
        make_reaching_law("gao", 8, 0.5, 0.01)


def test_branches_and_sign_of_zero():
    law = ChatteringFreeReachingLaw(8.0, 0.5, 0.01)
    eta = law.eta
    outer = np.array([2 * eta, -0.5 * eta])  # ||s||_inf > eta: classic step for every component
    np.testing.assert_allclose(law.step(outer), 0.92 * outer - 0.005 * np.sign(outer))
    inner = np.array([eta, -0.5 * eta, 0.0])  # ||s||_inf == eta takes the inner branch
    np.testing.assert_allclose(law.step(inner), -0.005 * inner**2 / eta * np.sign(inner))
    assert law.step(np.zeros(2)).tolist() == [0.0, 0.0]


def test_reference_trajectory_iterates_the_law():
    law = ClassicReachingLaw(8.0, 0.5, 0.01)
    s0 = np.array([1.0, -2.0])
    ref = law.reference(s0, 4)
    assert ref.shape == (4, 2)
    s = s0
    for p in range(4):
        s = 0.92 * s - 0.005 * np.sign(s)
        np.testing.assert_allclose(ref[p], s)


def _random_laws(rng, count):
    for _ in range(count):
        T = 10 ** rng.uniform(-3, -1)
        q = rng.uniform(0.01, 0.99) / T
        eps = rng.uniform(0.01, 0.99) / T
        yield ChatteringFreeReachingLaw(q, eps, T)


def test_theorem1_step_bound_and_invariance_over_random_parameters():
    rng = np.random.default_rng(2019)
    for law in _random_laws(rng, 200):
        m = int(rng.integers(1, 4))
        s = rng.normal(size=m) * law.eta * 10 ** rng.uniform(0, 1)
        bound = reaching_step_bound(s, law.eta)
        inside_since = np.full(m, -1)
        for k in range(int(bound.max()) + 50):
            for i in range(m):
                if inside_since[i] < 0 and abs(s[i]) <= law.eta:
                    inside_since[i] = k
                if inside_since[i] >= 0:
                    assert abs(s[i]) <= law.eta * (1 + 1e-12), "left the band (Theorem 1)"
            previous = s
            s = law.step(s)
            outside = np.abs(previous) > law.eta
            # outside the band s_i^2 drops by at least eta^2 per step, paper (50)
            assert np.all(s[outside] ** 2 - previous[outside] ** 2 <= -(law.eta**2) * (1 - 1e-9))
        assert np.all(inside_since >= 0)
        assert np.all(inside_since <= bound), (inside_since, bound)


def test_theorem2_contraction_over_random_states():
    rng = np.random.default_rng(1)
    for law in _random_laws(rng, 300):
        s = rng.uniform(-1, 1, size=int(rng.integers(1, 4))) * law.eta
        for _ in range(10):
            nxt = law.step(s)
            assert np.all(np.abs(nxt) <= law.eps * law.T * np.abs(s) * (1 + 1e-12))
            s = nxt


def test_classic_law_chatters_at_its_band():
    law = ClassicReachingLaw(8.0, 0.5, 0.01)
    s = np.array([0.3])
    for _ in range(500):
        s = law.step(s)
    assert abs(s[0]) == pytest.approx(law.classic_band, rel=1e-6)
    assert abs(law.step(s)[0]) == pytest.approx(law.classic_band, rel=1e-6)


def test_step_bound_formula():
    eta = 0.1
    assert reaching_step_bound([0.05, 0.35, -1.03], eta).tolist() == [
        0,
        math.floor((0.35**2 - 0.01) / 0.01) + 1,
        math.floor((1.03**2 - 0.01) / 0.01) + 1,
    ]


@pytest.mark.parametrize("name", ["classic", "chattering-free"])
def test_reference_equals_iterating_step(name):
    """The float kernel of reference() and the numpy step() agree bit for bit."""
    law = make_reaching_law(name, 8.0, 0.5, 0.01)
    rng = np.random.default_rng(5)
    for scale, m in ((1e-4, 2), (3e-3, 2), (1.0, 2), (30.0, 2), (1e-4, 3), (3e-3, 3), (1.0, 1), (30.0, 3)):
        s0 = rng.normal(size=m) * scale
        s0[rng.integers(m)] = 0.0
        ref = law.reference(s0, 15)
        s = s0
        for p in range(15):
            s = law.step(s)
            np.testing.assert_array_equal(ref[p], s)
