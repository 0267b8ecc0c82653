/* --- estimator ekf-imm: the IMM of a slow and a fast load mode; the belief is the mixture's 4-state
   marginal (imm_init, imm_step) --- */

static void est_init(pmsm_state *s, const pmsm_real x0[4], const pmsm_real P0[16])
{
    imm_init(s, x0, P0);
    publish4(s->x5, s->P5, 5, s->xh, s->Ph);
}

static void est_first(pmsm_state *s, const pmsm_real y[2])
{
    (void)s;
    (void)y;
}

static pmsm_real est_update(pmsm_state *s, const pmsm_real u[2], const pmsm_real y[2])
{
    pmsm_real nis = imm_step(s, u, y);
    publish4(s->x5, s->P5, 5, s->xh, s->Ph);
    return nis;
}
