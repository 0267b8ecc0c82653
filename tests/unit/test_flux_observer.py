"""The flux observer with its PLL: the true flux is an equilibrium of the observer, convergence from a wrong
angle where the back-EMF is strong, the PLL's second-order response in closed form, options, and the stated
covariance (NEES not applicable)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_estimators import wrap

from pmsm.estimators.flux_observer import W_PHI, W_XA, W_XB, flux_init, flux_step, make_params, pll_update
from pmsm.loop.simulation import estimate_offline, run_study, simulate
from pmsm.model.dynamics import g
from pmsm.model.params import DriveConfig, coeffs


def run_observer(p, x0, y, u):
    """The observer over ``y`` (N, 2), ``u`` (N, 2) by direct kernel calls: the beliefs, |eta_hat| and phi."""
    xh, Ph = np.empty(4), np.empty((4, 4))
    ws = flux_init(p, x0, np.eye(4), y[0], xh, Ph, np.zeros(1, dtype=np.uint64))
    co = p.co
    out = [xh.copy()]
    eta, phi = [math.hypot(ws[W_XA] - co.Ls * y[0, 0], ws[W_XB] - co.Ls * y[0, 1])], [ws[W_PHI]]
    for k in range(1, y.shape[0]):
        assert math.isnan(flux_step(p, xh, Ph, ws, u[k - 1], y[k]))
        out.append(xh.copy())
        eta.append(math.hypot(ws[W_XA] - co.Ls * y[k, 0], ws[W_XB] - co.Ls * y[k, 1]))
        phi.append(ws[W_PHI])
    return np.array(out), np.array(eta), np.array(phi)


def test_the_true_flux_is_an_equilibrium(co):
    """Currents built from a flux that obeys the observer's own recursion ``lambda_{t+1} = lambda_t + dt (u - Rs i)``
    with ``eta = Psi_pm [cos, sin](theta)``: started on the true flux, ``|eta_hat|`` stays ``Psi_pm`` and the
    observer's angle is the true one, to rounding, over a speed that varies and reverses."""
    p = make_params(DriveConfig())
    n = 6000
    rng = np.random.default_rng(3)
    omega = 20.0 * np.sin(2 * np.pi * np.arange(n) / 4000)  # through zero twice
    theta = 0.4 + np.concatenate([[0.0], np.cumsum(omega[:-1] * co.dt)])
    u = rng.normal(0.0, 10.0, (n, 2))
    lam = np.empty((n, 2))
    i = np.empty((n, 2))
    lam[0] = co.Ls * np.array([1.0, -0.5]) + co.Psi_pm * np.array([math.cos(theta[0]), math.sin(theta[0])])
    for t in range(n):
        i[t] = (lam[t] - co.Psi_pm * np.array([math.cos(theta[t]), math.sin(theta[t])])) / co.Ls
        if t + 1 < n:
            lam[t + 1] = lam[t] + co.dt * (u[t] - co.Rs * i[t])
    assert np.ptp(i[:, 0]) > 1.0  # the currents are not trivial
    _, eta, phi = run_observer(p, np.array([0, 0, omega[0], theta[0]]), i, u)
    np.testing.assert_allclose(eta, co.Psi_pm, rtol=1e-12)
    np.testing.assert_allclose(wrap(phi - theta), 0.0, atol=1e-10)


@pytest.mark.parametrize("omega", [1.0, 30.0])
def test_on_the_noiseless_euler_plant_the_flux_stays_on_its_circle(co, omega):
    """Model (3) evaluates the back-EMF at the start of each sample, a half-sample angle lag against the flux model
    (its magnet flux lags by about ``omega dt / 2``): |eta_hat| and the angle then stay within ``omega dt`` of
    ``Psi_pm`` and the truth, over a second."""
    p = make_params(DriveConfig())
    n = 8000
    x = np.array([0.5, -0.3, omega, 1.0])
    xs, us = [x], []
    for _ in range(n):
        s, c = math.sin(x[3]), math.cos(x[3])
        i_ref = np.array([c, s]) * 1.0  # 1 A on the d axis: no torque, the speed stays
        u_t = (i_ref - co.a * x[:2] - co.b * x[2] * np.array([s, -c])) / co.c
        x = g(co, x, u_t)
        xs.append(x)
        us.append(u_t)
    X = np.array(xs)
    U = np.vstack([us, [0.0, 0.0]])
    xh, eta, _ = run_observer(p, X[0], X[:, :2], U)
    d = omega * co.dt
    assert np.abs(eta / co.Psi_pm - 1.0).max() < d
    assert np.abs(wrap(xh[:, 3] - X[:, 3])).max() < d
    assert np.abs(xh[100:, 2] - omega).max() < 0.05 * max(omega, 1.0)


