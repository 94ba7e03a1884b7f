"""cpsmc against the independent implementation in reference/make_paper_reference.py."""

from pathlib import Path

import numpy as np
import pytest

from cpsmc import DelayTrace, PredictionModel, paper_controllers, simulate

from .conftest import X0

REFERENCE = np.load(Path(__file__).parent / "reference" / "paper_reference.npz")


def test_phi_psi(surface):
    model = PredictionModel(surface, 12, 9)
    np.testing.assert_allclose(model.Phi, REFERENCE["Phi"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(model.Psi, REFERENCE["Psi"], rtol=0, atol=1e-10)


def test_eta(law):
    assert law.reaching.eta == pytest.approx(float(REFERENCE["eta"]), abs=1e-15)


def test_first_sequences_and_short_closed_loop(law):
    result = simulate(paper_controllers(law)["PSMC"], X0, trace=DelayTrace.from_lumped(REFERENCE["delays"]))
    np.testing.assert_allclose(result.x, REFERENCE["x"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(result.u, REFERENCE["u"], rtol=0, atol=1e-10)
    for k in range(3):
        np.testing.assert_allclose(
            law.sequence(REFERENCE["x"][k]), REFERENCE["first_sequences"][k], rtol=0, atol=1e-10
        )
