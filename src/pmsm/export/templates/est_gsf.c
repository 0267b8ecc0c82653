/* --- estimator gsf: the Gaussian sum over the 4-state EKF (gsf_init, gsf_step) --- */

static void est_init(pmsm_state *s, const pmsm_real x0[4], const pmsm_real P0[16])
{
    gsf_init(s, x0, P0);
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
