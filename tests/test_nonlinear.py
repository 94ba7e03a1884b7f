"""Nonlinear plants: the loop on them, their linearization, the shipped example."""

import json

import numpy as np
import pytest

from cpsmc import DelayTrace, Plant, ProblemError, paper_controllers, simulate
from cpsmc.cli.main import main
from cpsmc.errors import CPSMCWarning
from cpsmc.sim.batch import simulate_batch

from .conftest import X0, A, B

ca = pytest.importorskip("casadi")
from cpsmc.model.nonlinear import NonlinearPlant  # noqa: E402
from cpsmc.sim import LoopOptions  # noqa: E402

TRACE = DelayTrace.from_lumped(np.arange(120) % 9)


def test_a_linear_discrete_map_gives_the_plant_run_exactly(law):
    controller = paper_controllers(law)["PSMC"]
    linear = NonlinearPlant(
        lambda x, u: np.einsum("ij,j->i", A, x) + np.einsum("ij,j->i", B, u), 3, 2, 0.01, continuous=False
    )
    reference = simulate(
        controller, X0, trace=TRACE, options=LoopOptions(plant=Plant(A.copy(), B.copy(), 0.01))
    )
    result = simulate(controller, X0, trace=TRACE, options=LoopOptions(plant=linear))
    np.testing.assert_array_equal(result.x, reference.x)
    np.testing.assert_array_equal(result.u, reference.u)


@pytest.mark.parametrize(("integrator", "tolerance"), [("rk4", 1e-12), ("cvodes", 1e-8)])
def test_linear_continuous_dynamics_match_the_zoh_plant(law, integrator, tolerance):
    Ac = np.array([[0.0, 1.0, 0.0], [-2.0, -0.5, 0.3], [0.1, 0.0, -1.0]])
    Bc = np.array([[0.0, 0.0], [1.0, 0.2], [0.0, 1.0]])
    exact = Plant.from_continuous(Ac, Bc, 0.01)
    plant = NonlinearPlant(
        lambda x, u: ca.mtimes(ca.DM(Ac), x) + ca.mtimes(ca.DM(Bc), u), 3, 2, 0.01, integrator=integrator
    )
    controller = paper_controllers(law)["PSMC"]
    reference = simulate(controller, X0, trace=TRACE, options=LoopOptions(plant=exact))
    result = simulate(controller, X0, trace=TRACE, options=LoopOptions(plant=plant))
    np.testing.assert_allclose(result.x, reference.x, rtol=tolerance, atol=tolerance)


def test_linearize_gives_the_analytic_jacobians():
    g, length, damping = 9.81, 0.5, 0.1

    def pendulum(x, u):  # theta'' = -g/l sin(theta) - d theta' + u
        return ca.vertcat(x[1], -g / length * ca.sin(x[0]) - damping * x[1] + u[0])

    plant = NonlinearPlant(pendulum, 2, 1, 0.02)
    for theta in (0.0, np.pi):  # hanging and upright
        model = plant.linearize([theta, 0.0], [0.0])
        Ac = np.array([[0.0, 1.0], [-g / length * np.cos(theta), -damping]])
        expected = Plant.from_continuous(Ac, [[0.0], [1.0]], 0.02)
        np.testing.assert_allclose(model.A, expected.A, rtol=0, atol=1e-14)
        np.testing.assert_allclose(model.B, expected.B, rtol=0, atol=1e-14)
    discrete = NonlinearPlant(
        lambda x, u: np.array([x[0] + 0.1 * np.sin(x[1]), 0.9 * x[1] + u[0] ** 3]),
        2,
        1,
        0.1,
        continuous=False,
    )  # numpy only: central differences
    with pytest.warns(CPSMCWarning, match="is not an equilibrium"):  # x1 drifts by 0.1 sin(1.25)
        model = discrete.linearize([0.0, 1.25], [0.5])
    np.testing.assert_allclose(model.A, [[1.0, 0.1 * np.cos(1.25)], [0.0, 0.9]], atol=1e-9)
    np.testing.assert_allclose(model.B, [[0.0], [0.75]], atol=1e-9)
    with pytest.warns(CPSMCWarning, match="is not an equilibrium"):
        plant.linearize([0.3, 0.0], [0.0])


def test_about_shifts_to_the_operating_point():
    plant = NonlinearPlant(lambda x, u: ca.vertcat(-x[0] + u[0] ** 2), 1, 1, 0.1)
    shifted = plant.about([4.0], [2.0])  # -4 + 2^2 = 0: an equilibrium
    np.testing.assert_allclose(shifted.step(np.zeros(1), np.zeros(1)), [0.0], atol=1e-15)
    np.testing.assert_allclose(
        shifted.step(np.array([0.5]), np.zeros(1)) + 4.0,
        plant.step(np.array([4.5]), np.array([2.0])),
        atol=1e-14,
    )


def test_bad_nonlinear_plants():
    with pytest.raises(ProblemError, match="continuous dynamics f\\(x, u\\) must accept CasADi symbols"):
        NonlinearPlant(lambda x, u: np.array([np.sqrt(x[0])]), 1, 1, 0.1)
    with pytest.raises(ProblemError, match="f\\(x, u\\) has 1 entries but n_states = 2"):
        NonlinearPlant(lambda x, u: ca.vertcat(x[0]), 2, 1, 0.1)
    with pytest.raises(ProblemError, match="integrator = 'euler'"):
        NonlinearPlant(lambda x, u: ca.vertcat(x[0]), 1, 1, 0.1, integrator="euler")
    with pytest.raises(ProblemError, match="T must be a positive number"):
        NonlinearPlant(lambda x, u: ca.vertcat(x[0]), 1, 1, "0.1")


def test_the_batch_engine_refuses_a_nonlinear_plant(law, network):
    plant = NonlinearPlant(lambda x, u: A @ x + B @ u, 3, 2, 0.01, continuous=False)
    with pytest.raises(ProblemError, match="simulate_batch needs a linear Plant; got NonlinearPlant"):
        simulate_batch(
            paper_controllers(law)["PSMC"],
            X0,
            seeds=[1],
            network=network,
            steps=10,
            options=LoopOptions(plant=plant),
        )


@pytest.mark.slow
def test_the_quadruple_tank_example(tmp_path, capsys):
    from cpsmc.model.systems.quadruple_tank import equilibrium, quadruple_tank

    h_eq = equilibrium()
    np.testing.assert_allclose(quadruple_tank().step(h_eq, np.array([3.0, 3.0])), h_eq, atol=1e-12)
    out = tmp_path / "qt"
    assert main(["example", "quadruple-tank", "--out", str(out), "--steps", "120", "--format", "svg"]) == 0
    summary = json.loads((out / "quadruple_tank_summary.json").read_text())
    metrics = summary["metrics"]
    # the bounds are what keep tank 2 from overflowing its 2 cm margin and tank 4 from running dry
    assert metrics["QP of the limits"]["max h2 (cm)"] > h_eq[1] + 5
    assert metrics["QP + level bounds, hard"]["max h2 (cm)"] < h_eq[1] + 2.1
    assert metrics["QP + level bounds, soft"]["min h4 (cm)"] > 0.4
    assert (out / "quadruple_tank_levels.svg").exists() and (out / "quadruple_tank_inputs.svg").exists()
    assert "| QP + level bounds, hard |" in capsys.readouterr().out
