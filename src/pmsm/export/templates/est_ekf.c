/* --- estimator ekf: the 4-state EKF, its mean and covariance are the belief (ekf_init, ekf_step) --- */

static void est_init(pmsm_state *s, const pmsm_real x0[4], const pmsm_real P0[16])
{
    int i;
    for (i = 0; i < 4; i++) s->xh[i] = x0[i];
    for (i = 0; i < 16; i++) s->Ph[i] = P0[i];
    s->xh[3] = wrap_angle(s->xh[3]);
}

static void est_first(pmsm_state *s, const pmsm_real y[2])
{
    (void)s;
    (void)y;
}

static pmsm_real est_update(pmsm_state *s, const pmsm_real u[2], const pmsm_real y[2])
{
    ekf_predict(s->xh, s->Ph, u);
    return ekf_update(4, s->xh, s->Ph, y);
}
