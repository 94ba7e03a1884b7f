"""Peers measured beside cpsmc's backends on the same problem (``cpsmc bench solvers``).

- do-mpc: its MPC on the paper's plant with the same prediction horizon, the same
  stage cost ``||C x(k+p) - s_r(k+p)||^2`` (the reaching-law reference passed as
  time-varying parameters) and the same input limits. What its API does not express
  is left out and reported: a control horizon shorter than the prediction horizon
  (do-mpc optimizes all ``N`` inputs), and hard rate limits (do-mpc offers only a rate
  penalty). It solves with IPOPT, its default.
- CasADi Opti rebuilt every step: the QP of cpsmc (same variables, cost, limits) written
  with ``casadi.Opti`` and solved with qpOASES, building the problem anew at every step
  as code written by hand often does.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np

from ..model.law import PSMCLaw
from ..qp.backends.base import require, silenced_stdout
from ..qp.problem import InputConstraints, SequenceQP


def do_mpc_steps(law: PSMCLaw, limits: InputConstraints, x0: np.ndarray, steps: int) -> dict[str, Any]:
    """Median time of do-mpc's ``make_step`` over a delay-free closed loop."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        do_mpc = require("do_mpc", "peers")

    with silenced_stdout(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # do-mpc's notices about optional features and casadi
        return _do_mpc_steps(do_mpc, law, limits, x0, steps)


def _do_mpc_steps(
    do_mpc: Any, law: PSMCLaw, limits: InputConstraints, x0: np.ndarray, steps: int
) -> dict[str, Any]:
    import casadi as ca

    plant = law.prediction.plant
    C, N = law.prediction.C, law.prediction.N
    n, m = plant.n_states, plant.n_inputs
    model = do_mpc.model.Model("discrete")
    x = model.set_variable("_x", "x", (n, 1))
    u = model.set_variable("_u", "u", (m, 1))
    s_ref = model.set_variable("_tvp", "s_ref", (m, 1))
    model.set_rhs("x", ca.DM(plant.A) @ x + ca.DM(plant.B) @ u)
    error = ca.DM(C) @ x - s_ref
    model.set_expression("cost", ca.sumsqr(error))
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.set_param(
        n_horizon=N,
        t_step=plant.T,
        store_full_solution=False,
        nlpsol_opts={"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0},
    )
    mpc.set_objective(lterm=model.aux["cost"], mterm=model.aux["cost"])
    mpc.set_rterm(u=0.0)
    mpc.bounds["lower", "_u", "u"] = limits.u_min
    mpc.bounds["upper", "_u", "u"] = limits.u_max
    template = mpc.get_tvp_template()
    state = {"x": np.asarray(x0, dtype=float)}

    def tvp(_: float) -> Any:
        reference = law.reaching.reference(C @ state["x"], N)
        for p in range(N + 1):
            template["_tvp", p, "s_ref"] = reference[min(max(p - 1, 0), N - 1)] if p else C @ state["x"]
        return template

    mpc.set_tvp_fun(tvp)
    mpc.setup()
    mpc.x0 = state["x"]
    mpc.set_initial_guess()
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        u_k = np.asarray(mpc.make_step(state["x"].reshape(-1, 1))).reshape(-1)
        times.append(time.perf_counter() - start)
        state["x"] = plant.A @ state["x"] + plant.B @ u_k
    return {
        "time_median": float(np.median(times)),
        "steps": steps,
        "note": f"IPOPT; N = {N} with all {N} inputs free (no control horizon M), |u| limits, "
        "no hard rate limits (do-mpc has only a rate penalty)",
    }


def opti_rebuilt_steps(law: PSMCLaw, limits: InputConstraints, x0: np.ndarray, steps: int) -> dict[str, Any]:
    """Median time of building and solving a ``casadi.Opti`` QP at every step."""
    ca = require("casadi", "casadi")
    plant = law.prediction.plant
    qp = SequenceQP(law.hessian, limits, law.prediction.M)
    m, M = qp.m, qp.M
    x, u_prev = np.asarray(x0, dtype=float), np.zeros(m)
    times = []
    for _ in range(steps):
        q = qp.linear_term(law.sequence(x).reshape(-1))
        start = time.perf_counter()
        opti = ca.Opti("conic")
        U = opti.variable(m * M)
        opti.minimize(0.5 * ca.mtimes([U.T, ca.DM(np.array(qp.P)), U]) + ca.dot(ca.DM(q), U))
        previous = ca.DM(u_prev)
        for j in range(M):
            u_j = U[j * m : (j + 1) * m]
            opti.subject_to(opti.bounded(ca.DM(limits.u_min), u_j, ca.DM(limits.u_max)))
            opti.subject_to(opti.bounded(ca.DM(limits.du_min), u_j - previous, ca.DM(limits.du_max)))
            previous = u_j
        with silenced_stdout():
            opti.solver("qpoases", {"printLevel": "none", "error_on_fail": False})
            solution = np.array(opti.solve().value(U)).reshape(-1)
        times.append(time.perf_counter() - start)
        u_prev = solution[:m]
        x = plant.A @ x + plant.B @ u_prev
    return {
        "time_median": float(np.median(times)),
        "steps": steps,
        "note": "the same QP (18 variables, |u| and |du| limits), Opti built and solved with qpOASES every step",
    }
