"""Square-root EKFs: the Householder kernel against numpy, the array updates against the
Kalman filter on linear models, equality with ``ekf`` / ``reduced-ekf`` on recorded seed-scenario data, and
the plug-ins in the loop with every controller."""

from __future__ import annotations

import numpy as np
import pytest

from pmsm.estimators.srekf import sr_predict, sr_update
from pmsm.loop.simulation import estimate_offline, run_study, simulate
from pmsm.model.params import DriveConfig, MotorParams, coeffs, psd_factor
from pmsm.numerics.linalg import lower_gram, tria_lower
from pmsm.truth.scenarios import Scenario, scenario_names

SEED_SCENARIOS = tuple(scenario_names("seed"))


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def recorded(scenario: str, horizon_s: float = 2.0, run: int = 3, seed: int = 0):
    """A closed-loop run (PI + EKF) of ``scenario``: measured currents ``y`` and applied voltages ``u``."""
    tr = simulate(scenario, seed=seed, run=run, horizon_s=horizon_s)
    d = tr.data
    y = np.column_stack([d["y_alpha"], d["y_beta"]])
    u = np.column_stack([d["u_alpha"], d["u_beta"]])
    u[-1] = 0.0  # never applied
    return y, u


# --- kernels ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("m", "k"), [(4, 8), (6, 6), (2, 6), (3, 3), (1, 4)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tria_lower_gives_the_cholesky_factor_of_m_mt(m, k, seed):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(m, k)) * np.logspace(0, -4, k)  # badly scaled columns
    W = M.copy()
    tria_lower(W, m, k)
    L = W[:, :m]
    assert np.all(W[:, m:] == 0.0) and np.all(np.triu(L, 1) == 0.0)
    np.testing.assert_allclose(L @ L.T, M @ M.T, rtol=1e-13, atol=1e-15 * np.abs(M @ M.T).max())
    R = np.linalg.qr(M.T, mode="r")  # LAPACK's Householder QR of M': M' = Q R, so M Q = R'
    np.testing.assert_allclose(L, (R * np.sign(np.diag(R))[:, None]).T, rtol=1e-9, atol=1e-12 * np.abs(L).max())


def test_tria_lower_of_a_rank_deficient_array_is_psd_and_exact():
    rng = np.random.default_rng(3)
    B = rng.normal(size=(4, 2))
    M = np.hstack([B, B @ rng.normal(size=(2, 3))])  # rank 2
    W = M.copy()
    tria_lower(W, 4, 5)
    L = W[:, :4]
    np.testing.assert_allclose(L @ L.T, M @ M.T, atol=1e-13)
    assert np.all(np.diag(L) >= 0.0) and np.sort(np.abs(np.diag(L)))[:2].max() < 1e-12


def test_tria_lower_leaves_an_already_triangular_array_alone():
    L0 = np.linalg.cholesky(np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]]))
    W = np.hstack([L0, np.zeros((3, 2))])
    tria_lower(W, 3, 5)
    np.testing.assert_array_equal(W[:, :3], L0)


def test_lower_gram():
    L = np.tril(np.random.default_rng(5).normal(size=(4, 4)))
    P = np.empty((4, 4))
    lower_gram(L, P)
    np.testing.assert_allclose(P, L @ L.T, rtol=1e-14)
    np.testing.assert_array_equal(P, P.T)


# --- the linear-Gaussian limit: the array updates are the Kalman filter --------------------------------


def kalman_numpy(A, C, Q, R, x0, P0, ys):
    """The standard Kalman filter (predict, then update in Joseph form) in plain numpy."""
    x, P = x0.copy(), P0.copy()
    xs, Ps, nis = [], [], []
    n = x.size
    for y in ys:
        x = A @ x
        P = A @ P @ A.T + Q
        S = C @ P @ C.T + R
        K = P @ C.T @ np.linalg.inv(S)
        r = y - C @ x
        nis.append(float(r @ np.linalg.solve(S, r)))
        x = x + K @ r
        M = np.eye(n) - K @ C
        P = M @ P @ M.T + K @ R @ K.T
        xs.append(x)
        Ps.append(P)
    return np.array(xs), np.array(Ps), np.array(nis)


