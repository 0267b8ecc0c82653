/* --- the EKF of docs/model.md, 'The extended Kalman filter' (pmsm.estimators.ekf): model (3), its Jacobian, time and Joseph-form updates --- */

/* The state-dependent entries of A = dg/dx (jacobian_sc): A02, A03, A12, A13, A20, A21, A23. */
static void jacobian(const pmsm_real *x, pmsm_real s, pmsm_real c, pmsm_real J[7])
{
    J[0] = CO_B * s;
    J[1] = CO_B * x[2] * c;
    J[2] = -CO_B * c;
    J[3] = CO_B * x[2] * s;
    J[4] = -CO_E * s;
    J[5] = CO_E * c;
    J[6] = -CO_E * (x[1] * s + x[0] * c);
}

/* A v with A's sparsity (apply_A). */
static void apply_A(const pmsm_real J[7], pmsm_real v0, pmsm_real v1, pmsm_real v2, pmsm_real v3, pmsm_real r[4])
{
    r[0] = CO_A * v0 + J[0] * v2 + J[1] * v3;
    r[1] = CO_A * v1 + J[2] * v2 + J[3] * v3;
    r[2] = J[4] * v0 + J[5] * v1 + CO_D * v2 + J[6] * v3;
    r[3] = CO_DT * v2 + v3;
}

/* Time update of the 4-state part of an n-state filter (predict4): x[:4] <- g(x, u, T_L),
   P[:4, :4] <- A P A' + Q with A at the old x (J, s, c from there); the whole n x n P is symmetrised. */
static void predict4(int n, pmsm_real *x, pmsm_real *P, const pmsm_real J[7], pmsm_real s, pmsm_real c,
                     const pmsm_real u[2], pmsm_real T_L)
{
    pmsm_real xp[4], T[4][4], r[4];
    int i, j;
    xp[0] = CO_A * x[0] + CO_B * x[2] * s + CO_C * u[0];
    xp[1] = CO_A * x[1] - CO_B * x[2] * c + CO_C * u[1];
    xp[2] = CO_D * x[2] + CO_E * (x[1] * c - x[0] * s) - CO_LOAD * T_L;
    xp[3] = x[3] + CO_DT * x[2];
    for (j = 0; j < 4; j++) {
        apply_A(J, P[0 * n + j], P[1 * n + j], P[2 * n + j], P[3 * n + j], r);
        T[0][j] = r[0];
        T[1][j] = r[1];
        T[2][j] = r[2];
        T[3][j] = r[3];
    }
    for (i = 0; i < 4; i++) {
        apply_A(J, T[i][0], T[i][1], T[i][2], T[i][3], r);
        for (j = 0; j < 4; j++) P[i * n + j] = r[j] + EKF_Q[i][j];
    }
    for (i = 0; i < n; i++)
        for (j = i + 1; j < n; j++) {
            pmsm_real v = K(0.5) * (P[i * n + j] + P[j * n + i]);
            P[i * n + j] = v;
            P[j * n + i] = v;
        }
    for (i = 0; i < 4; i++) x[i] = xp[i];
}

/* Measurement update of an n-state filter whose first two states are the currents (ekf_update): Joseph form
   (I - K C) P (I - K C)' + K R K' with C = [I 0]; the angle (index 3) wrapped; returns the NIS. */
static pmsm_real ekf_update(int n, pmsm_real *x, pmsm_real *P, const pmsm_real y[2])
{
    pmsm_real Si[4], Kg[EKF_NMAX][2], T[EKF_NMAX][EKF_NMAX];
    pmsm_real r0, r1, nis;
    int i, j;
    inv2(P[0] + EKF_R[0][0], P[1] + EKF_R[0][1], P[n] + EKF_R[1][0], P[n + 1] + EKF_R[1][1], Si);
    r0 = y[0] - x[0];
    r1 = y[1] - x[1];
    nis = r0 * (Si[0] * r0 + Si[1] * r1) + r1 * (Si[2] * r0 + Si[3] * r1);
    for (i = 0; i < n; i++) {
        pmsm_real k0 = P[i * n] * Si[0] + P[i * n + 1] * Si[2];
        pmsm_real k1 = P[i * n] * Si[1] + P[i * n + 1] * Si[3];
        x[i] += k0 * r0 + k1 * r1;
        Kg[i][0] = k0;
        Kg[i][1] = k1;
    }
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) T[i][j] = P[i * n + j] - Kg[i][0] * P[j] - Kg[i][1] * P[n + j];
    for (i = 0; i < n; i++) {
        pmsm_real a0 = Kg[i][0] * EKF_R[0][0] + Kg[i][1] * EKF_R[1][0];
        pmsm_real a1 = Kg[i][0] * EKF_R[0][1] + Kg[i][1] * EKF_R[1][1];
        for (j = i; j < n; j++) {
            pmsm_real v = T[i][j] - T[i][0] * Kg[j][0] - T[i][1] * Kg[j][1] + a0 * Kg[j][0] + a1 * Kg[j][1];
            P[i * n + j] = v;
            P[j * n + i] = v;
        }
    }
    x[3] = wrap_angle(x[3]);
    return nis;
}
