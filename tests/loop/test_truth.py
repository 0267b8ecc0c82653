"""The realistic truth: the continuous plant against scipy, the inverter's and the sensor's non-idealities,
the plant's own parameters, time-varying requests and loads in the metrics, lost lock on a hand-made
trajectory, and the LQ controllers' request preview against a numpy dynamic programme."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit
from scipy.integrate import solve_ivp

from pmsm.controllers import lqg
from pmsm.controllers.lq import NO_AFF, riccati_kernel, riccati_work_size
from pmsm.loop.engine import LOCK_MIN_S, LOCK_START_S
from pmsm.loop.simulation import simulate
from pmsm.model.dynamics import g, g_dq
from pmsm.model.params import Coeffs, DriveConfig, MotorParams, NoiseModel, coeffs
from pmsm.model.transforms import clarke, inv_clarke, wrap_angle
from pmsm.plugins.contracts import Estimator
from pmsm.truth.inverter import dead_time_error
from pmsm.truth.plants import continuous_step, make_continuous_params
from pmsm.truth.scenarios import Prior, Profile, Scenario, Truth

DT = 125e-6
QUIET = NoiseModel(Q=[0.0, 0.0, 0.0, 0.0], R=[0.0006, 0.0006])  # a deterministic plant, the seed's sensor


def model1(co: Coeffs, u: np.ndarray, T_L: float):
    def f(_t, x):
        s, c = math.sin(x[3]), math.cos(x[3])
        return [
            -co.Rs / co.Ls * x[0] + co.Psi_pm / co.Ls * x[2] * s + u[0] / co.Ls,
            -co.Rs / co.Ls * x[1] - co.Psi_pm / co.Ls * x[2] * c + u[1] / co.Ls,
            co.kp * co.p**2 * co.Psi_pm / co.J * (x[1] * c - x[0] * s) - co.B / co.J * x[2] - co.p / co.J * T_L,
            x[2],
        ]

    return f


def _rk4(config: DriveConfig, n_sub: int, x, u, T_L):
    out = np.empty(4)
    continuous_step(
        make_continuous_params(config.model_copy(update={"noise": QUIET}), n_sub), x, u, T_L, np.zeros(6), out
    )
    return out


def test_continuous_plant_matches_solve_ivp_on_a_noiseless_trajectory():
    config = DriveConfig(motor=MotorParams(B=0.01))
    co = coeffs(config)
    rng = np.random.default_rng(3)
    x = np.array([0.4, -0.2, 3.0, 0.3])
    for k in range(40):  # 40 samples with changing voltages and loads
        u = rng.normal(0.0, 5.0, 2)
        T_L = 0.3 * math.sin(0.2 * k)
        ref = solve_ivp(model1(co, u, T_L), (0.0, DT), x, rtol=1e-10, atol=1e-12, method="DOP853").y[:, -1]
        got = _rk4(config, 10, x, u, T_L)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10)
        x = ref


def test_rotated_sine_and_cosine_are_those_of_the_sum():
    from pmsm.truth.plants import _rotated

    rng = np.random.default_rng(0)
    offsets = np.concatenate([rng.uniform(-0.1, 0.1, 100), rng.uniform(-2, 2, 100)])
    for th, d in zip(rng.uniform(-4, 4, 200), offsets, strict=True):
        s, c = _rotated(math.sin(th), math.cos(th), d)
        assert abs(s - math.sin(th + d)) < 2e-15 and abs(c - math.cos(th + d)) < 2e-15  # th + d rounds too


def test_continuous_plant_converges_at_fourth_order_in_n_sub():
    config = DriveConfig(motor=MotorParams(dt=2e-3))  # a long sample so that the RK4 error is visible
    co = coeffs(config)
    x = np.array([2.0, -1.0, 300.0, 0.5])
    u, T_L = np.array([20.0, -10.0]), 0.5
    ref = solve_ivp(model1(co, u, T_L), (0.0, co.dt), x, rtol=1e-13, atol=1e-13, method="DOP853").y[:, -1]
    errors = [np.max(np.abs(_rk4(config, n, x, u, T_L) - ref)) for n in (2, 4, 8, 16)]
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > 12.0) & (ratios < 20.0)), (errors, ratios)  # 2^4 = 16


def test_euler_model_3_departs_from_the_continuous_plant_at_second_order():
    """Model (3)'s step is model (1)'s to O(dt^2): halving dt quarters the one-step difference."""
    x = np.array([0.3, -0.4, 1.0, 0.7])
    u = np.array([3.0, -2.0])
    diffs = []
    for dt in (4e-4, 2e-4, 1e-4):
        config = DriveConfig(motor=MotorParams(dt=dt))
        diffs.append(np.abs(g(coeffs(config), x, u) - _rk4(config, 100, x, u, 0.0))[:3])
    ratios = np.array(diffs[:-1]) / np.array(diffs[1:])
    assert np.all((ratios > 3.6) & (ratios < 4.4)), ratios


def test_dead_time_error_is_the_clarke_transform_of_the_phase_errors():
    rng = np.random.default_rng(1)
    for _ in range(50):
        i_ab = rng.normal(size=2)
        U = rng.uniform(0.1, 3.0)
        phases = inv_clarke(i_ab)
        expected = clarke(-U * np.sign(phases))
        np.testing.assert_allclose(dead_time_error(U, i_ab[0], i_ab[1]), expected, rtol=0, atol=1e-14)


def _scenario(truth: Truth, load: Profile | None = None, reference: Profile | None = None) -> Scenario:
    return Scenario(
        name="t",
        horizon_s=0.05,
        prior=Prior(x0=[0.0, 0.0, 1.0, 1.0], P0=np.zeros((4, 4)).tolist()),
        truth=truth,
        load=load or Profile.constant(0.0),
        reference=reference or Profile.constant(1.0015),
    )


def _columns(tr, *names):
    return np.column_stack([tr.data[n] for n in names])


def _replay_plant(step, tr, co, delay=0, U_dt=0.0, T_L=None):
    """Recompute x_{t+1} from the recorded x_t and u_t with the given plant function."""
    x = _columns(tr, "i_alpha", "i_beta", "omega", "theta")
    u = _columns(tr, "u_alpha", "u_beta")
    load = tr.data["T_L"] if T_L is None else T_L
    worst = 0.0
    for t in range(x.shape[0] - 1):
        ua = (u[t - 1] if t > 0 else np.zeros(2)) if delay else u[t].copy()
        if U_dt:
            ua = ua + np.asarray(dead_time_error(U_dt, x[t, 0], x[t, 1]))
        nxt = step(co, x[t], ua, load[t])
        d = nxt - x[t + 1]
        d[3] = wrap_angle(d[3])
        worst = max(worst, float(np.max(np.abs(d))))
    return worst


def test_the_plant_receives_the_delayed_voltage_with_the_dead_time_error():
    cfg = DriveConfig(noise=QUIET)
    co = coeffs(cfg)
    sc = _scenario(Truth(delay_samples=1, inverter={"dead_time_voltage": 0.8}))
    tr = simulate(sc, config=cfg, seed=1)
    assert _replay_plant(g, tr, co, delay=1, U_dt=0.8) < 1e-12
    assert _replay_plant(g, tr, co) > 1e-3  # the undelayed, ideal voltage would not give this trajectory


def test_the_plant_uses_its_own_parameters_and_the_load_profile():
    cfg = DriveConfig(noise=QUIET)
    load = Profile(points=[[0.0, 0.0], [0.02, 0.0], [0.02, 0.7]])
    sc = _scenario(Truth(motor={"Psi_pm": 0.18, "Rs": 0.35}), load=load)
    tr = simulate(sc, config=cfg, seed=2)
    plant_co = coeffs(DriveConfig(motor=MotorParams(Psi_pm=0.18, Rs=0.35)))
    np.testing.assert_array_equal(tr.data["T_L"][:-1], load.sample(400, DT))
    assert _replay_plant(g, tr, plant_co) < 1e-12
    assert _replay_plant(g, tr, coeffs(cfg)) > 1e-4


def test_salient_and_continuous_truths_are_those_plants():
    cfg = DriveConfig(noise=QUIET)
    motor = {"Ld": 0.003465, "Lq": 0.0051975}
    tr = simulate(_scenario(Truth(plant="salient-dq", motor=motor)), config=cfg, seed=0)
    assert _replay_plant(g_dq, tr, coeffs(DriveConfig(motor=MotorParams(**motor)))) < 1e-12
    tr = simulate(_scenario(Truth(plant="continuous", n_sub=3)), config=cfg, seed=0)
    assert _replay_plant(lambda co, x, u, T_L: _rk4(cfg, 3, x, u, T_L), tr, coeffs(cfg)) < 1e-12


def test_the_sensor_adds_offset_gain_noise_and_quantization():
    cfg = DriveConfig()
    sensor = {"offset": [0.002, -0.001], "gain": [1.02, 0.97]}
    sc = _scenario(Truth(sensor=sensor)).model_copy(update={"horizon_s": 2.0})
    tr = simulate(sc, config=cfg, seed=4)
    i = _columns(tr, "i_alpha", "i_beta")
    y = _columns(tr, "y_alpha", "y_beta")
    v = y - (np.array(sensor["gain"]) * i + np.array(sensor["offset"]))
    n = v.shape[0]
    R = cfg.noise.R_array
    np.testing.assert_allclose(v.mean(axis=0), 0.0, atol=4.0 * math.sqrt(R[0, 0] / n))  # 4 s.e. of the mean
    np.testing.assert_allclose(np.cov(v.T), R, rtol=4.0 * math.sqrt(2.0 / n), atol=4.0 * R[0, 0] / math.sqrt(n))
    step = 0.01
    tr = simulate(_scenario(Truth(sensor={"quantization": step})), config=cfg, seed=4)
    y = _columns(tr, "y_alpha", "y_beta")
    np.testing.assert_allclose(y / step, np.round(y / step), rtol=0, atol=1e-9)
    assert np.max(np.abs(y - _columns(tr, "i_alpha", "i_beta"))) < 6 * math.sqrt(R[0, 0]) + step


def test_metrics_follow_a_time_varying_request():
    ref = Profile(points=[[0.0, 1.0], [0.01, 1.0], [0.03, -2.0]])
    tr = simulate(_scenario(Truth(), reference=ref), controller="oracle", seed=0)
    w, wb = tr.data["omega"], tr.data["omega_bar"]
    np.testing.assert_array_equal(wb, ref.sample(401, DT))
    assert tr.metrics["speed_loss"] == pytest.approx(np.sum((w[1:] - wb[1:]) ** 2), rel=1e-12)
    tail = slice(400 - 400 // 4, 401)  # t = N - N//4 .. N
    assert tr.metrics["omega_tail_mean"] == pytest.approx(np.mean(w[tail]), rel=1e-12)
    assert np.mean(wb[tail]) < 0
    assert tr.metrics["wrong_direction"] == float(np.mean(w[tail]) * np.mean(wb[tail]) < 0)


# --- lost lock on a hand-made trajectory -------------------------------------------------------------------
# A deterministic plant (Q = 0, P0 = 0) and an "estimator" that integrates the plant's own model from the
# exact initial state, so its belief is the truth, except for an angle offset of 0.75 pi in chosen windows.
WINDOWS = np.array([[1000, 3000], [5000, 5300], [6000, 6400], [7800, 8000]])  # in samples, [start, end)


@njit
def _follower_init(p, x0, P0, y0, xh, Ph, st):
    for i in range(4):
        xh[i] = x0[i]
        for j in range(4):
            Ph[i, j] = 1.0 if i == j else 0.0
    return (x0.copy(), np.zeros(1))


@njit
def _follower_step(p, xh, Ph, ws, u, y):
    xs, count = ws
    co, windows = p
    s, c = math.sin(xs[3]), math.cos(xs[3])
    n0 = co.a * xs[0] + co.b * xs[2] * s + co.c * u[0]
    n1 = co.a * xs[1] - co.b * xs[2] * c + co.c * u[1]
    n2 = co.d * xs[2] + co.e * (xs[1] * c - xs[0] * s)
    n3 = xs[3] + co.dt * xs[2]
    xs[0], xs[1], xs[2], xs[3] = n0, n1, n2, n3
    count[0] += 1.0
    off = 0.0
    for k in range(windows.shape[0]):
        if windows[k, 0] <= count[0] < windows[k, 1]:
            off = 0.75 * math.pi
    for i in range(4):
        xh[i] = xs[i]
    xh[3] = wrap_angle(xs[3] + off)
    return 0.0


FOLLOWER = Estimator(
    "follower", "the truth plus a scheduled angle offset (test only)", _follower_init, _follower_step,
    lambda config: (coeffs(config), WINDOWS.astype(np.float64)),
)  # fmt: skip


def test_lost_lock_counts_long_episodes_after_the_first_quarter_second():
    sc = _scenario(Truth()).model_copy(update={"horizon_s": 1.0})
    tr = simulate(sc, estimator=FOLLOWER, controller="oracle", config=DriveConfig(noise=QUIET), seed=0)
    err = np.abs(wrap_angle_array(tr.data["theta_hat"] - tr.data["theta"]))
    start, n_min = round(LOCK_START_S / DT), round(LOCK_MIN_S / DT)
    assert (start, n_min) == (2000, 400)
    # by hand: [1000, 3000) counts from sample 2001 (999 samples); [5000, 5300) is too short (300);
    # [6000, 6400) is exactly 50 ms (400); [7800, 8000) runs to the end but is too short (200)
    expected = (999 + 400) * DT
    assert tr.metrics["lost_lock"] == 1.0
    assert tr.metrics["lost_lock_s"] == pytest.approx(expected, rel=1e-12)
    assert np.sum(err[1:] > math.pi / 2) == 2000 + 300 + 400 + 200  # the belief is the truth elsewhere
    sc_short = sc.model_copy(update={"horizon_s": 0.75})
    tr = simulate(sc_short, estimator=FOLLOWER, controller="oracle", config=DriveConfig(noise=QUIET), seed=0)
    assert tr.metrics["lost_lock_s"] == pytest.approx(999 * DT, rel=1e-12)


def wrap_angle_array(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


# --- the LQ controllers' preview --------------------------------------------------------------------------


def _dp_reference(As, B, Xi, U):
    """Finite-horizon LQ with stage matrices As[k] (k = 0..h-1): the textbook recursion (docs/model.md, 'LQG, cautious
    and dual control')."""
    S = Xi.copy()
    for A in As[::-1]:
        G = B.T @ S @ B + U
        L = -np.linalg.solve(G, B.T @ S @ A)
        S1 = S
        S = A.T @ (S - S @ B @ np.linalg.solve(G, B.T @ S)) @ A + Xi
    return L, S, S1


def test_time_varying_riccati_matches_the_textbook_recursion():
    rng = np.random.default_rng(7)
    n, m, h = 5, 2, 6
    A0 = rng.normal(size=(n, n)) * 0.5
    B = rng.normal(size=(n, m))
    Xi = np.diag([0.0, 0.0, 1.0, 0.0, 0.0])
    U = 1e-2 * np.eye(m)
    aff = rng.normal(size=(h, n))
    As = []
    for k in range(h):
        A = A0.copy()
        A[:, 4] = aff[k]
        As.append(A)
    L, K, S1, S0 = np.empty((m, n)), np.empty((m, n)), np.empty((n, n)), np.empty((n, n))
    riccati_kernel(n, m)(A0, B, Xi, U, h, L, K, S1, S0, np.empty(riccati_work_size(n, m)), aff, 4)
    L_ref, S_ref, S1_ref = _dp_reference(As, B, Xi, U)
    np.testing.assert_allclose(L, L_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(S0, S_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(S1, S1_ref, rtol=1e-9, atol=1e-12)
    # identical stages give the time-invariant answer bit for bit
    L2, K2, S12, S02 = (np.empty_like(a) for a in (L, K, S1, S0))
    same = np.tile(A0[:, 4], (h, 1))
    riccati_kernel(n, m)(A0, B, Xi, U, h, L2, K2, S12, S02, np.empty(riccati_work_size(n, m)), same, 4)
    riccati_kernel(n, m)(A0, B, Xi, U, h, L, K, S1, S0, np.empty(riccati_work_size(n, m)), NO_AFF, 0)
    np.testing.assert_array_equal(L2, L)
    np.testing.assert_array_equal(S02, S0)


def test_ce_lqg_plans_with_the_request_it_previews():
    """With a request that steps within the horizon, CE-LQG's input is the DP solution of the stage-varying
    tracking model: the certainty-equivalent model of lqg.py with each stage's own affine column."""
    cfg = DriveConfig()
    co = coeffs(cfg)
    h = 8
    p = lqg.make_params(cfg, v=1e-4, h=h)
    xh = np.array([0.1, 0.3, 1.0, 0.4])
    ref = np.array([1.0] * 3 + [5.0] * 20)
    ws = np.zeros(lqg.LQG.work_size(p))
    ud, uq, c, s = lqg.ce_action(p, ws, xh, ref, 0)
    # reference: stage k maps z_k = x_k - x_bar_k to z_{k+1}, x_bar_k = [0, 0, ref_k, theta_hat]
    i_d, i_q = c * xh[0] + s * xh[1], -s * xh[0] + c * xh[1]
    A = np.zeros((5, 5))
    A[0, 0] = A[1, 1] = co.a
    A[0, 3] = co.b * xh[2]
    A[1, 2] = -co.b
    A[2, 1] = co.e
    A[2, 2] = co.d
    A[2, 3] = -co.e * i_d
    A[3, 2] = co.dt
    A[3, 3] = 1.0
    A[4, 4] = 1.0
    As = []
    for k in range(h):
        Ak = A.copy()
        Ak[:, 4] = [0.0, -co.b * ref[k], co.d * ref[k] - ref[k + 1], co.dt * ref[k], 1.0]
        As.append(Ak)
    B = np.zeros((5, 2))
    B[0, 0] = B[1, 1] = co.c
    Xi = np.zeros((5, 5))
    Xi[2, 2] = 1.0
    L0, _, _ = _dp_reference(As, B, Xi, 1e-4 * np.eye(2))
    z0 = np.array([i_d, i_q, xh[2] - ref[0], 0.0, 1.0])
    np.testing.assert_allclose([ud, uq], L0 @ z0, rtol=1e-8, atol=1e-10)
    _, uq_c, _, _ = lqg.ce_action(p, np.zeros(lqg.LQG.work_size(p)), xh, np.full(h + 1, 1.0), 0)
    assert abs(uq - uq_c) > 1.0  # the step ahead changes the plan
