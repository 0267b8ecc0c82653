"""The unscented Kalman filter: weights, options, filterpy's UKF on recorded seed-scenario data, the
linear-Gaussian limit, the circular mean across the -pi/pi seam, what aliasing does at P_theta = 10,
consistency in the easy scenario and the plug-in in the loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import NEES_HORIZON_S, NEES_RUNS, NEES_SEED
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from filterpy.kalman import update as kf_update
from test_estimators import _band
from test_srekf import SEED_SCENARIOS, recorded, wrap

from pmsm.estimators.ukf import (
    UKF,
    aliased_angle_variance,
    circular_mean,
    make_params,
    sigma_weights,
    ukf_init,
    ukf_predict,
    unscented_kf,
)
from pmsm.loop.simulation import estimate_offline, run_study
from pmsm.model.dynamics import g
from pmsm.model.params import DriveConfig, MotorParams, coeffs
from pmsm.truth.scenarios import Scenario, get_scenario

H = np.hstack([np.eye(2), np.zeros((2, 2))])


def x_mean(sigmas, Wm):
    """Weighted mean, circular in the angle (atan2 of the weighted sin and cos sums)."""
    m = Wm @ sigmas
    m[3] = math.atan2(Wm @ np.sin(sigmas[:, 3]), Wm @ np.cos(sigmas[:, 3]))
    return m


def residual_x(a, b):
    d = a - b
    d[3] = wrap(d[3])
    return d


def filterpy_ukf(y, u, scenario, config, alpha=1.0, beta=2.0, kappa=0.0):
    """filterpy's UKF (Merwe's scaled sigma points, the same circular mean and wrapped residuals) predicting
    with model (3), then filterpy's linear Kalman update (Joseph form) with C = [I 0]: the pmsm UKF's choices."""
    sc = scenario if isinstance(scenario, Scenario) else get_scenario(scenario)
    co = coeffs(config)
    pts = MerweScaledSigmaPoints(4, alpha=alpha, beta=beta, kappa=kappa)
    f = UnscentedKalmanFilter(
        dim_x=4, dim_z=2, dt=co.dt, hx=lambda x: x[:2], fx=lambda x, dt, u: g(co, x.copy(), u), points=pts,
        x_mean_fn=x_mean, residual_x=residual_x,
    )  # fmt: skip
    f.x = sc.x0.copy()
    f.x[3] = wrap(f.x[3])
    f.P = sc.P0.copy()
    f.Q = config.noise.Q_array
    R = config.noise.R_array
    xs, Ps, nis = [f.x.copy()], [f.P.copy()], [math.nan]
    for k in range(1, y.shape[0]):
        f.predict(u=u[k - 1])
        x, P, r, _, S, _ = kf_update(f.x, f.P, y[k], R, H, return_all=True)
        x[3] = wrap(x[3])
        f.x, f.P = x, P
        xs.append(x.copy())
        Ps.append(P.copy())
        nis.append(float(r @ np.linalg.solve(S, r)))
    return np.array(xs), np.array(Ps), np.array(nis)


# --- weights and options --------------------------------------------------------------------------------


def test_default_weights():
    p = make_params(DriveConfig())
    assert (p.alpha, p.beta, p.kappa) == (1.0, 2.0, 0.0)
    assert p.gamma == 2.0
    np.testing.assert_array_equal(p.Wm, [0.0] + [0.125] * 8)
    np.testing.assert_array_equal(p.Wc, [2.0] + [0.125] * 8)


@pytest.mark.parametrize(
    ("alpha", "beta", "kappa"), [(1.0, 2.0, 0.0), (0.3, 2.0, 0.0), (1e-3, 2.0, 0.0), (0.5, 0.0, 3.0)]
)
def test_weights_match_filterpy_and_reproduce_a_gaussian(alpha, beta, kappa):
    gamma, Wm, Wc = sigma_weights(alpha, beta, kappa)
    pts = MerweScaledSigmaPoints(4, alpha=alpha, beta=beta, kappa=kappa)
    np.testing.assert_allclose(Wm, pts.Wm, rtol=1e-13)
    np.testing.assert_allclose(Wc, pts.Wc, rtol=1e-13)
    assert Wm.sum() == pytest.approx(1.0, abs=1e-9)
    x = np.array([0.1, -0.2, 1.0, 0.4])
    B = np.random.default_rng(0).normal(size=(4, 4))
    P = B @ B.T
    X = pts.sigma_points(x, P)
    np.testing.assert_allclose(X[1:5] - x, gamma * np.linalg.cholesky(P).T, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Wm @ X, x, atol=1e-9 * max(1.0, abs(Wm[0])))
    D = X - x
    np.testing.assert_allclose((D.T * Wc) @ D, P, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    ("opts", "match"),
    [
        ({"alpha": 0.0}, "alpha must lie in"),
        ({"alpha": 1.5}, "alpha must lie in"),
        ({"alpha": math.nan}, "alpha must be a finite number"),
        ({"beta": -1.0}, "beta must be >= 0"),
        ({"kappa": -4.0}, "kappa must be > -4"),
        ({"alpha": "big"}, "alpha must be a finite number"),
    ],
)
def test_options_are_validated_with_one_line_errors(opts, match):
    with pytest.raises(ValueError, match=match) as e:
        make_params(DriveConfig(), **opts)
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match=match):
        unscented_kf(**opts)
    with pytest.raises(ValueError, match=match):  # through the user layer
        estimate_offline(np.zeros((5, 2)), np.zeros((5, 2)), estimator="ukf", estimator_options=opts)
    with pytest.raises(ValueError, match="has no option 'gamma'"):
        estimate_offline(np.zeros((5, 2)), np.zeros((5, 2)), estimator="ukf", estimator_options={"gamma": 1.0})


# --- against filterpy -----------------------------------------------------------------------------------


@pytest.mark.parametrize("scenario", SEED_SCENARIOS)
@pytest.mark.parametrize("alpha", [1.0, 0.3])
def test_ukf_matches_filterpy(scenario, alpha):
    if alpha < 1.0 and scenario == "seed-ptheta-10":
        pytest.skip("P_theta = 10 with alpha < 1 diverges in both (the circular mean flips; see test_aliasing)")
    # the defaults over the 2 s recordings the square-root filters are checked on; another alpha over the
    # first 0.1 s (800 samples through the transient, where the angle is learnt)
    y, u = recorded(scenario, horizon_s=2.0 if alpha == 1.0 else 0.1)
    config = DriveConfig()
    opts = {"alpha": alpha}
    xh, Ph, nis = estimate_offline(y, u, estimator="ukf", scenario=scenario, config=config, estimator_options=opts)
    xf, Pf, nisf = filterpy_ukf(y, u, scenario, config, alpha=alpha)
    np.testing.assert_allclose(xh[:, :3], xf[:, :3], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(wrap(xh[:, 3] - xf[:, 3]), 0.0, atol=1e-9)
    np.testing.assert_allclose(Ph, Pf, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(nis[1:], nisf[1:], rtol=1e-9, atol=1e-12)
    assert np.ptp(xh[:, 2]) > 0.01 and Ph[-1, 3, 3] < 0.8 * Ph[0, 3, 3]


def test_ukf_equals_the_ekf_to_second_order_in_the_easy_scenario():
    """At P_theta = 0.01 the model is nearly linear over the sigma points' spread: the UKF and the EKF agree
    closely (not exactly: the transform keeps the second-order terms the EKF drops)."""
    y, u = recorded("seed-ptheta-0.01", horizon_s=0.5)
    xu, Pu, _ = estimate_offline(y, u, estimator="ukf", scenario="seed-ptheta-0.01")
    xe, Pe, _ = estimate_offline(y, u, estimator="ekf", scenario="seed-ptheta-0.01")
    d = np.abs(xu - xe).max(axis=0)
    assert 0.0 < d[2] < 0.01 and np.abs(wrap(xu[:, 3] - xe[:, 3])).max() < 0.01
    np.testing.assert_allclose(Pu, Pe, rtol=0.05, atol=1e-6)


# --- the linear-Gaussian limit and the seam -------------------------------------------------------------


@pytest.mark.parametrize("theta0", [0.3, math.pi - 0.02, -math.pi + 0.01])
def test_linear_limit_is_the_kalman_filter_also_across_the_seam(theta0):
    """With a vanishing magnet flux model (3) is linear; the UKF then is the Kalman filter exactly (for linear
    dynamics the transform is exact, and the circular mean of symmetric pairs is exact). With the prior angle
    next to the seam and P_theta = 1 (sigma points 2 rad either side) the angle points straddle -pi/pi."""
    config = DriveConfig(motor=MotorParams(Psi_pm=1e-200, B=0.5))
    co = coeffs(config)
    A = np.diag([co.a, co.a, co.d, 1.0])
    A[3, 2] = co.dt
    Bu = np.zeros((4, 2))
    Bu[0, 0] = Bu[1, 1] = co.c
    C = np.eye(2, 4)
    rng = np.random.default_rng(21)
    n = 300
    u = rng.normal(scale=5.0, size=(n, 2))
    y = rng.normal(scale=0.3, size=(n, 2))
    x0 = np.array([0.1, -0.2, 30.0, theta0])  # 30 rad/s: the angle crosses the seam during the run
    P0 = np.array([[0.02, 0.005, 0.0, 0.0], [0.005, 0.01, 0.0, 0.0], [0.0, 0.0, 0.01, 0.003], [0.0, 0.0, 0.003, 1.0]])
    sc = Scenario.simple(name="linear", description="a correlated prior", x0=x0, P0=P0)
    xh, Ph, _ = estimate_offline(y, u, estimator="ukf", scenario=sc, config=config)
    Q, R = config.noise.Q_array, config.noise.R_array
    x, P = x0.copy(), P0.copy()
    crossed = False
    for k in range(1, n):
        x = A @ x + Bu @ u[k - 1]
        P = A @ P @ A.T + Q
        K = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
        x = x + K @ (y[k] - C @ x)
        P = (np.eye(4) - K @ C) @ P @ (np.eye(4) - K @ C).T + K @ R @ K.T
        np.testing.assert_allclose(xh[k, :3], x[:3], rtol=1e-9, atol=1e-11)
        assert wrap(xh[k, 3] - x[3]) == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(Ph[k], P, rtol=1e-9, atol=1e-14)
        lo, hi = x[3] - 2.0 * math.sqrt(P[3, 3]), x[3] + 2.0 * math.sqrt(P[3, 3])  # the angle points (unwrapped)
        crossed |= math.floor((hi - math.pi) / (2 * math.pi)) > math.floor((lo - math.pi) / (2 * math.pi))
    assert crossed  # the sigma points did straddle the seam
    assert np.all((xh[:, 3] > -math.pi) & (xh[:, 3] <= math.pi))


def test_circular_mean_across_the_seam():
    W = np.full(4, 0.25)
    a = np.array([math.pi - 0.1, math.pi - 0.2, -math.pi + 0.1, -math.pi + 0.2])  # symmetric about pi
    assert abs(wrap(circular_mean(W, a) - math.pi)) < 1e-14  # not 0, which an arithmetic mean gives
    b = np.array([math.pi - 0.1, -math.pi + 0.3, -math.pi + 0.3, -math.pi + 0.3])  # mean at -pi + 0.2
    assert circular_mean(W, b) == pytest.approx(-math.pi + 0.2, abs=2e-3)
    exact = math.atan2(np.mean(np.sin(b)), np.mean(np.cos(b)))
    assert circular_mean(W, b) == pytest.approx(exact, abs=1e-14)
    # the default weights (Wm_0 = 0) on points 3 rad either side of the mean: the mean stays put
    p = make_params(DriveConfig())
    th = np.concatenate([[2.5], 2.5 + np.array([3.0, 0.1, -0.3, 0.2]), 2.5 - np.array([3.0, 0.1, -0.3, 0.2])])
    assert circular_mean(p.Wm, th) == pytest.approx(2.5, abs=1e-12)
    assert -math.pi < circular_mean(W, np.full(4, math.pi)) <= math.pi


# --- what the UKF does at P_theta = 10 ------------------------------------------------------------------


def one_prediction(scenario, **opts):
    """The UKF's first time update from the prior of ``scenario`` (a direct kernel call)."""
    p = make_params(DriveConfig(), **opts)
    sc = get_scenario(scenario)
    xh, Ph = np.empty(4), np.empty((4, 4))
    ws = ukf_init(p, sc.x0, sc.P0, np.zeros(2), xh, Ph, None)
    ukf_predict(p, xh, Ph, ws, np.zeros(2))
    return p, xh, Ph


