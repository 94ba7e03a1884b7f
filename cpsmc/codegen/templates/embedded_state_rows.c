    for (j = 0; j < ${count}; ++j) { /* bounds on the prediction: affine in x */
        int row = j;
        double dl = 0.0, du = 0.0;
        for (i = 0; i < ${n}; ++i) {
            dl += ${P}_qp_LX[row][i] * x[i];
            du += ${P}_qp_UX[row][i] * x[i];
        }
        if (l[${first} + row] > -OSQP_INFTY) l[${first} + row] += dl;
        if (u[${first} + row] < OSQP_INFTY) u[${first} + row] += du;
    }
