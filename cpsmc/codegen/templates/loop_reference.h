
#define ${U}_N_REFERENCE ${p}

/* The steady state of a reference r (p = ${U}_N_REFERENCE values of y_r = C_r x):
 * [A - I, B; C_r, 0] [xs; us] = [0; r] in the least-squares sense, xs n, us m. */
void ${P}_steady_state(const double *r, double *xs, double *us);

/* ${P}_sequence about the steady state of r: U = us + the law's sequence on x - xs. */
void ${P}_sequence_ref(const double *x, const double *r, double *U);
