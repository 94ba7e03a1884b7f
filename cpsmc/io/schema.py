"""The scenario file's keys, declared once.

Every table of a scenario and every key of each table is declared here with its type,
shape, range, default, unit and a one-line description. The parser
(:mod:`cpsmc.io.scenario`) takes the allowed and required keys and the defaults from it,
``cpsmc init`` (:mod:`cpsmc.io.starter`) writes each key with its description,
``cpsmc check`` lists the keys a file leaves at their defaults, and the key tables of
docs/scenario.md are generated from it (``python -c "import cpsmc.io.schema as s;
s.write_page('docs/scenario.md')"`` rewrites them; ``tests/test_scenario.py`` fails when
the page is stale). The checks of
the values themselves (a matrix's shape against ``n``, a chain's structure) stay with the
objects they build, whose one-line errors name the file, the table and the key.

Shapes use ``n`` (states), ``m`` (inputs), ``p`` (tracked outputs), ``N`` and ``M``
(the horizons).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .._records import generated_blocks, markdown_cell, regenerate_blocks

__all__ = [
    "ABSENT",
    "Key",
    "Table",
    "TABLES",
    "SCHEMA",
    "TOP_LEVEL",
    "table",
    "default",
    "markdown",
    "update_page",
    "page_tables",
    "defaults_used",
    "write_page",
]


class _Absent:
    """The default of a key whose absence means "none" (no limit, no disturbance, ..)."""

    def __repr__(self) -> str:
        return "ABSENT"


#: The default of a key whose absence means that the thing it describes is not there.
ABSENT: Any = _Absent()


@dataclass(frozen=True)
class Key:
    """One key of a scenario table.

    Parameters
    ----------
    name : str
        The key as written in the file.
    type : str
        What it holds, in words: ``"number"``, ``"integer"``, ``"boolean"``,
        ``"string"``, ``"numbers"`` (one or more), ``"matrix"``, ``"strings"``,
        ``"table"`` or ``"tables"`` (an array of tables).
    doc : str
        One line: what it means.
    required : bool
        Whether the table needs it.
    shape : str
        Its size in the loop's dimensions (``"n x n"``, ``"m"``; empty for a scalar).
    range : str
        The values it takes (``"> 0"``; empty when any value of its type is valid).
    default : object
        The value the parser uses when the key is absent; :data:`ABSENT` when its absence
        means "none"; unused for a required key.
    default_doc : str
        How the default reads in the docs when it is not a plain value ("the model's").
    unit : str
        Its unit (empty when it has none).
    """

    name: str
    type: str
    doc: str
    required: bool = False
    shape: str = ""
    range: str = ""
    default: Any = ABSENT
    default_doc: str = ""
    unit: str = ""

    def default_text(self) -> str:
        """The default as the docs show it ("" for a required key)."""
        if self.required:
            return ""
        if self.default_doc:
            return self.default_doc
        return "none" if self.default is ABSENT else _toml(self.default)


@dataclass(frozen=True)
class Table:
    """One table of a scenario (``[plant]``) or a sub-table (``[channel.ca]``).

    Parameters
    ----------
    name : str
        Its dotted name.
    required : bool
        Whether a scenario needs it (``[channel]``: unless a delay trace is given).
    keys : tuple of Key
        Its keys, in the order the docs and ``cpsmc init`` show them.
    """

    name: str
    required: bool
    keys: tuple[Key, ...]

    def key(self, name: str) -> Key:
        """The key called ``name``."""
        for key in self.keys:
            if key.name == name:
                return key
        raise KeyError(f"[{self.name}] has no key {name!r}")


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if isinstance(value, dict):
        return "{}" if not value else "{ " + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + " }"
    return repr(value)


_WEIGHT = "a number (that times I), {per} numbers (one per step), {diag} numbers (the diagonal) or a matrix"

TABLES: tuple[Table, ...] = (
    Table(
        "plant",
        True,
        (
            Key("A", "matrix", "state matrix (list of rows)", True, "n x n"),
            Key("B", "matrix", "input matrix", True, "n x m"),
            Key("x0", "numbers", "initial state", True, "n"),
            Key("T", "number", "sampling period", True, range="> 0", unit="s"),
            Key("A_true", "matrix", "the simulated plant's A when it differs from the model", shape="n x n",
                default_doc="the model's"),
            Key("B_true", "matrix", "the simulated plant's B when it differs from the model", shape="n x m",
                default_doc="the model's"),
            Key("continuous", "boolean", "true: A and B (and A_true, B_true) are continuous-time, discretized "
                "by zero-order hold with T", default=False),
            Key("input_latency", "number", "the actuator applies u(k) at kT + input_latency: the plant "
                "becomes the exact sampled plant of z = [x; u(k-1)] (needs continuous = true)",
                range="0 <= value < T", unit="s", default=0.0),
            Key("latency_in_model", "boolean", "true: the controller predicts with the latency; false: "
                "with the zero-order-hold plant, the simulated plant keeping it", default=True),
            Key("held_inputs", "integer", "how many of the last states are the input held from the step "
                "before (a plant written with its input latency); the metrics leave them out",
                range="0 <= value < n", default=0),
            Key("disturbance", "table", "additive w(k) on the simulated plant: "
                '{ kind = "gaussian" (std), "uniform" (bound) or "constant" (the value), scale = 1 or n numbers }'),
            Key("state_names", "strings", "what the states are called (figures, CSV headers)", shape="n",
                default_doc="x1 .. xn"),
            Key("state_units", "strings", "the states' units", shape="n", default_doc="none"),
            Key("input_names", "strings", "what the inputs are called", shape="m", default_doc="u1 .. um"),
            Key("input_units", "strings", "the inputs' units", shape="m", default_doc="none"),
        ),
    ),
    Table(
        "plant.disturbance",
        False,
        (
            Key("kind", "string", "the distribution", range='"gaussian", "uniform" or "constant"',
                default="gaussian"),
            Key("scale", "numbers", "standard deviation (gaussian), bound (uniform) or the value (constant)",
                True, "1 or n"),
        ),
    ),
    Table(
        "surface",
        True,
        (
            Key("C", "matrix", "the surface matrix s = C x (C B invertible); exactly one of C and poles",
                shape="m x n"),
            Key("poles", "numbers", "the sliding motion's z-plane poles, C designed from them (|z| < 1)",
                shape="n - m"),
        ),
    ),
    Table(
        "reaching",
        True,
        (
            Key("law", "string", "the reaching law: chattering-free (12)-(14) or classic (11)",
                range='"chattering-free" or "classic"', default="chattering-free"),
            Key("q", "number", "exponential rate", True, range="0 < 1 - q T < 1", unit="1/s"),
            Key("eps", "number", "switching gain; band eta = eps T / (1 - q T)", True,
                range="eps > 0; eps T < 1 for the chattering-free law"),
        ),
    ),
    Table(
        "controller",
        True,
        (
            Key("kind", "string", '"psmc": the compensator applies entry d(k); "hold": entry 0 (#1)',
                range='"psmc" or "hold"', default="psmc"),
            Key("N", "integer", "prediction horizon", True, range=">= 1", unit="steps"),
            Key("M", "integer", "control horizon (the paper: the largest lumped delay + 1)", True,
                range=">= 1", unit="steps"),
            Key("Q", "numbers", "output weight: " + _WEIGHT.format(per="N", diag="m N"), shape="1, N, m N or "
                "m N x m N", range="symmetric PSD", default=1.0),
            Key("R", "numbers", "input weight: the same forms with M", shape="1, M, m M or m M x m M",
                range="symmetric PSD", default=0.0),
            Key("H", "numbers", "error-feedback correction H_p, the same forms with N (0 turns it off)",
                shape="1, N, m N or m N x m N", default=1.0),
        ),
    ),
    Table(
        "channel",
        False,
        (
            Key("compose", "string", '"sum": d = tau_ca + tau_sc (the paper); "timestamp": d(k) = tau_ca(k) + '
                "tau_sc(k - tau_ca(k)) (exact)", range='"sum" or "timestamp"', default="sum"),
            Key("ca", "table", "the controller-actuator link (Pi)", True),
            Key("sc", "table", "the sensor-controller link (Delta)", True),
        ),
    ),
    *(
        Table(
            f"channel.{link}",
            True,
            (
                Key("tau_max", "integer", "largest delay of a packet that arrives", True, range=">= 0",
                    unit="steps"),
                Key("rho_max", "integer", "most consecutive dropouts", True, range=">= 0"),
                Key("P", "matrix", "transition matrix with the structure of paper (5); states above tau_max "
                    "are dropouts", True, "(tau_max + rho_max + 1) square", "rows sum to 1"),
            ),
        )
        for link in ("ca", "sc")
    ),
    Table(
        "simulation",
        False,
        (
            Key("steps", "integer", "number of control steps", range=">= 1", default=300),
            Key("seed", "integer", "seed of the delay and disturbance draws (without it: a fresh one, "
                "recorded in summary.json)", range=">= 0", default_doc="fresh"),
            Key("x_tolerance", "number", "||x||_inf below which the run counts as settled", range="> 0",
                default=0.01),
        ),
    ),
    Table(
        "constraints",
        False,
        (
            Key("u_min", "numbers", "lower input limit: u(k) >= u_min", shape="1 or m", default=-math.inf),
            Key("u_max", "numbers", "upper input limit: u(k) <= u_max", shape="1 or m", default=math.inf),
            Key("du_min", "numbers", "lower rate limit: u(k) - u(k-1) >= du_min; the rate range must contain 0", shape="1 or m",
                default=-math.inf),
            Key("du_max", "numbers", "upper rate limit: u(k) - u(k-1) <= du_max", shape="1 or m", default=math.inf),
            Key("u_prev0", "numbers", "the input applied before k = 0 (rate limits of the first step)",
                shape="1 or m", default=0.0),
            Key("x_min", "numbers", "lower state bound on the prediction: x(k+j|k) >= x_min, j = 1..N (-inf: unbounded)", shape="n"),
            Key("x_max", "numbers", "upper state bound on the prediction: x(k+j|k) <= x_max (inf: unbounded)", shape="n"),
            Key("y_C", "matrix", "the bounded outputs y = y_C x", shape="p x n"),
            Key("y_min", "numbers", "lower output bound: y_C x(k+j|k) >= y_min (needs y_C)", shape="1 or p"),
            Key("y_max", "numbers", "upper output bound: y_C x(k+j|k) <= y_max (needs y_C)", shape="1 or p"),
            Key("soft", "boolean", "soften the state and output bounds (one slack per row); input and rate "
                "limits stay hard", default=False),
            Key("soft_l1", "number", "cost soft_l1 sum(e) of the slacks", range=">= 0", default=0.0),
            Key("soft_l2", "number", "cost soft_l2 e'e of the slacks (> 0 for a strictly convex QP)",
                range=">= 0", default=0.0),
        ),
    ),
    Table(
        "solver",
        False,
        (
            Key("backend", "string", "the QP backend (cpsmc backends lists them)", default="closed-form"),
            Key("options", "table", "passed through to the solver", default={}),
            Key("fallback", "string", "when a solve does not succeed: keep the buffered sequence, the "
                "clipped closed form, or hold u_prev", range='"previous", "clip" or "hold"', default="previous"),
            Key("fast_path", "boolean", "return the closed form without solving when it meets every limit",
                default=True),
            Key("kkt_check", "boolean", "compute the KKT residual of every answer", default=True),
            Key("accept_inaccurate", "boolean", "count INACCURATE answers as success", default=False),
        ),
    ),
    Table(
        "analysis",
        False,
        (
            Key("Q_x", "numbers", "state weight of the expected cost: a number (times I) or a matrix",
                shape="1 or n x n", range="symmetric PSD", default=1.0),
            Key("R_u", "numbers", "input weight: a number (times I) or a matrix", shape="1 or m x m",
                range="symmetric PSD", default=0.0),
            Key("plants", "tables", "[[analysis.plants]]: vertices of a polytope of plants, each with A and B "
                "(cpsmc analyze --robust-plants)", shape="A: n x n, B: n x m"),
        ),
    ),
    Table(
        "reference",
        False,
        (
            Key("C_r", "matrix", "what is tracked, y_r = C_r x", shape="p x n", default_doc="identity"),
            Key("value", "numbers", "a constant setpoint; exactly one of value, schedule and file", shape="p"),
            Key("schedule", "matrix", "rows [t, r_1, .., r_p], t in seconds from 0, strictly increasing; each "
                "row holds until the next", shape="rows x (1 + p)"),
            Key("file", "string", "a CSV of the same rows (a header and # comments allowed), relative to the "
                "scenario file"),
        ),
    ),
)  # fmt: skip

_BY_NAME = {t.name: t for t in TABLES}

#: Allowed keys per table: True for required, False for optional (read by the parser).
SCHEMA: dict[str, dict[str, bool]] = {t.name: {k.name: k.required for k in t.keys} for t in TABLES}
#: The top-level tables: True for required.
TOP_LEVEL: dict[str, bool] = {t.name: t.required for t in TABLES if "." not in t.name}


def table(name: str) -> Table:
    """The declared table ``name``.

    Parameters
    ----------
    name : str
        Its dotted name (``"plant"``, ``"channel.ca"``).
    """
    return _BY_NAME[name]


def default(table_name: str, key: str) -> Any:
    """The declared default of ``[table_name] key`` (what the parser uses when it is absent).

    Parameters
    ----------
    table_name : str
        The table's dotted name.
    key : str
        The key.
    """
    value = _BY_NAME[table_name].key(key).default
    return dict(value) if isinstance(value, dict) else value


#: Keys whose default means something only beside another key of their table.
_ONLY_WITH = {("plant", "latency_in_model"): "input_latency"}


def defaults_used(data: dict[str, Any]) -> dict[str, dict[str, str]]:
    """Per table a file holds, the optional keys it leaves out that have a value by default,
    with that value as TOML text (``cpsmc check`` lists them).

    Parameters
    ----------
    data : dict
        The parsed TOML of a scenario.
    """
    used: dict[str, dict[str, str]] = {}
    for declared in TABLES:
        holder: Any = data
        for part in declared.name.split("."):
            holder = holder.get(part) if isinstance(holder, dict) else None
        if not isinstance(holder, dict):
            continue
        left = {
            key.name: key.default_text()
            for key in declared.keys
            if not key.required
            and key.name not in holder
            and key.default is not ABSENT
            and _ONLY_WITH.get((declared.name, key.name), key.name) in {key.name, *holder}
        }
        if left:
            used[declared.name] = left
    return used


def markdown(table_name: str) -> str:
    """The key table of ``[table_name]`` as docs/scenario.md shows it: the key, its default
    ("required" for a required key), its values (shape, range, unit) and its meaning.

    Parameters
    ----------
    table_name : str
        The table's dotted name.
    """
    rows = ["| key | default | values | meaning |", "|---|---|---|---|"]
    for key in _BY_NAME[table_name].keys:
        if key.required:
            shown = "**required**"
        elif key.default_doc or key.default is ABSENT:
            shown = key.default_text()
        else:
            shown = _code(key.default_text())
        values = "; ".join(
            part
            for part in (_code(key.shape), _code(key.range), f"in {key.unit}" if key.unit else "")
            if part
        )
        rows.append(f"| `{key.name}` | {shown} | {values} | {_prose(key.doc)} |")
    return "\n".join(rows) + "\n"


def _prose(text: str) -> str:
    """A description as a Markdown cell: TOML inline tables as code (braces would be read
    as attributes), pipes escaped."""
    return markdown_cell(re.sub(r"(\{[^}]*\})", r"`\1`", text))


def _code(text: str) -> str:
    return f"`{text}`" if text else ""


def update_page(text: str) -> str:
    """``text`` with every ``<!-- keys: TABLE -->`` block regenerated.

    Parameters
    ----------
    text : str
        A page (docs/scenario.md).
    """
    return regenerate_blocks(text, "keys", markdown)


def page_tables(text: str) -> list[str]:
    """The tables whose key blocks ``text`` holds, in order.

    Parameters
    ----------
    text : str
        A page.
    """
    return [m.group("name") for m in generated_blocks("keys").finditer(text)]


def write_page(path: str | Path) -> None:
    """Regenerate the key blocks of the page at ``path`` in place.

    Parameters
    ----------
    path : str or pathlib.Path
        The page (docs/scenario.md).
    """
    page = Path(path)
    page.write_text(update_page(page.read_text()))
