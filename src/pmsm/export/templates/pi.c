/* --- controller pi: the cascaded PI of docs/model.md, 'The PI cascade', on the belief (pmsm.controllers.pi.pi_law_sc); the
   integral gains act on the running sums S (omega, d, q) --- */

static void ctrl_init(pmsm_state *s)
{
    s->S[0] = s->S[1] = s->S[2] = K(0.0);
}

static void ctrl_command(pmsm_state *s, pmsm_real omega_ref, pmsm_real u[2])
{
    const pmsm_real c = PMSM_COS(s->xh[3]), sn = PMSM_SIN(s->xh[3]);
    const pmsm_real omega = s->xh[2];
    pmsm_real i_d = c * s->xh[0] + sn * s->xh[1];
    pmsm_real i_q = -sn * s->xh[0] + c * s->xh[1];
    pmsm_real eps = omega_ref - omega, i_q_ref, eps_d, eps_q, u_d, u_q;
    s->S[0] += eps;
    i_q_ref = PI_P_SPEED * eps + PI_I_SPEED * s->S[0];
    eps_d = -i_d;
    s->S[1] += eps_d;
    u_d = PI_P_CURRENT * eps_d + PI_I_CURRENT * s->S[1];
    eps_q = i_q_ref - i_q;
    s->S[2] += eps_q;
    u_q = PI_P_CURRENT * eps_q + PI_I_CURRENT * s->S[2];
    u_d -= omega * CO_LQ * i_q_ref;
    u_q += omega * CO_PSI_PM;
    u[0] = c * u_d - sn * u_q;
    u[1] = sn * u_d + c * u_q;
    limit_u(&u[0], &u[1]);
}
