import numpy as np
import pytest

from cpsmc import PredictionModel, ProblemError, weight_matrix
from cpsmc.model.prediction import ErrorFeedback

from .conftest import A, B, C


def test_predict_equals_rolling_out_the_model(surface):
    model = PredictionModel(surface, N=12, M=9)
    assert model.Phi.shape == (24, 3) and model.Psi.shape == (24, 18)
    rng = np.random.default_rng(0)
    x0, U = rng.normal(size=3), rng.normal(size=(9, 2))
    x, expected = x0.copy(), []
    for p in range(12):
        u = U[p] if p < 9 else np.zeros(2)  # inputs after the control horizon are 0
        x = A @ x + B @ u
        expected.append(C @ x)
    np.testing.assert_allclose(model.predict(x0, U), np.array(expected), atol=1e-12)


def test_psi_blocks(surface):
    model = PredictionModel(surface, N=4, M=2)
    Psi = model.Psi
    np.testing.assert_allclose(Psi[0:2, 0:2], C @ B)
    np.testing.assert_allclose(Psi[6:8, 0:2], C @ np.linalg.matrix_power(A, 3) @ B)
    np.testing.assert_allclose(Psi[6:8, 2:4], C @ A @ A @ B)
    np.testing.assert_array_equal(Psi[0:2, 2:4], 0)


def test_horizons_are_checked(surface):
    with pytest.raises(ProblemError, match="N = 0 but must be >= 1"):
        PredictionModel(surface, 0, 1)
    with pytest.raises(ProblemError, match="M must be an integer"):
        PredictionModel(surface, 3, 2.0)


def test_weight_forms():
    np.testing.assert_array_equal(weight_matrix(2.0, 3, 2, "Q"), 2 * np.eye(6))
    np.testing.assert_array_equal(weight_matrix([1, 2, 3], 3, 2, "Q"), np.diag([1, 1, 2, 2, 3, 3]))
    np.testing.assert_array_equal(weight_matrix(list(range(6)), 3, 2, "Q"), np.diag(range(6)))
    full = np.array([[2.0, 1.0], [1.0, 2.0]])
    np.testing.assert_array_equal(weight_matrix(full, 1, 2, "R"), full)


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ([1, 2], r"Q has 2 entries but a diagonal needs 3 \(one per step\) or 6 \(one per entry\)"),
        (np.ones((5, 5)), r"Q has shape \(5, 5\) but must be \(6, 6\)"),
        (np.diag([1, 1, 1, 1, 1, -1.0]), r"Q has eigenvalue -1 < 0; it must be positive semidefinite"),
        (np.triu(np.ones((6, 6))), r"Q must be symmetric"),
        ("x", r"Q must be a number, a list or a matrix"),
    ],
)
def test_bad_weights(value, message):
    with pytest.raises(ProblemError, match=message):
        weight_matrix(value, 3, 2, "Q")


def test_error_feedback_matches_formula_18(surface):
    """e_p(k) = s(k) - [C A^p x(k-p) + sum_i C A^(i-1) B u(k-i)] with a mismatched plant."""
    model = PredictionModel(surface, N=5, M=3)
    feedback = ErrorFeedback(model, steps=10)
    rng = np.random.default_rng(3)
    A_true = A + 0.01 * rng.normal(size=A.shape)
    xs, us = [rng.normal(size=3)], []
    for k in range(9):
        E = feedback.errors(k)
        if k == 0:
            assert E is None  # no prediction reaches time 0
        for p in range(1, 6):
            if p > k:
                if E is not None:
                    np.testing.assert_array_equal(E[p - 1], 0.0)
                continue
            pred = C @ np.linalg.matrix_power(A, p) @ xs[k - p]
            pred = pred + sum(C @ np.linalg.matrix_power(A, i - 1) @ B @ us[k - i] for i in range(1, p + 1))
            np.testing.assert_allclose(E[p - 1], C @ xs[k] - pred, atol=1e-12)
        # only the first rows the controller has packets for
        if k >= 3:
            partial = feedback.errors(k, rows=2)
            np.testing.assert_array_equal(partial[:2], E[:2])
            np.testing.assert_array_equal(partial[2:], 0.0)
        us.append(rng.normal(size=2))
        xs.append(A_true @ xs[k] + B @ us[k])
        feedback.record(k + 1, xs[k + 1], A @ xs[k] + B @ us[k])


def test_error_feedback_is_exactly_zero_for_a_perfect_model(surface):
    model = PredictionModel(surface, N=5, M=3)
    feedback = ErrorFeedback(model, steps=4)
    x, u = np.array([1.0, 2.0, 3.0]), np.array([0.5, -0.5])
    predicted = A @ x + B @ u
    feedback.record(1, predicted.copy(), predicted)
    assert feedback.errors(1) is None
