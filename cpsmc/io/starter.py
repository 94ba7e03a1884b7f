"""Starter scenarios (``cpsmc init``): every key of a scenario present, the optional ones
commented out, with units, defaults and conventions, for a plant to start from.
"""

from __future__ import annotations

from typing import Any

from ..errors import ProblemError
from .choices import STARTERS
from .schema import TABLES, Key

__all__ = ["STARTERS", "starter_scenario"]


def _paper() -> dict[str, Any]:
    """The shipped example's tables (its plant and its two chains), as data."""
    from .._validation import parse_toml, read_text
    from .scenario import paper_scenario_path

    path = paper_scenario_path()
    return parse_toml(read_text(path, "the shipped example"), str(path))


def _matrix(value: Any, indent: int = 5) -> str:
    import numpy as np  # not at import: the command line's parser reads STARTERS

    rows = np.atleast_2d(np.asarray(value, dtype=float))
    body = (",\n" + " " * indent).join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in rows)
    return f"[{body}]"


def _names(prefix: str, count: int) -> str:
    return "[" + ", ".join(f'"{prefix}{i + 1}"' if prefix else '""' for i in range(count)) + "]"


def _vector(value: Any) -> str:
    import numpy as np

    return "[" + ", ".join(repr(float(v)) for v in np.asarray(value, dtype=float).ravel()) + "]"


