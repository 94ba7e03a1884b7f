    for (p = 0; p < ${U}_N; ++p) {
        if (outside) { /* once inside the band the law never leaves it (Theorem 1) */
            double widest = 0.0;
            for (i = 0; i < ${U}_N_INPUTS; ++i) {
                if (fabs(s[i]) > widest) widest = fabs(s[i]);
            }
            outside = widest > ${P}_eta;
        }
        for (i = 0; i < ${U}_N_INPUTS; ++i) {
            s[i] = outside ? ${P}_decay * s[i] - ${P}_signed_gain(s[i]) : ${P}_inner * fabs(s[i]) * s[i];
            v[p * ${U}_N_INPUTS + i] = s[i];
        }
    }
