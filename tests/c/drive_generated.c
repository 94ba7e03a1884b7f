/* Drives every public function of the generated code (ctl.h, ctl_qp.h) with random and
 * extreme inputs, under -fsanitize=address,undefined (tests/test_codegen_sanitized.py).
 * Prints one line per broken promise and exits 1 if there was any. */
#include "ctl.h"
#include "ctl_qp.h"
#include "run_states.h" /* RUN_STEPS states x(k) and inputs u(k) of a run of the scenario */

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

static uint64_t rng_state = 88172645463325252ULL;
static int failures = 0;

static uint64_t next(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 7;
    rng_state ^= rng_state << 17;
    return rng_state;
}

static double uniform(double lo, double hi) { return lo + (hi - lo) * (double)(next() >> 11) / 9007199254740992.0; }

static double extreme(void)
{
    static const double values[] = {0.0, -0.0, 5e-324, -5e-324, DBL_MIN, 1e-300, 1e300, -1e300,
                                    DBL_MAX, -DBL_MAX, INFINITY, -INFINITY, NAN, 1.0, -1.0};
    if (next() % 3 == 0) return uniform(-10.0, 10.0);
    return values[next() % (sizeof values / sizeof values[0])];
}

static int64_t extreme_int(void)
{
    static const int64_t values[] = {INT64_MIN, INT64_MIN + 1, -2, -1, 0, 1, 2, CTL_M - 1, CTL_M, CTL_M + 1,
                                     INT64_MAX - 1, INT64_MAX};
    if (next() % 3 == 0) return (int64_t)(next() % 1000) - 500;
    return values[next() % (sizeof values / sizeof values[0])];
}

#define FAIL(...) do { printf(__VA_ARGS__); printf("\n"); ++failures; } while (0)

static void sequences(void)
{
    double x[CTL_N_STATES], U[CTL_M * CTL_N_INPUTS], v[CTL_N * CTL_N_INPUTS + CTL_N_STATES];
    int trial, i;
    for (trial = 0; trial < 3000; ++trial) {
        for (i = 0; i < CTL_N_STATES; ++i) x[i] = trial < 1000 ? uniform(-5.0, 5.0) : extreme();
        ctl_sequence(x, U);
        ctl_values(x, v);
        if (trial < 1000)
            for (i = 0; i < CTL_M * CTL_N_INPUTS; ++i)
                if (!isfinite(U[i])) FAIL("sequence: finite x gave U[%d] = %g", i, U[i]);
    }
}

static void actuator(void)
{
    ctl_actuator actuator;
    double U[CTL_M * CTL_N_INPUTS], u[CTL_N_INPUTS];
    int trial, i;
    ctl_actuator_init(&actuator);
    for (trial = 0; trial < 20000; ++trial) {
        int64_t stamp = extreme_int(), k = extreme_int(), held;
        int code;
        for (i = 0; i < CTL_M * CTL_N_INPUTS; ++i) U[i] = uniform(-1.0, 1.0);
        if (next() % 2) ctl_actuator_receive(&actuator, stamp, U);
        if (next() % 50 == 0) ctl_actuator_init(&actuator);
        held = actuator.stamp;
        code = ctl_actuator_output(&actuator, k, u);
        if (held < 0 && code != CTL_NO_SEQUENCE) FAIL("actuator: no sequence but code %d", code);
        if (held >= 0 && k < held && code != CTL_FUTURE) FAIL("actuator: k < stamp but code %d", code);
        if (held >= 0 && k >= held && code != CTL_ENTRY && code != CTL_HOLD_LAST)
            FAIL("actuator: k >= stamp but code %d", code);
    }
}

