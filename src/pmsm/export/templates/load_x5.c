/* --- a filter whose posterior (or mixture of posteriors) is s->x5, s->P5 (ekf-load, ekf-imm): the belief
   it publishes and its load estimate --- */

/* The belief the controllers see: the 4-state marginal (publish4). */
static void publish4(const pmsm_real *x, const pmsm_real *P, int n, pmsm_real xh[4], pmsm_real Ph[16])
{
    int i, j;
    for (i = 0; i < 4; i++) {
        xh[i] = x[i];
        for (j = 0; j < 4; j++) Ph[i * 4 + j] = P[i * n + j];
    }
}

pmsm_real pmsm_load_estimate(const pmsm_state *s, pmsm_real *variance)
{
    if (variance) *variance = s->P5[4 * 5 + 4];
    return s->x5[4];
}
