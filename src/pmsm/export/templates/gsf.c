/* --- the Gaussian sum (pmsm.estimators.gsf): a bank of GSF_M component filters of GSF_N states over angle
   hypotheses; comp_predict / comp_update are the component filter's --- */

/* Split N(x0, P0) along the angle into GSF_M components (split_prior). */
static void split_prior(const pmsm_real *x0, const pmsm_real *P0, pmsm_real *X, pmsm_real *P, pmsm_real *w)
{
    const int M = GSF_M, ns = GSF_N;
    pmsm_real var = P0[3 * ns + 3], sigma = PMSM_SQRT(var);
    pmsm_real span, delta, var_c, var_g, shrink, total, second, offs[GSF_M];
    int full_circle, k, i, j, m;
    if (M == 1 || sigma <= GSF_SPLIT_SIGMA) {
        for (k = 0; k < M; k++) {
            w[k] = k == 0 ? K(1.0) : K(0.0);
            for (i = 0; i < ns; i++) {
                X[k * ns + i] = x0[i];
                for (j = 0; j < ns; j++) P[(k * ns + i) * ns + j] = P0[i * ns + j];
            }
        }
        X[3] = wrap_angle(x0[3]);
        return;
    }
    span = PMSM_TWO_PI < K(6.0) * sigma ? PMSM_TWO_PI : K(6.0) * sigma;
    full_circle = span >= PMSM_TWO_PI;
    delta = span / (pmsm_real)M;
    var_c = K(0.25) * delta * delta < K(0.5) * var ? K(0.25) * delta * delta : K(0.5) * var;
    var_g = var - var_c;
    shrink = var_g / var;
    total = K(0.0);
    for (k = 0; k < M; k++) {
        pmsm_real dens = K(0.0);
        offs[k] = delta * ((pmsm_real)k - K(0.5) * (pmsm_real)(M - 1));
        for (m = -3; m < 4; m++) {
            pmsm_real z = offs[k] + PMSM_TWO_PI * (pmsm_real)m;
            dens += PMSM_EXP(K(-0.5) * z * z / var_g);
        }
        w[k] = dens;
        total += dens;
    }
    second = K(0.0);
    for (k = 0; k < M; k++) {
        w[k] /= total;
        second += w[k] * offs[k] * offs[k];
    }
    if (!full_circle) {
        pmsm_real stretch = PMSM_SQRT(var_g / second);
        for (k = 0; k < M; k++) offs[k] *= stretch;
    }
    for (k = 0; k < M; k++) {
        pmsm_real off = offs[k];
        for (i = 0; i < ns; i++) {
            X[k * ns + i] = x0[i] + P0[i * ns + 3] / var * off;
            for (j = 0; j < ns; j++)
                P[(k * ns + i) * ns + j] = P0[i * ns + j] - P0[i * ns + 3] * P0[3 * ns + j] / var * shrink;
        }
        X[k * ns + 3] = wrap_angle(x0[3] + off);
    }
}

/* The heaviest live component's angle and the mixture's mean angle offset from it (_chart). */
static void gsf_chart(const pmsm_state *s, pmsm_real *t_ref, pmsm_real *shift)
{
    int k, ref = 0;
    pmsm_real sh = K(0.0), tr;
    for (k = 0; k < GSF_M; k++)
        if (s->alive[k] && s->w[k] > s->w[ref]) ref = k;
    tr = s->X[ref * GSF_N + 3];
    for (k = 0; k < GSF_M; k++)
        if (s->alive[k]) sh += s->w[k] * wrap_angle(s->X[k * GSF_N + 3] - tr);
    *t_ref = tr;
    *shift = sh;
}

/* Mixture moments of the 4 belief states in the chart of the heaviest component (_publish). */
static void gsf_publish(pmsm_state *s)
{
    pmsm_real t_ref, shift, d[4];
    int k, i, j;
    gsf_chart(s, &t_ref, &shift);
    for (i = 0; i < 3; i++) s->xh[i] = K(0.0);
    for (k = 0; k < GSF_M; k++)
        if (s->alive[k])
            for (i = 0; i < 3; i++) s->xh[i] += s->w[k] * s->X[k * GSF_N + i];
    s->xh[3] = wrap_angle(t_ref + shift);
    for (i = 0; i < 16; i++) s->Ph[i] = K(0.0);
    for (k = 0; k < GSF_M; k++) {
        const pmsm_real *Pk = s->P + k * GSF_N * GSF_N;
        if (!s->alive[k]) continue;
        for (i = 0; i < 3; i++) d[i] = s->X[k * GSF_N + i] - s->xh[i];
        d[3] = wrap_angle(s->X[k * GSF_N + 3] - t_ref) - shift;
        for (i = 0; i < 4; i++)
            for (j = 0; j < 4; j++) s->Ph[i * 4 + j] += s->w[k] * (Pk[i * GSF_N + j] + d[i] * d[j]);
    }
}

