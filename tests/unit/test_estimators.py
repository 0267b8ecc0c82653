"""Estimators: the 4-state EKF against filterpy, the reduced EKF against a numpy transcription of its
equations, covariance sanity, and NEES / NIS consistency in the easy scenario."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import NEES_HORIZON_S, NEES_RUNS
from filterpy.kalman import ExtendedKalmanFilter
from scipy import stats

from pmsm.loop.simulation import estimate_offline
from pmsm.model.dynamics import g, jacobian_A
from pmsm.model.params import DriveConfig, coeffs
from pmsm.truth.scenarios import get_scenario


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


class PmsmEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the state transition of model (3)."""

    def __init__(self, co):
        super().__init__(dim_x=4, dim_z=2, dim_u=2)
        self.co = co

    def predict_x(self, u=0):
        self.x = g(self.co, self.x.ravel().copy(), np.asarray(u, dtype=float)).reshape(4, 1)


H = np.hstack([np.eye(2), np.zeros((2, 2))])


def make_filterpy_ekf(x0, P0, config):
    f = PmsmEKF(coeffs(config))
    f.x = np.array(x0, dtype=float).reshape(4, 1)
    f.P = np.array(P0, dtype=float)
    f.Q = config.noise.Q_array
    f.R = config.noise.R_array
    return f


def filterpy_bank_step(f, u, y):
    """One predict/update of filterpy's EKF with pmsm's conventions."""
    f.F = jacobian_A(f.co, f.x.ravel().copy())  # A at x(k-1|k-1), before the prediction
    f.predict(u=u)
    f.update(np.asarray(y, dtype=float).reshape(2, 1), HJacobian=lambda x: H, Hx=lambda x: x[:2])
    f.x[3, 0] = wrap(f.x[3, 0])  # pmsm wraps theta to (-pi, pi] after each update


def filterpy_run(y, u, scenario, config):
    sc = get_scenario(scenario)
    f = make_filterpy_ekf(sc.x0, sc.P0, config)
    n = y.shape[0]
    xs, Ps, nis = [f.x.ravel().copy()], [f.P.copy()], [math.nan]
    for k in range(1, n):
        filterpy_bank_step(f, u[k - 1], y[k])
        xs.append(f.x.ravel().copy())
        Ps.append(f.P.copy())
        nis.append((f.y.T @ f.SI @ f.y).item())
    return np.array(xs), np.array(Ps), np.array(nis)


