"""The load-aware estimators (ekf-load, gsf-load): against filterpy's EKF with the same 5-state model,
consistency where the model is the truth and in the library's load scenarios, convergence of the load
estimate after a step, option checks, offline use, and every controller in the loop."""

from __future__ import annotations

import json
import math
import re
import runpy
import shutil
from pathlib import Path

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter
from scipy import stats
from test_estimators import _band, wrap
from test_gsf import mixture_moments

from pmsm.estimators.ekf_load import ekf_load_init, ekf_load_step
from pmsm.estimators.ekf_load import make_params as ekf_load_params
from pmsm.estimators.gsf import _merge, gaussian_sum_ekf_load, split_prior
from pmsm.loop.simulation import estimate_offline, run_study, simulate
from pmsm.model.dynamics import g, jacobian_A
from pmsm.model.params import DriveConfig, coeffs
from pmsm.truth.scenarios import get_scenario

H5 = np.hstack([np.eye(2), np.zeros((2, 3))])


def g5(co, x, u):
    """Model (1)/(3) with the load as a fifth state (a random walk: its mean stays)."""
    return np.append(g(co, x[:4].copy(), np.asarray(u, dtype=float), x[4]), x[4])


def jacobian_A5(co, x):
    """``dg5/dx``: the 4-state Jacobian (pmsm.model.dynamics, itself checked by finite differences in test_model)
    with the load's column ``-p dt / J`` on the speed row, and 1 for the random walk."""
    A = np.zeros((5, 5))
    A[:4, :4] = jacobian_A(co, x[:4].copy())
    A[2, 4] = -co.load
    A[4, 4] = 1.0
    return A


def test_jacobian_A5_matches_finite_differences(co):
    rng = np.random.default_rng(5)
    for _ in range(5):
        x = rng.normal(size=5) * [1, 1, 5, 2, 1]
        u = rng.normal(size=2) * 10
        h = 1e-6
        fd = np.column_stack([(g5(co, x + h * e, u) - g5(co, x - h * e, u)) / (2 * h) for e in np.eye(5)])
        np.testing.assert_allclose(jacobian_A5(co, x), fd, atol=1e-8)
    assert -jacobian_A5(co, x)[2, 4] == pytest.approx(4 * 125e-6 / 0.04)  # p dt / J: 0.0125 rad/s per N m


class LoadEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the 5-state model."""

    def __init__(self, co):
        super().__init__(dim_x=5, dim_z=2, dim_u=2)
        self.co = co

    def predict_x(self, u=0):
        self.x = g5(self.co, self.x.ravel(), u).reshape(5, 1)


def make_filterpy_load_ekf(x0, P0, config, q_load, P0_load):
    f = LoadEKF(coeffs(config))
    f.x = np.append(x0, 0.0).reshape(5, 1)
    f.x[3, 0] = wrap(f.x[3, 0])
    f.P = np.zeros((5, 5))
    f.P[:4, :4] = P0
    f.P[4, 4] = P0_load
    f.Q = np.zeros((5, 5))
    f.Q[:4, :4] = config.noise.Q_array
    f.Q[4, 4] = q_load
    f.R = config.noise.R_array
    return f


def filterpy_load_step(f, u, y):
    f.F = jacobian_A5(f.co, f.x.ravel().copy())  # at x(k-1|k-1)
    f.predict(u=u)
    f.update(np.asarray(y, dtype=float).reshape(2, 1), HJacobian=lambda x: H5, Hx=lambda x: x[:2])
    f.x[3, 0] = wrap(f.x[3, 0])


@pytest.fixture(scope="module")
def loaded_data():
    """A closed-loop run with a 0.5 N m load from t = 0 (load-constant, seed 3, 0.05 s): the measured
    currents and the applied voltages (the last row, never applied, set to 0)."""
    d = simulate("load-constant", estimator="ekf-load", seed=3, horizon_s=0.05).data
    y = np.column_stack([d["y_alpha"], d["y_beta"]])
    u = np.column_stack([d["u_alpha"], d["u_beta"]])
    u[-1] = 0.0
    return y, u, d


@pytest.mark.parametrize(("scenario", "options"), [("seed-ptheta-1", {}), ("seed-ptheta-1", {"q_load": 1e-4})])
def test_ekf_load_matches_filterpy(loaded_data, scenario, options):
    y, u, _ = loaded_data
    config = DriveConfig()
    p = ekf_load_params(config, **options)
    xh, Ph, nis, aux = estimate_offline(
        y, u, estimator="ekf-load", scenario=scenario, estimator_options=options, return_aux=True
    )
    sc = get_scenario(scenario)
    f = make_filterpy_load_ekf(sc.x0, sc.P0, config, p.q_load, p.P0_load)
    xs, Ps, ns = [f.x.ravel().copy()], [f.P.copy()], [math.nan]
    for k in range(1, y.shape[0]):
        filterpy_load_step(f, u[k - 1], y[k])
        xs.append(f.x.ravel().copy())
        Ps.append(f.P.copy())
        ns.append((f.y.T @ f.SI @ f.y).item())
    xf, Pf, nf = np.array(xs), np.array(Ps), np.array(ns)
    np.testing.assert_allclose(xh[:, [0, 1, 2]], xf[:, [0, 1, 2]], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(wrap(xh[:, 3] - xf[:, 3]), 0.0, atol=1e-9)
    np.testing.assert_allclose(aux[:, 0], xf[:, 4], rtol=1e-9, atol=1e-9)  # T_L_hat
    np.testing.assert_allclose(Ph, Pf[:, :4, :4], rtol=1e-9, atol=1e-12)  # the published 4-state marginal
    np.testing.assert_allclose(aux[:, 1], Pf[:, 4, 4], rtol=1e-9, atol=1e-12)  # var_T_L
    np.testing.assert_allclose(nis[1:], nf[1:], rtol=1e-9, atol=1e-12)
    assert np.all(np.isnan(aux[:, 2]))  # no mirror mass from a single EKF
    # the filter learned something about the load, which moved: not a comparison of untouched priors
    assert aux[-1, 1] < 0.5 * p.P0_load
    assert np.ptp(aux[:, 0]) > 0.05
    assert np.max(np.abs(Pf[-1, :4, 4])) > 1e-4  # the cross terms matter


def test_ekf_load_with_no_load_variance_is_the_ekf_on_its_states(loaded_data):
    """``P0_load`` tiny and ``q_load = 0``: the load stays at 0 and the filter is the 4-state EKF."""
    y, u, _ = loaded_data
    xe, Pe, ne = estimate_offline(y, u, estimator="ekf", scenario="seed-ptheta-1")
    opts = {"q_load": 0.0, "P0_load": 1e-300}
    xl, Pl, nl, aux = estimate_offline(
        y, u, estimator="ekf-load", scenario="seed-ptheta-1", estimator_options=opts, return_aux=True
    )
    np.testing.assert_allclose(xl, xe, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Pl, Pe, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(nl[1:], ne[1:], rtol=1e-12)
    assert np.all(np.abs(aux[:, 0]) < 1e-200)


# --- consistency where the 5-state model is the truth ------------------------------------------


def _simulate_random_walk_load(co, config, x0, P0, q_load, P0_load, u, runs, rng):
    """Truths of the 5-state model (the load a random walk from N(0, P0_load)) driven by ``u`` (N, 2) in
    open loop, and their measured currents: ``X`` (runs, N, 5), ``Y`` (runs, N, 2). ``q_load`` is the walk's
    variance per sample, a number or an array (runs, N) of each run's and sample's (a walk that switches), and
    ``P0_load`` a number or each run's (runs,)."""
    n = u.shape[0]
    sd_load = np.sqrt(np.broadcast_to(q_load, (runs, n)))
    Q = config.noise.Q_array
    R = config.noise.R_array
    LQ = np.linalg.cholesky(Q)
    LR = np.linalg.cholesky(R)
    X = np.empty((runs, n, 5))
    x = np.column_stack(
        [rng.multivariate_normal(x0, P0, size=runs), rng.normal(0, np.sqrt(np.broadcast_to(P0_load, (runs,))), runs)]
    )
    x[:, 3] = wrap(x[:, 3])
    X[:, 0] = x
    for k in range(1, n):
        s, c = np.sin(x[:, 3]), np.cos(x[:, 3])
        ua, ub = u[k - 1]
        nxt = np.column_stack(
            [
                co.a * x[:, 0] + co.b * x[:, 2] * s + co.c * ua,
                co.a * x[:, 1] - co.b * x[:, 2] * c + co.c * ub,
                co.d * x[:, 2] + co.e * (x[:, 1] * c - x[:, 0] * s) - co.p * co.dt / co.J * x[:, 4],
                x[:, 3] + co.dt * x[:, 2],
                x[:, 4],
            ]
        )
        nxt[:, :4] += rng.standard_normal((runs, 4)) @ LQ.T
        nxt[:, 4] += rng.normal(0.0, sd_load[:, k - 1], runs)
        nxt[:, 3] = wrap(nxt[:, 3])
        x = nxt
        X[:, k] = x
    Y = X[:, :, :2] + rng.standard_normal((runs, n, 2)) @ LR.T
    return X, Y


