/* --- the reduced-order EKF of docs/model.md, 'The reduced model (8)-(9)' (pmsm.estimators.reduced_ekf): state [omega, theta], the
   measured currents as inputs; the belief's currents are the last measured ones, with zero variance --- */

static void est_init(pmsm_state *s, const pmsm_real x0[4], const pmsm_real P0[16])
{
    int i;
    for (i = 0; i < 16; i++) s->Ph[i] = K(0.0);
    s->xh[0] = K(0.0); /* set from y_0 by est_first */
    s->xh[1] = K(0.0);
    s->xh[2] = x0[2];
    s->xh[3] = wrap_angle(x0[3]);
    s->Ph[2 * 4 + 2] = P0[2 * 4 + 2];
    s->Ph[2 * 4 + 3] = P0[2 * 4 + 3];
    s->Ph[3 * 4 + 2] = P0[3 * 4 + 2];
    s->Ph[3 * 4 + 3] = P0[3 * 4 + 3];
}

static void est_first(pmsm_state *s, const pmsm_real y[2])
{
    s->xh[0] = y[0];
    s->xh[1] = y[1];
}

static pmsm_real est_update(pmsm_state *s, const pmsm_real u[2], const pmsm_real y[2])
{
    const pmsm_real i_a = s->xh[0], i_b = s->xh[1];
    pmsm_real w = s->xh[2], th = s->xh[3];
    pmsm_real p00 = s->Ph[2 * 4 + 2], p01 = s->Ph[2 * 4 + 3], p11 = s->Ph[3 * 4 + 3];
    pmsm_real sn = PMSM_SIN(th), cs = PMSM_COS(th);
    pmsm_real z0, z1, r0, r1, C00, C01, C10, C11, PC00, PC01, PC10, PC11, S00, S01, S11, Si[4], nis;
    pmsm_real K00, K01, K10, K11, M00, M01, M10, M11, T00, T01, T10, T11, KR00, KR01, KR10, KR11;
    pmsm_real A00, A01, A10, g0, g1, GRG, AP00, AP01, w_next, th_next;
    /* update [omega_t, theta_t] with the back-EMF z = y_{t+1} - a y_t - c u_t (_update_sc) */
    z0 = y[0] - CO_A * i_a - CO_C * u[0];
    z1 = y[1] - CO_A * i_b - CO_C * u[1];
    r0 = z0 - CO_B * w * sn;
    r1 = z1 + CO_B * w * cs;
    C00 = CO_B * sn;
    C01 = CO_B * w * cs;
    C10 = -CO_B * cs;
    C11 = CO_B * w * sn;
    PC00 = p00 * C00 + p01 * C01;
    PC01 = p00 * C10 + p01 * C11;
    PC10 = p01 * C00 + p11 * C01;
    PC11 = p01 * C10 + p11 * C11;
    S00 = C00 * PC00 + C01 * PC10 + RED_RZ[0][0];
    S01 = C00 * PC01 + C01 * PC11 + RED_RZ[0][1];
    S11 = C10 * PC01 + C11 * PC11 + RED_RZ[1][1];
    inv2(S00, S01, S01, S11, Si);
    nis = r0 * (Si[0] * r0 + Si[1] * r1) + r1 * (Si[2] * r0 + Si[3] * r1);
    K00 = PC00 * Si[0] + PC01 * Si[2];
    K01 = PC00 * Si[1] + PC01 * Si[3];
    K10 = PC10 * Si[0] + PC11 * Si[2];
    K11 = PC10 * Si[1] + PC11 * Si[3];
    w += K00 * r0 + K01 * r1;
    th += K10 * r0 + K11 * r1;
    M00 = K(1.0) - (K00 * C00 + K01 * C10);
    M01 = -(K00 * C01 + K01 * C11);
    M10 = -(K10 * C00 + K11 * C10);
    M11 = K(1.0) - (K10 * C01 + K11 * C11);
    T00 = M00 * p00 + M01 * p01;
    T01 = M00 * p01 + M01 * p11;
    T10 = M10 * p00 + M11 * p01;
    T11 = M10 * p01 + M11 * p11;
    KR00 = K00 * RED_RZ[0][0] + K01 * RED_RZ[1][0];
    KR01 = K00 * RED_RZ[0][1] + K01 * RED_RZ[1][1];
    KR10 = K10 * RED_RZ[0][0] + K11 * RED_RZ[1][0];
    KR11 = K10 * RED_RZ[0][1] + K11 * RED_RZ[1][1];
    p00 = T00 * M00 + T01 * M01 + KR00 * K00 + KR01 * K01;
    p01 = T00 * M10 + T01 * M11 + KR00 * K10 + KR01 * K11;
    p11 = T10 * M10 + T11 * M11 + KR10 * K10 + KR11 * K11;
    /* predict with model (8) driven by the measured currents y_t (_predict_sc) */
    sn = PMSM_SIN(th);
    cs = PMSM_COS(th);
    A00 = CO_D;
    A01 = -CO_E * (i_b * sn + i_a * cs);
    A10 = CO_DT;
    w_next = CO_D * w + CO_E * (i_b * cs - i_a * sn);
    th_next = th + CO_DT * w;
    g0 = -CO_E * sn;
    g1 = CO_E * cs;
    GRG = g0 * (EKF_R[0][0] * g0 + EKF_R[0][1] * g1) + g1 * (EKF_R[1][0] * g0 + EKF_R[1][1] * g1);
    AP00 = A00 * p00 + A01 * p01;
    AP01 = A00 * p01 + A01 * p11;
    s->Ph[2 * 4 + 2] = AP00 * A00 + AP01 * A01 + RED_Q[0][0] + GRG;
    s->Ph[2 * 4 + 3] = AP00 * A10 + AP01 + RED_Q[0][1];
    s->Ph[3 * 4 + 2] = s->Ph[2 * 4 + 3];
    s->Ph[3 * 4 + 3] = A10 * (A10 * p00 + p01) + (A10 * p01 + p11) + RED_Q[1][1];
    s->xh[0] = y[0];
    s->xh[1] = y[1];
    s->xh[2] = w_next;
    s->xh[3] = wrap_angle(th_next);
    return nis;
}
