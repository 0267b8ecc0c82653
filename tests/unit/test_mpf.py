"""The marginalized particle filter: one step against the joint Gaussian computed in numpy, the linear-Gaussian
limit (one particle = the Kalman filter of the currents given the particle's path, checked against batch
Gaussian conditioning), the optimal proposal's draws, systematic resampling, normalised weights, the
circular mean, the posterior against a bootstrap filter, and the closed loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats
from test_estimators import wrap
from test_gsf import _particle_posteriors

from pmsm.estimators import mpf
from pmsm.estimators.mpf import MPFParams, make_params, mpf_init, mpf_step, systematic_resample
from pmsm.loop.simulation import estimate_offline, run_study, simulate
from pmsm.model.params import DriveConfig, coeffs
from pmsm.numerics.rng import new_stream, normals
from pmsm.truth.scenarios import get_scenario


def correlated_noise():
    """A full PD ``Q`` (the model's variances, correlations up to 0.4, the angle's included) and a full ``R``."""
    sd = np.sqrt([0.0013, 0.0013, 5e-6, 1e-10])
    C = np.array([[1, 0.2, 0.3, -0.4], [0.2, 1, -0.1, 0.2], [0.3, -0.1, 1, 0.25], [-0.4, 0.2, 0.25, 1]])
    assert np.linalg.eigvalsh(C).min() > 0.1
    R = np.array([[6e-4, 1e-4], [1e-4, 5e-4]])
    return sd[:, None] * C * sd[None, :], R


def params(N=1, Q=None, R=None, ess=0.5):
    cfg = DriveConfig()
    return MPFParams(coeffs(cfg), cfg.noise.Q_array if Q is None else Q, cfg.noise.R_array if R is None else R, N, ess)


def particle_array(states, P):
    """``X`` for particles ``states`` (k, 4) = [m0, m1, omega, theta] sharing the current covariance ``P``."""
    k = len(states)
    X = np.empty((mpf.N_X, k))
    X[mpf.X_M0], X[mpf.X_M1], X[mpf.X_OM], X[mpf.X_TH] = np.asarray(states, dtype=float).T
    X[mpf.X_SN], X[mpf.X_CS] = np.sin(X[mpf.X_TH]), np.cos(X[mpf.X_TH])
    X[mpf.X_P00], X[mpf.X_P01], X[mpf.X_P11] = P[0, 0], P[0, 1], P[1, 1]
    return X


def joint_predictive(co, m, P, om, th, u, Q):
    """Mean and covariance of ``x_{t+1} = [l; omega; theta]`` given ``z_t`` and ``l_t ~ N(m, P)`` (model (3))."""
    s, c = math.sin(th), math.cos(th)
    F = np.array([[co.a, 0], [0, co.a], [-co.e * s, co.e * c], [0, 0]])
    mean = np.array(
        [
            co.a * m[0] + co.b * om * s + co.c * u[0],
            co.a * m[1] - co.b * om * c + co.c * u[1],
            co.d * om + co.e * (c * m[1] - s * m[0]),
            th + co.dt * om,
        ]
    )
    return mean, F @ P @ F.T + Q


def condition(mean, cov, idx, value):
    """Gaussian conditioning of ``N(mean, cov)`` on the components ``idx`` equal to ``value``."""
    rest = [i for i in range(len(mean)) if i not in idx]
    G = cov[np.ix_(rest, idx)] @ np.linalg.inv(cov[np.ix_(idx, idx)])
    return mean[rest] + G @ (value - mean[idx]), cov[np.ix_(rest, rest)] - G @ cov[np.ix_(idx, rest)]


# --- one step, one particle --------------------------------------------------------------------------


def test_one_step_is_the_joint_gaussian(co):
    """Predictive likelihood, optimal proposal and the KF's conditioning on the drawn ``z`` equal numpy's
    conditioning of the joint Gaussian of ``(x_{t+1}, y_{t+1})`` (full Q and R, the angle noise correlated)."""
    Q, R = correlated_noise()
    p = params(1, Q, R)
    m, P = np.array([0.3, -0.2]), np.array([[2e-3, 4e-4], [4e-4, 1e-3]])
    om, th, u, y = 1.3, 2.9, np.array([4.0, -7.0]), np.array([0.31, -0.45])
    X = particle_array([[m[0], m[1], om, th]], P)
    S = np.empty((mpf.N_S, 1))
    nis = mpf.mpf_condition(p, X, S, u, y, np.ones(1))
    mean, Sig = joint_predictive(co, m, P, om, th, u, Q)
    Sy = Sig[:2, :2] + R
    r = y - mean[:2]
    assert S[mpf.S_NIS, 0] == pytest.approx(r @ np.linalg.solve(Sy, r), rel=1e-12)
    assert nis == pytest.approx(S[mpf.S_NIS, 0], rel=1e-12)  # one particle: the moment-matched NIS is its own
    assert S[mpf.S_IDET, 0] == pytest.approx(1 / np.linalg.det(Sy), rel=1e-12)
    logpdf = -0.5 * (S[mpf.S_NIS, 0] - math.log(S[mpf.S_IDET, 0])) - math.log(2 * math.pi)
    assert logpdf == pytest.approx(stats.multivariate_normal(mean[:2], Sy).logpdf(y), rel=1e-12)
    # x_{t+1} | y_{t+1}: joint of (x, y) with y = x[:2] + v
    J = np.block([[Sig, Sig[:, :2]], [Sig[:2, :], Sy]])
    mx, Cx = condition(np.concatenate([mean, mean[:2]]), J, [4, 5], y)
    np.testing.assert_allclose(S[[mpf.S_MZ0, mpf.S_MZ1], 0], mx[2:], rtol=1e-12)
    np.testing.assert_allclose(S[[mpf.S_ML0, mpf.S_ML1], 0], mx[:2], rtol=1e-12)
    L = np.array([[S[mpf.S_L00, 0], 0], [S[mpf.S_L10, 0], S[mpf.S_L11, 0]]])
    np.testing.assert_allclose(L @ L.T, Cx[2:, 2:], rtol=1e-9, atol=1e-22)
    # the KF conditioned on a drawn z: m = mu_l + H xi with z = mu_z + L xi
    z = mx[2:] + np.array([0.02, 3e-5])
    ml, Cl = condition(mx, Cx, [2, 3], z)
    xi = np.linalg.solve(L, z - mx[2:])
    H = np.array([[S[mpf.S_H00, 0], S[mpf.S_H01, 0]], [S[mpf.S_H10, 0], S[mpf.S_H11, 0]]])
    np.testing.assert_allclose(mx[:2] + H @ xi, ml, rtol=1e-8)
    Pn = np.array([[S[mpf.S_C00, 0], S[mpf.S_C01, 0]], [S[mpf.S_C01, 0], S[mpf.S_C11, 0]]])
    np.testing.assert_allclose(Pn, Cl, rtol=1e-8)


@pytest.mark.parametrize("model", ["exact", "correlated", "default"])
def test_the_optimal_proposal_draws_from_the_right_gaussian(co, model):
    """200,000 draws of one particle's move: the sample joint of ``(m_{t+1}, z_{t+1})`` has the closed-form
    mean and covariance, the near-deterministic angle included (its variance, ``Q[3, 3] = 1e-10`` in the exact
    model and ``1e-10 + 3e-7`` with the default jitter, within the chi-square 99.9 % band)."""
    if model == "default":
        p = make_params(DriveConfig(), particles=1)
        assert p.Q[3, 3] == pytest.approx(1e-10 + 3e-7, rel=1e-12)
    else:
        p = params(1, *(correlated_noise() if model == "correlated" else (None, None)))
    Q, R = p.Q, p.R
    n = 200_000
    m, P = np.array([0.1, 0.4]), np.array([[1.5e-3, -2e-4], [-2e-4, 1.2e-3]])
    om, th, u, y = 0.8, -3.1, np.array([-2.0, 5.0]), np.array([0.05, 0.52])
    X = particle_array(np.broadcast_to([m[0], m[1], om, th], (n, 4)), P)
    S = np.empty((mpf.N_S, n))
    mpf.mpf_condition(p, X, S, u, y, np.full(n, 1 / n))
    xi = np.empty(2 * n)
    normals(new_stream(3, 0, 1), xi)
    mpf.mpf_move(X, S, np.arange(n), xi)
    mean, Sig = joint_predictive(co, m, P, om, th, u, Q)
    J = np.block([[Sig, Sig[:, :2]], [Sig[:2, :], Sig[:2, :2] + R]])
    mx, Cx = condition(np.concatenate([mean, mean[:2]]), J, [4, 5], y)
    # E[l | z] is the KF mean; across draws (m, z) is Gaussian with cov [[C_lz C_zz^-1 C_zl, C_lz], [., C_zz]]
    G = Cx[:2, 2:] @ np.linalg.inv(Cx[2:, 2:])
    target = np.block([[G @ Cx[2:, :2], Cx[:2, 2:]], [Cx[2:, :2], Cx[2:, 2:]]])
    D = np.column_stack([X[mpf.X_M0], X[mpf.X_M1], X[mpf.X_OM], wrap(X[mpf.X_TH] - mx[3]) + mx[3]])
    sd = np.sqrt(np.diag(target))
    np.testing.assert_array_less(np.abs(D.mean(axis=0) - mx) / (sd / math.sqrt(n)), 5.0)
    emp = np.cov(D.T)
    lo, hi = stats.chi2(n - 1).ppf([0.0005, 0.9995]) / (n - 1)
    for i in range(4):
        assert lo < emp[i, i] / target[i, i] < hi, (i, emp[i, i], target[i, i])
    # correlations: sd of a sample correlation ~ 1/sqrt(n); allow 5 sd
    corr_e = emp / np.sqrt(np.outer(np.diag(emp), np.diag(emp)))
    corr_t = target / np.outer(sd, sd)
    np.testing.assert_allclose(corr_e, corr_t, atol=5 / math.sqrt(n))
    assert target[3, 3] == pytest.approx(Q[3, 3], rel=0.6)  # the angle keeps (about) the model's variance
    # the KF covariance carried by every draw is the conditional one
    np.testing.assert_allclose(X[mpf.X_P00], (Cx[:2, :2] - G @ Cx[2:, :2])[0, 0], rtol=1e-8)


# --- the linear-Gaussian limit: one particle is the exact KF of the currents given its path -----------


def batch_posterior(co, x0, P0, z, y, u, Q, R, T):
    """``E[l_T | z_{0:T}, y_{1:T}]`` and its covariance by conditioning one big Gaussian (numpy).

    Latent: ``l_0 | z_0`` (the prior's conditional), the process noises ``w_0..w_{T-1}`` and the sensor noises
    ``v_1..v_T``, all independent; every current is affine in them given the path ``z``. Observations:
    ``y_{t+1} = l_{t+1} + v_{t+1}`` and the path's own increments ``omega_{t+1} - d omega_t = e q_t' l_t + w^omega``,
    ``wrap(theta_{t+1} - theta_t - dt omega_t) = w^theta``.
    """
    dz = np.array([z[0, 0] - x0[2], wrap(z[0, 1] - x0[3])])
    m0, P0l = condition(np.concatenate([x0[:2], [0.0, 0.0]]), P0, [2, 3], dz)
    nl = 2 + 4 * T + 2 * T
    mean = np.zeros(nl)
    mean[:2] = m0
    cov = np.zeros((nl, nl))
    cov[:2, :2] = P0l
    for t in range(T):
        cov[2 + 4 * t : 6 + 4 * t, 2 + 4 * t : 6 + 4 * t] = Q
        k = 2 + 4 * T + 2 * t
        cov[k : k + 2, k : k + 2] = R
    Lmap = np.zeros((2, nl))  # l_t = Lmap @ latent + lc
    Lmap[:, :2] = np.eye(2)
    lc = np.zeros(2)
    rows, vals = [], []
    for t in range(T):
        om, th = z[t]
        s, c = math.sin(th), math.cos(th)
        w = 2 + 4 * t
        r_om = np.zeros(nl)
        r_om[:] = co.e * (-s * Lmap[0] + c * Lmap[1])
        r_om[w + 2] += 1.0
        rows.append(r_om)
        vals.append(z[t + 1, 0] - co.d * om - co.e * (-s * lc[0] + c * lc[1]))
        r_th = np.zeros(nl)
        r_th[w + 3] = 1.0
        rows.append(r_th)
        vals.append(wrap(z[t + 1, 1] - th - co.dt * om))
        Lmap = co.a * Lmap
        Lmap[0, w], Lmap[1, w + 1] = Lmap[0, w] + 1.0, Lmap[1, w + 1] + 1.0
        lc = co.a * lc + co.b * om * np.array([s, -c]) + co.c * u[t]
        v = 2 + 4 * T + 2 * t
        for i in range(2):
            r_y = Lmap[i].copy()
            r_y[v + i] += 1.0
            rows.append(r_y)
            vals.append(y[t + 1, i] - lc[i])
    A = np.array(rows)
    Sxx = Lmap @ cov @ Lmap.T
    Sxo = Lmap @ cov @ A.T
    Soo = A @ cov @ A.T
    K = Sxo @ np.linalg.inv(Soo)
    return Lmap @ mean + lc + K @ (np.array(vals) - A @ mean), Sxx - K @ Sxo.T


def test_one_particle_is_the_closed_form_kalman_filter(recorded_data, co):
    """With one particle nothing is resampled, and its ``(m_T, P_T)`` must be the exact Gaussian posterior of the
    currents given its own (omega, theta) path and the data: batch conditioning in numpy, 1e-8."""
    y, u, _ = recorded_data
    Q, R = correlated_noise()
    p = params(1, Q, R)
    x0 = np.array([0.05, -0.1, 1.0, 3.0])  # near the seam, so theta wraps
    Lp = np.array([[1, 0, 0, 0], [0.3, 1, 0, 0], [0.2, -0.1, 1, 0], [0.5, 0.1, 0.2, 1]])
    P0 = Lp @ np.diag([0.01, 0.01, 0.01, 0.5]) @ Lp.T
    xh, Ph = np.empty(4), np.empty((4, 4))
    ws = mpf_init(p, x0, P0, y[0], xh, Ph, new_stream(1, 2, 1))
    X = ws[0]
    path, mP = [(X[mpf.X_OM, 0], X[mpf.X_TH, 0])], []
    for k in range(1, 41):
        mpf_step(p, xh, Ph, ws, u[k - 1], y[k])
        path.append((X[mpf.X_OM, 0], X[mpf.X_TH, 0]))
        mP.append(
            (
                X[[mpf.X_M0, mpf.X_M1], 0].copy(),
                np.array([[X[mpf.X_P00, 0], X[mpf.X_P01, 0]], [X[mpf.X_P01, 0], X[mpf.X_P11, 0]]]),
            )
        )
        # one particle: the belief is the particle, its angle covariance zero
        np.testing.assert_allclose(xh[:2], mP[-1][0], rtol=1e-15)
        assert Ph[3, 3] < 1e-28 and ws[1][0] == pytest.approx(1.0, abs=1e-15)
    z = np.array(path)
    assert np.ptp(np.unwrap(z[:, 1])) > 1e-3  # the path moved
    for T in (1, 2, 7, 20, 40):
        mb, Pb = batch_posterior(co, x0, P0, z, y, u, Q, R, T)
        np.testing.assert_allclose(mP[T - 1][0], mb, rtol=1e-8, atol=1e-11)
        np.testing.assert_allclose(mP[T - 1][1], Pb, rtol=1e-8, atol=1e-14)


# --- weights and resampling --------------------------------------------------------------------------


def test_systematic_resampling_is_unbiased():
    """Each particle gets floor(N w_i) or ceil(N w_i) copies, N w_i on average over 40,000 resamplings (the
    count's sd is at most 1/2, so the mean lies within 5 * 0.5 / sqrt(40,000) = 0.0125 of N w_i)."""
    rng = np.random.default_rng(7)
    N = 64
    w = rng.dirichlet(np.full(N, 0.3))
    w[[3, 10]] = 0.0  # dead particles are never drawn
    w /= w.sum()
    anc = np.empty(N, dtype=np.int64)
    T = 40_000
    counts = np.zeros((T, N))
    for k, u0 in enumerate(rng.random(T)):
        systematic_resample(w, u0, anc)
        counts[k] = np.bincount(anc, minlength=N)
    assert np.all(counts.sum(axis=1) == N)
    assert np.all((counts >= np.floor(N * w) - 1e-9) & (counts <= np.ceil(N * w) + 1e-9))
    assert np.all(counts[:, [3, 10]] == 0)
    np.testing.assert_allclose(counts.mean(axis=0), N * w, atol=5 * 0.5 / math.sqrt(T))
    assert np.abs(counts.mean(axis=0) - N * w).max() > 1e-4  # random: not an identity by construction


def test_weights_stay_normalised_and_resampling_resets_them(recorded_data):
    y, u, _ = recorded_data
    sc = get_scenario("seed-ptheta-10")
    p = make_params(DriveConfig(), particles=128)
    xh, Ph = np.empty(4), np.empty((4, 4))
    ws = mpf_init(p, sc.x0, sc.P0, y[0], xh, Ph, new_stream(0, 0, 1))
    w, pub = ws[1], ws[5]
    resampled = 0
    for k in range(1, y.shape[0]):
        before = w.copy()
        mpf_step(p, xh, Ph, ws, u[k - 1], y[k])
        assert abs(w.sum() - 1.0) < 1e-12 and np.all(w >= 0.0)
        if pub[mpf.PUB_RESAMPLED]:
            resampled += 1
            assert pub[mpf.PUB_ESS] < 0.5 * 128
            np.testing.assert_array_equal(w, 1 / 128)
        else:
            assert pub[mpf.PUB_ESS] >= 0.5 * 128
            assert pub[mpf.PUB_ESS] == pytest.approx(1 / np.sum(w * w), rel=1e-12)
            assert not np.array_equal(w, before)
    assert 2 <= resampled == pub[mpf.PUB_COUNT] < y.shape[0] // 10  # the angle is unknown: it resamples, not always


# --- the published belief ----------------------------------------------------------------------------


def published(X, w):
    xh, Ph, pub = np.empty(4), np.empty((4, 4)), np.zeros(4)
    mpf._publish(X, w, xh, Ph, pub)
    return xh, Ph


def test_circular_mean_and_covariance_across_the_seam():
    """Particles on both sides of +-pi: the mean angle is near pi (not near 0) and the angle variance is the
    spread of the wrapped deviations; the rest is numpy's weighted moments plus the mean KF covariance."""
    rng = np.random.default_rng(2)
    n = 50
    dev = rng.normal(0, 0.1, n)
    th = wrap(math.pi + dev)
    states = np.column_stack([rng.normal(0, 0.1, n), rng.normal(0, 0.1, n), 1.0 + 0.05 * dev, th])
    w = rng.random(n)
    w /= w.sum()
    P = np.array([[2e-3, 3e-4], [3e-4, 1e-3]])
    xh, Ph = published(particle_array(states, P), w)
    mean_angle = np.angle(np.sum(w * np.exp(1j * th)))
    assert xh[3] == pytest.approx(mean_angle, abs=1e-14) and abs(wrap(xh[3] - math.pi)) < 0.05
    d = states.copy()
    d[:, :3] -= w @ states[:, :3]
    d[:, 3] = wrap(th - mean_angle)
    C = np.einsum("k,ki,kj->ij", w, d, d)
    C[:2, :2] += P
    np.testing.assert_allclose(xh[:3], w @ states[:, :3], rtol=1e-13)
    np.testing.assert_allclose(Ph, C, rtol=1e-12, atol=1e-17)
    assert Ph[3, 3] < 0.02  # the seam does not blow the variance up to ~pi^2
    assert Ph[2, 3] == pytest.approx(0.05 * Ph[3, 3], rel=0.02)  # omega follows the angle across the seam


def test_mirror_mass_is_the_weight_near_theta_hat_plus_pi():
    th = np.array([0.3, 0.31, 0.29, 0.3 + math.pi, 0.3 - math.pi + 0.1, 0.3 + 1.4, 0.3 - 1.8])
    w = np.array([0.3, 0.2, 0.2, 0.1, 0.1, 0.05, 0.05])
    X = particle_array(np.column_stack([np.zeros(7), np.zeros(7), np.ones(7), wrap(th)]), np.eye(2) * 1e-3)
    S = np.empty((mpf.N_S, 7))
    ws = (X, w, S, np.arange(7), np.empty(14), np.zeros(4), new_stream(0, 0, 1))
    xh, Ph, pub = np.empty(4), np.empty((4, 4)), ws[5]
    mpf._publish(X, w, xh, Ph, pub)
    out = np.empty(3)
    mpf.mpf_aux(params(7), ws, out)
    expected = w[np.abs(wrap(th - (xh[3] + math.pi))) < math.pi / 2].sum()
    assert out[2] == pytest.approx(expected, abs=1e-15) and expected == pytest.approx(0.25)
    assert np.isnan(out[:2]).all()


def test_the_posterior_matches_a_bootstrap_filter(drive):
    """While the angle is ambiguous (first 100 samples, P_theta = 10) the MPF's mass near the true angle, its
    mean angle and its mirror mass agree with a 100,000-particle filter on all four states (numpy, independent
    of pmsm's kernels). 4,096 particles, so that the comparison tests the algorithm rather than its
    Monte Carlo error (the tolerance 0.05 is about 4 of its standard deviations)."""
    co = coeffs(drive)
    steps = 100
    d = simulate("seed-ptheta-10", estimator="gsf", seed=0, run=124, horizon_s=(steps + 1) * co.dt).data
    y = np.column_stack([d["y_alpha"], d["y_beta"]])
    u = np.column_stack([d["u_alpha"], d["u_beta"]])
    ref = _particle_posteriors(y, u, steps, 100_000, drive, np.random.default_rng(1))
    sc = get_scenario("seed-ptheta-10")
    p = make_params(drive, particles=4096)
    xh, Ph = np.empty(4), np.empty((4, 4))
    ws = mpf_init(p, sc.x0, sc.P0, y[0], xh, Ph, new_stream(5, 0, 1))
    X, w = ws[0], ws[1]
    out = np.empty(3)
    checked = 0
    for k in range(1, steps + 1):
        mpf_step(p, xh, Ph, ws, u[k - 1], y[k])
        if k not in (10, 25, 50, 100):
            continue
        Xr, wr = ref[k - 1]
        truth = d["theta"][k]
        near = w[np.abs(wrap(X[mpf.X_TH] - truth)) < math.pi / 2].sum()
        near_ref = wr[np.abs(wrap(Xr[:, 3] - truth)) < math.pi / 2].sum()
        assert abs(near - near_ref) < 0.05, (k, near, near_ref)
        mean_ref = np.angle(np.sum(wr * np.exp(1j * Xr[:, 3])))
        assert abs(wrap(xh[3] - mean_ref)) < 0.1, (k, xh[3], mean_ref)
        mpf.mpf_aux(p, ws, out)
        mirror_ref = wr[np.cos(Xr[:, 3] - mean_ref) < 0].sum()
        assert abs(out[2] - mirror_ref) < 0.05, (k, out[2], mirror_ref)
        checked += 1
    assert checked == 4


# --- options, registration, closed loop --------------------------------------------------------------


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"particles": 0}, r"particles must be an integer in \[1, 1000000\]"),
        ({"particles": 2.5}, "particles must be an integer"),
        ({"particles": True}, "particles must be an integer"),
        ({"ess_threshold": 1.5}, r"ess_threshold is a fraction of the particle count in \[0, 1\]"),
        ({"ess_threshold": float("nan")}, "ess_threshold is a fraction"),
        ({"theta_jitter": -1e-9}, "theta_jitter"),
        ({"theta_jitter": float("inf")}, "theta_jitter"),
    ],
)
def test_bad_options_are_refused_with_one_line(options, message):
    with pytest.raises(ValueError, match=message) as exc:
        make_params(DriveConfig(), **options)
    assert "\n" not in str(exc.value)
    with pytest.raises(ValueError, match=message):
        run_study("seed-ptheta-1", estimator="mpf", runs=1, horizon_s=0.001, estimator_options=options)


