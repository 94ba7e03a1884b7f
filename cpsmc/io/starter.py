"""Starter scenarios (``cpsmc init``): every key of a scenario present, the optional ones
commented out, with units, defaults and conventions, for a plant to start from.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ProblemError

__all__ = ["STARTERS", "starter_scenario"]

#: The plants a starter can be written for.
STARTERS = ("paper", "double-integrator", "quadruple-tank")


def _paper() -> dict[str, Any]:
    """The shipped example's tables (its plant and its two chains), as data."""
    from .._validation import parse_toml, read_text
    from .scenario import paper_scenario_path

    path = paper_scenario_path()
    return parse_toml(read_text(path, "the shipped example"), str(path))


def _matrix(value: Any, indent: int = 5) -> str:
    rows = np.atleast_2d(np.asarray(value, dtype=float))
    body = (",\n" + " " * indent).join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in rows)
    return f"[{body}]"


def _names(prefix: str, count: int) -> str:
    return "[" + ", ".join(f'"{prefix}{i + 1}"' if prefix else '""' for i in range(count)) + "]"


def _vector(value: Any) -> str:
    return "[" + ", ".join(repr(float(v)) for v in np.asarray(value, dtype=float).ravel()) + "]"


def _plant(name: str) -> dict[str, Any]:
    if name == "paper":
        plant = _paper()["plant"]
        return {
            "about": "the paper's aero-engine example (Sec. IV): x = [n_L, n_H, p_3] deviations (%), "
            "u = [m_f, A_8]",
            "A": plant["A"],
            "B": plant["B"],
            "x0": plant["x0"],
            "T": plant["T"],
            "poles": [0.087],
            "u_limit": 40.0,
            "q": 8.0,
            "eps": 0.5,
        }
    if name == "double-integrator":
        T = 0.01
        return {
            "about": "a double integrator x = [position (m), velocity (m/s)], u = force per mass (m/s^2), "
            "discretized by zero-order hold",
            "A": [[1.0, T], [0.0, 1.0]],
            "B": [[T * T / 2], [T]],
            "x0": [1.0, 0.0],
            "T": T,
            "poles": [0.9],
            "u_limit": 50.0,
            "q": 8.0,
            "eps": 0.5,
        }
    if name == "quadruple-tank":
        from ..model.systems.quadruple_tank import equilibrium, quadruple_tank

        T = 1.0
        plant = quadruple_tank(T=T)
        v = np.array([3.0, 3.0])
        h = equilibrium(v)
        model = plant.linearize(h, v)
        return {
            "about": "the quadruple tank linearized at its operating point: x = levels h1..h4 minus "
            f"{_vector(np.round(h, 4))} (cm), u = pump voltages minus {_vector(np.round(v, 4))} (V)",
            "A": model.A.tolist(),
            "B": model.B.tolist(),
            "x0": [2.0, 2.0, 0.5, 0.5],
            "T": T,
            "poles": [0.8, 0.85],  # as cpsmc example quadruple-tank
            "u_limit": 3.0,
            "q": 0.3,
            "eps": 0.05,
        }
    raise ProblemError(f"plant {name!r} is not one of {', '.join(STARTERS)}", parameter="plant")


