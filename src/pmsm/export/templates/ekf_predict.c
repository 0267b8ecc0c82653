/* --- the 4-state EKF's time update (pmsm.estimators.ekf.ekf_predict) --- */

/* The EKF's time update (ekf_predict). */
static void ekf_predict(pmsm_real *x, pmsm_real *P, const pmsm_real u[2])
{
    pmsm_real J[7];
    pmsm_real s = PMSM_SIN(x[3]), c = PMSM_COS(x[3]);
    jacobian(x, s, c, J);
    predict4(4, x, P, J, s, c, u, K(0.0));
}
