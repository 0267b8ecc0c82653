/* --- the public functions: the engine's time convention (pmsm.loop.engine) --- */

void pmsm_init(pmsm_state *s, const pmsm_real x0[4], const pmsm_real P0[16])
{
    est_init(s, x0, P0);
    ctrl_init(s);
    s->u[0] = s->u[1] = K(0.0);
    s->nis = K(0.0);
    s->k = 0;
}

pmsm_real pmsm_observe(pmsm_state *s, const pmsm_real y[2])
{
    pmsm_real nis = K(0.0);
    if (s->k == 0)
        est_first(s, y);
    else
        nis = est_update(s, s->u, y);
    s->nis = nis;
    if (s->k != (unsigned long)-1) s->k += 1; /* saturates: k = 0 stays the first sample only */
    return nis;
}

void pmsm_command(pmsm_state *s, pmsm_real omega_ref, pmsm_real u[2])
{
    ctrl_command(s, omega_ref, s->u);
    limit_u(&s->u[0], &s->u[1]); /* the engine limits every controller output (pmsm.truth.inverter.saturate) */
    u[0] = s->u[0];
    u[1] = s->u[1];
}

void pmsm_step(pmsm_state *s, const pmsm_real y[2], pmsm_real omega_ref, pmsm_real u[2])
{
    pmsm_observe(s, y);
    pmsm_command(s, omega_ref, u);
}

void pmsm_belief(const pmsm_state *s, pmsm_real xh[4], pmsm_real Ph[16])
{
    int i;
    for (i = 0; i < 4; i++) xh[i] = s->xh[i];
    if (Ph)
        for (i = 0; i < 16; i++) Ph[i] = s->Ph[i];
}
