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

    def write(self, out: Path) -> list[Path]:
        """Write ``{prefix}.h``, ``{prefix}.c`` and ``README.md`` into ``out``."""
        out.mkdir(parents=True, exist_ok=True)
        p = self.prefix
        readme = (
            f"# Generated PSMC code ({p})\n\n"
            f"C99, no heap, standard headers only. Build and link with your program:\n\n"
            f"```\ngcc -std=c99 -O2 -Wall -Wextra -Werror -pedantic -c {p}.c\n```\n\n"
            f"`{p}.h` documents every function and the row-major layouts.\n"
        )
        return [
            atomic_write_text(out / f"{p}.h", self.header),
            atomic_write_text(out / f"{p}.c", self.source),
            atomic_write_text(out / "README.md", readme),
        ]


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
    header = _HEADER.format(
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
            else _REFERENCE_API.format(P=P, U=U, p=controller.reference.n_outputs)
        )
        + ("" if network is None else _SAMPLED_API.format(P=P, U=U)),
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
    recursion = _CHATTERING_FREE if chattering_free else _CLASSIC
    width = law.stacked_gain.shape[1]
    product = "\n".join(f"    U[{i}] = {_dot(f'{P}_G', i, 'v', width)};" for i in range(M * m))
    entries = "\n".join(
        f"    case {e}:\n"
        + "\n".join(f"        u[{i}] = {_dot(f'{P}_G', e * m + i, 'v', width)};" for i in range(m))
        + "\n        break;"
        for e in range(M)
    )
    source = _SOURCE.format(
        P=P,
        U=U,
        constants=constants,
        recursion=recursion.format(P=P, U=U),
        product=product,
        entries=entries,
        entry="0" if hold else f"(age > {U}_M - 1 ? {U}_M - 1 : age)",
        hold_last="0" if hold else f"age > {U}_M - 1",
        reference_source=("" if controller.reference is None else _REFERENCE_SOURCE.format(P=P, U=U))
        + ("" if network is None else _sampled_source(network, P, U)),
    )
    return GeneratedCode(P, header, source)


def _sampled_source(network: Network, P: str, U: str) -> str:
    """The chains' cumulative rows and the sampled batch (see :data:`_SAMPLED_SOURCE`)."""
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
    return constants + _SAMPLED_SOURCE.format(P=P, U=U)


