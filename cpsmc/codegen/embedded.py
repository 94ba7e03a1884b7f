"""The constrained PSMC step in C: the QP of :class:`~cpsmc.qp.SequenceQP` (input and
rate limits, and bounds on the prediction) solved at every step by generated code.

Two solvers, one API (``{prefix}_qp_step``, ``{prefix}_qp_reset``): ``"active-set"``
(the default; :mod:`cpsmc.codegen.active_set`), an exact dual active-set method with a
bounded number of iterations and no library; and ``"osqp"``, OSQP's code generation with
generated glue that builds ``q(x)`` and the bounds from ``x`` and ``u_prev``, kept as an
option. What follows is about the OSQP variant.

Why OSQP with these settings: it is the QP solver with a maintained C code generator
(``osqp >= 1.0``), and its generated workspace is static (no heap). The paper's
constrained QP is ill-conditioned, and OSQP's polishing, which makes its desktop
answers exact, does not exist in embedded code. Without adaptive ``rho`` (absent in
OSQP's embedded mode 1) many steps of that problem stop at 20 000 iterations. So the
code is generated in embedded mode 2 ("matrices"), where ``rho`` adapts every 100
iterations, with ``eps_abs = eps_rel = 1e-12`` and a fixed cap of 4000 iterations; each
solve starts from the last solution shifted by one step (as the desktop backend). What
these settings give against DAQP, and what the alternatives give, is measured by
``benchmarks/codegen_accuracy.py`` (docs/codegen.md, "Why these settings").

The step plans with ``E = 0`` (exact for a perfect model without disturbance; the
error feedback of (18)-(20) is not generated). The glue (``{prefix}_qp.c``) has no heap and uses only standard headers besides OSQP's.
OSQP's own sources are compiled as OSQP ships them.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import tempfile
from dataclasses import dataclass, replace
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse

from .._files import atomic_write_text
from ..control.controller import Controller
from ..errors import ProblemError
from ..qp.backends.registry import mapped_status
from ..qp.constrained import ConstrainedLaw
from ..qp.problem import Status
from .active_set import DATA_LIMIT, embedded_planner
from .build import build_library, cache_key, compiler
from .c_loop import _literal, _matrix, build_lines, generate
from .template import render

__all__ = [
    "EMBEDDED_SETTINGS",
    "EMBEDDED_SOLVERS",
    "EmbeddedQP",
    "write_embedded",
    "build_embedded",
    "build_inputs",
]

#: The generated solvers of the constrained step.
EMBEDDED_SOLVERS: tuple[str, ...] = ("active-set", "osqp")
#: Return codes of the active-set step -> status (-1, not finite, is ERROR).
ACTIVE_SET_STATUS = {1: Status.SOLVED, 3: Status.INFEASIBLE, 7: Status.MAX_ITER}

#: OSQP settings of the generated solver (see the module docstring).
EMBEDDED_SETTINGS: dict[str, Any] = {
    "eps_abs": 1e-12,
    "eps_rel": 1e-12,
    "eps_prim_inf": 1e-12,
    "eps_dual_inf": 1e-12,
    "max_iter": 4000,
    "polishing": False,
    "adaptive_rho": 1,
    "rho": 0.1,  # OSQP's default; a failed step and a reset restore it
    "adaptive_rho_interval": 100,
    "warm_starting": True,
    "verbose": False,
}


def _glue(controller: Controller, planner: ConstrainedLaw, prefix: str) -> tuple[str, str]:
    qp = planner.qp
    law = controller.law
    P, U = prefix.lower(), prefix.upper()
    n = law.prediction.plant.n_states
    n_u, n_z, m = qp.n_inputs, qp.n_variables, qp.m
    lower, upper = qp.bounds(np.zeros(m))
    rows = lower.size
    finite = lambda v: np.clip(v, -1e30, 1e30)  # noqa: E731  OSQP_INFTY: larger is infinite
    linear = -(qp.hessian @ law.stacked_gain)  # q_u = -H U_cf = -H G v
    linear_us = -(qp.hessian @ np.tile(np.eye(m), (qp.M, 1)))  # and -H [u_s; ..; u_s]
    reference = controller.reference
    p = 0 if reference is None else reference.n_outputs
    rho = _literal(EMBEDDED_SETTINGS["rho"])
    reference_api = reference_steady = reference_entry = ""
    if reference is not None:
        reference_api = render("embedded_reference.h", P=P, p=p)
        reference_steady = f"    if (r) {P}_steady_state(r, xs, us);\n"
        reference_entry = render("embedded_reference.c", P=P)
    x_rows = qp.state_rows
    header = render(
        "embedded.h",
        P=P,
        U=U,
        name=controller.name,
        n_z=n_z,
        rows=rows,
        limit=_literal(DATA_LIMIT),
        rho=rho,
        reference_api=reference_api,
    )
    state_rows = ""
    if x_rows.size:
        state_rows = render("embedded_state_rows.c", P=P, count=x_rows.size, first=int(x_rows[0]), n=n)
    source = render(
        "embedded.c",
        P=P,
        U=U,
        matrix_q=_matrix(f"{P}_qp_Q", linear),
        matrix_qu=_matrix(f"{P}_qp_QU", linear_us),
        lower=", ".join(_literal(v) for v in finite(lower)),
        upper=", ".join(_literal(v) for v in finite(upper)),
        lx=_matrix(f"{P}_qp_LX", qp.state_lower) if x_rows.size else "",
        ux=_matrix(f"{P}_qp_UX", qp.state_upper) if x_rows.size else "",
        rho=rho,
        width=law.stacked_gain.shape[1],
        n=n,
        m=m,
        p=p,
        n_u=n_u,
        n_z=n_z,
        rows=rows,
        reference_steady=reference_steady,
        slack_price=_literal(0.5 * qp.soft_l1),
        state_rows=state_rows,
        reference_entry=reference_entry,
    )
    return header, source


def _check_solver(solver: str) -> None:
    if solver not in EMBEDDED_SOLVERS:
        raise ProblemError(f"solver = {solver!r} but must be one of {EMBEDDED_SOLVERS}", parameter="solver")


def write_embedded(
    controller: Controller, out: Path, prefix: str = "psmc", solver: str = "active-set"
) -> list[Path]:
    """Write the embedded constrained step into ``out``: ``{prefix}.h/.c`` (the
    reference and the closed form) and ``{prefix}_qp.h/.c``: the active-set step, or
    the glue with OSQP's generated solver under ``osqp/``; with a README and a
    Makefile-free build line.

    Parameters
    ----------
    controller : Controller
        A controller with ``constraints``.
    out : pathlib.Path
        The output folder.
    prefix : str
        The prefix of every C name.
    solver : {"active-set", "osqp"}
        The generated solver.
    """
    _check_solver(solver)
    if solver == "active-set":
        from .active_set import write_active_set

        return write_active_set(controller, out, prefix)
    planner = embedded_planner(controller)
    qp = planner.qp
    import osqp

    out.mkdir(parents=True, exist_ok=True)
    written = generate(replace(controller, constraints=None, solver=None), prefix=prefix).write(
        out, readme=False
    )
    header, source = _glue(controller, planner, prefix)
    written += [
        atomic_write_text(out / f"{prefix}_qp.h", header),
        atomic_write_text(out / f"{prefix}_qp.c", source),
    ]
    workspace = osqp.OSQP()
    lower, upper = qp.bounds(np.zeros(qp.m))
    workspace.setup(
        scipy.sparse.csc_matrix(np.triu(qp.P)),
        np.zeros(qp.n_variables),
        scipy.sparse.csc_matrix(qp.A),
        lower,
        upper,
        **EMBEDDED_SETTINGS,
    )
    target = out / "osqp"
    workspace.codegen(
        str(target), parameters="matrices", prefix=f"{prefix}qp_", force_rewrite=True, compile=False
    )
    includes = "-Iosqp -Iosqp/inc/public -Iosqp/inc/private -I."
    readme = (
        f"# Embedded constrained PSMC step ({prefix}_qp)\n\n"
        f"OSQP {version('osqp')} generated solver (embedded mode 2, static workspace) and cpsmc's glue.\n"
        f"Build OSQP's files:\n\n```\ngcc -O2 {includes} -c osqp/src/*.c osqp/{prefix}qp_workspace.c\n```\n\n"
        "and cpsmc's, strictly (OSQP's headers read as system headers):\n\n"
        f"{build_lines(f'{prefix}.c {prefix}_qp.c', '-isystem osqp -isystem osqp/inc/public -I.')}\n"
        f"`{prefix}_qp.h` documents `{prefix}_qp_step`; `{prefix}.h` the closed form (23).\n"
    )
    written.append(atomic_write_text(out / "README.md", readme))
    return written


def build_inputs(folder: Path, prefix: str = "psmc") -> tuple[list[str], list[str]]:
    """The C files and ``-I`` flags of what :func:`write_embedded` wrote into ``folder``
    (link them with your program's own files, and ``-lm``).

    Parameters
    ----------
    folder : pathlib.Path
        Where :func:`write_embedded` wrote.
    prefix : str
        The prefix it used.
    """
    if not (folder / "osqp").is_dir():  # the active-set step: two files, standard headers
        return [str(folder / f"{prefix}.c"), str(folder / f"{prefix}_qp.c")], [f"-I{folder}"]
    sources = [str(p) for p in sorted((folder / "osqp" / "src").glob("*.c"))]
    sources += [
        str(folder / "osqp" / f"{prefix}qp_workspace.c"),
        str(folder / f"{prefix}.c"),
        str(folder / f"{prefix}_qp.c"),
    ]
    includes = [
        f"-I{folder / 'osqp'}",
        f"-I{folder / 'osqp' / 'inc' / 'public'}",
        f"-I{folder / 'osqp' / 'inc' / 'private'}",
        f"-I{folder}",
    ]
    return sources, includes


@dataclass(frozen=True, eq=False)
class EmbeddedQP:
    """The compiled embedded step, loaded through ctypes.

    Parameters
    ----------
    library : ctypes.CDLL
        The loaded shared library (a private copy: its own static workspace).
    prefix : str
        The prefix of its C names.
    n, m : int
        States and inputs.
    M : int
        Control horizon.
    solver : {"osqp", "active-set"}
        Which generated solver it is (its return codes differ).
    """

    library: ctypes.CDLL
    prefix: str
    n: int
    m: int
    M: int
    solver: str = "osqp"

    def reset(self) -> None:
        """Forget the warm start (a new run)."""
        getattr(self.library, f"{self.prefix}_qp_reset")()

    def step(
        self, x: np.ndarray, u_prev: np.ndarray, r: np.ndarray | None = None
    ) -> tuple[np.ndarray, Status, int]:
        """``(U, status, iterations)`` of one solve (warm-started from the last one);
        with ``r`` about the steady state of that reference (``{prefix}_qp_step_ref``,
        generated for a controller with a reference)."""
        U = np.empty(self.M * self.m)
        iterations = ctypes.c_int(0)
        double_p = ctypes.POINTER(ctypes.c_double)
        pointer = lambda a: np.ascontiguousarray(a, dtype=float).ctypes.data_as(double_p)  # noqa: E731
        arguments: tuple[Any, ...]
        if r is None:
            arguments = (pointer(x), pointer(u_prev))
            function = getattr(self.library, f"{self.prefix}_qp_step")
        else:
            arguments = (pointer(x), pointer(r), pointer(u_prev))
            function = getattr(self.library, f"{self.prefix}_qp_step_ref")
        code = function(*arguments, U.ctypes.data_as(double_p), ctypes.byref(iterations))
        if code in (-1, -2):  # QP_NOT_FINITE, QP_OUT_OF_RANGE: nothing solved
            return U.reshape(self.M, self.m), Status.ERROR, 0
        if self.solver == "active-set":
            status = ACTIVE_SET_STATUS.get(int(code), Status.ERROR)
        else:  # the generated OSQP returns OSQP's own codes
            status = mapped_status("osqp", int(code))
        return U.reshape(self.M, self.m), status, int(iterations.value)


def build_embedded(controller: Controller, prefix: str = "psmc", solver: str = "active-set") -> EmbeddedQP:
    """Generate, compile (cached by the QP data, the solver, its settings and version)
    and load the embedded step of ``controller``. Each build is a fresh solver workspace.

    Parameters
    ----------
    controller : Controller
        A controller with ``constraints`` (the QP to generate).
    prefix : str
        The prefix of every C name.
    solver : {"active-set", "osqp"}
        The generated solver.
    """
    _check_solver(solver)
    if solver == "active-set":
        return _build_active_set(controller, prefix)
    planner = embedded_planner(controller)
    qp = planner.qp
    data = b"".join(
        np.ascontiguousarray(part, dtype=float).tobytes()
        for part in (
            qp.P,
            qp.A,
            *qp.bounds(np.zeros(qp.m)),
            qp.state_lower,
            qp.state_upper,
            controller.law.stacked_gain,
        )
    )
    key = "embedded-osqp-" + cache_key(  # "osqp": a key once built with the active-set sources is not reused
        data,
        repr(
            (
                sorted(EMBEDDED_SETTINGS.items()),
                version("osqp"),
                prefix,
                _glue(controller, planner, prefix),
                generate(replace(controller, constraints=None, solver=None), prefix=prefix).source,
            )
        ),
        compiler(),
    )

    def sources(work: Path) -> list[str]:
        write_embedded(controller, work, prefix, "osqp")
        files, includes = build_inputs(work, prefix)
        return [*includes, *files]

    library = build_library(
        f"lib{prefix}_qp.so", key, sources, ("-O2", "-fPIC", "-shared"), what="the embedded QP"
    )
    # a private copy per build: each loaded library is its own static OSQP workspace
    handle, private = tempfile.mkstemp(suffix=".so")
    os.close(handle)
    shutil.copyfile(library, private)
    loaded = ctypes.CDLL(private)
    os.unlink(private)  # the mapping stays valid; nothing is left on disk
    model = controller.law.prediction
    return EmbeddedQP(loaded, prefix, model.plant.n_states, model.m, model.M, "osqp")


def _build_active_set(controller: Controller, prefix: str) -> EmbeddedQP:
    """The active-set step, compiled (cached by its sources) and loaded (it holds no
    state, so the cached library is loaded as it is)."""
    from .active_set import active_set_sources

    header, source = active_set_sources(controller, prefix)
    closed_form = generate(replace(controller, constraints=None, solver=None), prefix=prefix)
    from .compiled import FLAGS as flags  # the strict C99 shared-library build of the engine

    key = "active-set-" + cache_key(
        header, source, closed_form.header, closed_form.source, compiler(), *flags
    )

    def sources(work: Path) -> list[str]:
        write_embedded(controller, work, prefix, "active-set")
        files, _ = build_inputs(work, prefix)
        return files

    library = build_library(f"lib{prefix}_qpas.so", key, sources, flags, what="the embedded QP")
    model = controller.law.prediction
    return EmbeddedQP(ctypes.CDLL(str(library)), prefix, model.plant.n_states, model.m, model.M, "active-set")
