/* --- estimator gsf-load: the Gaussian sum over the load-aware EKF, 5 states (gsf_load_init, gsf_load_step) --- */

static void est_init(pmsm_state *s, const pmsm_real x0[4], const pmsm_real P0[16])
{
    pmsm_real x5[5], P5[25];
    load_prior(x0, P0, x5, P5);
    gsf_init(s, x5, P5);
}

static void est_first(pmsm_state *s, const pmsm_real y[2])
{
    (void)s;
    (void)y;
}

static pmsm_real est_update(pmsm_state *s, const pmsm_real u[2], const pmsm_real y[2])
{
    return gsf_step(s, u, y);
}

pmsm_real pmsm_load_estimate(const pmsm_state *s, pmsm_real *variance)
{
    pmsm_real mean = K(0.0), var = K(0.0);
    int k;
    for (k = 0; k < GSF_M; k++)
        if (s->alive[k]) mean += s->w[k] * s->X[k * GSF_N + 4];
    for (k = 0; k < GSF_M; k++)
        if (s->alive[k]) {
            pmsm_real dk = s->X[k * GSF_N + 4] - mean;
            var += s->w[k] * (s->P[(k * GSF_N + 4) * GSF_N + 4] + dk * dk);
        }
    if (variance) *variance = var;
    return mean;
}