_HEADER = """\
/* Generated by cpsmc: {name} ({law} reaching law, {compensation} compensation).
 * C99, no heap. Matrices are row-major; k counts samples from 0. */
#ifndef {U}_H
#define {U}_H

#include <stddef.h>
#include <stdint.h>

#define {U}_N_STATES {n}
#define {U}_N_INPUTS {m}
#define {U}_N {N}
#define {U}_M {M}

/* Return codes of {P}_simulate and {P}_batch. */
#define {U}_OK 0
#define {U}_TRACE_NEGATIVE 1     /* a delay d(k) < 0 */
#define {U}_TRACE_BEFORE_START 2 /* d(k) > k: no sequence was computed before time 0 */
#define {U}_TRACE_JUMP 3         /* d(k) > d(k-1) + 1: the logic ZOH never goes back */
#define {U}_BAD_STEPS 4          /* steps < 1 or runs < 1 */
#define {U}_BAD_LIMITS 5         /* u_min[i] > u_max[i], or a NaN limit */
#define {U}_BAD_STEADY_STATE 6   /* one of xs, us NULL and not the other, or a non-finite entry */

/* Return codes of {P}_actuator_output. */
#define {U}_ENTRY 0              /* entry k - stamp of the held sequence */
#define {U}_HOLD_LAST 1          /* k - stamp > M - 1: its last entry, held */
#define {U}_NO_SEQUENCE 2        /* nothing received yet: u = 0 */
#define {U}_FUTURE 3             /* k < stamp: u = 0 */

/* The whole sequence of law (23) with reference (15), E = 0: U is M x m, row j = u(k + j). */
void {P}_sequence(const double *x, double *U);

/* v = [S_r(k+1); x(k)] (N m + n): the reference (15) from s(k) = C x(k), then x; the
 * sequence is G v with G = [K, -K Phi] (and the embedded QP's linear term is -H G v). */
void {P}_values(const double *x, double *v);

/* The actuator: logic ZOH (keeps the newest stamp) and compensator. */
typedef struct {{
    int64_t stamp;                       /* stamp of the held sequence, -1 before the first */
    double U[{U}_M * {U}_N_INPUTS];
}} {P}_actuator;

void {P}_actuator_init({P}_actuator *actuator);
/* Takes U (M x m) computed from x(stamp) if stamp is newer than the held one: returns 1, else 0. */
int {P}_actuator_receive({P}_actuator *actuator, int64_t stamp, const double *U);
/* The input to apply at step k into u (m); returns one of the codes above (any int64 k). */
int {P}_actuator_output(const {P}_actuator *actuator, int64_t k, double *u);

/* The closed loop on the applied-delay trace delays[0 .. steps-1] (cpsmc simulate --delays):
 * x_out is (steps + 1) x n, u_out is steps x m. A run whose state stops being finite is
 * NaN from there on. Returns {U}_OK or a trace code (checked before anything is written). */
int {P}_simulate(const double *x0, const int *delays, int steps, double *x_out, double *u_out);

/* runs closed loops at once (the compiled engine of cpsmc.sim.batch): x0 is runs x n, delays
 * runs x steps, w NULL or runs x steps x n (added to x(k+1)), u_min, u_max NULL (no bound on
 * that side) or m (saturation of the applied input), x_out runs x (steps + 1) x n, u_out runs x steps x m,
 * events runs x 5: hold_last, zero_input, sequences_used, diverged_at (-1: never), clipped. */
int {P}_batch(int runs, int steps, const double *x0, const int32_t *delays, const double *w,
              const double *u_min, const double *u_max, double *x_out, double *u_out, int64_t *events);

/* {P}_batch about a moving equilibrium: xs (steps x n) and us (steps x m) are the steady
 * state of the reference in force at each stamp, shared by the runs (NULL, NULL: the origin).
 * The sequence computed from x(stamp) is us[stamp] + the law's on x(stamp) - xs[stamp]. */
int {P}_batch_about(int runs, int steps, const double *x0, const int32_t *delays, const double *w,
                    const double *u_min, const double *u_max, const double *xs, const double *us,
                    double *x_out, double *u_out, int64_t *events);
{reference_api}
#endif
"""

_REFERENCE_API = """
#define {U}_N_REFERENCE {p}

/* The steady state of a reference r (p = {U}_N_REFERENCE values of y_r = C_r x):
 * [A - I, B; C_r, 0] [xs; us] = [0; r] in the least-squares sense, xs n, us m. */
void {P}_steady_state(const double *r, double *xs, double *us);

/* {P}_sequence about the steady state of r: U = us + the law's sequence on x - xs. */
void {P}_sequence_ref(const double *x, const double *r, double *U);
"""

_REFERENCE_SOURCE = """
void {P}_steady_state(const double *r, double *xs, double *us)
{{
    int i, j;
    for (i = 0; i < {U}_N_STATES; ++i) {{
        double sum = 0.0;
        for (j = 0; j < {U}_N_REFERENCE; ++j) sum += {P}_Sx[i][j] * r[j];
        xs[i] = sum;
    }}
    for (i = 0; i < {U}_N_INPUTS; ++i) {{
        double sum = 0.0;
        for (j = 0; j < {U}_N_REFERENCE; ++j) sum += {P}_Su[i][j] * r[j];
        us[i] = sum;
    }}
}}

void {P}_sequence_ref(const double *x, const double *r, double *U)
{{
    double xs[{U}_N_STATES], us[{U}_N_INPUTS], dx[{U}_N_STATES];
    int i, j;
    {P}_steady_state(r, xs, us);
    for (i = 0; i < {U}_N_STATES; ++i) dx[i] = x[i] - xs[i];
    {P}_sequence(dx, U);
    for (j = 0; j < {U}_M; ++j)
        for (i = 0; i < {U}_N_INPUTS; ++i) U[j * {U}_N_INPUTS + i] += us[i];
}}
"""

