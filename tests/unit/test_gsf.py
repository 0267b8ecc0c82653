"""The Gaussian-sum EKF: prior split, Bayes weights against an independent filterpy bank, merge moments,
one component = the EKF, consistency where the position is unknown, and the runs the EKF loses."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats
from test_estimators import filterpy_bank_step, make_filterpy_ekf, wrap

from pmsm.estimators.gsf import _merge, gaussian_sum_ekf, gsf_init, gsf_step, split_prior
from pmsm.estimators.gsf import make_params as gsf_make_params
from pmsm.loop.simulation import estimate_offline, run_study, simulate
from pmsm.model.dynamics import g
from pmsm.model.params import DriveConfig, coeffs
from pmsm.truth.scenarios import get_scenario


def mixture_moments(X, P, w):
    """Mixture mean and covariance in the chart of the heaviest component (angle differences wrapped)."""
    ref = int(np.argmax(w))
    D = X - X[ref]
    D[:, 3] = wrap(D[:, 3])
    mean_d = w @ D
    m = X[ref] + mean_d
    m[3] = wrap(m[3])
    E = D - mean_d
    C = np.einsum("k,kij->ij", w, P) + np.einsum("k,ki,kj->ij", w, E, E)
    return m, C


def split(x0, P0, M, split_sigma=0.0):
    X, P, w = np.empty((M, 4)), np.empty((M, 4, 4)), np.empty(M)
    split_prior(x0, P0, M, split_sigma, X, P, w)
    return X, P, w


@pytest.mark.parametrize("var", [1e-4, 0.01, 0.3])
def test_split_of_a_narrow_prior_keeps_its_moments(var):
    x0 = np.array([0.1, -0.2, 1.0, 0.5])
    L = np.array([[1, 0, 0, 0], [0.2, 1, 0, 0], [0.1, -0.3, 1, 0], [0.4, 0.2, 0.5, 1.0]])
    P0 = L @ np.diag([0.01, 0.02, 0.01, var]) @ L.T  # the angle correlated with every other state
    X, P, w = split(x0, P0, 8)
    assert w.sum() == pytest.approx(1.0, abs=1e-14)
    m, C = mixture_moments(X, P, w)
    np.testing.assert_allclose(m, x0, atol=1e-12)
    np.testing.assert_allclose(C, P0, rtol=1e-12, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(P) > -1e-15)


def test_split_of_an_unknown_angle_matches_the_wrapped_normal():
    sc = get_scenario("seed-ptheta-10")
    X, P, w = split(sc.x0, sc.P0, 9)
    # trigonometric moments of the mixture: E e^{i n theta} = sum w_k e^{i n theta_k} e^{-n^2 s_k^2 / 2}
    for n in (1, 2):
        mix = np.sum(w * np.exp(1j * n * X[:, 3] - 0.5 * n * n * P[:, 3, 3]))
        exact = np.exp(1j * n * sc.x0[3] - 0.5 * n * n * sc.P0[3, 3])
        assert abs(mix - exact) < 2e-3
    np.testing.assert_allclose(P[:, :3, :3], np.broadcast_to(sc.P0[:3, :3], (9, 3, 3)))


@pytest.mark.parametrize(
    ("scenario", "estimator"),
    [("seed-ptheta-1", gaussian_sum_ekf(M=1)), ("seed-ptheta-0.01", "gsf")],  # one component; a narrow prior
)
def test_one_component_is_the_ekf(recorded_data, scenario, estimator):
    y, u, _ = recorded_data
    xe, Pe, ne = estimate_offline(y, u, estimator="ekf", scenario=scenario)
    xg, Pg, ng = estimate_offline(y, u, estimator=estimator, scenario=scenario)
    np.testing.assert_array_equal(xg, xe)
    np.testing.assert_array_equal(Pg, Pe)
    np.testing.assert_array_equal(ng[1:], ne[1:])


def test_a_prior_narrower_than_split_sigma_is_one_component():
    sc = get_scenario("seed-ptheta-0.01")
    X, P, w = split(sc.x0, sc.P0, 9, split_sigma=0.25)
    assert w[0] == 1.0 and np.all(w[1:] == 0.0)
    np.testing.assert_array_equal(X[0], sc.x0)
    np.testing.assert_array_equal(P[0], sc.P0)
    assert split(sc.x0, sc.P0, 9, split_sigma=0.05)[2].min() > 0.0  # below its std it splits


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"M": 0}, r"M in \[1, 10000\]"),
        ({"M": 10**10, "prune": 0.0}, r"M in \[1, 10000\]"),  # would exhaust the memory mid-run
        ({"M": 9.0}, "M .* must be an integer"),
        ({"prune": 0.5}, r"prune must lie in \[0, 1/M\)"),
        ({"split_sigma": -1.0}, "split_sigma must be a finite angle >= 0"),
        ({"split_sigma": float("inf")}, "split_sigma must be a finite angle >= 0"),  # ran as the plain EKF
        ({"merge_gate": float("nan")}, "merge_gate must be >= 0"),
        ({"merge_every": 0}, "merge_every .* integer >= 1"),
        ({"merge_every": 2.9}, "merge_every .* integer >= 1"),  # ran as merge_every=2, labelled 2.9
    ],
)
def test_bad_options_are_refused_with_a_clear_message(options, message):
    with pytest.raises(ValueError, match=message):
        gaussian_sum_ekf(**options)


def test_bank_matches_filterpy_components_with_bayes_weights(recorded_data):
    """No pruning or merging: every component is filterpy's EKF, weights by the innovation likelihood."""
    y, u, _ = recorded_data
    sc = get_scenario("seed-ptheta-10")
    config = DriveConfig()
    M = 5
    X, P, w = split(sc.x0, sc.P0, M)
    bank = [make_filterpy_ekf(X[k], P[k], config) for k in range(M)]
    xg, Pg, _ = estimate_offline(y, u, estimator=gaussian_sum_ekf(M=M, prune=0.0, merge_gate=0.0), scenario=sc)
    m, C = mixture_moments(X, P, w)
    np.testing.assert_allclose(xg[0], m, atol=1e-12)
    for k in range(1, y.shape[0]):
        like = np.empty(M)
        for j, f in enumerate(bank):
            filterpy_bank_step(f, u[k - 1], y[k])
            like[j] = stats.multivariate_normal(np.zeros(2), f.S).pdf(f.y.ravel())
        w = w * like
        w /= w.sum()
        Xk = np.array([f.x.ravel() for f in bank])
        Pk = np.array([f.P for f in bank])
        m, C = mixture_moments(Xk, Pk, w)
        np.testing.assert_allclose(xg[k], m, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(Pg[k], C, rtol=1e-7, atol=1e-12)


def test_merge_preserves_the_pair_moments():
    rng = np.random.default_rng(4)
    X = np.array([[0.1, 0.2, 1.0, math.pi - 0.01], [0.12, 0.19, 1.01, -math.pi + 0.02], [0, 0, 1.0, 0.0]])
    P = np.empty((3, 4, 4))
    for k in range(3):
        G = rng.normal(size=(4, 4))
        P[k] = 0.01 * (G @ G.T) + 0.05 * np.eye(4)
    w = np.array([0.3, 0.5, 0.2])
    alive = np.ones(3, dtype=bool)
    m_pair, C_pair = mixture_moments(X[:2], P[:2], w[:2] / 0.8)  # the pair straddles the wrap at pi
    X2, P2, w2 = X.copy(), P.copy(), w.copy()
    _merge(X2, P2, w2, alive, 1.0, np.empty(4))
    assert list(alive) == [True, False, True]  # the third is pi away in angle: kept apart
    assert w2[0] == pytest.approx(0.8) and w2[1] == 0.0
    np.testing.assert_allclose(X2[0], m_pair, atol=1e-14)
    np.testing.assert_allclose(P2[0], C_pair, atol=1e-14)
    np.testing.assert_array_equal(X2[2], X[2])


@pytest.fixture(scope="module")
def unknown_angle():
    """PI with each estimator, P_theta = 10, 300 runs of 2 s, seed 0 (the study's seed, a subset of its runs)."""
    return {e: run_study("seed-ptheta-10", estimator=e, controller="pi", runs=300, seed=0) for e in ("ekf", "gsf")}


def test_gsf_keeps_the_runs_the_ekf_loses(unknown_angle):
    ekf, gsf = unknown_angle["ekf"].per_run, unknown_angle["gsf"].per_run
    lost = np.flatnonzero(ekf["wrong_direction"] == 1)
    assert lost.size >= 1  # seed 0 holds EKF failures among its first 300 runs
    assert gsf["wrong_direction"].sum() == 0
    assert gsf["diverged"].sum() == 0


def test_gsf_is_consistent_where_the_position_is_unknown(unknown_angle):
    """NEES over 4 states: the GSF's pooled mean lies near 4 while the EKF's is several times too large."""
    assert unknown_angle["ekf"].summary["nees_mean"] > 10.0
    assert 3.6 < unknown_angle["gsf"].summary["nees_mean"] < 4.6


def test_gsf_in_the_closed_loop_of_a_wrong_direction_run(unknown_angle):
    """A run the EKF loses (seed 0): the GSF's angle error settles below 0.3 rad within 0.5 s."""
    run = int(np.flatnonzero(unknown_angle["ekf"].per_run["wrong_direction"] == 1)[0])
    tr = simulate("seed-ptheta-10", estimator="gsf", seed=0, run=run, horizon_s=1.0)
    err = np.abs(wrap(tr.data["theta_hat"] - tr.data["theta"]))
    assert np.all(err[4000:] < 0.3)
    assert tr.data["omega"][-1] > 0.5


def test_gsf_rows_do_not_depend_on_chunking_or_threads():
    kw = dict(estimator="gsf", controller="cautious", runs=12, horizon_s=0.05, seed=2)
    a = run_study("seed-ptheta-10", chunk_size=5, threads=2, **kw).per_run
    b = run_study("seed-ptheta-10", chunk_size=12, threads=1, **kw).per_run
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _g_numpy(co, X, u):
    """Model (3) for a batch of states (N, 4), transcribed from docs/model.md, 'The Euler model (3)' independently of
    pmsm.model.dynamics."""
    s, c = np.sin(X[:, 3]), np.cos(X[:, 3])
    return np.column_stack(
        [
            co.a * X[:, 0] + co.b * X[:, 2] * s + co.c * u[0],
            co.a * X[:, 1] - co.b * X[:, 2] * c + co.c * u[1],
            co.d * X[:, 2] + co.e * (X[:, 1] * c - X[:, 0] * s),
            X[:, 3] + co.dt * X[:, 2],
        ]
    )


def _particle_posteriors(y, u, steps, n, config, rng):
    """A particle filter with the optimal proposal: a sample-based reference posterior, free of any
    linearisation. The sensor sees the currents linearly and the noise is additive Gaussian, so
    ``p(x_k | x_{k-1}, y_k)`` is Gaussian and the weights are ``p(y_k | x_{k-1}) = N(y_k; g(x_{k-1})[:2], S)``
    with ``S = Q[:2, :2] + R`` (Doucet, Godsill and Andrieu, Stat. Comput. 2000); systematic resampling
    when the effective sample size falls below n / 2."""
    sc = get_scenario("seed-ptheta-10")
    co = coeffs(config)
    Q, R = config.noise.Q_array, config.noise.R_array
    S = Q[:2, :2] + R
    K = Q[:, :2] @ np.linalg.inv(S)
    L = np.linalg.cholesky(Q - K @ Q[:2, :])
    Si = np.linalg.inv(S)
    X = rng.multivariate_normal(sc.x0, sc.P0, size=n)
    logw = np.zeros(n)
    out = []
    for k in range(1, steps + 1):
        m = _g_numpy(co, X, u[k - 1])
        r = y[k] - m[:, :2]
        logw = logw - 0.5 * np.einsum("ni,ij,nj->n", r, Si, r)
        X = m + r @ K.T + rng.standard_normal((n, 4)) @ L.T
        w = np.exp(logw - logw.max())
        w /= w.sum()
        out.append((X.copy(), w))
        if 1.0 / np.sum(w * w) < 0.5 * n:
            cs = np.cumsum(w)
            cs[-1] = 1.0
            X = X[np.searchsorted(cs, (rng.random() + np.arange(n)) / n)]
            logw = np.zeros(n)
        else:
            logw = np.log(w)
    return out


@pytest.mark.parametrize("run", [124, 7])  # 124: the first P_theta = 10 run (seed 0) that PI + EKF loses
def test_gsf_posterior_matches_a_particle_filter(run, drive):
    """While the angle is ambiguous (first 100 samples, P_theta = 10) the Gaussian sum's posterior mass near
    the true angle and its mean angle agree with a 100,000-particle filter with the optimal proposal on the same
    data."""
    co = coeffs(drive)
    Xr = np.random.default_rng(0).normal(size=(5, 4))
    np.testing.assert_allclose(_g_numpy(co, Xr, [3.0, -2.0]), [g(co, x, np.array([3.0, -2.0])) for x in Xr])
    steps = 100
    d = simulate("seed-ptheta-10", estimator="gsf", seed=0, run=run, horizon_s=(steps + 1) * co.dt).data
    y = np.column_stack([d["y_alpha"], d["y_beta"]])
    u = np.column_stack([d["u_alpha"], d["u_beta"]])
    particles = _particle_posteriors(y, u, steps, 100_000, drive, np.random.default_rng(1))
    p = gsf_make_params(drive)
    sc = get_scenario("seed-ptheta-10")
    xh, Ph = np.empty(4), np.empty((4, 4))
    ws = gsf_init(p, sc.x0, sc.P0, y[0], xh, Ph, np.zeros(1, dtype=np.uint64))
    for k in range(1, steps + 1):
        gsf_step(p, xh, Ph, ws, u[k - 1], y[k])
        if k not in (10, 25, 50, 100):
            continue
        X, w = particles[k - 1]
        near_pf = w[np.abs(wrap(X[:, 3] - d["theta"][k])) < np.pi / 2].sum()
        Xg, Pg, wg, alive = ws[0], ws[1], ws[2], ws[3]
        e, s = wrap(Xg[alive, 3] - d["theta"][k]), np.sqrt(Pg[alive, 3, 3])
        near_gsf = np.sum(wg[alive] * (stats.norm.cdf((np.pi / 2 - e) / s) - stats.norm.cdf((-np.pi / 2 - e) / s)))
        assert abs(near_gsf - near_pf) < 0.05, (k, near_gsf, near_pf)
        mean_pf = np.angle(np.sum(w * np.exp(1j * X[:, 3])))
        assert abs(wrap(xh[3] - mean_pf)) < 0.1, (k, xh[3], mean_pf)
