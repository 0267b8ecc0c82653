/* --- estimator ekf-load: the 5-state EKF with the load torque; the belief is its 4-state marginal
   (ekf_load_init, ekf_load_step) --- */

/* The belief the controllers see: the 4-state marginal (publish4). */
static void publish4(const pmsm_real *x, const pmsm_real *P, int n, pmsm_real xh[4], pmsm_real Ph[16])
{
    int i, j;
    for (i = 0; i < 4; i++) {
        xh[i] = x[i];
        for (j = 0; j < 4; j++) Ph[i * 4 + j] = P[i * n + j];
    }
}

static void est_init(pmsm_state *s, const pmsm_real x0[4], const pmsm_real P0[16])
{
    load_prior(x0, P0, s->x5, s->P5);
    publish4(s->x5, s->P5, 5, s->xh, s->Ph);
}

static void est_first(pmsm_state *s, const pmsm_real y[2])
{
    (void)s;
    (void)y;
}

static pmsm_real est_update(pmsm_state *s, const pmsm_real u[2], const pmsm_real y[2])
{
    pmsm_real nis;
    ekf_load_predict(s->x5, s->P5, u);
    nis = ekf_update(5, s->x5, s->P5, y);
    publish4(s->x5, s->P5, 5, s->xh, s->Ph);
    return nis;
}

pmsm_real pmsm_load_estimate(const pmsm_state *s, pmsm_real *variance)
{
    if (variance) *variance = s->P5[4 * 5 + 4];
    return s->x5[4];
}