_SAMPLED_API = """
/* runs closed loops on links sampled in C: each run r draws its C-A chain, then its S-C
 * chain, from xoshiro256** seeded by splitmix64 from seeds[r] (both chains start in state
 * 0; a state's successor is the number of its cumulative probabilities <= a uniform draw
 * in [0, 1) of 53 bits). The lumped delay composes them as the scenario says, the logic
 * ZOH gives the applied delay, and the loops run as {P}_batch_about. Writes the delays
 * (runs x steps each: lumped, applied, tau_ca, tau_sc) and events runs x 7: those of
 * {P}_batch, then the C-A and S-C dropouts. */
int {P}_batch_sampled(int runs, int steps, const double *x0, const uint64_t *seeds, const double *u_min,
                      const double *u_max, const double *xs, const double *us, double *x_out, double *u_out,
                      int64_t *lumped, int64_t *applied, int64_t *tau_ca, int64_t *tau_sc, int64_t *events);
"""

_SAMPLED_SOURCE = """
/* xoshiro256** 1.0 (Blackman and Vigna, 2018), its state filled by splitmix64 */
typedef struct {{
    uint64_t s[4];
}} {P}_rng;

static uint64_t {P}_rotl(uint64_t v, int k)
{{
    return (v << k) | (v >> (64 - k));
}}

static void {P}_rng_seed({P}_rng *g, uint64_t seed)
{{
    int i;
    for (i = 0; i < 4; ++i) {{
        uint64_t z = (seed += UINT64_C(0x9E3779B97F4A7C15));
        z = (z ^ (z >> 30)) * UINT64_C(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)) * UINT64_C(0x94D049BB133111EB);
        g->s[i] = z ^ (z >> 31);
    }}
}}

static double {P}_uniform({P}_rng *g)
{{
    uint64_t *s = g->s;
    uint64_t result = {P}_rotl(s[1] * 5, 7) * 9, t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = {P}_rotl(s[3], 45);
    return (double)(result >> 11) * 0x1.0p-53;
}}

int {P}_batch_sampled(int runs, int steps, const double *x0, const uint64_t *seeds, const double *u_min,
                      const double *u_max, const double *xs, const double *us, double *x_out, double *u_out,
                      int64_t *lumped, int64_t *applied, int64_t *tau_ca, int64_t *tau_sc, int64_t *events)
{{
    int r, k, j, code = {P}_check_batch(runs, steps, u_min, u_max, xs, us);
    if (code != {U}_OK) return code;
    for (r = 0; r < runs; ++r) {{
        {P}_rng g;
        size_t row = (size_t)r * steps;
        int64_t *ca = tau_ca + row, *sc = tau_sc + row, *lu = lumped + row, *ap = applied + row;
        int64_t *ev = events + (size_t)r * 7;
        int64_t drop_ca = 0, drop_sc = 0;
        double *x = x_out + (size_t)r * (steps + 1) * {U}_N_STATES;
        {P}_rng_seed(&g, seeds[r]);
        ca[0] = 0;
        sc[0] = 0;
        for (k = 1; k < steps; ++k) {{ /* C-A first, then S-C, as DelayChain.sample */
            double draw = {P}_uniform(&g);
            int next = 0;
            for (j = 0; j < {U}_STATES_CA; ++j) next += {P}_cum_ca[ca[k - 1]][j] <= draw;
            ca[k] = next;
        }}
        for (k = 1; k < steps; ++k) {{
            double draw = {P}_uniform(&g);
            int next = 0;
            for (j = 0; j < {U}_STATES_SC; ++j) next += {P}_cum_sc[sc[k - 1]][j] <= draw;
            sc[k] = next;
        }}
        for (k = 0; k < steps; ++k) {{
            int64_t d = ca[k] + ({U}_TIMESTAMP ? sc[k - ca[k] >= 0 ? k - ca[k] : 0] : sc[k]);
            int64_t before = k ? ap[k - 1] : -1;
            lu[k] = d;
            d = d < before + 1 ? d : before + 1; /* the logic ZOH never goes back */
            ap[k] = d < k ? d : k;
            drop_ca += ca[k] > {U}_TAU_MAX_CA;
            drop_sc += sc[k] > {U}_TAU_MAX_SC;
        }}
        memcpy(x, x0 + (size_t)r * {U}_N_STATES, sizeof(double) * {U}_N_STATES);
        {P}_run(steps, ap, NULL, NULL, NULL, u_min, u_max, xs, us, x, u_out + (size_t)r * steps * {U}_N_INPUTS, ev);
        ev[5] = drop_ca;
        ev[6] = drop_sc;
    }}
    return {U}_OK;
}}
"""

