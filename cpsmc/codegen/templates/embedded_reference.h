
/* ${P}_qp_step about the steady state of the reference r (${p} values of y_r = C_r x): the
 * cost is centred on the closed form about it; every bound stays in absolute units. */
int ${P}_qp_step_ref(const double *x, const double *r, const double *u_prev, double *U, int *iterations);
