
void ${P}_steady_state(const double *r, double *xs, double *us)
{
    int i, j;
    for (i = 0; i < ${U}_N_STATES; ++i) {
        double sum = 0.0;
        for (j = 0; j < ${U}_N_REFERENCE; ++j) sum += ${P}_Sx[i][j] * r[j];
        xs[i] = sum;
    }
    for (i = 0; i < ${U}_N_INPUTS; ++i) {
        double sum = 0.0;
        for (j = 0; j < ${U}_N_REFERENCE; ++j) sum += ${P}_Su[i][j] * r[j];
        us[i] = sum;
    }
}

void ${P}_sequence_ref(const double *x, const double *r, double *U)
{
    double xs[${U}_N_STATES], us[${U}_N_INPUTS], dx[${U}_N_STATES];
    int i, j;
    ${P}_steady_state(r, xs, us);
    for (i = 0; i < ${U}_N_STATES; ++i) dx[i] = x[i] - xs[i];
    ${P}_sequence(dx, U);
    for (j = 0; j < ${U}_M; ++j)
        for (i = 0; i < ${U}_N_INPUTS; ++i) U[j * ${U}_N_INPUTS + i] += us[i];
}
