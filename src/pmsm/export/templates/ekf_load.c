/* --- the load-aware EKF's time update (pmsm.estimators.ekf_load.ekf_load_predict): 5 states, the load a
   random walk at index 4 of variance q per sample --- */

static void ekf_load_predict_q(pmsm_real *x, pmsm_real *P, const pmsm_real u[2], pmsm_real q)
{
    pmsm_real J[7], cv[4];
    pmsm_real s = PMSM_SIN(x[3]), c = PMSM_COS(x[3]);
    const pmsm_real l = CO_LOAD;
    pmsm_real sl;
    int j;
    jacobian(x, s, c, J);
    sl = P[4 * 5 + 4];
    apply_A(J, P[0 * 5 + 4], P[1 * 5 + 4], P[2 * 5 + 4], P[3 * 5 + 4], cv); /* A p at x(t|t) */
    predict4(5, x, P, J, s, c, u, x[4]);
    for (j = 0; j < 4; j++) {
        pmsm_real v;
        if (j == 2) continue;
        v = P[2 * 5 + j] - l * cv[j];
        P[2 * 5 + j] = v;
        P[j * 5 + 2] = v;
    }
    P[2 * 5 + 2] += l * (l * sl - K(2.0) * cv[2]);
    P[0 * 5 + 4] = P[4 * 5 + 0] = cv[0];
    P[1 * 5 + 4] = P[4 * 5 + 1] = cv[1];
    P[2 * 5 + 4] = P[4 * 5 + 2] = cv[2] - l * sl;
    P[3 * 5 + 4] = P[4 * 5 + 3] = cv[3];
    P[4 * 5 + 4] = sl + q;
}

#ifdef LOAD_Q
/* The filter with one load walk, LOAD_Q (ekf-load, gsf-load's components). */
static void ekf_load_predict(pmsm_real *x, pmsm_real *P, const pmsm_real u[2])
{
    ekf_load_predict_q(x, P, u, LOAD_Q);
}
#endif

/* The 5-state prior N([x0, 0], blkdiag(P0, P0_load)) (load_prior). */
static void load_prior(const pmsm_real x0[4], const pmsm_real P0[16], pmsm_real x[5], pmsm_real P[25])
{
    int i, j;
    for (i = 0; i < 5; i++) {
        x[i] = K(0.0);
        for (j = 0; j < 5; j++) P[i * 5 + j] = K(0.0);
    }
    for (i = 0; i < 4; i++) {
        x[i] = x0[i];
        for (j = 0; j < 4; j++) P[i * 5 + j] = P0[i * 4 + j];
    }
    x[3] = wrap_angle(x[3]);
    P[4 * 5 + 4] = LOAD_P0;
}