static void loops(void)
{
    enum { STEPS = 40, RUNS = 3 };
    int delays[STEPS];
    int32_t batch_delays[RUNS * STEPS];
    double x0[RUNS * CTL_N_STATES], x[RUNS * (STEPS + 1) * CTL_N_STATES], u[RUNS * STEPS * CTL_N_INPUTS];
    double lo[CTL_N_INPUTS], hi[CTL_N_INPUTS], xs[STEPS * CTL_N_STATES], us[STEPS * CTL_N_INPUTS];
    int64_t events[RUNS * 5];
    int trial, k, i, code;
    for (trial = 0; trial < 300; ++trial) {
        int d = 0;
        for (k = 0; k < STEPS; ++k) { /* an admissible trace: d <= k, grows by at most one */
            d = k == 0 ? 0 : (int)(next() % (unsigned)(d + 2));
            if (d > k) d = k;
            delays[k] = d;
        }
        if (trial % 10 == 1) delays[next() % STEPS] = -3;
        if (trial % 10 == 2) delays[STEPS - 1] = STEPS + 5;
        for (i = 0; i < CTL_N_STATES; ++i) x0[i] = trial % 4 == 3 ? extreme() : uniform(-2.0, 2.0);
        code = ctl_simulate(x0, delays, STEPS, x, u);
        if (code < CTL_OK || code > CTL_BAD_STEADY_STATE) FAIL("simulate: undocumented code %d", code);
        if (code == CTL_OK && trial % 10 == 1) FAIL("simulate: a negative delay was accepted");
        for (i = 0; i < RUNS * STEPS; ++i) batch_delays[i] = delays[i % STEPS] < 0 ? 0 : delays[i % STEPS];
        for (i = 0; i < RUNS * STEPS; ++i)
            if (batch_delays[i] > i % STEPS) batch_delays[i] = i % STEPS;
        for (i = 0; i < RUNS * STEPS; ++i)
            if (i % STEPS && batch_delays[i] > batch_delays[i - 1] + 1) batch_delays[i] = batch_delays[i - 1] + 1;
        for (i = 0; i < RUNS * CTL_N_STATES; ++i) x0[i] = uniform(-2.0, 2.0);
        for (i = 0; i < CTL_N_INPUTS; ++i) {
            lo[i] = -uniform(0.0, 5.0);
            hi[i] = uniform(0.0, 5.0);
        }
        switch (trial % 5) {
        case 0: /* only u_min: it must still saturate from below */
            code = ctl_batch(RUNS, STEPS, x0, batch_delays, NULL, lo, NULL, x, u, events);
            for (i = 0; code == CTL_OK && i < RUNS * STEPS * CTL_N_INPUTS; ++i)
                if (isfinite(u[i]) && u[i] < lo[i % CTL_N_INPUTS]) FAIL("batch: u = %g below u_min", u[i]);
            break;
        case 1: /* only u_max */
            code = ctl_batch(RUNS, STEPS, x0, batch_delays, NULL, NULL, hi, x, u, events);
            for (i = 0; code == CTL_OK && i < RUNS * STEPS * CTL_N_INPUTS; ++i)
                if (isfinite(u[i]) && u[i] > hi[i % CTL_N_INPUTS]) FAIL("batch: u = %g above u_max", u[i]);
            break;
        case 2: /* u_min > u_max: refused */
            code = ctl_batch(RUNS, STEPS, x0, batch_delays, NULL, hi, lo, x, u, events);
            if (code != CTL_BAD_LIMITS && CTL_N_INPUTS > 0) FAIL("batch: u_min > u_max gave code %d", code);
            break;
        case 3: /* a NaN limit: refused */
            lo[0] = NAN;
            code = ctl_batch(RUNS, STEPS, x0, batch_delays, NULL, lo, hi, x, u, events);
            if (code != CTL_BAD_LIMITS) FAIL("batch: a NaN limit gave code %d", code);
            break;
        default:
            code = ctl_batch(RUNS, STEPS, x0, batch_delays, NULL, NULL, NULL, x, u, events);
            if (code != CTL_OK) FAIL("batch: an admissible trace gave code %d", code);
        }
        if (ctl_batch(0, STEPS, x0, batch_delays, NULL, NULL, NULL, x, u, events) != CTL_BAD_STEPS)
            FAIL("batch: runs = 0 accepted");
        for (i = 0; i < STEPS * CTL_N_STATES; ++i) xs[i] = uniform(-1.0, 1.0);
        for (i = 0; i < STEPS * CTL_N_INPUTS; ++i) us[i] = uniform(-1.0, 1.0);
        if (ctl_batch_about(RUNS, STEPS, x0, batch_delays, NULL, NULL, NULL, xs, NULL, x, u, events) !=
            CTL_BAD_STEADY_STATE)
            FAIL("batch_about: xs without us accepted");
        if (ctl_batch_about(RUNS, STEPS, x0, batch_delays, NULL, NULL, NULL, NULL, us, x, u, events) !=
            CTL_BAD_STEADY_STATE)
            FAIL("batch_about: us without xs accepted");
        xs[next() % (STEPS * CTL_N_STATES)] = trial % 2 ? NAN : INFINITY;
        if (ctl_batch_about(RUNS, STEPS, x0, batch_delays, NULL, NULL, NULL, xs, us, x, u, events) !=
            CTL_BAD_STEADY_STATE)
            FAIL("batch_about: a non-finite steady state accepted");
    }
}

