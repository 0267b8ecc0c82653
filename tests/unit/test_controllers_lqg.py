"""The LQG-family controllers: certainty-equivalent LQG, cautious LQG and the poor-man's dual LQG."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from pmsm.controllers import CONTROLLERS, cautious, dual, lqg
from pmsm.controllers.lq import dlq_gain
from pmsm.loop.simulation import run_study
from pmsm.model.dynamics import g, input_matrix, jacobian_A, jacobian_A_into
from pmsm.model.params import DriveConfig, coeffs
from pmsm.numerics.linalg import inv2, sandwich_add4

OMEGA_BAR = 1.0015
X_NAN = np.full(4, np.nan)  # the true state: only oracles may read it


def _beliefs(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        xh = np.array([0.3 * rng.normal(), 0.3 * rng.normal(), 1.0 + 0.2 * rng.normal(), rng.uniform(-3.1, 3.1)])
        M = 0.1 * rng.normal(size=(4, 4))
        yield xh, M @ M.T + np.diag([1e-3, 1e-3, 1e-2, 0.5])


def _u(ctrl, params, xh, Ph, omega_bar=OMEGA_BAR):
    ws = np.zeros(ctrl.work_size(params))
    ctrl.init(params, ws)
    u = np.zeros(2)
    ctrl.step(params, ws, xh, Ph, X_NAN, np.full(1, omega_bar), 0, u)
    return u


def test_registry_and_options():
    assert CONTROLLERS["lqg"].options == ("v", "h")
    assert CONTROLLERS["cautious"].options == ("v", "h")
    assert CONTROLLERS["dual"].options == ("v", "h", "lam")


@pytest.mark.parametrize("h", [2, 15])
def test_ce_lqg_is_the_alpha_beta_problem_on_the_linearisation_at_the_estimate(drive, co, h):
    """The d-q formulation equals the seed's LQ law (docs/model.md, 'LQG, cautious and dual control') on A =
    jacobian_A(xh), z = [x - x_bar; 1], any free x_bar."""
    p = lqg.make_params(drive, v=1e-4, h=h)
    rng = np.random.default_rng(5)
    for xh, Ph in _beliefs(4):
        A = jacobian_A(co, xh)
        x_bar = np.array([rng.normal(), rng.normal(), OMEGA_BAR, rng.normal()])  # only omega is weighted
        At = np.zeros((5, 5))
        At[:4, :4] = A
        At[:4, 4] = g(co, xh, np.zeros(2)) - x_bar + A @ (x_bar - xh)
        At[4, 4] = 1.0
        Bt = np.vstack([input_matrix(co), np.zeros((1, 2))])
        Xi = np.zeros((5, 5))
        Xi[2, 2] = 1.0
        L, _ = dlq_gain(At, Bt, Xi, 1e-4 * np.eye(2), h)
        u_ref = L @ np.append(xh - x_bar, 1.0)
        assert np.max(np.abs(u_ref)) < co.u_max  # below the voltage limit
        np.testing.assert_allclose(_u(lqg.LQG, p, xh, Ph), u_ref, rtol=1e-9, atol=1e-12)


def test_horizon_one_gives_no_input(drive):
    p = lqg.make_params(drive, h=1)
    for xh, Ph in _beliefs(2):
        np.testing.assert_array_equal(_u(lqg.LQG, p, xh, Ph), 0.0)


def test_voltage_limit_is_applied(drive, co):
    p = lqg.make_params(drive, v=1e-8, h=30)
    xh = np.array([0.0, 0.0, -20.0, 0.3])
    u = _u(lqg.LQG, p, xh, np.eye(4) * 1e-3, omega_bar=20.0)
    assert math.hypot(*u) == pytest.approx(co.u_max, rel=1e-12)


@pytest.mark.parametrize("scale", [1e-10, 1e-14])
def test_cautious_tends_to_ce_lqg_as_the_covariance_vanishes(drive, scale):
    pl = lqg.make_params(drive, v=2e-5, h=8)
    pc = cautious.make_params(drive, v=2e-5, h=8)
    for xh, Ph in _beliefs(5, seed=1):
        u_ce = _u(lqg.LQG, pl, xh, Ph)
        u_c = _u(cautious.CAUTIOUS, pc, xh, scale * Ph)
        np.testing.assert_allclose(u_c, u_ce, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(_u(cautious.CAUTIOUS, pc, xh, 0.0 * Ph), u_ce, rtol=1e-12, atol=1e-12)


def test_cautious_acts_less_when_the_angle_is_unknown(drive):
    """A speed error with the angle unknown: the torque direction is a gamble, so the cautious input is small."""
    pl = lqg.make_params(drive, v=1e-5, h=10)
    pc = cautious.make_params(drive, v=1e-5, h=10)
    xh = np.array([0.0, 0.0, 0.6, 0.4])
    P = np.diag([1e-3, 1e-3, 1e-2, 10.0])
    u_ce = _u(lqg.LQG, pl, xh, P)
    u_c = _u(cautious.CAUTIOUS, pc, xh, P)
    assert np.linalg.norm(u_c) < 0.2 * np.linalg.norm(u_ce)
    # it grows back as the angle becomes known (for small P slightly above CE: the mean torque gain E cos is < 1)
    norms = [np.linalg.norm(_u(cautious.CAUTIOUS, pc, xh, np.diag([1e-3, 1e-3, 1e-2, pt]))) for pt in (10, 3, 1, 0.3)]
    assert norms == sorted(norms)
    np.testing.assert_allclose(_u(cautious.CAUTIOUS, pc, xh, np.diag([1e-3, 1e-3, 1e-2, 0.0])), u_ce, rtol=1e-12)


@pytest.mark.parametrize("P", [0.0, 1e-9, 1e-4, 1e-3, 0.02, 0.7, 3.0, 10.0, 1e3])
def test_angle_nodes_match_the_trigonometric_moments(P):
    s, w1, lam = cautious.angle_nodes(P)
    w0 = 1.0 - 2.0 * w1
    assert 1.0 / 6.0 - 1e-12 <= w1 <= 1.0 / 3.0 + 1e-12
    assert w0 + 2 * w1 * math.cos(s) == pytest.approx(math.exp(-P / 2), abs=1e-13)
    assert w0 + 2 * w1 * math.cos(2 * s) == pytest.approx(math.exp(-2 * P), abs=1e-13)
    assert 2 * w1 * lam**2 == pytest.approx(P, rel=1e-12, abs=1e-300)
    if 0 < P < 1e-3:  # the unscented transform with n + kappa = 3
        assert s == pytest.approx(math.sqrt(3 * P), rel=2 * P)
    if P > 100:
        assert (s, w1) == pytest.approx((2 * math.pi / 3, 1 / 3), rel=1e-12)


def test_dual_term_vanishes_when_lam_is_zero(drive):
    pl = lqg.make_params(drive, v=3e-4, h=12)
    pd = dual.make_params(drive, v=3e-4, h=12, lam=0.0)
    for xh, Ph in _beliefs(5, seed=2):
        np.testing.assert_array_equal(_u(dual.DUAL, pd, xh, Ph), _u(lqg.LQG, pl, xh, Ph))


@pytest.mark.parametrize("lam", [10.0, 1e3, 1e5])
def test_dual_input_minimises_lq_cost_plus_predicted_speed_variance(drive, co, lam):
    """The closed form equals a numerical minimum of (u - u*)' G (u - u*) + lam P_{t+2}[omega, omega](u)."""
    pd = dual.make_params(drive, lam=lam)
    Q, R = drive.noise.Q_array, drive.noise.R_array
    for xh, Ph in _beliefs(2, seed=3):
        ws = np.zeros(dual.DUAL.work_size(pd))
        ud, uq, c, s = lqg.ce_action(pd.lq, ws, xh, np.full(1, OMEGA_BAR), 0)
        G = ws[lqg.RW_G : lqg.RW_G + 4].reshape(2, 2).copy()
        A = jacobian_A(co, xh)
        Pp = A @ Ph @ A.T + Q
        P1 = Pp - Pp[:, :2] @ np.linalg.solve(Pp[:2, :2] + R, Pp[:2])

        def J(w, ud=ud, uq=uq, c=c, s=s, G=G, P1=P1, xh=xh):
            x1 = g(co, xh, np.array([c * w[0] - s * w[1], s * w[0] + c * w[1]]))
            A1 = jacobian_A(co, x1)
            du = w - np.array([ud, uq])
            return du @ G @ du + lam * (A1 @ P1 @ A1.T + Q)[2, 2]

        best = minimize(J, np.array([ud, uq]), method="Nelder-Mead", options={"xatol": 1e-11, "fatol": 1e-18})
        u_dq = np.array(dual.dual_correction(pd, ws, xh, Ph, ud, uq, c, s))
        assert J(u_dq) <= best.fun + 1e-12 * max(1.0, abs(best.fun))
        np.testing.assert_allclose(u_dq, best.x, rtol=1e-5, atol=1e-6)