_CLASSIC = """\
    for (p = 0; p < {U}_N; ++p) {{
        for (i = 0; i < {U}_N_INPUTS; ++i) {{
            s[i] = {P}_decay * s[i] - {P}_signed_gain(s[i]);
            v[p * {U}_N_INPUTS + i] = s[i];
        }}
    }}
"""

_CHATTERING_FREE = """\
    for (p = 0; p < {U}_N; ++p) {{
        if (outside) {{ /* once inside the band the law never leaves it (Theorem 1) */
            double widest = 0.0;
            for (i = 0; i < {U}_N_INPUTS; ++i) {{
                if (fabs(s[i]) > widest) widest = fabs(s[i]);
            }}
            outside = widest > {P}_eta;
        }}
        for (i = 0; i < {U}_N_INPUTS; ++i) {{
            s[i] = outside ? {P}_decay * s[i] - {P}_signed_gain(s[i]) : {P}_inner * fabs(s[i]) * s[i];
            v[p * {U}_N_INPUTS + i] = s[i];
        }}
    }}
"""

_SOURCE = """\
/* Generated by cpsmc; see {P}.h. */
#include "{P}.h"

#include <math.h>
#include <string.h>

#define {U}_VALUES ({U}_N * {U}_N_INPUTS + {U}_N_STATES)

{constants}
/* eps T sgn(v), with the sign of a zero kept and NaN passed on */
static double {P}_signed_gain(double v)
{{
    return v > 0.0 ? {P}_gain : (v < 0.0 ? -{P}_gain : 0.0 * v);
}}

/* v = [S_r(k+1); x(k)]: the reference recursion (15) from s(k) = C x(k), then x(k) */
void {P}_values(const double *x, double *v)
{{
    double s[{U}_N_INPUTS];
    int i, j, p;
    int outside = 1;
    (void)outside;
    for (i = 0; i < {U}_N_INPUTS; ++i) {{
        double sum = 0.0;
        for (j = 0; j < {U}_N_STATES; ++j) sum += {P}_C[i][j] * x[j];
        s[i] = sum;
    }}
{recursion}    for (j = 0; j < {U}_N_STATES; ++j) v[{U}_N * {U}_N_INPUTS + j] = x[j];
}}

void {P}_sequence(const double *x, double *U)
{{
    double v[{U}_VALUES];
    {P}_values(x, v);
    /* U = G v, unrolled: each sum adds its terms left to right, in the order of a
     * row-wise loop, and the M m independent sums overlap in the pipeline */
{product}
}}

/* Entry e of the sequence whose values are v: the same sums as {P}_sequence, bit for bit,
 * for one row block (the simulated loops compute only the entry they apply). */
static void {P}_entry(const double *v, int e, double *u)
{{
    switch (e) {{
{entries}
    default: break;
    }}
}}

void {P}_actuator_init({P}_actuator *actuator)
{{
    actuator->stamp = -1;
    memset(actuator->U, 0, sizeof actuator->U);
}}

int {P}_actuator_receive({P}_actuator *actuator, int64_t stamp, const double *U)
{{
    if (stamp <= actuator->stamp) return 0;
    actuator->stamp = stamp;
    memcpy(actuator->U, U, sizeof actuator->U);
    return 1;
}}

int {P}_actuator_output(const {P}_actuator *actuator, int64_t k, double *u)
{{
    int64_t age, entry;
    int i;
    /* compared before subtracting: k - stamp cannot overflow once 0 <= stamp <= k */
    if (actuator->stamp < 0 || k < actuator->stamp) {{
        for (i = 0; i < {U}_N_INPUTS; ++i) u[i] = 0.0;
        return actuator->stamp < 0 ? {U}_NO_SEQUENCE : {U}_FUTURE;
    }}
    age = k - actuator->stamp;
    (void)age; /* unused when the compensation holds entry 0 */
    entry = {entry};
    for (i = 0; i < {U}_N_INPUTS; ++i) u[i] = actuator->U[entry * {U}_N_INPUTS + i];
    return ({hold_last}) ? {U}_HOLD_LAST : {U}_ENTRY;
}}

/* The arguments every batch checks before it writes anything. */
static int {P}_check_batch(int runs, int steps, const double *u_min, const double *u_max, const double *xs,
                           const double *us)
{{
    size_t i;
    if (steps < 1 || runs < 1) return {U}_BAD_STEPS;
    for (i = 0; i < {U}_N_INPUTS; ++i) {{
        if ((u_min && isnan(u_min[i])) || (u_max && isnan(u_max[i]))) return {U}_BAD_LIMITS;
        if (u_min && u_max && u_min[i] > u_max[i]) return {U}_BAD_LIMITS;
    }}
    if ((xs == NULL) != (us == NULL)) return {U}_BAD_STEADY_STATE;
    for (i = 0; xs && i < (size_t)steps * {U}_N_STATES; ++i)
        if (!isfinite(xs[i])) return {U}_BAD_STEADY_STATE;
    for (i = 0; us && i < (size_t)steps * {U}_N_INPUTS; ++i)
        if (!isfinite(us[i])) return {U}_BAD_STEADY_STATE;
    return {U}_OK;
}}

static int {P}_check_trace(const int32_t *d32, const int *d, int steps)
{{
    int k;
    for (k = 0; k < steps; ++k) {{
        long now = d32 ? (long)d32[k] : (long)d[k];
        long before = k ? (d32 ? (long)d32[k - 1] : (long)d[k - 1]) : -1;
        if (now < 0) return {U}_TRACE_NEGATIVE;
        if (now > k) return {U}_TRACE_BEFORE_START;
        if (k && now > before + 1) return {U}_TRACE_JUMP;
    }}
    return {U}_OK;
}}

/* One closed loop; x (steps + 1) x n holds x0 in its first row. */
static void {P}_run(int steps, const int64_t *d64, const int32_t *d32, const int *d, const double *w, const double *u_min,
                    const double *u_max, const double *xs, const double *us, double *x, double *u,
                    int64_t *events)
{{
    int64_t held = -1;               /* the logic ZOH's stamp */
    double v[{U}_VALUES];            /* the values of the held sequence: its entries on demand */
    const double *held_us = NULL;    /* u_s of the held sequence's reference (NULL: the origin) */
    int k, i, j;
    events[0] = events[1] = events[2] = events[4] = 0;
    events[3] = -1;
    for (k = 0; k < steps; ++k) {{
        int64_t stamp = k - (d64 ? d64[k] : (int64_t)(d32 ? d32[k] : d[k]));
        double *uk = u + (size_t)k * {U}_N_INPUTS;
        const double *xk = x + (size_t)k * {U}_N_STATES;
        double *next = x + (size_t)(k + 1) * {U}_N_STATES;
        int finite = 1;
        if (stamp > held) {{ /* a newer sequence: the actuator's logic ZOH takes it */
            const double *xj = x + (size_t)stamp * {U}_N_STATES;
            if (xs) {{ /* about the steady state of the reference in force at the stamp */
                double dx[{U}_N_STATES];
                for (i = 0; i < {U}_N_STATES; ++i) dx[i] = xj[i] - xs[(size_t)stamp * {U}_N_STATES + i];
                {P}_values(dx, v);
                held_us = us + (size_t)stamp * {U}_N_INPUTS;
            }} else {{
                {P}_values(xj, v);
            }}
            held = stamp;
            events[2] += 1;
        }}
        if (held < 0) {{
            for (i = 0; i < {U}_N_INPUTS; ++i) uk[i] = 0.0;
            events[1] += 1;
        }} else {{
            int64_t age = k - held;
            (void)age;
            {P}_entry(v, (int)({entry}), uk);
            if (held_us)
                for (i = 0; i < {U}_N_INPUTS; ++i) uk[i] += held_us[i];
            events[0] += {hold_last};
        }}
        if (u_min || u_max) {{ /* a NULL side is unbounded */
            int clipped = 0;
            for (i = 0; i < {U}_N_INPUTS; ++i) {{
                double planned = uk[i];
                double lo = u_min ? u_min[i] : -INFINITY, hi = u_max ? u_max[i] : INFINITY;
                double saturated = planned < lo ? lo : (planned > hi ? hi : planned);
                double scale = fabs(planned) > 1.0 ? fabs(planned) : 1.0;
                clipped |= fabs(saturated - planned) > 1e-9 * scale;
                uk[i] = saturated;
            }}
            events[4] += clipped;
        }}
        for (i = 0; i < {U}_N_STATES; ++i) {{
            double sum = 0.0;
            for (j = 0; j < {U}_N_STATES; ++j) sum += {P}_A[i][j] * xk[j];
            for (j = 0; j < {U}_N_INPUTS; ++j) sum += {P}_B[i][j] * uk[j];
            if (w) sum += w[(size_t)k * {U}_N_STATES + i];
            next[i] = sum;
            finite &= isfinite(sum) != 0;
        }}
        if (!finite) {{ /* diverged: NaN from here on, as the Python engines */
            size_t r;
            for (r = (size_t)(k + 1) * {U}_N_STATES; r < (size_t)(steps + 1) * {U}_N_STATES; ++r) x[r] = NAN;
            for (r = (size_t)(k + 1) * {U}_N_INPUTS; r < (size_t)steps * {U}_N_INPUTS; ++r) u[r] = NAN;
            events[3] = k + 1;
            return;
        }}
    }}
}}

int {P}_simulate(const double *x0, const int *delays, int steps, double *x_out, double *u_out)
{{
    int64_t events[5];
    int code;
    if (steps < 1) return {U}_BAD_STEPS;
    code = {P}_check_trace(NULL, delays, steps);
    if (code != {U}_OK) return code;
    memcpy(x_out, x0, sizeof(double) * {U}_N_STATES);
    {P}_run(steps, NULL, NULL, delays, NULL, NULL, NULL, NULL, NULL, x_out, u_out, events);
    return {U}_OK;
}}

int {P}_batch(int runs, int steps, const double *x0, const int32_t *delays, const double *w,
              const double *u_min, const double *u_max, double *x_out, double *u_out, int64_t *events)
{{
    return {P}_batch_about(runs, steps, x0, delays, w, u_min, u_max, NULL, NULL, x_out, u_out, events);
}}

int {P}_batch_about(int runs, int steps, const double *x0, const int32_t *delays, const double *w,
                    const double *u_min, const double *u_max, const double *xs, const double *us,
                    double *x_out, double *u_out, int64_t *events)
{{
    int r, code = {P}_check_batch(runs, steps, u_min, u_max, xs, us);
    if (code != {U}_OK) return code;
    for (r = 0; r < runs; ++r) {{
        code = {P}_check_trace(delays + (size_t)r * steps, NULL, steps);
        if (code != {U}_OK) return code;
    }}
    for (r = 0; r < runs; ++r) {{
        double *x = x_out + (size_t)r * (steps + 1) * {U}_N_STATES;
        memcpy(x, x0 + (size_t)r * {U}_N_STATES, sizeof(double) * {U}_N_STATES);
        {P}_run(steps, NULL, delays + (size_t)r * steps, NULL, w ? w + (size_t)r * steps * {U}_N_STATES : NULL,
                u_min, u_max, xs, us, x, u_out + (size_t)r * steps * {U}_N_INPUTS, events + (size_t)r * 5);
    }}
    return {U}_OK;
}}
{reference_source}"""
