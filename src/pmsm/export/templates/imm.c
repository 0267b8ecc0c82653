/* --- the interacting multiple models (pmsm.estimators.imm): IMM_M load-aware EKFs of IMM_N = 5 states, one
   per mode of the load (its walk's variance IMM_Q[j]), and the Markov chain IMM_PI between the modes --- */

/* Moment-matched mixture of m components X (m x 5), P (m x 5 x 5) with weights w into x, Px: the angle
   (index 3) averaged as wrapped offsets from the first component's (_moments). */
static void imm_moments(int m, const pmsm_real *X, const pmsm_real *P, const pmsm_real *w, pmsm_real *x,
                        pmsm_real *Px)
{
    const int n = IMM_N;
    pmsm_real d[IMM_N];
    int i, j, k;
    for (i = 0; i < n; i++) x[i] = K(0.0);
    for (k = 0; k < m; k++)
        for (i = 0; i < n; i++) x[i] += w[k] * (i != 3 ? X[k * n + i] : wrap_angle(X[k * n + 3] - X[3]));
    x[3] = wrap_angle(X[3] + x[3]);
    for (i = 0; i < n * n; i++) Px[i] = K(0.0);
    for (k = 0; k < m; k++) {
        for (i = 0; i < n; i++) d[i] = X[k * n + i] - x[i];
        d[3] = wrap_angle(X[k * n + 3] - x[3]);
        for (i = 0; i < n; i++)
            for (j = 0; j < n; j++) Px[i * n + j] += w[k] * (P[(k * n + i) * n + j] + d[i] * d[j]);
    }
}

/* Both modes at the 5-state prior, with the prior mode probabilities; the mixture is the prior (imm_init). */
static void imm_init(pmsm_state *s, const pmsm_real x0[4], const pmsm_real P0[16])
{
    int k, i;
    load_prior(x0, P0, s->x5, s->P5);
    for (k = 0; k < IMM_M; k++) {
        for (i = 0; i < IMM_N; i++) s->X[k * IMM_N + i] = s->x5[i];
        for (i = 0; i < IMM_N * IMM_N; i++) s->P[k * IMM_N * IMM_N + i] = s->P5[i];
        s->mu[k] = IMM_MU0[k];
    }
}

/* One IMM cycle (imm_step): mixing, each mode's EKF predicting with u and its own walk, updating with y,
   the mode probabilities from the log-likelihoods (the largest subtracted before exp, so neither
   underflows to 0/0), and the mixture in s->x5, s->P5; returns the modes' NIS weighted by the predicted
   mode probabilities. */
static pmsm_real imm_step(pmsm_state *s, const pmsm_real u[2], const pmsm_real y[2])
{
    const int n = IMM_N, nn = IMM_N * IMM_N;
    pmsm_real c[IMM_M], mix[IMM_M], loglik[IMM_M], X0[IMM_M * IMM_N], P0[IMM_M * IMM_N * IMM_N];
    pmsm_real lmax = -INFINITY, out = K(0.0), total;
    int i, j;
    /* 1. mixing */
    for (j = 0; j < IMM_M; j++) {
        c[j] = K(0.0);
        for (i = 0; i < IMM_M; i++) c[j] += IMM_PI[i][j] * s->mu[i];
    }
    for (j = 0; j < IMM_M; j++) {
        for (i = 0; i < IMM_M; i++) mix[i] = c[j] > K(0.0) ? IMM_PI[i][j] * s->mu[i] / c[j] : s->mu[i];
        imm_moments(IMM_M, s->X, s->P, mix, X0 + j * n, P0 + j * nn);
    }
    /* 2. each mode's EKF and its log-likelihood */
    for (j = 0; j < IMM_M; j++) {
        pmsm_real *xj = s->X + j * n, *Pj = s->P + j * nn;
        pmsm_real det, nis;
        for (i = 0; i < n; i++) xj[i] = X0[j * n + i];
        for (i = 0; i < nn; i++) Pj[i] = P0[j * nn + i];
        ekf_load_predict_q(xj, Pj, u, IMM_Q[j]);
        det = (Pj[0] + EKF_R[0][0]) * (Pj[n + 1] + EKF_R[1][1]) - (Pj[1] + EKF_R[0][1]) * (Pj[n] + EKF_R[1][0]);
        nis = ekf_update(n, xj, Pj, y);
        out += c[j] * nis;
        loglik[j] = c[j] > K(0.0) ? PMSM_LOG(c[j]) - K(0.5) * (nis + PMSM_LOG(det)) : K(-INFINITY);
        if (loglik[j] > lmax) lmax = loglik[j];
    }
    /* 3. mode probabilities */
    total = K(0.0);
    for (j = 0; j < IMM_M; j++) {
        s->mu[j] = PMSM_EXP(loglik[j] - lmax);
        total += s->mu[j];
    }
    for (j = 0; j < IMM_M; j++) s->mu[j] /= total;
    imm_moments(IMM_M, s->X, s->P, s->mu, s->x5, s->P5);
    return out;
}