def test_runs_are_fixed_by_seed_and_run_whatever_the_chunking():
    kw = dict(estimator="mpf", controller="pi", runs=6, horizon_s=0.02, seed=4, estimator_options={"particles": 64})
    a = run_study("seed-ptheta-10", chunk_size=4, threads=2, **kw).per_run
    b = run_study("seed-ptheta-10", chunk_size=6, threads=1, **kw).per_run
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    c = run_study("seed-ptheta-10", **{**kw, "seed": 5}).per_run
    assert not np.array_equal(a["rmse_theta"], c["rmse_theta"])


def test_offline_filtering_is_reproducible_and_seeded(recorded_data):
    y, u, _ = recorded_data
    a = estimate_offline(y, u, estimator="mpf", scenario="seed-ptheta-1", seed=3)
    b = estimate_offline(y, u, estimator="mpf", scenario="seed-ptheta-1", seed=3)
    c = estimate_offline(y, u, estimator="mpf", scenario="seed-ptheta-1", seed=4)
    for x, z in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, z)
    assert not np.array_equal(a[0], c[0])
    assert np.isfinite(a[1]).all() and np.all(np.linalg.eigvalsh(a[1]) > 0)


@pytest.mark.parametrize("controller", ["pi", "lqg", "cautious", "dual"])
def test_in_the_loop_with_every_controller(controller):
    res = run_study("seed-ptheta-1", estimator="mpf", controller=controller, runs=2, horizon_s=0.05, seed=3)
    pr = res.per_run
    assert res.summary["diverged"] == 0 and np.all(pr["steps"] == 400)
    for k in ("loss", "rmse_omega", "rmse_theta", "nees_mean", "nis_mean"):
        assert np.isfinite(pr[k]).all(), k
    assert np.all(pr["rmse_theta"] < 1.5)


