
int ${P}_qp_step_ref(const double *x, const double *r, const double *u_prev, double *U, int *iterations)
{
    return ${P}_qp_solve(x, r, u_prev, U, iterations);
}