static int solve(const double *x, const double *u_prev, double *U)
{
    int iterations, code, i, finite = 1;
    code = ctl_qp_step(x, u_prev, U, &iterations);
    if (code != CTL_QP_NOT_FINITE && code != CTL_QP_OUT_OF_RANGE && (code < 1 || code > 11))
        FAIL("qp: undocumented status %d", code);
    for (i = 0; i < CTL_M * CTL_N_INPUTS; ++i) finite &= isfinite(U[i]) != 0;
    if ((code == 1 || code == 2) && !finite) FAIL("qp: status %d with a non-finite U", code);
    for (i = 0; code != 1 && code != 2 && i < CTL_M * CTL_N_INPUTS; ++i)
        if (!isnan(U[i])) FAIL("qp: status %d wrote U[%d] = %g", code, i, U[i]);
    return code;
}

/* Bit for bit: a restored solver (rho included) repeats itself exactly. */
static int same(const double *a, const double *b) { return memcmp(a, b, sizeof(double) * CTL_M * CTL_N_INPUTS) == 0; }

static void qp(void)
{
    double x0[CTL_N_STATES], x1[CTL_N_STATES], bad[CTL_N_STATES], up[CTL_N_INPUTS], bad_up[CTL_N_INPUTS];
    double a[CTL_M * CTL_N_INPUTS], b[CTL_M * CTL_N_INPUTS];
    double fresh[RUN_STEPS][CTL_M * CTL_N_INPUTS];
    int fresh_code[RUN_STEPS];
    int trial, i, k, code;
    for (k = 1; k < RUN_STEPS; ++k) { /* each run state from a fresh solver */
        ctl_qp_reset();
        fresh_code[k] = solve(RUN_X[k], RUN_U[k - 1], fresh[k]);
    }
    for (trial = 0; trial < 200; ++trial) {
        k = 1 + (int)(next() % (RUN_STEPS - 2)); /* consecutive states of a real run */
        for (i = 0; i < CTL_N_STATES; ++i) {
            x0[i] = RUN_X[k][i];
            x1[i] = RUN_X[k + 1][i];
            bad[i] = extreme();
        }
        for (i = 0; i < CTL_N_INPUTS; ++i) {
            up[i] = RUN_U[k - 1][i];
            bad_up[i] = trial % 3 == 0 ? extreme() : up[i];
        }
        if (trial % 2) bad[next() % CTL_N_STATES] = NAN;
        if (trial % 4 == 2) bad[next() % CTL_N_STATES] = next() % 2 ? DBL_MAX : -DBL_MAX;
        ctl_qp_reset();
        solve(x0, up, a);
        code = solve(bad, bad_up, b);
        if (code == CTL_QP_NOT_FINITE || code == CTL_QP_OUT_OF_RANGE) {
            /* refused: the next step is the one it would have been without it */
            int after = solve(x1, up, b), alone;
            ctl_qp_reset();
            solve(x0, up, a);
            alone = solve(x1, up, a);
            if (after != alone || !same(a, b)) FAIL("qp: a refused step (code %d) changed the next one", code);
        } else if (code != 1 && code != 2) { /* failed: the next step is that of a fresh solver */
            int after = solve(x1, up, b), alone;
            ctl_qp_reset();
            alone = solve(x1, up, a);
            if (after != alone || !same(a, b)) FAIL("qp: a failed step (status %d) changed the next one", code);
        }
        for (i = 0; i < CTL_N_STATES; ++i)
            if (bad[i] == DBL_MAX || bad[i] == -DBL_MAX) {
                if (code != CTL_QP_OUT_OF_RANGE && code != CTL_QP_NOT_FINITE)
                    FAIL("qp: x = +-DBL_MAX gave status %d, not CTL_QP_OUT_OF_RANGE", code);
                break;
            }
        /* whatever happened, a reset gives back the fresh solver exactly */
        ctl_qp_reset();
        code = solve(x1, RUN_U[k], b);
        if (code != fresh_code[k + 1] || !same(b, fresh[k + 1])) FAIL("qp: after a reset, a step differs from a fresh one");
    }
}

int main(void)
{
    sequences();
    actuator();
    loops();
    qp();
    printf("%d failures\n", failures);
    return failures ? 1 : 0;
}