def test_dual_covariance_terms_are_the_dense_product_bit_for_bit(drive, co):
    """The dual term's sparse P_{t+1|t+1}[:, theta] equals the dense A Ph A' + Q and update, bit for bit."""
    Q, R = drive.noise.Q_array, drive.noise.R_array
    rng = np.random.default_rng(11)
    A = np.empty((4, 4))
    tmp = np.empty((4, 4))
    Pp = np.empty((4, 4))
    for k in range(500):
        xh = rng.normal(size=4) * [1.0, 1.0, 20.0, 3.0]
        F = rng.normal(size=(4, 4)) * rng.choice([1e-4, 1e-2, 1.0, 10.0], size=4)
        Ph = F @ F.T
        if k % 5 == 0:
            Ph[0, 1] = Ph[1, 0] = 0.0
        jacobian_A_into(co, xh, A)
        sandwich_add4(A, Ph, Q, tmp, Pp)
        s00, s01, s10, s11, _ = inv2(Pp[0, 0] + R[0, 0], Pp[0, 1] + R[0, 1], Pp[1, 0] + R[1, 0], Pp[1, 1] + R[1, 1])
        want = [
            Pp[i, 3] - (Pp[i, 0] * s00 + Pp[i, 1] * s10) * Pp[0, 3] - (Pp[i, 0] * s01 + Pp[i, 1] * s11) * Pp[1, 3]
            for i in range(4)
        ]
        got = dual.speed_variance_terms(co, Q, R, xh, Ph, math.sin(xh[3]), math.cos(xh[3]))
        assert list(got) == want