def test_rmse_is_within_5_percent_of_the_ekf_in_the_easy_scenario():
    """PI, seed-ptheta-0.01, 300 runs of 0.5 s (seed 1, the same plant noise for both filters): the pooled RMSE
    of omega and of the wrapped theta within 5 % of the EKF's (measured: +0.4 % and +0.6 %)."""
    kw = dict(controller="pi", runs=300, horizon_s=0.5, seed=1, threads=2)
    ekf = run_study("seed-ptheta-0.01", estimator="ekf", **kw).summary
    res = run_study("seed-ptheta-0.01", estimator="mpf", **kw).summary
    assert res["diverged"] == 0 and res["wrong_direction"] == 0
    for k in ("rmse_omega", "rmse_theta"):
        assert res[k] < 1.05 * ekf[k], (k, res[k], ekf[k])
    assert 3.5 < res["nees_mean"] < 4.6


def test_keeps_the_runs_the_ekf_loses_at_p_theta_10():
    """Runs 124 and 182 of seed 0 at P_theta = 10, the first two that PI + EKF drives the wrong way (as the
    Gaussian sum, tests/unit/test_gsf.py): PI on the MPF turns them the right way."""
    for run in (124, 182):
        kw = dict(controller="pi", runs=1, first_run=run, seed=0)
        assert run_study("seed-ptheta-10", estimator="ekf", **kw).per_run["wrong_direction"][0] == 1
        res = run_study("seed-ptheta-10", estimator="mpf", **kw)
        assert res.per_run["wrong_direction"][0] == 0 and res.per_run["omega_tail_mean"][0] > 0.5


def test_pmsm_estimate_runs_it_offline(capsys, tmp_path, recorded_data):
    from pmsm.cli import main
    from pmsm.io.files import write_table

    y, u, _ = recorded_data
    rec = tmp_path / "rec.csv"
    t = 125e-6 * np.arange(y.shape[0])
    write_table(rec, {"t": t, "i_alpha": y[:, 0], "i_beta": y[:, 1], "u_alpha": u[:, 0], "u_beta": u[:, 1]})
    out = tmp_path / "est.csv"
    with pytest.raises(SystemExit) as exc:
        main(["estimate", str(rec), "--estimator", "mpf", "--out", str(out)])
        raise SystemExit(0)
    assert int(exc.value.code or 0) == 0
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    xh, Ph, _ = estimate_offline(y, u, estimator="mpf", scenario="seed-ptheta-1", seed=0)
    np.testing.assert_allclose(data[:, 1:5], xh, rtol=1e-12, atol=1e-12)  # the CLI's default prior and seed
    np.testing.assert_allclose(data[:, 5:9], np.diagonal(Ph, axis1=1, axis2=2), rtol=1e-12, atol=1e-15)
