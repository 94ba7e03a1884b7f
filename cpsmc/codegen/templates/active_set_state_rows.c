    for (j = 0; j < ${count}; ++j) { /* bounds on the prediction: affine in x */
        double dl = 0.0, du = 0.0;
        for (i = 0; i < ${n}; ++i) {
            dl += ${P}_qp_LX[j][i] * x[i];
            du += ${P}_qp_UX[j][i] * x[i];
        }
        if (lo[${first} + j] > -INFINITE) lo[${first} + j] += dl;
        if (hi[${first} + j] < INFINITE) hi[${first} + j] += du;
    }