def test_ekf_matches_filterpy(recorded_data):
    y, u, _ = recorded_data
    config = DriveConfig()
    xh, Ph, nis = estimate_offline(y, u, estimator="ekf", scenario="seed-ptheta-1", config=config)
    xf, Pf, nisf = filterpy_run(y, u, "seed-ptheta-1", config)
    assert xh.shape == (401, 4) and Ph.shape == (401, 4, 4)
    np.testing.assert_allclose(xh[:, :3], xf[:, :3], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(wrap(xh[:, 3] - xf[:, 3]), 0.0, atol=1e-9)
    np.testing.assert_allclose(Ph, Pf, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(nis[1:], nisf[1:], rtol=1e-9, atol=1e-12)
    assert math.isnan(nis[0])
    # the filter actually moved: not a comparison of two untouched priors
    assert Ph[-1, 3, 3] < 0.5 * Ph[0, 3, 3]
    assert np.ptp(xh[:, 2]) > 0.01 and np.ptp(xh[:, 0]) > 0.1


def test_ekf_theta_estimate_is_wrapped(recorded_data):
    y, u, _ = recorded_data
    xh, _, _ = estimate_offline(y, u, estimator="ekf", scenario="seed-ptheta-10")
    assert np.all((xh[:, 3] > -np.pi) & (xh[:, 3] <= np.pi))


def reduced_numpy(y, u, scenario, config):
    """The reduced EKF (docs/model.md, 'The reduced model (8)-(9)') as its module docstring states it, in plain
    numpy."""
    co = coeffs(config)
    Q = config.noise.Q_array
    R = config.noise.R_array
    R_z = Q[:2, :2] + (1 + co.a**2) * R
    sc = get_scenario(scenario)
    x = sc.x0[2:].copy()
    x[1] = wrap(x[1])
    P = sc.P0[2:, 2:].copy()
    xs, Ps, nis = [x.copy()], [P.copy()], [math.nan]
    for k in range(1, y.shape[0]):
        w, th = x
        # update [omega_t, theta_t] with z = y_{k} - a y_{k-1} - c u_{k-1} = b omega [sin, -cos]
        z = y[k] - co.a * y[k - 1] - co.c * u[k - 1]
        h = co.b * w * np.array([np.sin(th), -np.cos(th)])
        C = np.array([[co.b * np.sin(th), co.b * w * np.cos(th)], [-co.b * np.cos(th), co.b * w * np.sin(th)]])
        S = C @ P @ C.T + R_z
        K = P @ C.T @ np.linalg.inv(S)
        r = z - h
        nis.append(float(r @ np.linalg.solve(S, r)))
        x = x + K @ r
        M = np.eye(2) - K @ C
        P = M @ P @ M.T + K @ R_z @ K.T
        # predict with model (8) driven by the measured currents y_{k-1}
        w, th = x
        ia, ib = y[k - 1]
        A = np.array([[co.d, -co.e * (ib * np.sin(th) + ia * np.cos(th))], [co.dt, 1.0]])
        G = np.array([[-co.e * np.sin(th), co.e * np.cos(th)], [0.0, 0.0]])
        x = np.array([co.d * w + co.e * (ib * np.cos(th) - ia * np.sin(th)), th + co.dt * w])
        x[1] = wrap(x[1])
        P = A @ P @ A.T + Q[2:, 2:] + G @ R @ G.T
        xs.append(x.copy())
        Ps.append(P.copy())
    return np.array(xs), np.array(Ps), np.array(nis)


def test_reduced_ekf_matches_its_equations_in_numpy(recorded_data):
    y, u, _ = recorded_data
    config = DriveConfig()
    xh, Ph, nis = estimate_offline(y, u, estimator="reduced-ekf", scenario="seed-ptheta-1", config=config)
    xr, Pr, nisr = reduced_numpy(y, u, "seed-ptheta-1", config)
    np.testing.assert_allclose(xh[:, 2], xr[:, 0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(wrap(xh[:, 3] - xr[:, 1]), 0.0, atol=1e-9)
    np.testing.assert_allclose(Ph[:, 2:, 2:], Pr, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(nis[1:], nisr[1:], rtol=1e-9)
    # its belief publishes the measured currents with zero variance
    np.testing.assert_array_equal(xh[:, :2], y)
    assert np.all(Ph[:, :2, :] == 0.0) and np.all(Ph[:, :, :2] == 0.0)
    assert Ph[-1, 3, 3] < 0.5 * Ph[0, 3, 3]


@pytest.mark.parametrize("estimator", ["ekf", "reduced-ekf", "gsf"])
@pytest.mark.parametrize("scenario", ["seed-ptheta-1", "seed-ptheta-10"])
def test_covariances_stay_symmetric_and_psd(recorded_data, estimator, scenario):
    y, u, _ = recorded_data
    _, Ph, nis = estimate_offline(y, u, estimator=estimator, scenario=scenario)
    assert np.isfinite(Ph).all()
    np.testing.assert_array_equal(Ph, np.swapaxes(Ph, 1, 2))
    eig = np.linalg.eigvalsh(Ph)
    assert np.all(eig >= -1e-12 * eig.max(axis=1, keepdims=True))
    first = 0 if estimator == "ekf" else 2  # the reduced filter's current block is exactly zero
    est = np.linalg.eigvalsh(Ph[:, first:, first:])
    assert np.all(est > 0.0)
    assert np.all(nis[1:] >= 0.0)


def test_estimate_offline_validates_its_inputs():
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        estimate_offline(np.zeros((5, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        estimate_offline(np.zeros((5, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="at least 2"):
        estimate_offline(np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="unknown estimator"):
        estimate_offline(np.zeros((5, 2)), np.zeros((5, 2)), estimator="kf9")
    with pytest.raises(ValueError, match="unknown scenario"):
        estimate_offline(np.zeros((5, 2)), np.zeros((5, 2)), scenario="nope")


# --- consistency in the easy scenario (closed loop, PI on the estimate) ---------------------------


def _band(dof: int, runs: int, z: float = 2.576) -> tuple[float, float]:
    """A 99 % band for the mean over runs of per-run NEES time averages under consistency.

    Each time average of chi2(dof) values has mean ``dof`` and variance at most ``2 dof`` (the variance
    of one chi2(dof) value, Cauchy-Schwarz), and runs are independent, so by the CLT the mean over runs
    lies within ``dof +- z sqrt(2 dof / runs)``.
    """
    half = z * math.sqrt(2 * dof / runs)
    return dof - half, dof + half


def test_ekf_nees_is_consistent(ekf_study):
    pr = ekf_study.per_run
    assert ekf_study.summary["diverged"] == 0
    assert ekf_study.horizon_s == NEES_HORIZON_S
    nees = pr["nees_mean"]
    assert np.isfinite(nees).all()
    lo, hi = _band(4, NEES_RUNS)
    assert lo < nees.mean() < hi, nees.mean()
    assert ekf_study.summary["nees_mean"] == pytest.approx(nees.mean(), rel=1e-12)


def test_ekf_nis_mean_is_two(ekf_study):
    nis = ekf_study.per_run["nis_mean"]
    # innovations of a consistent filter are white: the grand mean over runs x steps of chi2(2) values
    # has sd 2 / sqrt(runs * steps) ~ 0.003; the band allows 6 sd
    n = NEES_RUNS * round(NEES_HORIZON_S / 125e-6)
    assert abs(nis.mean() - 2.0) < 6 * 2 / math.sqrt(n)


def test_ekf_nis_per_run_is_chi_square(ekf_study):
    # per run, steps * NIS mean ~ chi2(2 * steps); test the spread across runs with KS
    steps = round(NEES_HORIZON_S / 125e-6)
    s = ekf_study.per_run["nis_mean"] * steps
    assert stats.kstest(s, stats.chi2(2 * steps).cdf).pvalue > 0.01


def test_reduced_ekf_nees_is_near_two(reduced_study):
    """Over [omega, theta] (2 states) the reduced EKF is consistent within the same CLT band as the 4-state one,
    its white approximation of the coloured back-EMF noise notwithstanding (measured 1.88 in (1.64, 2.36))."""
    nees = reduced_study.per_run["nees_mean"]
    assert reduced_study.summary["diverged"] == 0
    assert np.isfinite(nees).all()
    assert nees.var() < 2 * 2  # the band's premise: a per-run time average varies less than one chi2(2) value
    lo, hi = _band(2, NEES_RUNS)
    assert lo < nees.mean() < hi, nees.mean()


@pytest.mark.parametrize(("estimator", "first"), [("ekf", 0), ("reduced-ekf", 2), ("gsf", 0)])
def test_nees_recomputed_from_a_recorded_trajectory(estimator, first):
    """The engine's NEES metric is the mean over t = 1..N of e' P^-1 e over the estimated states, with the
    full covariances rebuilt by the offline filter (bit-identical beliefs) and the angle error wrapped."""
    from pmsm.loop.simulation import simulate

    tr = simulate("seed-ptheta-1", estimator=estimator, seed=2, run=1, horizon_s=0.05)
    d = tr.data
    y = np.column_stack([d["y_alpha"], d["y_beta"]])
    u = np.column_stack([d["u_alpha"], d["u_beta"]])
    xh, Ph, _ = estimate_offline(y, u, estimator=estimator, scenario="seed-ptheta-1")
    x = np.column_stack([d[c] for c in ("i_alpha", "i_beta", "omega", "theta")])
    e = xh - x
    e[:, 3] = wrap(e[:, 3])
    q = [float(e[t, first:] @ np.linalg.solve(Ph[t, first:, first:], e[t, first:])) for t in range(1, len(e))]
    assert tr.metrics["nees_mean"] == pytest.approx(np.mean(q), rel=1e-9)
    assert 0.5 < tr.metrics["nees_mean"] < 100


def test_reduced_ekf_nis_mean_is_two(reduced_study):
    nis = reduced_study.per_run["nis_mean"]
    assert abs(nis.mean() - 2.0) < 0.02