/* Merge pairs of live components closer than the gate in angle and speed (_merge). */
static void gsf_merge(pmsm_state *s)
{
    const int M = GSF_M, n = GSF_N;
    pmsm_real di[GSF_N];
    int i, j, r, c;
    for (i = 0; i < M; i++) {
        pmsm_real *Xi = s->X + i * n, *Pi = s->P + i * n * n;
        if (!s->alive[i]) continue;
        for (j = i + 1; j < M; j++) {
            pmsm_real *Xj = s->X + j * n, *Pj = s->P + j * n * n;
            pmsm_real dth, dom, wi, wj, ws, a, b;
            if (!s->alive[j]) continue;
            dth = wrap_angle(Xj[3] - Xi[3]);
            dom = Xj[2] - Xi[2];
            if (dth * dth > GSF_MERGE_GATE * (Pi[3 * n + 3] + Pj[3 * n + 3]) ||
                dom * dom > GSF_MERGE_GATE * (Pi[2 * n + 2] + Pj[2 * n + 2]))
                continue;
            wi = s->w[i];
            wj = s->w[j];
            ws = wi + wj;
            a = wi / ws;
            b = wj / ws;
            for (r = 0; r < n; r++) di[r] = Xj[r] - Xi[r];
            di[3] = dth;
            for (r = 0; r < n; r++)
                for (c = 0; c < n; c++) Pi[r * n + c] = a * Pi[r * n + c] + b * Pj[r * n + c] + a * b * di[r] * di[c];
            for (r = 0; r < n; r++)
                if (r != 3) Xi[r] += b * di[r];
            Xi[3] = wrap_angle(Xi[3] + b * dth);
            s->w[i] = ws;
            s->w[j] = K(0.0);
            s->alive[j] = 0;
        }
    }
}

/* Split the component prior and publish it (bank_init). */
static void gsf_init(pmsm_state *s, const pmsm_real *x0, const pmsm_real *P0)
{
    pmsm_real total = K(0.0);
    int k;
    split_prior(x0, P0, s->X, s->P, s->w);
    for (k = 0; k < GSF_M; k++) s->alive[k] = s->w[k] > GSF_PRUNE;
    for (k = 0; k < GSF_M; k++) {
        if (!s->alive[k]) s->w[k] = K(0.0);
        total += s->w[k];
    }
    for (k = 0; k < GSF_M; k++) s->w[k] /= total;
    s->count = 0;
    gsf_publish(s);
}

/* One step of the bank (bank_step): each live component predicts with u and updates with y, then the
   weights by the innovation likelihoods, pruning, merging every GSF_MERGE_EVERY steps, and the moments. */
static pmsm_real gsf_step(pmsm_state *s, const pmsm_real u[2], const pmsm_real y[2])
{
    pmsm_real loglik[GSF_M], lmax = -INFINITY, nis_mean = K(0.0), total;
    int k;
    for (k = 0; k < GSF_M; k++) {
        pmsm_real *xk = s->X + k * GSF_N, *Pk = s->P + k * GSF_N * GSF_N;
        pmsm_real det, nis;
        if (!s->alive[k]) {
            loglik[k] = -INFINITY;
            continue;
        }
        comp_predict(xk, Pk, u);
        det = (Pk[0] + EKF_R[0][0]) * (Pk[GSF_N + 1] + EKF_R[1][1]) - (Pk[1] + EKF_R[0][1]) * (Pk[GSF_N] + EKF_R[1][0]);
        nis = ekf_update(GSF_N, xk, Pk, y);
        nis_mean += s->w[k] * nis;
        loglik[k] = PMSM_LOG(s->w[k]) - K(0.5) * (nis + PMSM_LOG(det));
        if (loglik[k] > lmax) lmax = loglik[k];
    }
    total = K(0.0);
    for (k = 0; k < GSF_M; k++)
        if (s->alive[k]) {
            s->w[k] = PMSM_EXP(loglik[k] - lmax);
            total += s->w[k];
        }
    for (k = 0; k < GSF_M; k++)
        if (s->alive[k]) {
            s->w[k] /= total;
            if (s->w[k] < GSF_PRUNE) {
                s->alive[k] = 0;
                s->w[k] = K(0.0);
            }
        }
    s->count += 1;
    if (s->count % GSF_MERGE_EVERY == 0) gsf_merge(s);
    total = K(0.0);
    for (k = 0; k < GSF_M; k++) total += s->w[k];
    for (k = 0; k < GSF_M; k++) s->w[k] /= total;
    gsf_publish(s);
    return nis_mean;
}