def _plant(name: str) -> dict[str, Any]:
    import numpy as np

    if name == "paper":
        plant = _paper()["plant"]
        return {
            "about": "the paper's aero-engine example (Sec. IV): x = [n_L, n_H, p_3] deviations (%), "
            "u = [m_f, A_8]",
            "A": plant["A"],
            "B": plant["B"],
            "x0": plant["x0"],
            "T": plant["T"],
            "C": _paper()["surface"]["C"],  # the paper's surface matrix, not a pole design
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


def _starter_values(plant: str) -> tuple[dict[str, Any], dict[str, dict[str, tuple[str, bool]]]]:
    """The plant's description and, per table, the value text of each key the starter
    writes and whether it is set (True) or shown commented out at an example (False)."""
    import numpy as np

    p = _plant(plant)
    n, m = np.shape(p["B"])
    channel = _paper()["channel"]  # the paper's two chains (Sec. IV) for every starter
    u = p["u_limit"]
    chain = lambda link: {  # noqa: E731
        "tau_max": ("2", True),
        "rho_max": ("2", True),
        "P": (_matrix(channel[link]["P"]), True),
    }
    values: dict[str, dict[str, tuple[str, bool]]] = {
        "plant": {
            "A": (_matrix(p["A"]), True),
            "B": (_matrix(p["B"]), True),
            "x0": (_vector(p["x0"]), True),
            "T": (repr(p["T"]), True),
            "continuous": ("false", False),
            "input_latency": ("0.007", False),
            "latency_in_model": ("true", False),
            "held_inputs": ("0", False),
            "A_true": ("...", False),
            "B_true": ("...", False),
            "disturbance": ('{ kind = "gaussian", scale = 1e-3 }', False),
            "state_names": (_names("x", n), False),
            "state_units": (_names("", n), False),
            "input_names": (_names("u", m), False),
            "input_units": (_names("", m), False),
        },
        "surface": (
            {"C": (_matrix(p["C"]), True), "poles": (_vector(p["poles"]), False)}
            if "C" in p
            else {"poles": (_vector(p["poles"]), True), "C": ("[[...]]", False)}
        ),
        "reaching": {
            "law": ('"chattering-free"', True),
            "q": (repr(p["q"]), True),
            "eps": (repr(p["eps"]), True),
        },
        "controller": {
            "kind": ('"psmc"', True),
            "N": ("12", True),
            "M": ("9", True),
            "Q": ("1.0", True),
            "R": ("0.0", True),
            "H": ("1.0", True),
        },
        "channel": {"compose": ('"sum"', True)},
        "channel.ca": chain("ca"),
        "channel.sc": chain("sc"),
        "simulation": {"steps": ("300", True), "seed": ("2019", True), "x_tolerance": ("0.01", True)},
        "constraints": {
            "u_min": (repr(-u), False),
            "u_max": (repr(u), False),
            "du_min": (repr(-u / 2), False),
            "du_max": (repr(u / 2), False),
            "u_prev0": (_vector(np.zeros(m)), False),
            "x_max": (_vector(np.full(n, np.inf)), False),
            "soft": ("false", False),
        },
        "solver": {"backend": ('"daqp"', False), "fallback": ('"previous"', False)},
        "analysis": {
            "Q_x": ("1.0", False),
            "R_u": ("0.0", False),
            "plants": ("[{ A = [[...]], B = [[...]] }]", False),
        },
        "reference": {
            "C_r": (f"[{_vector(np.eye(n)[0])}]", False),
            "value": ("[1.0]", False),
            "schedule": (f"[[0.0, 1.0], [{150 * p['T']!r}, -1.0]]", False),
            "file": ('"reference.csv"', False),
        },
    }
    return p, values


#: The paper's starter keeps the paper's surface matrix (Sec. IV); its sliding pole is 0.087.
_PAPER_SURFACE = (
    "# The paper's sliding surface s = C x (Sec. IV), as printed; its sliding pole is 0.087.\n"
    "# Or design C from the n - m z-plane poles of the sliding motion (|z| < 1): set poles, remove C."
)

#: What the starter says at the head of a table, besides its keys' descriptions.
_NOTES = {
    "surface": "# The sliding surface s = C x, designed from its poles: the n - m eigenvalues of the\n"
    "# sliding motion, in the z-plane (discrete time: inside the unit circle |z| < 1; 0 is\n"
    "# deadbeat, closer to 1 is slower; complex poles in conjugate pairs).",
    "channel.ca": "# controller -> actuator (Pi)",
    "channel.sc": "# sensor -> controller (Delta)",
    "constraints": "# input and rate limits: the QP of the same cost (docs/constrained.md)",
    "solver": "# needs [constraints]",
    "analysis": "# weights of the exact expected cost of `cpsmc analyze`",
    "reference": "# track a setpoint or a schedule instead of the origin (docs/reference.md)",
}


def _key_line(key: Key, text: str, active: bool) -> str:
    """``key = value`` (commented out when not active) with the declared description."""
    line = f"{'' if active else '# '}{key.name} = {text}"
    about = key.doc
    extras = [part for part in (key.shape, key.range, key.unit) if part]
    if extras:
        about += f" [{'; '.join(extras)}]"
    if not key.required and not active:
        about += f" (default: {key.default_text()})"
    if "\n" not in text and len(line) < 24:  # short lines: the comments in one column
        return f"{line:<24} # {about}"
    return f"{line}   # {about}"


def starter_scenario(plant: str = "paper") -> str:
    """The TOML text of a starter scenario for ``plant`` (one of :data:`STARTERS`): every
    declared table and key (:mod:`cpsmc.io.schema`) with its description, the optional
    ones commented out.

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
    p, values = _starter_values(plant)
    parts = [
        "# A cpsmc scenario (docs/scenario.md lists every key). Written by "
        f"`cpsmc init --plant {plant}`.\n# {p['about']}.\n"
        "# Lines starting with # are optional keys at an example value: remove the # to set one.\n"
    ]
    for table in TABLES:
        if table.name == "plant.disturbance":
            continue  # written inline, as the value of [plant] disturbance
        chosen = values.get(table.name, {})
        active = any(on for _, on in chosen.values())
        lines = [f"{'' if active else '# '}[{table.name}]"]
        if table.name == "surface" and "C" in p:
            lines.append(_PAPER_SURFACE)
        elif table.name in _NOTES:
            lines.append(_NOTES[table.name])
        for key in table.keys:
            if any(t.name == f"{table.name}.{key.name}" for t in TABLES) and key.name not in chosen:
                continue  # a sub-table, written as its own [table.key] section
            if key.name in chosen:
                lines.append(_key_line(key, *chosen[key.name]))
            elif key.required:
                raise ProblemError(f"starter {plant!r}: [{table.name}] {key.name} has no value")  # a defect
        parts.append("\n".join(lines) + "\n")
    return "\n".join(parts)
