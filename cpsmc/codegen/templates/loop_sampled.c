
/* xoshiro256** 1.0 (Blackman and Vigna, 2018), its state filled by splitmix64 */
typedef struct {
    uint64_t s[4];
} ${P}_rng;

static uint64_t ${P}_rotl(uint64_t v, int k)
{
    return (v << k) | (v >> (64 - k));
}

static void ${P}_rng_seed(${P}_rng *g, uint64_t seed)
{
    int i;
    for (i = 0; i < 4; ++i) {
        uint64_t z = (seed += UINT64_C(0x9E3779B97F4A7C15));
        z = (z ^ (z >> 30)) * UINT64_C(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)) * UINT64_C(0x94D049BB133111EB);
        g->s[i] = z ^ (z >> 31);
    }
}

static double ${P}_uniform(${P}_rng *g)
{
    uint64_t *s = g->s;
    uint64_t result = ${P}_rotl(s[1] * 5, 7) * 9, t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = ${P}_rotl(s[3], 45);
    return (double)(result >> 11) * 0x1.0p-53;
}

int ${P}_batch_sampled(int runs, int steps, const double *x0, const uint64_t *seeds, const double *u_min,
                      const double *u_max, const double *xs, const double *us, double *x_out, double *u_out,
                      int64_t *lumped, int64_t *applied, int64_t *tau_ca, int64_t *tau_sc, int64_t *events)
{
    int r, k, j, code = ${P}_check_batch(runs, steps, u_min, u_max, xs, us);
    if (code != ${U}_OK) return code;
    for (r = 0; r < runs; ++r) {
        ${P}_rng g;
        size_t row = (size_t)r * (size_t)steps;
        int64_t *ca = tau_ca + row, *sc = tau_sc + row, *lu = lumped + row, *ap = applied + row;
        int64_t *ev = events + (size_t)r * 7;
        int64_t drop_ca = 0, drop_sc = 0;
        double *x = x_out + (size_t)r * (size_t)(steps + 1) * ${U}_N_STATES;
        ${P}_rng_seed(&g, seeds[r]);
        ca[0] = 0;
        sc[0] = 0;
        for (k = 1; k < steps; ++k) { /* C-A first, then S-C, as DelayChain.sample */
            double draw = ${P}_uniform(&g);
            int next = 0;
            for (j = 0; j < ${U}_STATES_CA; ++j) next += ${P}_cum_ca[ca[k - 1]][j] <= draw;
            ca[k] = next;
        }
        for (k = 1; k < steps; ++k) {
            double draw = ${P}_uniform(&g);
            int next = 0;
            for (j = 0; j < ${U}_STATES_SC; ++j) next += ${P}_cum_sc[sc[k - 1]][j] <= draw;
            sc[k] = next;
        }
        for (k = 0; k < steps; ++k) {
            int64_t d = ca[k] + (${U}_TIMESTAMP ? sc[k - ca[k] >= 0 ? k - ca[k] : 0] : sc[k]);
            int64_t before = k ? ap[k - 1] : -1;
            lu[k] = d;
            d = d < before + 1 ? d : before + 1; /* the logic ZOH never goes back */
            ap[k] = d < k ? d : k;
            drop_ca += ca[k] > ${U}_TAU_MAX_CA;
            drop_sc += sc[k] > ${U}_TAU_MAX_SC;
        }
        memcpy(x, x0 + (size_t)r * ${U}_N_STATES, sizeof(double) * ${U}_N_STATES);
        ${P}_run(steps, ap, NULL, NULL, NULL, u_min, u_max, xs, us, x, u_out + (size_t)r * (size_t)steps * ${U}_N_INPUTS, ev);
        ev[5] = drop_ca;
        ev[6] = drop_sc;
    }
    return ${U}_OK;
}
