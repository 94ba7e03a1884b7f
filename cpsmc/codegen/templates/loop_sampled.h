
/* runs closed loops on links sampled in C: each run r draws its C-A chain, then its S-C
 * chain, from xoshiro256** seeded by splitmix64 from seeds[r] (both chains start in state
 * 0; a state's successor is the number of its cumulative probabilities <= a uniform draw
 * in [0, 1) of 53 bits). The lumped delay composes them as the scenario says, the logic
 * ZOH gives the applied delay, and the loops run as ${P}_batch_about. Writes the delays
 * (runs x steps each: lumped, applied, tau_ca, tau_sc) and events runs x 7: those of
 * ${P}_batch, then the C-A and S-C dropouts. */
int ${P}_batch_sampled(int runs, int steps, const double *x0, const uint64_t *seeds, const double *u_min,
                      const double *u_max, const double *xs, const double *us, double *x_out, double *u_out,
                      int64_t *lumped, int64_t *applied, int64_t *tau_ca, int64_t *tau_sc, int64_t *events);