def noisy_trajectory(co, config, n, omega_ref, theta0, rng):
    """Model (3) with N(0, Q) process noise and N(0, R) sensor noise; the voltage holds 1 A on the d axis and a
    proportional speed loop on the q axis, computed from the true state (a trajectory generator, not a controller
    under test)."""
    Q, R = config.noise.Q_array, config.noise.R_array
    LQ, LR = np.linalg.cholesky(Q), np.linalg.cholesky(R)
    x = np.array([0.0, 0.0, omega_ref, theta0])
    X, U = [x], []
    for _ in range(n):
        s, c = math.sin(x[3]), math.cos(x[3])
        i_q = -2.0 * (x[2] - omega_ref)
        i_ref = np.array([c - s * i_q, s + c * i_q])
        u_t = (i_ref - co.a * x[:2] - co.b * x[2] * np.array([s, -c])) / co.c
        x = g(co, x, u_t) + LQ @ rng.standard_normal(4)
        X.append(x)
        U.append(u_t)
    X = np.array(X)
    y = X[:, :2] + rng.standard_normal((n + 1, 2)) @ LR.T
    return X, y, np.vstack([U, [0.0, 0.0]])


@pytest.mark.parametrize("offset", [1.0, -2.0, 3.0])
def test_converges_from_a_wrong_angle_at_30_rad_per_s(drive, offset):
    """At 30 rad/s (back-EMF 6 V), started ``offset`` rad off: the angle error is below 0.1 rad after 0.5 s and
    stays there, and the PLL's speed is within 3 rad/s of the truth on average."""
    co = coeffs(drive)
    X, y, u = noisy_trajectory(co, drive, 8000, 30.0, 0.7, np.random.default_rng(5))
    x0 = np.array([0.0, 0.0, 30.0, X[0, 3] + offset])
    xh, _, _ = run_observer(make_params(drive), x0, y, u)
    err = np.abs(wrap(xh[:, 3] - X[:, 3]))
    assert err[0] == pytest.approx(abs(wrap(offset)))
    assert err[4000:].max() < 0.1, err[4000:].max()
    assert np.sqrt(np.mean((xh[4000:, 2] - X[4000:, 2]) ** 2)) < 3.0


def test_a_large_gain_freezes_the_angle_error_at_low_speed(drive):
    """The reason for the default gain: at 10 rad/s a 0.5 rad error decays with ``k = 30 1/s`` but hardly with
    ``k = 1000 1/s`` (the slow rate ``omega^2 / k = 0.1 1/s``)."""
    co = coeffs(drive)
    X, y, u = noisy_trajectory(co, drive, 8000, 10.0, 0.2, np.random.default_rng(6))
    x0 = np.array([0.0, 0.0, 10.0, X[0, 3] + 0.5])
    e = {}
    for k in (30.0, 1000.0):
        xh, _, _ = run_observer(make_params(drive, gamma=k / co.Psi_pm**2), x0, y, u)
        e[k] = np.abs(wrap(xh[:, 3] - X[:, 3]))
    assert e[30.0][4000:].mean() < 0.1 < e[1000.0][4000:].mean()


def pll_response(wn, zeta, phi, dt):
    p = make_params(DriveConfig(), pll_bandwidth=wn, pll_damping=zeta)
    th, om = 0.0, 0.0
    out = np.empty((len(phi), 2))
    for k, f in enumerate(phi):
        th, om = pll_update(p.kp, p.ki, dt, th, om, f)
        out[k] = th, om
    return out


@pytest.mark.parametrize(("wn", "zeta"), [(1000.0, 1.0), (300.0, 0.5), (200.0, 2.0)])
def test_pll_step_response_is_the_second_order_closed_form(wn, zeta):
    """For a small angle step (linear regime) the tracking error follows ``E(s) = s / (s^2 + 2 zeta wn s + wn^2)``:
    ``e(t) = exp(-zeta wn t) (cos wd t - zeta / sqrt(1 - zeta^2) sin wd t)`` (under-damped), ``(1 - wn t) exp(-wn t)``
    (critical), the two real exponentials (over-damped). The discrete loop agrees to ``O(wn dt)``."""
    dt = 125e-6
    slowest = wn * (zeta - math.sqrt(zeta**2 - 1)) if zeta > 1 else zeta * wn
    n = round(10 / slowest / dt)
    step = 1e-3
    t = dt * np.arange(1, n + 1)
    e_num = (step - pll_response(wn, zeta, np.full(n, step), dt)[:, 0]) / step
    if zeta < 1:
        wd = wn * math.sqrt(1 - zeta**2)
        e_ref = np.exp(-zeta * wn * t) * (np.cos(wd * t) - zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    elif zeta == 1:
        e_ref = (1 - wn * t) * np.exp(-wn * t)
    else:
        r = math.sqrt(zeta**2 - 1)
        s1, s2 = -wn * (zeta - r), -wn * (zeta + r)
        e_ref = (s1 * np.exp(s1 * t) - s2 * np.exp(s2 * t)) / (s1 - s2)
    assert np.abs(e_num - e_ref).max() < 2 * wn * dt
    assert abs(e_num[-1]) < 1e-3  # settled
    if zeta < 1:  # the overshoot of an under-damped loop is there
        assert e_num.min() < -0.1


def test_pll_tracks_a_ramp_without_steady_error():
    """Type 2: a constant speed is followed with no steady angle error, and the speed estimate converges to it."""
    dt = 125e-6
    n = 8000
    phi = wrap(0.3 + 25.0 * dt * np.arange(1, n + 1))
    out = pll_response(1000.0, 1.0, phi, dt)
    assert np.abs(wrap(out[-1000:, 0] - phi[-1000:])).max() < 1e-9
    np.testing.assert_allclose(out[-1000:, 1], 25.0, rtol=1e-9)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"gamma": -1.0}, "gamma must be a finite number > 0"),
        ({"gamma": 1e9}, r"gamma Psi_pm\^2 dt = .* >= 2"),
        ({"pll_bandwidth": 0.0}, "pll_bandwidth must be a finite number > 0"),
        ({"pll_bandwidth": 1e5}, "too wide"),
        ({"pll_damping": float("nan")}, "pll_damping must be"),
        ({"var_omega": 0.0}, "var_omega must be"),
        ({"var_theta": "x"}, "var_theta must be"),
    ],
)
def test_bad_options_are_refused_with_one_line(options, message):
    with pytest.raises(ValueError, match=message) as exc:
        make_params(DriveConfig(), **options)
    assert "\n" not in str(exc.value)