@pytest.mark.parametrize("options", [{"P0_load": 0.01}, {"P0_load": 0.01, "q_load": 1e-4}])
def test_ekf_load_is_consistent_where_its_model_is_the_truth(loaded_data, options):
    """NEES over all 5 states, and of the load alone, time-averaged per run: the mean over 100 runs of
    0.25 s lies in its 99 % CLT band (test_estimators._band) when the truth is the filter's own model."""
    _, u_rec, _ = loaded_data
    config = DriveConfig()
    co = coeffs(config)
    p = ekf_load_params(config, **options)
    sc = get_scenario("seed-ptheta-0.01")
    steps, runs = 2000, 100
    u = np.tile(u_rec[:-1], (steps // (u_rec.shape[0] - 1) + 1, 1))[:steps]  # a 400-step record, repeated
    X, Y = _simulate_random_walk_load(co, config, sc.x0, sc.P0, p.q_load, p.P0_load, u, runs, np.random.default_rng(8))
    nees5 = np.empty(runs)
    nees_load = np.empty(runs)
    xh, Ph = np.empty(4), np.empty((4, 4))
    for r in range(runs):
        ws = ekf_load_init(p, sc.x0, sc.P0, Y[r, 0], xh, Ph, np.zeros(1, dtype=np.uint64))
        s5 = s1 = 0.0
        for k in range(1, steps):
            ekf_load_step(p, xh, Ph, ws, u[k - 1], Y[r, k])
            x5, P5 = ws[0], ws[1]
            e = x5 - X[r, k]
            e[3] = wrap(e[3])
            s5 += e @ np.linalg.solve(P5, e)
            s1 += e[4] ** 2 / P5[4, 4]
        nees5[r] = s5 / (steps - 1)
        nees_load[r] = s1 / (steps - 1)
    lo, hi = _band(5, runs)
    assert lo < nees5.mean() < hi, nees5.mean()
    lo, hi = _band(1, runs)
    assert lo < nees_load.mean() < hi, nees_load.mean()
    assert np.std(X[:, -1, 4]) > 0.05  # the loads differ from run to run: the filter had something to find


# --- the Gaussian sum over load-aware EKFs ---------------------------------------------------------


def test_gsf_load_bank_matches_filterpy_components_with_bayes_weights(loaded_data):
    """No pruning or merging: every component is filterpy's 5-state EKF, weighted by its innovation
    likelihood; the published belief is the 4-state marginal of the mixture and the load's mixture
    moments are its AUX."""
    y, u, _ = loaded_data
    config = DriveConfig()
    sc = get_scenario("seed-ptheta-10")
    M = 5
    est = gaussian_sum_ekf_load(M=M, prune=0.0, merge_gate=0.0)
    p = ekf_load_params(config)
    x05 = np.append(sc.x0, 0.0)
    P05 = np.zeros((5, 5))
    P05[:4, :4] = sc.P0
    P05[4, 4] = p.P0_load
    X, P, w = np.empty((M, 5)), np.empty((M, 5, 5)), np.empty(M)
    split_prior(x05, P05, M, 0.0, X, P, w)
    bank = [make_filterpy_load_ekf(X[k, :4], P[k, :4, :4], config, p.q_load, p.P0_load) for k in range(M)]
    xg, Pg, _, aux = estimate_offline(y, u, estimator=est, scenario=sc, return_aux=True)
    for k in range(1, y.shape[0]):
        like = np.empty(M)
        for j, f in enumerate(bank):
            filterpy_load_step(f, u[k - 1], y[k])
            like[j] = stats.multivariate_normal(np.zeros(2), f.S).pdf(f.y.ravel())
        w = w * like
        w /= w.sum()
        Xk = np.array([f.x.ravel() for f in bank])
        Pk = np.array([f.P for f in bank])
        m, C = mixture_moments(Xk[:, :4], Pk[:, :4, :4], w)
        np.testing.assert_allclose(xg[k], m, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(Pg[k], C, rtol=1e-7, atol=1e-12)
        mean_load = w @ Xk[:, 4]
        var_load = w @ (Pk[:, 4, 4] + (Xk[:, 4] - mean_load) ** 2)
        np.testing.assert_allclose(aux[k, :2], [mean_load, var_load], rtol=1e-8, atol=1e-10)
        mirror = np.abs(wrap(Xk[:, 3] - xg[k, 3] - np.pi)) < np.pi / 2
        assert aux[k, 2] == pytest.approx(w[mirror].sum(), abs=1e-9)
    assert 0.05 < aux[1, 2] < 0.95  # at the start the mirror hypothesis holds weight


def test_one_component_gsf_load_is_ekf_load(loaded_data):
    y, u, _ = loaded_data
    xe, Pe, ne, ae = estimate_offline(y, u, estimator="ekf-load", scenario="load-constant", return_aux=True)
    xg, Pg, ng, ag = estimate_offline(
        y, u, estimator=gaussian_sum_ekf_load(M=1), scenario="load-constant", return_aux=True
    )
    np.testing.assert_array_equal(xg, xe)
    np.testing.assert_array_equal(Pg, Pe)
    np.testing.assert_array_equal(ng[1:], ne[1:])
    np.testing.assert_array_equal(ag[:, :2], ae[:, :2])
    assert np.all(ag[:, 2] == 0.0)


def test_merge_of_five_state_components_preserves_the_pair_moments():
    rng = np.random.default_rng(6)
    X = np.array([[0.1, 0.2, 1.0, math.pi - 0.01, 0.3], [0.12, 0.19, 1.01, -math.pi + 0.02, 0.5]])
    P = np.empty((2, 5, 5))
    for k in range(2):
        G = rng.normal(size=(5, 5))
        P[k] = 0.01 * (G @ G.T) + 0.05 * np.eye(5)
    w = np.array([0.3, 0.5])
    ref = 1  # the heavier one's chart
    D = X - X[ref]
    D[:, 3] = wrap(D[:, 3])
    wn = w / w.sum()
    m = X[ref] + wn @ D
    E = D - wn @ D
    C = np.einsum("k,kij->ij", wn, P) + np.einsum("k,ki,kj->ij", wn, E, E)
    alive = np.ones(2, dtype=bool)
    _merge(X, P, w, alive, 1.0, np.empty(5))
    assert list(alive) == [True, False]
    np.testing.assert_allclose(wrap(X[0] - m), 0.0, atol=1e-14)
    np.testing.assert_allclose(P[0], C, atol=1e-14)


# --- options ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"q_load": -1e-6}, r"q_load: -1e-06 \(N m\)\^2 is outside \[0, 1e\+10\] \(N m\)\^2"),
        ({"q_load": 1e300}, r"q_load: 1e\+300 \(N m\)\^2 is outside \[0, 1e\+10\]"),
        ({"q_load": float("nan")}, "q_load must be a finite number"),
        ({"P0_load": 0.0}, r"P0_load: 0 \(N m\)\^2 is outside \(0, 1e\+10\] \(N m\)\^2"),
        ({"P0_load": "big"}, "P0_load must be a finite number, got 'big'"),
        ({"q_lod": 1e-6}, "has no option 'q_lod'; its options are q_load, P0_load"),
    ],
)
def test_bad_load_options_are_refused_in_one_line(options, message):
    with pytest.raises(ValueError, match=message) as e:
        estimate_offline(np.zeros((5, 2)), np.zeros((5, 2)), estimator="ekf-load", estimator_options=options)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"q_load": -1.0}, "q_load"),
        ({"M": 0}, r"M in \[1, 10000\]"),
        ({"M": 2.5}, r"M \(the number of components\) must be an integer, got 2.5"),
        ({"P0_load": math.inf}, "P0_load"),
    ],
)
def test_bad_gsf_load_options_are_refused(options, message):
    with pytest.raises(ValueError, match=message):
        gaussian_sum_ekf_load(**options)
    with pytest.raises(ValueError, match=message):
        run_study("load-constant", estimator="gsf-load", runs=1, horizon_s=0.01, estimator_options=options)


