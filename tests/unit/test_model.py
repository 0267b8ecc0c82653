"""Discrete drive models: model (3), its Jacobian, the reduced model (8)-(9) and the salient d-q model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pmsm.model.dynamics import (
    g,
    g_dq,
    input_matrix,
    jacobian_A,
    reduced_A,
    reduced_C,
    reduced_g,
    reduced_h,
)
from pmsm.model.params import DriveConfig, MotorParams, coeffs

finite = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False)
states = st.tuples(finite, finite, st.floats(-30.0, 30.0), st.floats(-4.0, 4.0)).map(np.array)


def random_states(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [rng.uniform(-20, 20, n), rng.uniform(-20, 20, n), rng.uniform(-30, 30, n), rng.uniform(-math.pi, math.pi, n)]
    )


def fd_jacobian(f, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central finite differences of ``f`` (R^n -> R^m) at ``x``, relative steps."""
    x = np.asarray(x, dtype=float)
    cols = []
    for j in range(x.size):
        hj = h * max(1.0, abs(x[j]))
        xp = x.copy()
        xm = x.copy()
        xp[j] += hj
        xm[j] -= hj
        cols.append((np.asarray(f(xp)) - np.asarray(f(xm))) / (2 * hj))
    return np.column_stack(cols)


# --- model (3) ------------------------------------------------------------------------------------


def test_g_matches_hand_computed_model_3(co):
    x = np.array([1.5, -0.7, 12.0, 0.9])
    u = np.array([20.0, -35.0])
    s, c = math.sin(0.9), math.cos(0.9)
    Rs, Ls, Psi, kp, p, J, dt = 0.28, 0.003465, 0.1989, 1.5, 4.0, 0.04, 125e-6
    expected = [
        (1 - Rs / Ls * dt) * 1.5 + Psi / Ls * dt * 12.0 * s + 20.0 * dt / Ls,
        (1 - Rs / Ls * dt) * -0.7 - Psi / Ls * dt * 12.0 * c - 35.0 * dt / Ls,
        12.0 + dt * kp * p**2 * Psi / J * (-0.7 * c - 1.5 * s),
        0.9 + 12.0 * dt,
    ]
    np.testing.assert_allclose(g(co, x, u), expected, rtol=1e-14, atol=1e-15)


def test_load_torque_slows_omega_by_p_dt_over_j():
    T_L = 2.5
    co = coeffs(DriveConfig(T_L=T_L))
    x = np.array([0.3, 0.2, 5.0, 1.0])
    u = np.array([1.0, 2.0])
    diff = g(co, x, u, T_L) - g(co, x, u)
    np.testing.assert_allclose(diff, [0.0, 0.0, -4.0 / 0.04 * T_L * 125e-6, 0.0], atol=1e-15)


def test_input_matrix_is_dg_du(co):
    x = np.array([0.3, -0.2, 3.0, 2.0])
    B_fd = fd_jacobian(lambda u: g(co, x, u), np.array([4.0, -7.0]))
    np.testing.assert_allclose(input_matrix(co), B_fd, rtol=1e-7, atol=1e-9)
    np.testing.assert_array_equal(input_matrix(co), [[co.c, 0], [0, co.c], [0, 0], [0, 0]])


@pytest.mark.parametrize("k", range(8))
def test_jacobian_a_matches_central_differences_fixed_states(co, k):
    x = random_states(8, seed=20)[k]
    u = np.array([13.0, -4.0])
    A_fd = fd_jacobian(lambda z: g(co, z, u), x)
    np.testing.assert_allclose(jacobian_A(co, x), A_fd, rtol=1e-6, atol=1e-8)


@given(states)
def test_jacobian_a_matches_central_differences_hypothesis(x):
    co = coeffs(DriveConfig())
    u = np.array([-3.0, 8.0])
    A_fd = fd_jacobian(lambda z: g(co, z, u), x)
    np.testing.assert_allclose(jacobian_A(co, x), A_fd, rtol=1e-6, atol=1e-8)