def starter_scenario(plant: str = "paper") -> str:
    """The TOML text of a starter scenario for ``plant`` (one of :data:`STARTERS`).

    Parameters
    ----------
    plant : str
        ``"paper"``, ``"double-integrator"`` or ``"quadruple-tank"`` (the last needs
        CasADi to linearize the tanks).

    Returns
    -------
    str
        A scenario that :func:`~cpsmc.io.scenario.load_scenario` loads as written.
    """
    p = _plant(plant)
    n, m = np.shape(p["B"])
    channel = _paper()["channel"]  # the paper's two chains (Sec. IV) for every starter
    return f"""\
# A cpsmc scenario (docs/scenario.md lists every key). Written by `cpsmc init --plant {plant}`.
# {p["about"]}.
# Lines starting with # are optional keys at their defaults: remove the # to set one.

[plant]
A = {_matrix(p["A"])}        # n x n = {n} x {n}, discrete time (unless continuous = true)
B = {_matrix(p["B"])}        # n x m = {n} x {m}
x0 = {_vector(p["x0"])}      # initial state, n values
T = {p["T"]!r}                 # sampling period, s (> 0)
# continuous = false     # true: A and B are continuous-time, discretized by ZOH with T
# A_true = ...           # the simulated plant when it differs from the model (n x n)
# B_true = ...           # (n x m); each defaults to the model's
# disturbance = {{ kind = "gaussian", scale = 1e-3 }}   # additive w(k) on x(k+1): "gaussian" (std), "uniform" (bound) or "constant"
# state_names = {_names("x", n)}   # used by the figures and the CSV headers
# state_units = {_names("", n)}
# input_names = {_names("u", m)}
# input_units = {_names("", m)}

[surface]
# The sliding surface s = C x, designed from its poles: the n - m = {n - m} eigenvalues of the
# sliding motion, in the z-plane (discrete time: inside the unit circle |z| < 1; 0 is
# deadbeat, closer to 1 is slower; complex poles in conjugate pairs).
poles = {_vector(p["poles"])}
# C = [[...]]            # or give the m x n surface matrix itself (C B must be invertible)

[reaching]
law = "chattering-free"  # "chattering-free" (paper (12)-(14)) or "classic" (11)
q = {p["q"]!r}                  # exponential rate, 1/s: 0 < 1 - q T < 1
eps = {p["eps"]!r}                # switching gain: eps > 0, eps T < 1; band eta = eps T / (1 - q T)

[controller]
kind = "psmc"            # "psmc": the compensator picks entry d(k); "hold": entry 0 (#1)
N = 12                   # prediction horizon, steps
M = 9                    # control horizon: the channels' largest lumped delay + 1 (here 2 + 2 + 2 + 2 + 1)
Q = 1.0                  # output weight: number, N or m N numbers, or an m N x m N matrix
R = 0.0                  # input weight, the same forms with M
H = 1.0                  # error-feedback correction H_p (0 turns it off)

[channel]
compose = "sum"          # "sum": d = tau_ca + tau_sc (the paper); "timestamp": exact composition

[channel.ca]             # controller -> actuator (Pi); states above tau_max are dropouts
tau_max = 2              # largest delay of a packet that arrives, steps
rho_max = 2              # most consecutive dropouts
P = {_matrix(channel["ca"]["P"])}

[channel.sc]             # sensor -> controller (Delta)
tau_max = 2
rho_max = 2
P = {_matrix(channel["sc"]["P"])}

[simulation]
steps = 300
seed = 2019              # remove for a fresh seed per run (recorded in summary.json)
x_tolerance = 0.01       # ||x||_inf below which the run counts as settled

# [constraints]          # input and rate limits: the QP of the same cost (docs/constrained.md)
# u_min = {-p["u_limit"]!r}
# u_max = {p["u_limit"]!r}
# du_min = {-p["u_limit"] / 2!r}
# du_max = {p["u_limit"] / 2!r}
# u_prev0 = {_vector(np.zeros(m))}
# x_max = {_vector(np.full(n, np.inf))}   # state bounds on the prediction (inf: none)
# soft = false

# [solver]               # needs [constraints]
# backend = "daqp"       # `cpsmc backends` lists them; "closed-form" clips nothing
# fallback = "previous"  # when a solve fails: "previous", "clip" or "hold"

# [analysis]             # weights of the exact expected cost of `cpsmc analyze`
# Q_x = 1.0              # number (times I) or n x n
# R_u = 0.0              # number (times I) or m x m

# [reference]            # track a setpoint or a schedule instead of the origin (docs/reference.md)
# C_r = [{_vector(np.eye(n)[0])}]      # what is tracked, y_r = C_r x (p x n); omit to track every state
# value = [1.0]          # a constant setpoint, p values (in the units of y_r)
# schedule = [[0.0, 1.0], [{150 * p["T"]!r}, -1.0]]   # or rows of (time in s, p values), the first at 0
# file = "reference.csv" # or the same rows as CSV, relative to this file
"""
