/* --- estimator ekf-load: the 5-state EKF with the load torque; the belief is its 4-state marginal
   (ekf_load_init, ekf_load_step) --- */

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
