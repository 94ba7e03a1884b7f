    for (p = 0; p < ${U}_N; ++p) {
        for (i = 0; i < ${U}_N_INPUTS; ++i) {
            s[i] = ${P}_decay * s[i] - ${P}_signed_gain(s[i]);
            v[p * ${U}_N_INPUTS + i] = s[i];
        }
    }