# --- in the closed loop -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("controller", "estimator"),
    [(c, "ekf-load") for c in ("pi", "lqg", "cautious", "dual")]
    + [(c, "gsf-load") for c in ("pi", "cautious")]
    + [(c, "gsf-imm") for c in ("cautious", "dual")],
)  # each pair compiles a closed loop (~20 s): the Gaussian sum with PI and with the covariance-aware cautious
def test_every_controller_runs_on_the_load_aware_estimators(controller, estimator):
    res = run_study("load-constant", estimator=estimator, controller=controller, runs=2, horizon_s=0.05, seed=0)
    pr = res.per_run
    assert np.all(pr["diverged"] == 0) and np.all(pr["steps"] == 400)
    assert np.all(np.isfinite(pr["loss"])) and np.all(np.isfinite(pr["nees_mean"]))
    tr = simulate("load-constant", estimator=estimator, controller=controller, seed=0, horizon_s=0.01)
    assert np.all(np.isfinite(tr.data["T_L_hat"])) and np.all(tr.data["var_T_L"] > 0.0)


def test_load_variance_under_a_constant_load_is_what_the_sensitivity_recursion_predicts(loaded_data):
    """A constant true load is not the random walk the filter assumes, so the filter's load variance
    overstates the actual error. By how much follows from the error-covariance recursion of a filter
    whose model differs from the truth (Gelb, "Applied Optimal Estimation", MIT Press 1974, ch. 7):
    ``S- = A S A' + Q_true``, ``S = (I - K C) S- (I - K C)' + K R K'`` with the filter's own gain ``K``
    and ``Q_true = blkdiag(Q, 0)``. The measured load NEES (time average of e_L^2 / P_L per run) must
    match the predicted ``S_L / P_L`` within 3 standard errors over the runs."""
    _, u_rec, _ = loaded_data
    config = DriveConfig()
    co = coeffs(config)
    p = ekf_load_params(config, P0_load=0.01)
    sc = get_scenario("seed-ptheta-0.01")
    steps, runs = 2000, 40
    u = np.tile(u_rec[:-1], (steps // (u_rec.shape[0] - 1) + 1, 1))[:steps]
    X, Y = _simulate_random_walk_load(co, config, sc.x0, sc.P0, 0.0, p.P0_load, u, runs, np.random.default_rng(9))
    Q5 = np.zeros((5, 5))
    Q5[:4, :4] = config.noise.Q_array
    Q_true = Q5.copy()
    Q5[4, 4] = p.q_load
    R = config.noise.R_array
    measured, predicted = np.empty(runs), np.empty(runs)
    xh, Ph = np.empty(4), np.empty((4, 4))
    for r in range(runs):
        ws = ekf_load_init(p, sc.x0, sc.P0, Y[r, 0], xh, Ph, np.zeros(1, dtype=np.uint64))
        S = ws[1].copy()  # the prior is right on average: the actual error's second moment starts at P0
        m = s = 0.0
        for k in range(1, steps):
            A = jacobian_A5(co, ws[0].copy())
            Pm = A @ ws[1] @ A.T + Q5
            K = Pm[:, :2] @ np.linalg.inv(Pm[:2, :2] + R)
            IKC = np.eye(5) - K @ H5
            S = IKC @ (A @ S @ A.T + Q_true) @ IKC.T + K @ R @ K.T
            ekf_load_step(p, xh, Ph, ws, u[k - 1], Y[r, k])
            m += (ws[0][4] - X[r, k, 4]) ** 2 / ws[1][4, 4]
            s += S[4, 4] / ws[1][4, 4]
        measured[r], predicted[r] = m / (steps - 1), s / (steps - 1)
    d = measured - predicted
    assert abs(d.mean()) < 3 * d.std(ddof=1) / math.sqrt(runs), (measured.mean(), predicted.mean())
    assert predicted.mean() < 0.8  # the random walk's variance makes the filter cautious about the load


@pytest.fixture(scope="module")
def load_step_runs():
    """PI + ekf-load on load-step (0.5 N m at t = 1 s): 10 recorded runs of seed 2."""
    return [simulate("load-step", estimator="ekf-load", seed=2, run=r).data for r in range(10)]


def test_load_estimate_follows_the_step(load_step_runs):
    for d in load_step_runs:
        t, e = d["t"][:-1], d["T_L_hat"][:-1] - d["T_L"][:-1]
        assert abs(np.mean(e[(t > 0.5) & (t < 1.0)])) < 0.05  # no load yet, none estimated
        after = t >= 1.2  # 0.2 s after the step
        assert abs(np.mean(e[after])) < 0.05  # within 10 % of the step on average ...
        assert np.max(np.abs(e[after])) < 0.25  # ... and never off by half of it
        assert np.mean(d["omega"][:-1][t > 2.25]) > 0.5  # the rotor turns forward, near the request


@pytest.mark.parametrize(("scenario", "estimator"), [("load-step", "ekf-load"), ("load-constant", "gsf-load")])
def test_published_belief_is_consistent_under_load(scenario, estimator):
    """NEES over the 4 published states (the engine's per-run time average): the mean over 200 runs lies
    in its 99 % CLT band around 4 with the load on the plant (seed 2)."""
    res = run_study(scenario, estimator=estimator, runs=200, seed=2)
    assert res.summary["wrong_direction"] == 0 and res.summary["lost_lock"] == 0
    lo, hi = _band(4, 200)
    assert lo < res.summary["nees_mean"] < hi, res.summary["nees_mean"]


def test_pmsm_estimate_writes_the_load_columns(loaded_data, tmp_path, capsys):
    from pmsm.cli import main
    from pmsm.io.files import write_table

    y, u, d = loaded_data
    rec = tmp_path / "rec.csv"
    write_table(rec, {"t": d["t"], "i_alpha": y[:, 0], "i_beta": y[:, 1], "u_alpha": u[:, 0], "u_beta": u[:, 1]})
    out = tmp_path / "est.csv"
    with pytest.raises(SystemExit) as e:
        main(["estimate", str(rec), "--estimator", "ekf-load", "--scenario", "load-constant", "--out", str(out)])
        raise SystemExit(0)
    assert e.value.code == 0
    header = out.read_text().splitlines()[0].split(",")
    assert header[-2:] == ["T_L_hat", "var_T_L"] and "mirror_mass" not in header
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    _, _, _, aux = estimate_offline(y, u, estimator="ekf-load", scenario="load-constant", return_aux=True)
    np.testing.assert_allclose(data[:, -2:], aux[:, :2], rtol=1e-12)
    capsys.readouterr()


# --- the stored study (docs/results/load.json, docs/load.md) -------------------------------------------

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def load_results():
    return json.loads((ROOT / "docs/results/load.json").read_text())


@pytest.fixture(scope="module")
def load_study_module():
    return runpy.run_path(str(ROOT / "examples/load_study.py"), run_name="load_study")


def _doc_block(name: str) -> str:
    m = re.search(rf"<!-- {name}:begin -->\n(.*?)\n<!-- {name}:end -->", (ROOT / "docs/load.md").read_text(), re.S)
    assert m, f"docs/load.md has no {name} block"
    return m.group(1)


def test_load_doc_tables_are_rendered_from_the_stored_results(load_results, load_study_module):
    from pmsm.report.tables import paired_table, results_table

    assert _doc_block("load-tuning") == load_study_module["tuning_table"](load_results["tuning"])
    assert _doc_block("load-study") == results_table(load_results["study"]["records"])
    assert _doc_block("load-paired") == paired_table(load_results["study"]["paired"])
    assert _doc_block("load-estimate") == load_study_module["load_table"](load_results["load_estimate"])


def test_stored_defaults_are_the_tuned_ones_and_the_code_s(load_results):
    from pmsm.estimators.ekf_load import P0_LOAD, Q_LOAD

    assert load_results["tuning"]["seed"] == 1000 and load_results["study"]["seed"] == 0
    assert load_results["tuning"]["best"] == {"q_load": Q_LOAD, "P0_load": P0_LOAD} == load_results["defaults"]


def test_stored_study_meets_the_issue_s_targets(load_results):
    """With PI: gsf-load at or below 0.5 % wrong direction on load-constant, both load-aware estimators on
    load-step and load-step-2 (the 95 % interval's upper end below the target too), where ekf and gsf fail."""
    rec = {(r["scenario"], r["estimator"], r["horizon_s"]): r for r in load_results["study"]["records"]}
    cells = [("load-constant", "gsf-load", 2.0)]
    cells += [(sc, e, 3.0) for sc in ("load-step", "load-step-2") for e in ("ekf-load", "gsf-load")]
    for cell in cells:
        r = rec[cell]
        assert r["runs"] >= 1000 and r["controller"] == "pi"
        assert r["wrong_direction_rate"] <= 0.005 and r["wrong_direction_ci95"][1] <= 0.005, cell
    for sc, h in (("load-constant", 2.0), ("load-step", 3.0), ("load-step-2", 3.0)):
        for e in ("ekf", "gsf"):
            assert rec[(sc, e, h)]["wrong_direction_rate"] > 0.9


@pytest.mark.parametrize(
    ("scenario", "estimator"), [("load-step", "ekf-load"), ("load-step-2", "gsf-load"), ("load-constant", "gsf-load")]
)
def test_stored_load_study_runs_are_reproduced_by_the_current_code(load_results, scenario, estimator):
    rec = next(r for r in load_results["study"]["records"] if r["scenario"] == scenario and r["estimator"] == estimator)
    res = run_study(scenario, estimator=estimator, runs=2, seed=rec["seed"], horizon_s=rec["horizon_s"])
    np.testing.assert_array_equal(res.per_run["loss"], rec["loss_runs_0_1"])


def test_load_study_script_runs_end_to_end(tmp_path, monkeypatch, capsys):
    from test_examples import run_example

    (tmp_path / "docs").mkdir()
    shutil.copy(ROOT / "docs/load.md", tmp_path / "docs/load.md")
    argv = ("--runs", "2", "--tune-runs", "2", "--load-runs", "2", "--q-grid", "3e-5", "--root", str(tmp_path))
    run_example("load_study.py", *argv, monkeypatch=monkeypatch)
    data = json.loads((tmp_path / "docs/results/load.json").read_text())
    assert {p["P0_load"] for p in data["tuning"]["points"]} == {0.1, 1.0, 10.0}
    assert len(data["study"]["records"]) == 20 and all(r["runs"] in (2, 20) for r in data["study"]["records"])
    assert len(data["load_estimate"]) == 4
    assert "| load-step | pi | ekf-load | 20 |" in (tmp_path / "docs/load.md").read_text()  # 0 of 2: undecided
    assert (tmp_path / "docs/figures/load_step_run.png").stat().st_size > 10_000


def test_load_doc_prose_quotes_the_stored_figures(load_results):
    """The prose of docs/load.md is written by hand; every figure it quotes must match the stored data."""
    text = " ".join((ROOT / "docs/load.md").read_text().split())
    rec = {(r["scenario"], r["horizon_s"], r["estimator"]): r for r in load_results["study"]["records"]}
    pair = {(t["scenario"], t["estimator"], t["reference"]): t for t in load_results["study"]["paired"]}
    est = {(c["scenario"], c["estimator"]): c for c in load_results["load_estimate"]}
    tune = {(p["q_load"], p["P0_load"]): p for p in load_results["tuning"]["points"]}
    step, step2, const, none, hard = ("load-step", 3.0), ("load-step-2", 3.0), ("load-constant", 2.0), (
        "seed-ptheta-0.01", 3.0), ("seed-ptheta-10", 2.0)  # fmt: skip

    def loss(cell, e):
        return f"{rec[(*cell, e)]['loss_mean']:.0f}"

    def diff(sc, e, ref):
        t = pair[(sc, e, ref)]
        return f"{t['dloss_mean']:.0f} ([{t['dloss_ci_low']:.0f}, {t['dloss_ci_high']:.0f}])"

    def pct(cell, e):
        return f"{100 * rec[(*cell, e)]['wrong_direction_rate']:.{1 if e == 'ekf-load' else 2}f} %"

    assert all(rec[(*c, e)]["wrong_direction"] == 1000 for c in (step, step2, const) for e in ("ekf", "gsf"))
    study = json.loads((ROOT / "docs/results/study.json").read_text())["records"]
    ref = next(r for r in study if (r["scenario"], r["controller"], r["estimator"]) == ("seed-ptheta-10", "pi", "ekf"))
    mine = rec[(*hard, "ekf")]
    assert (mine["runs"], mine["wrong_direction"], mine["loss_mean"]) == (
        ref["runs"],
        ref["wrong_direction"],
        ref["loss_mean"],
    )
    assert f"the controller study's {ref['wrong_direction']} wrong-direction runs of {ref['runs']:,}" in text
    assert "1,000 of 1,000 turn backwards" in text
    no_load = "seed-ptheta-0.01 (3 s)/ekf-load"
    assert f"rises by {diff('load-step', 'ekf-load', no_load)} with the 0.5 N m step" in text
    assert f"({loss(none, 'ekf-load')} to {loss(step, 'ekf-load')})" in text
    assert f"by {diff('load-step-2', 'ekf-load', no_load)} with the 2 N m step (to {loss(step2, 'ekf-load')})" in text
    t = pair[("seed-ptheta-0.01", "ekf-load", "pi/ekf")]
    assert f"mean loss is {loss(none, 'ekf-load')} against the EKF's {loss(none, 'ekf')} on the same runs" in text
    assert f"(+{t['dloss_mean']:.0f}, [{t['dloss_ci_low']:.0f}, {t['dloss_ci_high']:.0f}])" in text
    assert f"costs {loss(hard, 'gsf-load')} against `gsf`'s {loss(hard, 'gsf')}" in text
    r_e, r_l = rec[(*none, "ekf")], rec[(*none, "ekf-load")]
    n = round(3.0 / 125e-6)
    assert (
        f"{r_e['rmse_omega']:.3f} rad/s gives {n * r_e['rmse_omega'] ** 2:.0f}, the EKF's {r_e['speed_loss_mean']:.0f}"
        in text
    )
    assert (
        f"{r_l['rmse_omega']:.3f} rad/s gives {n * r_l['rmse_omega'] ** 2:.0f}, "
        f"`ekf-load`'s {r_l['speed_loss_mean']:.0f}" in text
    )
    assert f"RMSE {r_e['rmse_omega']:.3f} to {r_l['rmse_omega']:.3f} rad/s" in text
    assert f"{pct(hard, 'ekf-load')} of the runs without load (the EKF: {pct(hard, 'ekf')})" in text
    assert f"and {pct(const, 'ekf-load')} with the 0.5 N m load" in text
    assert rec[(*const, "gsf-load")]["wrong_direction"] == 0 and rec[(*hard, "gsf-load")]["wrong_direction"] == 0
    assert f"({tune[(1e-7, 1.0)]['cells'][0]['loss_mean']:.0f} at `1e-7`)" in text
    assert f"(at `1e-7`, {tune[(1e-7, 1.0)]['cells'][2]['wrong_direction']} of 200 runs turn backwards)" in text
    s, s2 = est[("load-step", "ekf-load")], est[("load-step-2", "ekf-load")]
    assert f"to within 10 % in {1e3 * s['t10_median_s']:.0f} ms (median; {1e3 * s['t10_max_s']:.0f} ms at most)" in text
    assert f"2 N m step in {1e3 * s2['t10_median_s']:.0f} ms ({1e3 * s2['t10_max_s']:.0f} ms at most)" in text
    c = est[("load-constant", "gsf-load")]
    co = coeffs(DriveConfig())
    k_t = co.kp * co.p * co.Psi_pm  # N m per ampere of i_q
    assert f"its error is {s['rmse_load_settled']:.3f} N m RMS" in text
    assert (
        f"({100 * s['rmse_load_settled'] / 0.5:.0f} % of the 0.5 N m load, {1e3 * s['rmse_load_settled'] / k_t:.0f} mA"
        in text
    )
    assert f"(0.5 N m, which takes {0.5 / k_t:.2f} A of torque current)" in text
    assert f"NEES {c['nees_load_mean']:.2f} on `load-constant`, {s['nees_load_mean']:.2f} on `load-step`" in text
    assert f"On `load-step-2` the NEES is {s2['nees_load_mean']:.1f}" in text
    assert (
        f"step is {2.0 / s2['sd_load_settled']:.0f} of the filter's load standard deviations "
        f"({s2['sd_load_settled']:.3f} N m" in text
    )
    assert f"`ekf-load`'s {est[('load-constant', 'ekf-load')]['nees_load_mean']:.0f} on `load-constant`" in text
    nees = {k: f"{rec[k]['nees_mean']:.2f}" for k in rec}
    assert f"NEES {nees[(*const, 'gsf-load')]} on `load-constant` (`gsf-load`), {nees[(*step, 'ekf-load')]} on" in text
    assert (
        f"{nees[(*none, 'ekf-load')]} without load" in text and f"{nees[(*step2, 'ekf-load')]} on `load-step-2`" in text
    )
    noise = DriveConfig().noise
    q_i, r_i = (1e3 * math.sqrt(noise.Q_array[0, 0]), 1e3 * math.sqrt(noise.R_array[0, 0]))
    assert f"`b omega` = {1e3 * co.b:.0f} mA per sample against current noise of {q_i:.0f} mA (process)" in text
    assert f"and {r_i:.0f} mA (sensor)" in text
