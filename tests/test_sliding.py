import numpy as np
import pytest

from cpsmc import Plant, ProblemError, SlidingSurface, design_surface, sliding_dynamics

from .conftest import C


def test_paper_surface_has_its_actual_pole(plant):
    surface = SlidingSurface(C, plant)
    # PAPER_NOTES 3: the printed C gives {0, 0, 0.087}, not the -0.5 the paper asked for
    np.testing.assert_allclose(surface.sliding_poles().real, [0.0871388730], atol=1e-9)
    eig = np.sort(np.abs(np.linalg.eigvals(sliding_dynamics(plant, C))))
    np.testing.assert_allclose(eig[:2], 0, atol=1e-12)


def test_cb_must_be_invertible(plant):
    with pytest.raises(ProblemError, match=r"C B is singular .* choose C so that C B is invertible"):
        SlidingSurface(np.zeros((2, 3)), plant)
    with pytest.raises(ProblemError, match=r"C has shape \(1, 3\) but must be \(m, n\) = \(2, 3\)"):
        SlidingSurface(C[:1], plant)


def test_design_places_the_requested_pole_on_the_paper_plant(plant):
    surface = design_surface(plant, [-0.5])
    np.testing.assert_allclose(surface.sliding_poles(), [-0.5], atol=1e-10)


@pytest.mark.parametrize("seed", range(10))
def test_design_places_poles_on_random_plants(seed):
    rng = np.random.default_rng(seed)
    n, m = rng.integers(3, 7), rng.integers(1, 3)
    plant = Plant(rng.normal(size=(n, n)), rng.normal(size=(n, m)), 0.1)
    poles = rng.uniform(-0.9, 0.9, size=n - m)
    surface = design_surface(plant, poles)
    np.testing.assert_allclose(np.sort(surface.sliding_poles().real), np.sort(poles), atol=1e-7)
    # the equivalent-control dynamics hold the m surface zeros and the poles
    eig = np.linalg.eigvals(sliding_dynamics(plant, surface.C))
    assert np.sum(np.abs(eig) < 1e-8) >= m


def test_design_complex_pair(plant):
    rng = np.random.default_rng(0)
    p = Plant(rng.normal(size=(4, 4)), rng.normal(size=(4, 2)), 0.1)
    surface = design_surface(p, [0.3 + 0.2j, 0.3 - 0.2j])
    np.testing.assert_allclose(np.sort_complex(surface.sliding_poles()), [0.3 - 0.2j, 0.3 + 0.2j], atol=1e-9)


def test_design_bad_poles(plant):
    with pytest.raises(ProblemError, match="poles has 2 entries but the sliding motion has n - m = 1"):
        design_surface(plant, [-0.5, 0.2])
