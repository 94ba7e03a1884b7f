import numpy as np
import pytest
import scipy.linalg
from scipy import signal

from cpsmc import Disturbance, Plant, ProblemError

from .conftest import A, B


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(A=np.ones((3, 2)), B=B, T=0.01), r"A has shape \(3, 2\) but must be square"),
        (
            dict(A=A, B=np.ones((2, 2)), T=0.01),
            r"B has shape \(2, 2\) but must be \(3, \?\) \(axis 0 must have length 3\)",
        ),
        (dict(A=A, B=B, T=0.0), r"T = 0.0 but must be a finite number > 0"),
        (dict(A=np.where(np.eye(3) > 0, np.inf, A), B=B, T=0.01), r"A\[0, 0\] = inf is not finite"),
        (dict(A=A, B=np.full((3, 2), np.nan), T=0.01), r"B\[0, 0\] = nan is not finite"),
        (dict(A="abc", B=B, T=0.01), r"A must be a matrix of numbers"),
        (
            dict(A=np.zeros((0, 0)), B=np.zeros((0, 1)), T=0.01),
            r"A has shape \(0, 0\) but a plant needs at least one state",
        ),
    ],
)
def test_bad_plants(kwargs, message):
    with pytest.raises(ProblemError, match=message):
        Plant(**kwargs)


def test_arrays_are_frozen_copies():
    source = A.copy()
    plant = Plant(source, B, 0.01)
    source[0, 0] = 99.0
    assert plant.A[0, 0] == A[0, 0]
    with pytest.raises(ValueError):
        plant.A[0, 0] = 1.0


def test_from_continuous_is_the_zero_order_hold():
    Ac = np.array([[0.0, 1.0], [-2.0, -0.5]])
    Bc = np.array([[0.0], [1.0]])
    plant = Plant.from_continuous(Ac, Bc, 0.1)
    block = scipy.linalg.expm(np.block([[Ac, Bc], [np.zeros((1, 3))]]) * 0.1)
    np.testing.assert_allclose(plant.A, block[:2, :2], atol=1e-12)
    np.testing.assert_allclose(plant.B, block[:2, 2:], atol=1e-12)
    assert plant.T == 0.1


def test_from_scipy_discrete_and_continuous():
    system = signal.StateSpace(A, B, np.eye(3), np.zeros((3, 2)), dt=0.01)
    plant = Plant.from_scipy(system)
    np.testing.assert_array_equal(plant.A, A)
    assert plant.T == 0.01
    with pytest.raises(ProblemError, match="continuous scipy.signal system; use Plant.from_continuous"):
        Plant.from_scipy(signal.StateSpace(A, B, np.eye(3), np.zeros((3, 2))))
    assert Plant.from_any(system).n_inputs == 2


def test_from_control():
    control = pytest.importorskip("control", reason="python-control is an optional dependency")
    plant = Plant.from_control(control.ss(A, B, np.eye(3), np.zeros((3, 2)), 0.01))
    np.testing.assert_array_equal(plant.B, B)
    assert Plant.from_any(control.ss(A, B, np.eye(3), np.zeros((3, 2)), 0.01)).T == 0.01
    with pytest.raises(
        ProblemError, match=r"system has dt = 0; a discrete plant with a numeric sampling time"
    ):
        Plant.from_control(control.ss(A, B, np.eye(3), np.zeros((3, 2))))


def test_from_any_rejects_unknown_objects():
    with pytest.raises(ProblemError, match="cannot build a Plant from dict"):
        Plant.from_any({"A": A})


def test_disturbance_is_seeded_and_scaled():
    d = Disturbance("uniform", [0.1, 0.0, 1.0])
    w = d.sample(1000, 3, rng=4)
    assert w.shape == (1000, 3)
    assert np.all(np.abs(w[:, 0]) <= 0.1) and np.all(w[:, 1] == 0)
    np.testing.assert_array_equal(w, d.sample(1000, 3, rng=4))
    g = Disturbance("gaussian", 2.0).sample(20000, 2, rng=1)
    assert abs(g.std() - 2.0) < 0.05
    with pytest.raises(ProblemError, match="kind = 'cauchy' but must be one of"):
        Disturbance("cauchy", 1.0)
    with pytest.raises(ProblemError, match="scale has 2 entries but the plant has n = 3 states"):
        Disturbance("gaussian", [1.0, 2.0]).sample(3, 3)
