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
from .c_loop import _literal, _matrix, generate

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
    header = _HEADER.format(
        P=P,
        U=U,
        name=controller.name,
        n_z=n_z,
        rows=rows,
        cap=cap,
        limit=_literal(DATA_LIMIT),
        reference_api="" if reference is None else _REFERENCE_API.format(P=P, p=p),
    )
    state_rows = ""
    if x_rows.size:
        state_rows = _STATE_ROWS.format(P=P, count=x_rows.size, first=int(x_rows[0]), n=n)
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
    source = _SOURCE.format(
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
        reference_entry="" if reference is None else _REFERENCE_ENTRY.format(P=P),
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
    written = generate(replace(controller, constraints=None, solver=None), prefix=prefix).write(out)
    written += [
        atomic_write_text(out / f"{prefix}_qp.h", header),
        atomic_write_text(out / f"{prefix}_qp.c", source),
    ]
    readme = (
        f"# Embedded constrained PSMC step ({prefix}_qp), dual active-set method\n\n"
        "C99, no heap, standard headers only. Build and link with your program:\n\n"
        f"```\ngcc -std=c99 -O2 -c {prefix}.c {prefix}_qp.c\n```\n\n"
        f"`{prefix}_qp.h` documents `{prefix}_qp_step` and its return codes.\n"
    )
    written.append(atomic_write_text(out / "README.md", readme))
    return written


_HEADER = """\
/* Generated by cpsmc: the constrained step of {name} by a dual active-set method
 * (Goldfarb-Idnani), exact to rounding. C99, no heap. */
#ifndef {U}_QP_H
#define {U}_QP_H

#define {U}_QP_VARIABLES {n_z}
#define {U}_QP_ROWS {rows}
#define {U}_QP_MAX_ITERATIONS {cap}   /* the bound on iterations (adds + drops) per step */

/* Return codes of {P}_qp_step (the statuses of OSQP's variant where they mean the same). */
#define {U}_QP_NOT_FINITE (-1)   /* x, u_prev (or r) holds a NaN or an infinity: nothing solved, U is NaN */
#define {U}_QP_OUT_OF_RANGE (-2) /* x, u_prev (or r) so large that the problem data (the closed form,
                                  * a shifted bound) overflow or exceed {U}_QP_DATA_LIMIT: nothing
                                  * solved, U is NaN; a step never returns SOLVED with a non-finite U */
#define {U}_QP_DATA_LIMIT {limit}
#define {U}_QP_SOLVED 1
#define {U}_QP_INFEASIBLE 3      /* no sequence meets the hard limits and bounds: U is NaN */
#define {U}_QP_ITERATION_CAP 7   /* {U}_QP_MAX_ITERATIONS reached (not seen in the tests): U is NaN */

/* Solves the QP of cost (22) with the scenario's limits for state x (n) and previous input
 * u_prev (m), from the empty active set. Writes the sequence U (M x m, row j = u(k + j)) and
 * the iteration count; returns one of the codes above. Each call is independent of the last. */
int {P}_qp_step(const double *x, const double *u_prev, double *U, int *iterations);
{reference_api}
/* Nothing to forget (there is no warm start): kept so that callers of OSQP's variant compile. */
void {P}_qp_reset(void);

#endif
"""

_REFERENCE_API = """
/* {P}_qp_step about the steady state of the reference r ({p} values of y_r = C_r x): the cost
 * is centred on the closed form about it; every bound stays in absolute units. */
int {P}_qp_step_ref(const double *x, const double *r, const double *u_prev, double *U, int *iterations);
"""

_REFERENCE_ENTRY = """
int {P}_qp_step_ref(const double *x, const double *r, const double *u_prev, double *U, int *iterations)
{{
    return {P}_qp_solve(x, r, u_prev, U, iterations);
}}
"""

_STATE_ROWS = """\
    for (j = 0; j < {count}; ++j) {{ /* bounds on the prediction: affine in x */
        double dl = 0.0, du = 0.0;
        for (i = 0; i < {n}; ++i) {{
            dl += {P}_qp_LX[j][i] * x[i];
            du += {P}_qp_UX[j][i] * x[i];
        }}
        if (lo[{first} + j] > -INFINITE) lo[{first} + j] += dl;
        if (hi[{first} + j] < INFINITE) hi[{first} + j] += du;
    }}
"""

_SOURCE = """\
/* Generated by cpsmc; see {P}_qp.h. */
#include "{P}_qp.h"
#include "{P}.h"

#include <math.h>
#include <string.h>

#define NZ {n_z}
#define ROWS {rows}
#define INFINITE {infinite}
#define LIMIT {limit}

/* Y = P^-1 A' (NZ x ROWS) and M = A P^-1 A' (ROWS x ROWS), folded in at generation */
{constants}
void {P}_qp_reset(void)
{{
}}

/* Cholesky factor L (lower, row-major in an NZ x NZ block) of M over the active rows */
static int {P}_qp_factor(const int *row, const double *sign, int count, double L[NZ][NZ])
{{
    int a, b, c;
    for (a = 0; a < count; ++a) {{
        for (b = 0; b <= a; ++b) {{
            double sum = sign[a] * sign[b] * {P}_qp_M[row[a]][row[b]];
            for (c = 0; c < b; ++c) sum -= L[a][c] * L[b][c];
            if (a == b) {{
                if (!(sum > 0.0)) return 0;
                L[a][a] = sqrt(sum);
            }} else {{
                L[a][b] = sum / L[b][b];
            }}
        }}
    }}
    return 1;
}}

/* r NULL: about the origin; else about the steady state of r */
static int {P}_qp_solve(const double *x, const double *r, const double *u_prev, double *U, int *iterations)
{{
    double z[NZ], Az[ROWS], lo[ROWS], hi[ROWS], step[ROWS], xs[{n}], us[{m}], dx[{n}];
    double L[NZ][NZ], mu[NZ], b[NZ], d[NZ], sign[NZ];
    int row[NZ], active[ROWS];
    int count = 0, iteration = 0, i, j, k, finite = 1;
    for (i = 0; i < {n}; ++i) finite &= isfinite(x[i]) != 0;
    for (i = 0; i < {m}; ++i) finite &= isfinite(u_prev[i]) != 0;
    if (r)
        for (i = 0; i < {p}; ++i) finite &= isfinite(r[i]) != 0;
    *iterations = 0;
    if (!finite) {{ /* refused before anything is computed */
        for (i = 0; i < {n_u}; ++i) U[i] = NAN;
        return {U}_QP_NOT_FINITE;
    }}
    for (i = 0; i < {n}; ++i) xs[i] = 0.0;
    for (i = 0; i < {m}; ++i) us[i] = 0.0;
{steady}    for (i = 0; i < {n}; ++i) dx[i] = x[i] - xs[i];
    /* the unconstrained minimizer: the closed form of law (23), slacks at their own minimum */
    {P}_sequence(dx, z);
    for (j = 0; j < {n_u} / {m}; ++j)
        for (i = 0; i < {m}; ++i) z[j * {m} + i] += us[i];
    for (i = {n_u}; i < NZ; ++i) z[i] = {slack_start};
    memcpy(lo, {P}_qp_lower, sizeof lo);
    memcpy(hi, {P}_qp_upper, sizeof hi);
    for (i = 0; i < {m}; ++i) {{ /* rate rows: u(k) - u_prev */
        if (lo[NZ + i] > -INFINITE) lo[NZ + i] += u_prev[i];
        if (hi[NZ + i] < INFINITE) hi[NZ + i] += u_prev[i];
    }}
{state_rows}    for (i = 0; i < NZ; ++i) finite &= fabs(z[i]) <= LIMIT; /* false for NaN too */
    for (i = 0; i < ROWS; ++i) {{
        if ({P}_qp_lower[i] > -INFINITE) finite &= fabs(lo[i]) <= LIMIT;
        if ({P}_qp_upper[i] < INFINITE) finite &= fabs(hi[i]) <= LIMIT;
    }}
    if (!finite) {{ /* the data overflow: refused before the iterations */
        for (i = 0; i < {n_u}; ++i) U[i] = NAN;
        return {U}_QP_OUT_OF_RANGE;
    }}
    for (i = 0; i < ROWS; ++i) {{
        double sum = 0.0;
        for (j = 0; j < NZ; ++j) sum += {P}_qp_A[i][j] * z[j];
        Az[i] = sum;
        active[i] = 0;
    }}
    for (;;) {{
        /* the most violated inactive side, relative to its bound's size */
        int add = -1;
        double add_sign = 0.0, worst = 0.0, residual, mu_add = 0.0;
        for (i = 0; i < ROWS; ++i) {{
            double above, below, tol;
            if (active[i]) continue;
            above = hi[i] < INFINITE ? Az[i] - hi[i] : -1.0;
            below = lo[i] > -INFINITE ? lo[i] - Az[i] : -1.0;
            tol = 1e-11 * (1.0 + fabs(Az[i]));
            /* ranked by the violation over |a_i| in the metric of P^-1: the distance to the row */
            if (above > tol && above * {P}_qp_scale[i] > worst) {{
                worst = above * {P}_qp_scale[i];
                add = i;
                add_sign = 1.0;
            }}
            if (below > tol && below * {P}_qp_scale[i] > worst) {{
                worst = below * {P}_qp_scale[i];
                add = i;
                add_sign = -1.0;
            }}
        }}
        if (add < 0) break; /* primal feasible and dual feasible: the optimum */
        residual = add_sign > 0.0 ? Az[add] - hi[add] : lo[add] - Az[add];
        for (;;) {{ /* raise the multiplier of row add until it is met or an active one reaches 0 */
            double den, full, part = INFINITY, t;
            int block = -1;
            if (++iteration > {cap}) {{
                for (i = 0; i < {n_u}; ++i) U[i] = NAN;
                *iterations = iteration - 1;
                return {U}_QP_ITERATION_CAP;
            }}
            for (k = 0; k < count; ++k) b[k] = sign[k] * add_sign * {P}_qp_M[row[k]][add];
            /* d = L^-1 b, then dmu = -L^-T d */
            for (k = 0; k < count; ++k) {{
                double sum = b[k];
                for (j = 0; j < k; ++j) sum -= L[k][j] * d[j];
                d[k] = sum / L[k][k];
            }}
            den = {P}_qp_M[add][add];
            for (k = 0; k < count; ++k) den -= d[k] * d[k];
            for (k = count - 1; k >= 0; --k) {{
                double sum = d[k];
                for (j = k + 1; j < count; ++j) sum -= L[j][k] * b[j];
                b[k] = sum / L[k][k]; /* b now holds -dmu */
            }}
            full = den > 1e-14 * {P}_qp_M[add][add] ? residual / den : INFINITY;
            for (k = 0; k < count; ++k) {{
                if (b[k] > 0.0 && mu[k] / b[k] < part) {{
                    part = mu[k] / b[k];
                    block = k;
                }}
            }}
            if (full == INFINITY && block < 0) {{ /* row add cannot be met with the active ones */
                for (i = 0; i < {n_u}; ++i) U[i] = NAN;
                *iterations = iteration;
                return {U}_QP_INFEASIBLE;
            }}
            t = full < part ? full : part;
            /* A z -= t A P^-1 (sum_k sign_k a_k dmu_k + add_sign a_add); z itself at the end */
            for (k = 0; k < count; ++k) mu[k] -= t * b[k];
            mu_add += t;
            residual -= t * den;
            /* M is symmetric: row by row, so the inner loops run over contiguous memory */
            for (i = 0; i < ROWS; ++i) step[i] = add_sign * {P}_qp_M[add][i];
            for (k = 0; k < count; ++k) {{
                const double c = sign[k] * b[k], *Mk = {P}_qp_M[row[k]];
                for (i = 0; i < ROWS; ++i) step[i] -= c * Mk[i];
            }}
            for (i = 0; i < ROWS; ++i) Az[i] -= t * step[i];
            if (full <= part) {{ /* row add is met: it joins the active set */
                /* the factor grows by one row: [L 0; d' sqrt(den)] (den > 0: full is finite) */
                for (k = 0; k < count; ++k) L[count][k] = d[k];
                L[count][count] = sqrt(den);
                row[count] = add;
                sign[count] = add_sign;
                mu[count] = mu_add;
                active[add] = 1;
                ++count;
                break;
            }}
            /* an active multiplier reached 0: drop that row, keep raising row add */
            active[row[block]] = 0;
            for (k = block; k + 1 < count; ++k) {{
                row[k] = row[k + 1];
                sign[k] = sign[k + 1];
                mu[k] = mu[k + 1];
            }}
            --count;
            if (!{P}_qp_factor(row, sign, count, L)) {{ /* cannot happen for independent rows */
                for (i = 0; i < {n_u}; ++i) U[i] = NAN;
                *iterations = iteration;
                return {U}_QP_INFEASIBLE;
            }}
        }}
    }}
    /* z = z0 - P^-1 sum_k sign_k mu_k a_k: the optimum from its multipliers */
    for (i = 0; i < {n_u}; ++i) {{
        double sum = z[i];
        for (k = 0; k < count; ++k) sum -= sign[k] * mu[k] * {P}_qp_Y[i][row[k]];
        U[i] = sum;
        finite &= isfinite(sum) != 0;
    }}
    *iterations = iteration;
    if (!finite) {{ /* never SOLVED with a non-finite sequence */
        for (i = 0; i < {n_u}; ++i) U[i] = NAN;
        return {U}_QP_OUT_OF_RANGE;
    }}
    return {U}_QP_SOLVED;
}}

int {P}_qp_step(const double *x, const double *u_prev, double *U, int *iterations)
{{
    return {P}_qp_solve(x, NULL, u_prev, U, iterations);
}}
{reference_entry}"""