def test_defaults_follow_the_docstring(drive):
    p = make_params(drive)
    co = coeffs(drive)
    assert p.gamma * co.Psi_pm**2 == pytest.approx(30.0)
    assert (p.kp, p.ki) == (2000.0, 1e6)
    assert (p.var_omega, p.var_theta) == (1.0, 0.01)


def test_publishes_measured_currents_and_the_stated_covariance(recorded_data):
    y, u, _ = recorded_data
    xh, Ph, nis = estimate_offline(y, u, estimator="flux-observer", scenario="seed-ptheta-1")
    np.testing.assert_array_equal(xh[:, :2], y)
    expected = np.zeros((4, 4))
    expected[2, 2], expected[3, 3] = 1.0, 0.01
    np.testing.assert_array_equal(Ph, np.broadcast_to(expected, Ph.shape))
    assert np.isnan(nis).all()
    assert np.all((xh[:, 3] > -np.pi) & (xh[:, 3] <= np.pi))


def test_nees_is_not_applicable_in_studies_and_trajectories():
    res = run_study("seed-ptheta-0.01", estimator="flux-observer", runs=3, horizon_s=0.05, seed=1)
    assert np.isnan(res.per_run["nees_mean"]).all() and math.isnan(res.summary["nees_mean"])
    assert np.isfinite(res.per_run["rmse_theta"]).all() and res.summary["diverged"] == 0
    tr = simulate("seed-ptheta-0.01", estimator="flux-observer", horizon_s=0.05, seed=1)
    assert math.isnan(tr.metrics["nees_mean"])
    assert tr.metrics["rmse_theta"] == pytest.approx(res.per_run["rmse_theta"][0], rel=1e-12)
    ekf = run_study("seed-ptheta-0.01", estimator="ekf", runs=3, horizon_s=0.05, seed=1)
    assert np.isfinite(ekf.per_run["nees_mean"]).all()  # the flag, not the study, makes it NaN


@pytest.mark.parametrize("controller", ["pi", "lqg", "cautious", "dual"])
def test_in_the_loop_with_every_controller(controller):
    res = run_study("seed-ptheta-0.01", estimator="flux-observer", controller=controller, runs=2, horizon_s=0.05)
    pr = res.per_run
    assert res.summary["diverged"] == 0 and np.all(pr["steps"] == 400)
    for k in ("loss", "rmse_omega", "rmse_theta"):
        assert np.isfinite(pr[k]).all(), k
    assert np.isnan(pr["nees_mean"]).all()


def test_pmsm_estimate_runs_it_offline(capsys, tmp_path, recorded_data):
    from pmsm.cli import main
    from pmsm.io.files import write_table

    y, u, _ = recorded_data
    rec = tmp_path / "rec.parquet"
    t = 125e-6 * np.arange(y.shape[0])
    write_table(rec, {"t": t, "i_alpha": y[:, 0], "i_beta": y[:, 1], "u_alpha": u[:, 0], "u_beta": u[:, 1]})
    out = tmp_path / "est.csv"
    with pytest.raises(SystemExit) as exc:
        main(["estimate", str(rec), "--estimator", "flux-observer", "--out", str(out)])
        raise SystemExit(0)
    assert int(exc.value.code or 0) == 0
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    xh, _, _ = estimate_offline(y, u, estimator="flux-observer", scenario="seed-ptheta-1")
    np.testing.assert_allclose(data[:, 1:5], xh, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(data[:, 7:9], np.broadcast_to([1.0, 0.01], (len(t), 2)))