def test_jacobian_a_symbolically_with_sympy(co):
    sp = pytest.importorskip("sympy")
    ia, ib, w, th, ua, ub = sp.symbols("i_alpha i_beta omega theta u_alpha u_beta", real=True)
    a, b, c, d, e, dt = sp.symbols("a b c d e Delta_t", positive=True)
    g_sym = sp.Matrix(
        [
            a * ia + b * w * sp.sin(th) + c * ua,
            a * ib - b * w * sp.cos(th) + c * ub,
            d * w + e * (ib * sp.cos(th) - ia * sp.sin(th)),
            th + w * dt,
        ]
    )
    A_sym = g_sym.jacobian([ia, ib, w, th])
    # the seed's A (docs/model.md, 'The Euler model (3)'), entry by entry
    s, cs = sp.sin(th), sp.cos(th)
    A_doc = sp.Matrix(
        [
            [a, 0, b * s, b * w * cs],
            [0, a, -b * cs, b * w * s],
            [-e * s, e * cs, d, -e * (ib * s + ia * cs)],
            [0, 0, dt, 1],
        ]
    )
    assert sp.simplify(A_sym - A_doc) == sp.zeros(4, 4)
    # and the compiled jacobian_A against the symbolic one, numerically at fixed states
    f = sp.lambdify((ia, ib, w, th, a, b, c, d, e, dt), A_sym, "numpy")
    for x in random_states(5, seed=21):
        A_num = np.array(f(*x, co.a, co.b, co.c, co.d, co.e, co.dt), dtype=float)
        np.testing.assert_allclose(jacobian_A(co, x), A_num, rtol=1e-14, atol=1e-16)
    # B = dg/du
    B_sym = g_sym.jacobian([ua, ub])
    assert B_sym == sp.Matrix([[c, 0], [0, c], [0, 0], [0, 0]])


# --- reduced model (8)-(9) ------------------------------------------------------------------------