def test_aliasing_at_p_theta_10():
    """The default points lie 2 standard deviations out: at P_theta = 10 the angle points are +-6.32 rad,
    which wrap to -+0.04 rad, and the first prediction reports P_theta = 4e-4 (instead of 10)."""
    p, _, Ph = one_prediction("seed-ptheta-10")
    seen = aliased_angle_variance(10.0, p.gamma, p.Wc)
    assert seen == pytest.approx(2 * 0.125 * (2 * math.sqrt(10.0) - 2 * math.pi) ** 2, rel=1e-12)
    assert seen < 5e-4
    # the predicted angle variance is what the transform sees, plus the speed's share and Q(4,4)
    dt = 125e-6
    assert Ph[3, 3] == pytest.approx(seen + dt * dt * 0.01 + 1e-10, rel=1e-6)
    # without aliasing (P_theta = 1: points 2 rad out) it is the prior's
    p, _, Ph = one_prediction("seed-ptheta-1")
    assert aliased_angle_variance(1.0, p.gamma, p.Wc) == pytest.approx(1.0, rel=1e-12)
    assert Ph[3, 3] == pytest.approx(1.0 + dt * dt * 0.01 + 1e-10, rel=1e-9)


def test_a_negative_centre_weight_flips_the_circular_mean_at_p_theta_10():
    """With alpha < 1 (centre weight < 0) the weighted resultant ``sum Wm cos`` of the angle points goes
    negative once P_theta exceeds about 2, and the circular mean jumps to the opposite angle."""
    p, xh, _ = one_prediction("seed-ptheta-10", alpha=0.3)
    assert aliased_angle_variance(10.0, p.gamma, p.Wc) == pytest.approx(10.0, rel=1e-12)  # no aliasing
    resultant = p.Wm[0] + 6 * p.Wm[1] + 2 * p.Wm[1] * math.cos(p.gamma * math.sqrt(10.0))
    assert resultant < 0.0
    assert abs(wrap(xh[3] - (math.pi / 2 + math.pi))) < 1e-3  # the prior mean was pi/2


# --- consistency and the loop ---------------------------------------------------------------------------


def test_ukf_nees_is_consistent_in_the_easy_scenario():
    res = run_study(
        "seed-ptheta-0.01", estimator="ukf", controller="pi", runs=NEES_RUNS, horizon_s=NEES_HORIZON_S,
        seed=NEES_SEED, threads=2,
    )  # fmt: skip
    assert res.summary["diverged"] == 0
    lo, hi = _band(4, NEES_RUNS)
    assert lo < res.per_run["nees_mean"].mean() < hi


@pytest.mark.parametrize("controller", ["pi", "lqg", "cautious", "dual"])
def test_in_the_loop_with_every_controller(controller):
    res = run_study("seed-ptheta-1", estimator="ukf", controller=controller, runs=2, horizon_s=0.04, seed=2)
    assert res.summary["diverged"] == 0 and np.all(res.per_run["steps"] == 320)
    assert np.all(np.isfinite(res.per_run["loss"])) and np.all(np.isfinite(res.per_run["nees_mean"]))


def test_registered_with_its_options():
    from pmsm.estimators import ESTIMATORS

    assert ESTIMATORS["ukf"] is UKF and UKF.options == ("alpha", "beta", "kappa")
