"""The constrained PSMC step in C by an exact dual active-set method, generated for the
scenario's QP: no solver library, no heap, a bounded number of iterations.

Why this method: the QP of :class:`~cpsmc.qp.SequenceQP` has a Hessian ``P`` and a
constraint matrix ``A`` fixed per controller; only ``q`` and the bounds move with ``x``
and ``u_prev``. The Goldfarb-Idnani dual method (Math. Programming 27, 1983) starts
from the unconstrained minimizer ``z0 = -P^-1 q`` (here the closed form of law (23)
itself) and adds the most violated constraint, one at a time, dropping an active one
whenever its multiplier would turn negative, so every iterate is dual feasible and the
dual objective rises strictly: it cannot cycle and ends at the exact optimum (to
rounding), unlike a first-order method whose tail depends on its tolerance (OSQP's
generated code). With ``P`` fixed, ``P^-1``, ``P^-1 A'`` and ``A P^-1 A'`` are folded in
at generation, so an iteration is one triangular solve in the active set (at most
``n_z`` rows, its Cholesky factor updated when a row is added) and two rank-one updates.

Each call starts from the empty active set (no warm start: the worst case does not
depend on the last step). The iteration count is capped at ``4 (n_z + rows)``, the
documented bound; the tests measure the counts that occur.

The step plans with ``E = 0`` (as the OSQP variant). The QP must be strictly convex:
soft rows need ``soft_l2 > 0``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import scipy.linalg

from .._files import atomic_write_text
from ..control.controller import Controller
from ..errors import ProblemError
from ..qp.constrained import ConstrainedLaw
from .c_loop import _literal, _matrix, build_lines, generate
from .template import render

__all__ = [
    "write_active_set",
    "active_set_sources",
    "embedded_planner",
    "ITERATION_FACTOR",
    "INFINITE_BOUND",
    "DATA_LIMIT",
]

#: The cap on iterations is this factor times ``n_z + rows``.
ITERATION_FACTOR = 4
#: A bound at or beyond this magnitude is absent.
INFINITE_BOUND = 1e30
#: The largest magnitude of problem data (the closed form, ``q``, a shifted finite bound)
#: that a generated step accepts: ten orders below :data:`INFINITE_BOUND`, so that no
#: shift by ``x`` or ``u_prev`` turns a limit into "no limit" (OSQP's scaling factors are
#: at most 1e4), and far from overflow in every product of the iterations.
DATA_LIMIT = 1e20


def embedded_planner(controller: Controller) -> ConstrainedLaw:
    """The controller's :class:`~cpsmc.qp.ConstrainedLaw`, refused when there is nothing
    to generate (no constraints) or something C cannot hold (a CasADi hook).

    Parameters
    ----------
    controller : Controller
        A controller with ``constraints``.
    """
    planner = controller.planner()
    if planner is None:
        raise ProblemError(
            "the embedded QP needs a controller with constraints ([constraints] in a scenario)"
        )
    if planner.config.hook is not None:
        raise ProblemError(
            "[solver] hook: a CasADi hook has no C counterpart; the embedded QP takes the "
            "constraint layer's bounds only"
        )
    qp = planner.qp
    lower, upper = qp.bounds(np.zeros(qp.m))
    for side, values in (("lower", lower), ("upper", upper)):
        large = np.flatnonzero(np.isfinite(values) & (np.abs(values) > DATA_LIMIT))
        if large.size:
            raise ProblemError(
                f"the embedded QP takes finite limits and bounds up to {DATA_LIMIT:g} in magnitude "
                f"but the {side} bound of QP row {int(large[0])} is {values[large[0]]:g}; use inf "
                "for no limit",
                parameter="constraints",
            )
    return planner


def active_set_sources(controller: Controller, prefix: str = "psmc") -> tuple[str, str]:
    """The header and source of ``{prefix}_qp`` for ``controller`` (with constraints).

    Parameters
    ----------
    controller : Controller
        A controller with ``constraints``.
    prefix : str
        The prefix of every C name.

    Raises
    ------
    ProblemError
        Without constraints, for a CasADi hook, or a QP that is not strictly convex.
    """
    planner = embedded_planner(controller)
    qp = planner.qp
    P, U = prefix.lower(), prefix.upper()
    law = controller.law
    n = law.prediction.plant.n_states
    m, n_u, n_z = qp.m, qp.n_inputs, qp.n_variables
    try:
        factor = scipy.linalg.cho_factor(qp.P)
    except np.linalg.LinAlgError:
        raise ProblemError(
            "the active-set QP needs a strictly convex QP (P > 0): with soft rows set soft_l2 > 0 "
            "(e.g. 1000), or generate OSQP's solver (solver='osqp')",
            parameter="constraints",
        ) from None
    Hinv = scipy.linalg.cho_solve(factor, np.eye(n_z))
    Hinv = (Hinv + Hinv.T) / 2
    A = qp.A
    rows = A.shape[0]
    Y = Hinv @ A.T  # (n_z, rows): P^-1 a_i
    M = A @ Y  # (rows, rows): a_i' P^-1 a_j
    lower, upper = qp.bounds(np.zeros(m))
    clip = lambda v: np.clip(v, -INFINITE_BOUND, INFINITE_BOUND)  # noqa: E731
    x_rows = qp.state_rows
    reference = controller.reference
    p = 0 if reference is None else reference.n_outputs
    slack_start = -0.5 * qp.soft_l1 / qp.soft_l2 if qp.n_soft else 0.0
    cap = ITERATION_FACTOR * (n_z + rows)
    header = render(
        "active_set.h",
        P=P,
        U=U,
        name=controller.name,
        n_z=n_z,
        rows=rows,
        cap=cap,
        limit=_literal(DATA_LIMIT),
        reference_api="" if reference is None else render("active_set_reference.h", P=P, p=p),
    )
    state_rows = ""
    if x_rows.size:
        state_rows = render("active_set_state_rows.c", P=P, count=x_rows.size, first=int(x_rows[0]), n=n)
    constants = "".join(
        [
            _matrix(f"{P}_qp_Y", Y),
            _matrix(f"{P}_qp_M", M),
            f"static const double {P}_qp_scale[{rows}] = "
            f"{{{', '.join(_literal(1.0 / np.sqrt(v)) for v in np.diag(M))}}};\n",
            f"static const double {P}_qp_lower[{rows}] = {{{', '.join(_literal(v) for v in clip(lower))}}};\n",
            f"static const double {P}_qp_upper[{rows}] = {{{', '.join(_literal(v) for v in clip(upper))}}};\n",
            _matrix(f"{P}_qp_A", A),
            _matrix(f"{P}_qp_LX", qp.state_lower) if x_rows.size else "",
            _matrix(f"{P}_qp_UX", qp.state_upper) if x_rows.size else "",
        ]
    )
    source = render(
        "active_set.c",
        P=P,
        U=U,
        n=n,
        m=m,
        p=max(p, 1),
        n_u=n_u,
        n_z=n_z,
        rows=rows,
        cap=cap,
        constants=constants,
        state_rows=state_rows,
        slack_start=_literal(slack_start),
        infinite=_literal(INFINITE_BOUND),
        limit=_literal(DATA_LIMIT),
        steady=f"    if (r) {P}_steady_state(r, xs, us);\n" if reference is not None else "    (void)r;\n",
        reference_entry="" if reference is None else render("active_set_reference.c", P=P),
    )
    return header, source


def write_active_set(controller: Controller, out: Path, prefix: str = "psmc") -> list[Path]:
    """Write ``{prefix}.h/.c`` (the closed form), ``{prefix}_qp.h/.c`` (the active-set
    step) and a README into ``out``.

    Parameters
    ----------
    controller : Controller
        A controller with ``constraints``.
    out : pathlib.Path
        The output folder.
    prefix : str
        The prefix of every C name.
    """
    header, source = active_set_sources(controller, prefix)
    out.mkdir(parents=True, exist_ok=True)
    closed_form = generate(replace(controller, constraints=None, solver=None), prefix=prefix)
    written = closed_form.write(out, readme=False)
    written += [
        atomic_write_text(out / f"{prefix}_qp.h", header),
        atomic_write_text(out / f"{prefix}_qp.c", source),
    ]
    readme = (
        f"# Embedded constrained PSMC step ({prefix}_qp), dual active-set method\n\n"
        "C99, no heap, standard headers only. Build and link with your program:\n\n"
        f"{build_lines(f'{prefix}.c {prefix}_qp.c')}\n"
        f"`{prefix}_qp.h` documents `{prefix}_qp_step` and its return codes; `{prefix}.h` the "
        "closed form (23) and the reference it falls back to.\n"
    )
    written.append(atomic_write_text(out / "README.md", readme))
    return written
