"""Generated C99 of the PSMC loop: the sequence of law (23), the closed loop on a delay
trace, the actuator's logic ZOH and compensator, and a batch entry point for
:mod:`cpsmc.codegen.compiled`.

The code has no heap, includes only ``math.h``, ``string.h``, ``stdint.h`` and
``stddef.h``, and folds in every matrix of the scenario as a hexadecimal floating
constant (exact to the bit). The gain ``[K, -K Phi]`` is factored in Python as for the
closed form, so ``psmc_sequence`` is the reference recursion (15) followed by one
matrix-vector product: the same operations as :meth:`cpsmc.model.law.PSMCLaw.sequence`, up to
the order of the additions.

Supported: both reaching laws, both compensations (``psmc``, ``hold``), a simulated
plant that differs from the model. Not supported, with an error naming the key: error
feedback (``H != 0``) when ``E(k)`` is not zero (a model that differs from the plant),
and constraints (the QP; see :mod:`cpsmc.codegen.embedded`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._files import atomic_write_text
from ..control.controller import Controller
from ..errors import ProblemError
from ..model.plant import Plant
from ..model.reaching import ReachingLaw
from ..network.channel import Network
from .build import CLANG_STRICT, GCC_STRICT
from .template import render

__all__ = ["GeneratedCode", "generate", "UNSUPPORTED_FEEDBACK"]

UNSUPPORTED_FEEDBACK = (
    "[controller] H: the generated code has no error feedback, and with a model that differs "
    "from the plant E(k) is not zero; set H = 0 (or use the Python engine)"
)


@dataclass(frozen=True)
class GeneratedCode:
    """The header and the source, with the prefix they use.

    Parameters
    ----------
    prefix : str
        The prefix of every C name.
    header : str
        The text of ``{prefix}.h``.
    source : str
        The text of ``{prefix}.c``.
    """

    prefix: str
    header: str
    source: str

    def write(self, out: Path, readme: bool = True) -> list[Path]:
        """Write ``{prefix}.h``, ``{prefix}.c`` and (unless ``readme`` is false, for a
        writer that adds files and writes its own) ``README.md`` into ``out``."""
        out.mkdir(parents=True, exist_ok=True)
        p = self.prefix
        written = [
            atomic_write_text(out / f"{p}.h", self.header),
            atomic_write_text(out / f"{p}.c", self.source),
        ]
        if readme:
            text = (
                f"# Generated PSMC code ({p})\n\n"
                f"C99, no heap, standard headers only. Build and link with your program:\n\n"
                f"{build_lines(f'{p}.c')}\n"
                f"`{p}.h` documents every function and the row-major layouts.\n"
            )
            written.append(atomic_write_text(out / "README.md", text))
        return written


def build_lines(sources: str, includes: str = "") -> str:
    """The README's build commands of ``sources``: the strict gcc build and the clang one
    (``-Weverything`` minus :data:`~cpsmc.codegen.build.CLANG_EXCEPTIONS`), both clean."""
    flags = f" {includes}" if includes else ""
    return (
        f"```\ngcc {' '.join(GCC_STRICT)} -O2{flags} -c {sources}\n"
        f"clang {' '.join(CLANG_STRICT)} -Werror -O2{flags} -c {sources}\n```\n"
    )


def _literal(value: float) -> str:
    value = float(value)
    if not np.isfinite(value):
        raise ProblemError(f"a constant of the law is {value}: the generated code needs finite matrices")
    return "0.0" if value == 0.0 and not np.signbit(value) else value.hex()


def _matrix(name: str, M: np.ndarray) -> str:
    M = np.atleast_2d(np.asarray(M, dtype=float))
    rows = ",\n".join("    {" + ", ".join(_literal(v) for v in row) + "}" for row in M)
    return f"static const double {name}[{M.shape[0]}][{M.shape[1]}] = {{\n{rows}\n}};\n"


def _law_name(reaching: ReachingLaw) -> str:
    return reaching.name or type(reaching).__name__


def _dot(matrix: str, row: int, vector: str, length: int) -> str:
    """``matrix[row] . vector`` written out, terms added left to right."""
    return " + ".join(f"{matrix}[{row}][{j}] * {vector}[{j}]" for j in range(length))


#: C11's keywords and the names the generated code cannot take as its prefix.
C_KEYWORDS = frozenset(
    """auto break case char const continue default do double else enum extern float for goto if
    inline int long register restrict return short signed sizeof static struct switch typedef
    union unsigned void volatile while bool true false alignas alignof atomic noreturn
    static_assert thread_local main""".split()
)
#: The longest prefix: file names ``PREFIX.h`` stay far below any file system's limit.
MAX_PREFIX = 64


def check_prefix(prefix: object) -> str:
    """Refuse a prefix that cannot name the generated C: not an ASCII identifier, longer
    than :data:`MAX_PREFIX`, a C keyword, or reserved to the implementation (a leading
    underscore: ``_Bool`` would make the guard ``_BOOL_H``).

    Parameters
    ----------
    prefix : str
        The prefix of every C name.
    """
    if not isinstance(prefix, str):
        raise ProblemError(f"prefix must be a string such as 'psmc'; got {prefix!r}", parameter="prefix")
    if not prefix.isidentifier() or not prefix.isascii():
        raise ProblemError(
            f"prefix = {prefix[:40]!r} is not a C identifier; use letters, digits and _", parameter="prefix"
        )
    if len(prefix) > MAX_PREFIX:
        raise ProblemError(
            f"prefix has {len(prefix)} characters; give at most {MAX_PREFIX}", parameter="prefix"
        )
    if prefix.startswith("_"):
        raise ProblemError(
            f"prefix = {prefix!r} starts with _, which C reserves to the compiler; start with a letter",
            parameter="prefix",
        )
    if prefix.lower() in C_KEYWORDS:
        raise ProblemError(f"prefix = {prefix!r} is a C keyword; choose another name", parameter="prefix")
    return prefix


def generate(
    controller: Controller, plant: Plant | None = None, prefix: str = "psmc", network: Network | None = None
) -> GeneratedCode:
    """Generate the C code of ``controller``'s loop on ``plant`` (the model by default).

    Parameters
    ----------
    controller : Controller
        Closed-form law (no ``constraints``) and compensation.
    plant : Plant, optional
        The simulated plant of ``psmc_simulate`` and ``psmc_batch``.
    prefix : str
        Prefix of every function, type and macro (``psmc`` gives ``psmc_sequence`` and
        ``PSMC_N``); a C identifier.
    network : Network, optional
        The two links: adds ``psmc_batch_sampled``, which draws both chains in C
        (xoshiro256** seeded by splitmix64, one seed per run) and runs the loops on them.

    Raises
    ------
    ProblemError
        For constraints, for error feedback with a plant that differs from the model,
        or a prefix that is not a C identifier.
    """
    check_prefix(prefix)
    if controller.constraints is not None:
        raise ProblemError(
            "[constraints]: the generated closed form has no limits; remove the table, "
            "or generate the constrained step (cpsmc.codegen.embedded)"
        )
    law = controller.law
    model = law.prediction
    plant = model.plant if plant is None else plant
    if not isinstance(plant, Plant):
        raise ProblemError(f"the generated loop needs a linear Plant; got {type(plant).__name__}")
    if (plant.n_states, plant.n_inputs) != (model.plant.n_states, model.plant.n_inputs):
        raise ProblemError("plant and the controller's model have different (n, m)")
    same = np.array_equal(plant.A, model.plant.A) and np.array_equal(plant.B, model.plant.B)
    if law.uses_error_feedback and not same:
        raise ProblemError(UNSUPPORTED_FEEDBACK)
    n, m, N, M = model.plant.n_states, model.m, model.N, model.M
    P, U = prefix.lower(), prefix.upper()
    reaching = law.reaching
    description = reaching.recursion()
    if description is None:
        raise ProblemError(
            f"the reaching law {type(reaching).__name__} has no recursion() (a ReachingRecursion): "
            "the generated code needs the law as a piecewise recursion; define recursion() or use "
            "engine='numpy'"
        )
    chattering_free = description.band is not None
    hold = controller.compensation == "hold"
    header = render(
        "loop.h",
        P=P,
        U=U,
        n=n,
        m=m,
        N=N,
        M=M,
        name=controller.name,
        law=_law_name(reaching),
        compensation=controller.compensation,
        reference_api=(
            ""
            if controller.reference is None
            else render("loop_reference.h", P=P, U=U, p=controller.reference.n_outputs)
        )
        + ("" if network is None else render("loop_sampled.h", P=P)),
    )
    constants = "".join(
        [
            _matrix(f"{P}_C", model.C),
            _matrix(f"{P}_G", law.stacked_gain),
            _matrix(f"{P}_A", plant.A),
            _matrix(f"{P}_B", plant.B),
            f"static const double {P}_decay = {_literal(description.decay)};\n",
            f"static const double {P}_gain = {_literal(description.switching)};\n",
            *(
                [
                    f"static const double {P}_eta = {_literal(description.band)};\n",
                    f"static const double {P}_inner = {_literal(description.inner)};\n",
                ]
                if description.band is not None
                else []
            ),
            *(
                []
                if controller.reference is None
                else [
                    _matrix(f"{P}_Sx", controller.reference.steady_map[:n]),
                    _matrix(f"{P}_Su", controller.reference.steady_map[n:]),
                ]
            ),
        ]
    )
    recursion = "reaching_chattering_free.c" if chattering_free else "reaching_classic.c"
    width = law.stacked_gain.shape[1]
    product = "\n".join(f"    U[{i}] = {_dot(f'{P}_G', i, 'v', width)};" for i in range(M * m))
    entries = "\n".join(
        f"    case {e}:\n"
        + "\n".join(f"        u[{i}] = {_dot(f'{P}_G', e * m + i, 'v', width)};" for i in range(m))
        + "\n        break;"
        for e in range(M)
    )
    source = render(
        "loop.c",
        P=P,
        U=U,
        constants=constants,
        recursion=render(recursion, P=P, U=U),
        product=product,
        entries=entries,
        entry="0" if hold else f"(age > {U}_M - 1 ? {U}_M - 1 : age)",
        hold_last="0" if hold else f"age > {U}_M - 1",
        reference_source=("" if controller.reference is None else render("loop_reference.c", P=P, U=U))
        + ("" if network is None else _sampled_source(network, P, U)),
    )
    return GeneratedCode(P, header, source)


def _sampled_source(network: Network, P: str, U: str) -> str:
    """The chains' cumulative rows and the sampled batch (``templates/loop_sampled.c``)."""
    constants = "".join(
        [
            _matrix(f"{P}_cum_ca", network.ca.cumulative),
            _matrix(f"{P}_cum_sc", network.sc.cumulative),
            f"#define {U}_STATES_CA {network.ca.P.shape[0]}\n",
            f"#define {U}_STATES_SC {network.sc.P.shape[0]}\n",
            f"#define {U}_TAU_MAX_CA {network.ca.tau_max}\n",
            f"#define {U}_TAU_MAX_SC {network.sc.tau_max}\n",
            f"#define {U}_TIMESTAMP {int(network.compose == 'timestamp')}\n",
        ]
    )
    return constants + render("loop_sampled.c", P=P, U=U)
