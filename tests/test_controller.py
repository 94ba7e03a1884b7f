import numpy as np
import pytest
import scipy.linalg

from cpsmc import PAPER_CONTROLLERS, Controller, ProblemError, paper_controllers

from .conftest import X0, make_law


def test_first_sequence_matches_the_notes(law):
    U = law.sequence(X0)
    assert U.shape == (9, 2)
    np.testing.assert_allclose(U[0], [77.01, -82.85], atol=0.005)


def test_gain_solves_the_normal_equations(law):
    model = law.prediction
    H = model.Psi.T @ model.Psi
    np.testing.assert_allclose(law.hessian, H)
    np.testing.assert_allclose(H @ law.gain, model.Psi.T, atol=1e-6 * np.abs(model.Psi).max())


def test_law_minimizes_cost_22(surface):
    law = make_law(surface, N=6, M=4, Q=[1, 2, 3, 4, 5, 6], R=0.01, H=0.5)
    rng = np.random.default_rng(0)
    x, E = rng.normal(size=3), 1e-3 * rng.normal(size=(6, 2))
    model = law.prediction
    Sr = law.reaching.reference(model.C @ x, 6).reshape(-1)

    def cost(U):
        r = model.Phi @ x + model.Psi @ U + law.H @ E.reshape(-1) - Sr
        return r @ law.Q @ r + U @ law.R @ U

    U = law.sequence(x, E).reshape(-1)
    for _ in range(20):
        assert cost(U) <= cost(U + 1e-3 * rng.normal(size=U.size))
    grad = model.Psi.T @ law.Q @ (model.Phi @ x + model.Psi @ U + law.H @ E.reshape(-1) - Sr) + law.R @ U
    assert np.abs(grad).max() < 1e-8


def test_singular_hessian_is_explained(surface):
    with pytest.raises(ProblemError, match=r"Psi' Q Psi \+ R is not positive definite .* N = 3, M = 5"):
        make_law(surface, N=3, M=5)
    make_law(surface, N=3, M=5, R=1e-3)  # R > 0 makes it well posed


def test_reaching_law_and_model_must_share_T(surface):
    from cpsmc import PredictionModel, PSMCLaw, make_reaching_law

    with pytest.raises(ProblemError, match="the reaching law has T = 0.02 but the model has T = 0.01"):
        PSMCLaw(PredictionModel(surface, 4, 2), make_reaching_law("classic", 8, 0.5, 0.02))


def test_paper_controllers(law):
    controllers = paper_controllers(law)
    assert list(controllers) == list(PAPER_CONTROLLERS)
    assert controllers["#1"].compensation == "hold"
    assert controllers["#2"].law.reaching.name == "classic"
    assert controllers["PSMC"].law.reaching.name == "chattering-free"
    with pytest.raises(ProblemError, match="compensation = 'none' but must be one of"):
        Controller(law, "none")


def test_no_explicit_inverse_needed_for_solution(law):
    """The Cholesky solve agrees with a least-squares solve of Psi U = ... (R = 0)."""
    model = law.prediction
    Sr = law.reaching.reference(model.C @ X0, model.N).reshape(-1)
    U_ls = scipy.linalg.lstsq(model.Psi, Sr - model.Phi @ X0)[0]
    np.testing.assert_allclose(law.sequence(X0).reshape(-1), U_ls, rtol=1e-8, atol=1e-8)
