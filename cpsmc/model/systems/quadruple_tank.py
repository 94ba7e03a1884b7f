"""The quadruple-tank process (Johansson, IEEE TCST 8(3), 2000): a classic nonlinear
benchmark with two pumps and four tanks whose outflows go as the square root of the
level (Torricelli), in its minimum-phase setting.

States ``h1..h4`` (cm): tanks 1 and 2 at the bottom, 3 and 4 above them; inputs
``v1, v2`` (V): the pump voltages. Pump 1 feeds tank 1 (fraction ``gamma1``) and tank 4,
pump 2 feeds tank 2 (``gamma2``) and tank 3; tank 3 drains into 1, tank 4 into 2::

    dh1/dt = (-a1 sqrt(2 g h1) + a3 sqrt(2 g h3) + gamma1 k1 v1) / A1
    dh2/dt = (-a2 sqrt(2 g h2) + a4 sqrt(2 g h4) + gamma2 k2 v2) / A2
    dh3/dt = (-a3 sqrt(2 g h3) + (1 - gamma2) k2 v2) / A3
    dh4/dt = (-a4 sqrt(2 g h4) + (1 - gamma1) k1 v1) / A4
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..._typing import ArrayLike
from ..nonlinear import NonlinearPlant, require_casadi

__all__ = ["PARAMETERS", "quadruple_tank", "equilibrium"]

#: Johansson's parameters (cm, cm^2, cm^3 / (V s), cm / s^2).
PARAMETERS: dict[str, float] = {
    "A1": 28.0,
    "A2": 32.0,
    "A3": 28.0,
    "A4": 32.0,
    "a1": 0.071,
    "a2": 0.057,
    "a3": 0.071,
    "a4": 0.057,
    "k1": 3.33,
    "k2": 3.35,
    "gamma1": 0.70,
    "gamma2": 0.60,
    "g": 981.0,
}


def equilibrium(v: ArrayLike = (3.0, 3.0), p: dict[str, float] = PARAMETERS) -> np.ndarray:
    """The levels at which the pump voltages ``v`` hold the tanks still (``f = 0``).

    Parameters
    ----------
    v : array_like
        ``(2,)`` pump voltages.
    p : dict
        The process parameters.
    """
    v1, v2 = (float(x) for x in np.asarray(v, dtype=float).reshape(2))
    root = np.sqrt(2 * p["g"])
    h3 = ((1 - p["gamma2"]) * p["k2"] * v2 / (p["a3"] * root)) ** 2
    h4 = ((1 - p["gamma1"]) * p["k1"] * v1 / (p["a4"] * root)) ** 2
    h1 = ((p["a3"] * root * np.sqrt(h3) + p["gamma1"] * p["k1"] * v1) / (p["a1"] * root)) ** 2
    h2 = ((p["a4"] * root * np.sqrt(h4) + p["gamma2"] * p["k2"] * v2) / (p["a2"] * root)) ** 2
    return np.array([h1, h2, h3, h4])


def quadruple_tank(T: float = 1.0, substeps: int = 10, p: dict[str, float] = PARAMETERS) -> NonlinearPlant:
    """The process as a :class:`NonlinearPlant` in absolute levels and voltages (RK4 with
    ``substeps`` steps per sampling period ``T``). A level below 0 drains nothing.

    Parameters
    ----------
    T : float
        Sampling time in seconds.
    substeps : int
        RK4 steps per sample.
    p : dict
        The process parameters.
    """
    ca = require_casadi()

    def outflow(area: float, level: Any) -> Any:
        return area * ca.sqrt(2 * p["g"] * ca.fmax(level, 0.0))

    def f(h: Any, v: Any) -> Any:
        return ca.vertcat(
            (-outflow(p["a1"], h[0]) + outflow(p["a3"], h[2]) + p["gamma1"] * p["k1"] * v[0]) / p["A1"],
            (-outflow(p["a2"], h[1]) + outflow(p["a4"], h[3]) + p["gamma2"] * p["k2"] * v[1]) / p["A2"],
            (-outflow(p["a3"], h[2]) + (1 - p["gamma2"]) * p["k2"] * v[1]) / p["A3"],
            (-outflow(p["a4"], h[3]) + (1 - p["gamma1"]) * p["k1"] * v[0]) / p["A4"],
        )

    return NonlinearPlant(f, 4, 2, T, continuous=True, substeps=substeps)