@pytest.mark.parametrize("k", range(6))
def test_reduced_a_and_c_match_central_differences(co, k):
    ia, ib, w, th = random_states(6, seed=22)[k]
    z = np.array([w, th])
    A_fd = fd_jacobian(lambda v: np.array(reduced_g(co, v[0], v[1], ia, ib)), z)
    C_fd = fd_jacobian(lambda v: np.array(reduced_h(co, v[0], v[1])), z)
    np.testing.assert_allclose(reduced_A(co, w, th, ia, ib), A_fd, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(reduced_C(co, w, th), C_fd, rtol=1e-6, atol=1e-9)


def test_reduced_model_is_the_omega_theta_part_of_model_3(co):
    for x in random_states(5, seed=23):
        u = np.array([7.0, -2.0])
        full = g(co, x, u)
        w1, th1 = reduced_g(co, x[2], x[3], x[0], x[1])
        np.testing.assert_allclose([w1, th1], full[2:], rtol=1e-14, atol=1e-15)
        # observation (9): i_{t+1} - a i_t - c u_t = b omega [sin, -cos]
        np.testing.assert_allclose(reduced_h(co, x[2], x[3]), full[:2] - co.a * x[:2] - co.c * u, atol=1e-12)
        # the reduced Jacobians are the corresponding blocks of A
        A = jacobian_A(co, x)
        np.testing.assert_allclose(reduced_A(co, x[2], x[3], x[0], x[1]), A[2:, 2:], rtol=1e-15)
        np.testing.assert_allclose(reduced_C(co, x[2], x[3]), A[:2, 2:], rtol=1e-15)


def test_reduced_jacobians_symbolically_with_sympy(co):
    sp = pytest.importorskip("sympy")
    ia, ib, w, th = sp.symbols("i_alpha i_beta omega theta", real=True)
    b, d, e, dt = sp.symbols("b d e Delta_t", positive=True)
    f8 = sp.Matrix([d * w + e * (ib * sp.cos(th) - ia * sp.sin(th)), th + w * dt])
    h9 = sp.Matrix([b * w * sp.sin(th), -b * w * sp.cos(th)])
    A_doc = sp.Matrix([[d, -e * (ib * sp.sin(th) + ia * sp.cos(th))], [dt, 1]])
    C_doc = sp.Matrix([[b * sp.sin(th), b * w * sp.cos(th)], [-b * sp.cos(th), b * w * sp.sin(th)]])
    assert sp.simplify(f8.jacobian([w, th]) - A_doc) == sp.zeros(2, 2)
    assert sp.simplify(h9.jacobian([w, th]) - C_doc) == sp.zeros(2, 2)
    # the package's reduced model and Jacobians are the symbolic ones, evaluated at states and coefficients
    args = (w, th, ia, ib, b, d, e, dt)
    f8_n, A_n, h9_n, C_n = (sp.lambdify(args, m, "numpy") for m in (f8, f8.jacobian([w, th]), h9, h9.jacobian([w, th])))
    for x in random_states(20, seed=31):
        vals = (x[2], x[3], x[0], x[1], co.b, co.d, co.e, co.dt)
        np.testing.assert_allclose(reduced_A(co, x[2], x[3], x[0], x[1]), A_n(*vals), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(reduced_C(co, x[2], x[3]), C_n(*vals), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(reduced_g(co, x[2], x[3], x[0], x[1]), f8_n(*vals).ravel(), rtol=1e-13)
        np.testing.assert_allclose(reduced_h(co, x[2], x[3]), h9_n(*vals).ravel(), rtol=1e-13, atol=1e-15)


# --- salient d-q model (docs/model.md) --------------------------------------------------------------


def _dq_gap(dt: float) -> float:
    co = coeffs(DriveConfig(motor=MotorParams(dt=dt)))
    x = np.array([1.0, -2.0, 100.0, 0.3])
    u = np.array([10.0, 5.0])
    return float(np.max(np.abs(g(co, x, u) - g_dq(co, x, u))))


def test_dq_and_alpha_beta_agree_to_second_order_in_dt():
    gaps = [_dq_gap(dt) for dt in (125e-6, 62.5e-6, 31.25e-6)]
    # one step differs by O(dt^2): halving dt divides the gap by ~4
    assert gaps[0] / gaps[1] == pytest.approx(4.0, rel=0.05)
    assert gaps[1] / gaps[2] == pytest.approx(4.0, rel=0.05)
    assert gaps[0] > 1e-4  # far above round-off: the test measures the model, not the arithmetic


def test_dq_with_equal_inductances_has_identical_omega_and_theta(co):
    for x in random_states(5, seed=24):
        u = np.array([30.0, -10.0])
        a, b = g(co, x, u), g_dq(co, x, u)
        assert a[2] == pytest.approx(b[2], rel=1e-12, abs=1e-12)
        assert a[3] == b[3]


def test_salient_step_matches_the_section_1_1_formulas():
    Ld, Lq = 0.0025, 0.0045
    cfg = DriveConfig(motor=MotorParams(Ld=Ld, Lq=Lq), T_L=0.3)
    co = coeffs(cfg)
    Rs, Psi, kp, p, J, dt = 0.28, 0.1989, 1.5, 4.0, 0.04, 125e-6
    th, w = 0.7, 25.0
    i_d, i_q = -3.0, 5.0
    u_d, u_q = 12.0, -8.0
    c, s = math.cos(th), math.sin(th)
    x = np.array([c * i_d - s * i_q, s * i_d + c * i_q, w, th])
    u = np.array([c * u_d - s * u_q, s * u_d + c * u_q])
    out = g_dq(co, x, u, cfg.T_L)
    # omega: reluctance term (Ld - Lq) i_d i_q beside the magnet torque, minus the load
    w1 = w + dt * kp * p**2 / J * ((Ld - Lq) * i_d + Psi) * i_q - p / J * cfg.T_L * dt
    assert out[2] == pytest.approx(w1, rel=1e-14)
    reluctance = dt * kp * p**2 / J * (Ld - Lq) * i_d * i_q
    assert abs(reluctance) > 1e-3  # the term is large enough to be seen
    surface = coeffs(DriveConfig(T_L=0.3))
    assert out[2] - g(surface, x, u, cfg.T_L)[2] == pytest.approx(reluctance, rel=1e-9)
    # currents: Euler in the rotor frame, rotated back at theta_{t+1}
    i_d1 = (1 - Rs / Ld * dt) * i_d + Lq / Ld * i_q * dt * w + u_d * dt / Ld
    i_q1 = -Ld / Lq * dt * w * i_d + (1 - Rs / Lq * dt) * i_q - Psi / Lq * dt * w + u_q * dt / Lq
    th1 = th + dt * w
    c1, s1 = math.cos(th1), math.sin(th1)
    np.testing.assert_allclose(out[:2], [c1 * i_d1 - s1 * i_q1, s1 * i_d1 + c1 * i_q1], rtol=1e-13)
    assert out[3] == th1