@pytest.mark.parametrize(("n", "p"), [(4, 2), (2, 2), (3, 1)])
def test_array_updates_equal_the_kalman_filter_on_a_linear_model(n, p):
    """Direct kernel calls: ``sr_predict`` + ``sr_update`` on a random linear-Gaussian model with a singular,
    badly scaled Q (like the drive's, Q(4,4) = 1e-10) are the Kalman filter's recursion."""
    rng = np.random.default_rng(10 + n)
    A = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    A *= 0.99 / np.abs(np.linalg.eigvals(A)).max()  # stable, so rounding does not grow with the state
    C = rng.normal(size=(p, n))
    G = rng.normal(size=(n, n - 1))
    Q = G @ G.T * 1e-3  # rank n - 1
    Q[-1, -1] += 1e-10
    Rh = rng.normal(size=(p, p))
    R = Rh @ Rh.T + 0.01 * np.eye(p)
    x0 = rng.normal(size=n)
    B = rng.normal(size=(n, n))
    P0 = B @ B.T + np.eye(n)
    xt = x0 + np.linalg.cholesky(P0) @ rng.normal(size=n)
    ys = []
    for _ in range(200):  # data from the model itself
        xt = A @ xt + psd_factor(Q) @ rng.normal(size=n)
        ys.append(C @ xt + np.linalg.cholesky(R) @ rng.normal(size=p))
    xk, Pk, nisk = kalman_numpy(A, C, Q, R, x0, P0, ys)
    S = np.linalg.cholesky(P0)
    x = x0.copy()
    Nf, Rf = psd_factor(Q), np.linalg.cholesky(R)
    M = np.empty((n + p, n + p + n))
    e = np.empty(p)
    xp = np.empty(n)
    for k, y in enumerate(ys):
        xp[:] = A @ x
        sr_predict(A, S, Nf, M)
        nis = sr_update(S, C, Rf, y - C @ xp, xp, M, e)
        x = xp.copy()
        assert np.all(np.triu(S, 1) == 0.0)
        np.testing.assert_allclose(x, xk[k], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(S @ S.T, Pk[k], rtol=1e-9, atol=1e-12 * np.abs(Pk[k]).max())
        assert nis == pytest.approx(nisk[k], rel=1e-9, abs=1e-12)


def test_srekf_on_the_linear_limit_of_the_drive_is_the_kalman_filter():
    """With a vanishing magnet flux the drive model (3) is linear (currents ``a i + c u``, ``omega <- d omega``,
    ``theta <- theta + dt omega``): the whole plug-in then is the Kalman filter of that linear model."""
    config = DriveConfig(motor=MotorParams(Psi_pm=1e-200, B=0.5))  # B > 0: d < 1, a damped speed
    co = coeffs(config)
    assert co.b < 1e-190 and co.e < 1e-190 and co.d < 1.0
    A = np.diag([co.a, co.a, co.d, 1.0])
    A[3, 2] = co.dt
    Bu = np.zeros((4, 2))
    Bu[0, 0] = Bu[1, 1] = co.c
    C = np.eye(2, 4)
    rng = np.random.default_rng(20)
    n = 400
    u = rng.normal(scale=5.0, size=(n, 2))
    y = rng.normal(scale=0.3, size=(n, 2))
    x0 = np.array([0.1, -0.2, 1.0, 3.0])
    P0 = np.array([[0.02, 0.005, 0.0, 0.0], [0.005, 0.01, 0.0, 0.0], [0.0, 0.0, 0.01, 0.003], [0.0, 0.0, 0.003, 1.0]])
    sc = Scenario.simple(name="linear", description="a correlated prior", x0=x0, P0=P0)
    xh, Ph, _ = estimate_offline(y, u, estimator="srekf", scenario=sc, config=config)
    Q, R = config.noise.Q_array, config.noise.R_array
    x, P = x0.copy(), P0.copy()
    for k in range(1, n):
        x = A @ x + Bu @ u[k - 1]
        P = A @ P @ A.T + Q
        S = C @ P @ C.T + R
        K = P @ C.T @ np.linalg.inv(S)
        x = x + K @ (y[k] - C @ x)
        P = (np.eye(4) - K @ C) @ P @ (np.eye(4) - K @ C).T + K @ R @ K.T
        np.testing.assert_allclose(xh[k, :3], x[:3], rtol=1e-9, atol=1e-11)
        assert wrap(xh[k, 3] - x[3]) == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(Ph[k], P, rtol=1e-9, atol=1e-14)
    # a non-trivial recursion: the currents are learnt, the unobserved speed and angle drift apart
    assert Ph[-1, 0, 0] < 0.1 * P0[0, 0] and Ph[-1, 3, 3] > P0[3, 3] and Ph[-1, 2, 2] < 0.6 * P0[2, 2]


def test_reduced_srekf_on_the_linear_limit_is_the_kalman_prediction():
    """With a vanishing magnet flux the back-EMF observation (9) carries no information (``C = 0``) and model (8)
    is linear (``omega <- d omega``, ``theta <- theta + dt omega``): the reduced filter must then be the Kalman
    filter's prediction with ``Q_red`` (the update's gain is zero and its ``G R G'`` vanishes with ``e``)."""
    config = DriveConfig(motor=MotorParams(Psi_pm=1e-200, B=0.5))
    co = coeffs(config)
    A = np.array([[co.d, 0.0], [co.dt, 1.0]])
    rng = np.random.default_rng(22)
    n = 300
    u, y = rng.normal(scale=5.0, size=(n, 2)), rng.normal(scale=0.3, size=(n, 2))
    P0 = np.diag([0.01, 0.01, 0.2, 1.0])
    P0[2, 3] = P0[3, 2] = 0.1
    sc = Scenario.simple(name="linear", description="a correlated prior", x0=[0.0, 0.0, 2.0, 1.0], P0=P0)
    xh, Ph, _ = estimate_offline(y, u, estimator="reduced-srekf", scenario=sc, config=config)
    Q_red = config.noise.Q_array[2:, 2:]
    x, P = sc.x0[2:].copy(), P0[2:, 2:].copy()
    for k in range(1, n):
        x, P = A @ x, A @ P @ A.T + Q_red
        np.testing.assert_allclose(xh[k, 2], x[0], rtol=1e-12)
        assert wrap(xh[k, 3] - x[1]) == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(Ph[k, 2:, 2:], P, rtol=1e-10, atol=1e-16)
    assert Ph[-1, 2, 2] < P0[2, 2] and Ph[-1, 3, 3] > P0[3, 3]


# --- equal to the plain filters on recorded data of the seed scenarios ---------------------------------


@pytest.mark.parametrize("scenario", SEED_SCENARIOS)
@pytest.mark.parametrize(("plain", "sqrt"), [("ekf", "srekf"), ("reduced-ekf", "reduced-srekf")])
def test_square_root_filters_equal_the_plain_ones_on_recorded_data(scenario, plain, sqrt):
    y, u = recorded(scenario)  # 2 s, 16,000 samples
    xa, Pa, na = estimate_offline(y, u, estimator=plain, scenario=scenario)
    xb, Pb, nb = estimate_offline(y, u, estimator=sqrt, scenario=scenario)
    np.testing.assert_allclose(xb[:, :3], xa[:, :3], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(wrap(xb[:, 3] - xa[:, 3]), 0.0, atol=1e-9)
    np.testing.assert_allclose(Pb, Pa, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(nb[1:], na[1:], rtol=1e-9, atol=1e-12)
    # the recursions did something: the angle was learnt, the covariance left the prior
    first = 0 if plain == "ekf" else 2
    assert Pa[-1, 3, 3] < 0.7 * Pa[0, 3, 3] and np.ptp(xa[:, 2]) > 0.02
    assert np.all(np.linalg.eigvalsh(Pb[:, first:, first:]) > 0.0)


def test_square_root_filter_publishes_an_exactly_symmetric_covariance():
    y, u = recorded("seed-ptheta-1", horizon_s=0.25)
    for est in ("srekf", "reduced-srekf"):
        _, P, _ = estimate_offline(y, u, estimator=est, scenario="seed-ptheta-1")
        np.testing.assert_array_equal(P, np.swapaxes(P, 1, 2))


# --- in the loop ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("estimator", ["srekf", "reduced-srekf"])
@pytest.mark.parametrize("controller", ["pi", "lqg", "cautious", "dual"])
def test_in_the_loop_with_every_controller(estimator, controller):
    res = run_study("seed-ptheta-1", estimator=estimator, controller=controller, runs=2, horizon_s=0.04, seed=2)
    assert res.summary["diverged"] == 0
    assert np.all(res.per_run["steps"] == 320)
    assert np.all(np.isfinite(res.per_run["loss"])) and np.all(np.isfinite(res.per_run["nees_mean"]))


@pytest.mark.parametrize(("plain", "sqrt"), [("ekf", "srekf"), ("reduced-ekf", "reduced-srekf")])
def test_in_the_loop_the_square_root_filters_reproduce_the_plain_ones(plain, sqrt):
    """Closed loop, PI: the same runs give the same losses and estimation errors (to rounding)."""
    a = run_study("seed-ptheta-10", estimator=plain, runs=8, horizon_s=0.25, seed=4)
    b = run_study("seed-ptheta-10", estimator=sqrt, runs=8, horizon_s=0.25, seed=4)
    for k in ("loss", "rmse_omega", "rmse_theta", "nees_mean"):
        np.testing.assert_allclose(b.per_run[k], a.per_run[k], rtol=1e-7, err_msg=k)


# --- offline through the command line ------------------------------------------------------------------


@pytest.mark.parametrize("estimator", ["srekf", "reduced-srekf", "ukf"])
def test_pmsm_estimate_runs_the_new_estimators(tmp_path, capsys, estimator):
    from pmsm.cli import main
    from pmsm.io.files import write_table

    y, u = recorded("seed-ptheta-1", horizon_s=0.05)
    t = np.arange(y.shape[0]) * 125e-6
    rec = tmp_path / "rec.csv"
    write_table(rec, {"t": t, "i_alpha": y[:, 0], "i_beta": y[:, 1], "u_alpha": u[:, 0], "u_beta": u[:, 1]})
    out = tmp_path / "est.csv"
    with pytest.raises(SystemExit) as e:
        main(["estimate", str(rec), "--estimator", estimator, "--out", str(out)])
        raise SystemExit(0)
    assert (e.value.code or 0) == 0, capsys.readouterr().err
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    xh, Ph, _ = estimate_offline(y, u, estimator=estimator, scenario="seed-ptheta-1")
    np.testing.assert_allclose(data[:, 1:5], xh, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(data[:, 5:9], np.diagonal(Ph, axis1=1, axis2=2), rtol=1e-9, atol=1e-15)
