"""The C of the generated code, kept as C files: ``cpsmc/codegen/templates/*.c`` and ``*.h``.

Each template is the C text with :class:`string.Template` placeholders ``${name}``
(C itself has no ``$``, so nothing needs escaping). :func:`render` fills them and
refuses a missing or an unexpected one, so the set below is the whole contract
between the Python that decides the numbers and the C that uses them:

- ``${P}`` and ``${U}``: the prefix in lower and upper case (every template);
- sizes and counts: ``${n}``, ``${m}``, ``${N}``, ``${M}``, ``${p}``, ``${n_z}``,
  ``${n_u}``, ``${rows}``, ``${cap}``, ``${count}``, ``${first}``, ``${width}``;
- constants (hexadecimal floating literals, exact to the bit): ``${limit}``,
  ``${infinite}``, ``${rho}``, ``${slack_start}``, ``${slack_price}``, and the
  initializer lists ``${lower}``, ``${upper}``;
- blocks of generated C: ``${constants}``, ``${matrix_q}``, ``${matrix_qu}``, ``${lx}``,
  ``${ux}`` (the scenario's matrices), ``${recursion}``, ``${product}``, ``${entries}``
  and the optional sections ``${reference_api}``, ``${reference_source}``,
  ``${reference_entry}``, ``${reference_steady}``, ``${state_rows}``, ``${steady}``;
- words: ``${name}``, ``${law}``, ``${compensation}``, and the C expressions
  ``${entry}`` and ``${hold_last}``.

``tests/test_codegen.py`` compiles every rendering under ``gcc -std=c99 -Wall -Wextra
-pedantic`` (and clang where it is installed).
"""

from __future__ import annotations

import string
from functools import cache
from importlib import resources

__all__ = ["render", "placeholders", "TEMPLATES"]

#: Every template and the placeholders it takes.
TEMPLATES: dict[str, frozenset[str]] = {
    "loop.h": frozenset({"P", "U", "n", "m", "N", "M", "name", "law", "compensation", "reference_api"}),
    "loop.c": frozenset(
        {"P", "U", "constants", "recursion", "product", "entries", "entry", "hold_last", "reference_source"}
    ),
    "loop_reference.h": frozenset({"P", "U", "p"}),
    "loop_reference.c": frozenset({"P", "U"}),
    "loop_sampled.h": frozenset({"P"}),
    "loop_sampled.c": frozenset({"P", "U"}),
    "reaching_classic.c": frozenset({"P", "U"}),
    "reaching_chattering_free.c": frozenset({"P", "U"}),
    "active_set.h": frozenset({"P", "U", "cap", "limit", "n_z", "name", "reference_api", "rows"}),
    "active_set.c": frozenset(
        {
            "P",
            "U",
            "cap",
            "constants",
            "infinite",
            "limit",
            "m",
            "n",
            "n_u",
            "n_z",
            "p",
            "reference_entry",
            "rows",
            "slack_start",
            "state_rows",
            "steady",
        }
    ),  # fmt: skip
    "active_set_reference.h": frozenset({"P", "p"}),
    "active_set_reference.c": frozenset({"P"}),
    "active_set_state_rows.c": frozenset({"P", "count", "first", "n"}),
    "embedded.h": frozenset({"P", "U", "limit", "n_z", "name", "reference_api", "rho", "rows"}),
    "embedded.c": frozenset(
        {
            "P",
            "U",
            "lower",
            "lx",
            "m",
            "matrix_q",
            "matrix_qu",
            "n",
            "n_u",
            "n_z",
            "p",
            "reference_entry",
            "reference_steady",
            "rho",
            "rows",
            "slack_price",
            "state_rows",
            "upper",
            "ux",
            "width",
        }
    ),  # fmt: skip
    "embedded_reference.h": frozenset({"P", "p"}),
    "embedded_reference.c": frozenset({"P"}),
    "embedded_state_rows.c": frozenset({"P", "count", "first", "n"}),
}


@cache
def _template(name: str) -> string.Template:
    return string.Template((resources.files(__package__) / "templates" / name).read_text(encoding="utf-8"))


def placeholders(name: str) -> frozenset[str]:
    """The placeholders the template file ``name`` holds (read from the file itself).

    Parameters
    ----------
    name : str
        A key of :data:`TEMPLATES`.
    """
    return frozenset(
        match.group("braced") or match.group("named")
        for match in _template(name).pattern.finditer(_template(name).template)
        if match.group("braced") or match.group("named")
    )


def render(template: str, /, **fields: object) -> str:
    """The file ``template`` with every placeholder filled.

    Parameters
    ----------
    template : str
        A key of :data:`TEMPLATES` (positional: ``name`` is a placeholder).
    **fields
        One value per placeholder, written with ``str``.

    Raises
    ------
    KeyError
        For an unknown template, a placeholder without a value or a value without a
        placeholder (a defect of the generator, never of the user's input).
    """
    expected = TEMPLATES[template]
    if set(fields) != expected:
        raise KeyError(
            f"template {template}: missing {sorted(expected - set(fields))}, "
            f"unexpected {sorted(set(fields) - expected)}"
        )
    return _template(template).substitute({key: str(value) for key, value in fields.items()})