@pytest.mark.parametrize("name", ["lqg", "cautious", "dual"])
def test_closed_loop_reaches_the_requested_speed_in_the_easy_scenario(name):
    res = run_study("seed-ptheta-0.01", controller=name, runs=20, horizon_s=1.0, seed=7, threads=2)
    pr = res.per_run
    assert res.summary["diverged"] == 0 and res.summary["wrong_direction"] == 0
    assert np.all(pr["omega_tail_mean"] > 0.5)
    assert abs(np.mean(pr["omega_tail_mean"]) - OMEGA_BAR) < 0.05


@pytest.mark.parametrize("estimator", ["reduced-ekf", "gsf"])
@pytest.mark.parametrize("name", ["lqg", "cautious", "dual"])
def test_runs_with_other_estimators(name, estimator):
    res = run_study("seed-ptheta-1", estimator=estimator, controller=name, runs=4, horizon_s=0.1, threads=1)
    assert res.summary["diverged"] == 0
    assert np.all(np.isfinite(res.per_run["loss"]))


@pytest.mark.parametrize(
    ("name", "options", "message"),
    [
        ("lqg", {"v": 0.0}, r"v \(input weight, Upsilon = v I\) must be a finite number > 0, got 0.0"),
        ("lqg", {"v": -1}, "v .* must be a finite number > 0, got -1"),
        ("cautious", {"v": float("nan")}, "v .* must be a finite number > 0"),
        ("lqg", {"h": 0}, r"h \(horizon in samples\) must be an integer from 1 to 1000, got 0"),
        ("cautious", {"h": 2.5}, "h .* must be an integer from 1 to 1000, got 2.5"),
        ("lqg", {"h": 1001}, "h .* must be an integer from 1 to 1000, got 1001"),
        ("dual", {"h": True}, "h .* must be an integer from 1 to 1000, got True"),
        ("dual", {"h": "10"}, "h .* must be an integer from 1 to 1000, got '10'"),
        ("dual", {"lam": -1e-3}, r"lam \(dual weight\) must be a finite number >= 0, got -0.001"),
        ("dual", {"lam": float("inf")}, "lam .* must be a finite number >= 0"),
    ],
)
def test_bad_options_raise_one_clear_line(name, options, message):
    with pytest.raises(ValueError, match=message) as err:
        CONTROLLERS[name].make_params(DriveConfig(), **options)
    assert "\n" not in str(err.value)


def test_unknown_option_is_rejected_by_name():
    with pytest.raises(ValueError, match="controller 'lqg' has no option 'lam'; its options are v, h"):
        run_study("seed-ptheta-0.01", controller="lqg", runs=1, horizon_s=0.01, controller_options={"lam": 1.0})


def test_integral_float_horizon_is_accepted(drive):
    assert lqg.make_params(drive, h=12.0).h == 12
    assert isinstance(dual.make_params(drive, h=np.int64(7)).lq.h, int)


def test_steps_ignore_the_true_state_and_allocate_no_output(drive):
    """The LQ family reads only the belief: a NaN true state leaves the input finite and unchanged."""
    for ctrl in (lqg.LQG, cautious.CAUTIOUS, dual.DUAL):
        p = ctrl.make_params(drive)
        xh, Ph = next(_beliefs(1, seed=9))
        u = _u(ctrl, p, xh, Ph)
        assert np.all(np.isfinite(u))
        ws = np.zeros(ctrl.work_size(p))
        u2 = np.zeros(2)
        ctrl.step(p, ws, xh, Ph, np.zeros(4), np.full(1, OMEGA_BAR), 0, u2)
        np.testing.assert_array_equal(u, u2)


def test_coefficients_come_from_the_config():
    cfg = DriveConfig.model_validate({"motor": {"Ls": 0.004}})
    assert lqg.make_params(cfg).co == coeffs(cfg)
    assert lqg.make_params(cfg).B[0, 0] == pytest.approx(cfg.motor.dt / 0.004)
