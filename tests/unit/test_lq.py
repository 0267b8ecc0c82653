"""The compiled finite-horizon Riccati recursion (pmsm.controllers.lq) against python-control and by hand."""

from __future__ import annotations

import control
import numpy as np
import pytest

from pmsm.controllers.lq import NO_AFF, UNIT, dlq_gain, riccati_kernel, riccati_work_size


def _system(kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    if kind == "stable":
        A = np.array([[0.9, 0.2, 0.0], [-0.1, 0.8, 0.3], [0.0, 0.05, 0.7]])
        B = np.array([[0.0], [0.5], [1.0]])
        return A, B, np.diag([1.0, 0.5, 0.2]), np.array([[0.3]])
    A = np.array([[1.1, 0.3, 0.0, 0.0], [0.0, 0.95, 0.4, 0.0], [0.2, 0.0, 1.05, 0.1], [0.0, 0.0, 0.3, 0.6]])
    B = np.array([[1.0, 0.0], [0.0, 0.0], [0.3, 1.0], [0.0, 0.5]])
    return A, B, np.eye(4), np.array([[0.5, 0.1], [0.1, 2.0]])


@pytest.mark.parametrize("kind", ["stable", "unstable"])
def test_long_horizon_tends_to_the_infinite_horizon_dlqr_gain(kind):
    A, B, Xi, U = _system(kind)
    assert (np.max(np.abs(np.linalg.eigvals(A))) > 1.0) == (kind == "unstable")
    K, S_inf, _ = control.dlqr(A, B, Xi, U)  # u = -K x
    L, S = dlq_gain(A, B, Xi, U, 400)  # u = L x
    np.testing.assert_allclose(L, -K, rtol=0, atol=1e-8)
    np.testing.assert_allclose(S, S_inf, rtol=1e-8, atol=1e-8)


def test_two_steps_by_hand():
    A, B, Xi, U = _system("unstable")
    # S_2 = Xi; stage 1 -> L_1, S_1; stage 0 -> L_0 from S_1 (docs/model.md, 'LQG, cautious and dual control')
    G = B.T @ Xi @ B + U
    S1 = A.T @ (Xi - Xi @ B @ np.linalg.solve(G, B.T @ Xi)) @ A + Xi
    G1 = B.T @ S1 @ B + U
    L0 = -np.linalg.solve(G1, B.T @ S1 @ A)
    S0 = A.T @ (S1 - S1 @ B @ np.linalg.solve(G1, B.T @ S1)) @ A + Xi
    L, S = dlq_gain(A, B, Xi, U, 2)
    np.testing.assert_allclose(L, L0, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(S, S0, rtol=1e-12, atol=1e-14)
    L1, S_1 = dlq_gain(A, B, Xi, U, 1)
    np.testing.assert_allclose(L1, -np.linalg.solve(G, B.T @ Xi @ A), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(S_1, S1, rtol=1e-12, atol=1e-14)


def test_kernel_outputs_predicted_state_gain_and_next_cost():
    A, B, Xi, U = _system("unstable")
    n, m = B.shape
    L, K, S1, S0 = np.empty((m, n)), np.empty((m, n)), np.empty((n, n)), np.empty((n, n))
    riccati_kernel(n, m)(A, B, Xi, U, 3, L, K, S1, S0, np.empty(riccati_work_size(n, m)), NO_AFF, 0)
    _, S_two = dlq_gain(A, B, Xi, U, 2)
    np.testing.assert_allclose(S1, S_two, rtol=1e-12)  # S_1 of a 3-step problem is S_0 of a 2-step one
    np.testing.assert_allclose(K, -np.linalg.solve(B.T @ S1 @ B + U, B.T @ S1), rtol=1e-12)
    np.testing.assert_allclose(K @ A, L, rtol=1e-12, atol=1e-14)  # u_0 = K (A z_0) = L_0 z_0


def test_singular_weight_and_uncontrollable_modes_keep_S_symmetric_psd():
    # an integrator with no weight and an uncontrollable constant mode (the structure of the drive's LQ problem)
    A = np.array([[0.99, 0.0, 0.0, 0.1], [0.01, 1.0, 0.0, 0.0], [0.0, 1e-4, 1.0, 1e-4], [0.0, 0.0, 0.0, 1.0]])
    B = np.array([[0.04], [0.0], [0.0], [0.0]])
    Xi = np.diag([0.0, 1.0, 0.0, 0.0])
    L, S = dlq_gain(A, B, Xi, np.array([[1e-4]]), 3000)
    assert np.all(np.isfinite(L)) and np.all(np.isfinite(S))
    np.testing.assert_array_equal(S, S.T)
    assert np.linalg.eigvalsh(S)[0] >= -1e-9 * np.abs(S).max()


def test_dlq_gain_rejects_bad_arguments():
    A, B, Xi, U = _system("stable")
    with pytest.raises(ValueError, match="h must be an integer >= 1"):
        dlq_gain(A, B, Xi, U, 0)
    with pytest.raises(ValueError, match="positive definite"):
        dlq_gain(A, B, Xi, np.array([[0.0]]), 5)
    with pytest.raises(ValueError, match="inconsistent shapes"):
        dlq_gain(A, B, np.eye(2), U, 5)


# --- the unrolled kernels of the controllers (pmsm.controllers.riccati_unrolled) ---------------------------


def _unrolled_cases():
    from pmsm.controllers import cautious, lqg, riccati_unrolled

    return [
        ("lqg", riccati_unrolled.riccati_lqg, lqg.PATTERN),
        ("cautious", riccati_unrolled.riccati_cautious, cautious.PATTERN),
    ]


def test_unrolled_module_is_generated_from_the_patterns():
    from pathlib import Path

    from riccati_codegen import unrolled_module_source

    from pmsm.controllers import riccati_unrolled

    stored = Path(riccati_unrolled.__file__).read_text()
    assert stored == unrolled_module_source(), "run python tools/riccati_codegen.py"


@pytest.mark.parametrize("case", [0, 1], ids=["lqg", "cautious"])
def test_unrolled_kernel_is_the_loop_kernel_bit_for_bit(case):
    """Random problems of the controller's pattern, with entries the pattern allows set to +-0 at random (the
    loop kernel skips those terms, the unrolled one adds +-0), time-invariant and with a varying preview."""
    _, unrolled, (a_pat, b_nz, col) = _unrolled_cases()[case]
    a_pat, b_nz = np.array(a_pat), np.array(b_nz) > 0
    a_nz, a_one = a_pat > 0, a_pat == UNIT
    n, m = b_nz.shape
    loop = riccati_kernel(n, m)
    rng = np.random.default_rng(11 + case)
    for trial in range(60):
        A = rng.normal(size=(n, n)) * a_nz
        A[a_nz & (rng.random((n, n)) < 0.15)] = rng.choice([0.0, -0.0])
        A[a_one] = 1.0
        B = rng.normal(size=(n, m)) * b_nz
        R = rng.normal(size=(n, n))
        Xi = R @ R.T * (rng.random() < 0.5) + np.diag(rng.random(n) * (rng.random(n) < 0.5))
        Q = rng.normal(size=(m, m))
        U = Q @ Q.T + 0.1 * np.eye(m)
        h = int(rng.choice([1, 2, 10, 25]))
        aff = NO_AFF
        if trial % 2:
            aff = rng.normal(size=(h, n)) * a_nz[:, col]
            aff[:, a_one[:, col]] = 1.0
        want = [np.full((m, n), np.nan), np.full((m, n), np.nan), np.full((n, n), np.nan), np.full((n, n), np.nan)]
        w_want = np.zeros(riccati_work_size(n, m))
        loop(A, B, Xi, U, h, *want, w_want, aff, col)
        # the unrolled kernel's matrices at offsets in one flat work array: A | L | K | S_1 | S_0 | G_0 | aff
        sizes = [n * n, m * n, m * n, n * n, n * n, m * m, aff.size]
        offs = np.concatenate([[0], np.cumsum(sizes)])
        ws = np.full(offs[-1], np.nan)
        ws[: n * n] = A.ravel()
        ws[offs[6] :] = aff.ravel()
        unrolled(ws, 0, B, Xi, U, h, *offs[1:6], offs[6] if aff.size else -1)
        for i, (w, name) in enumerate(zip(want, ("L", "K", "S_1", "S_0"), strict=True)):
            assert np.all(np.isfinite(w))
            got = ws[offs[i + 1] : offs[i + 2]].reshape(w.shape)
            np.testing.assert_array_equal(got, w, err_msg=f"trial {trial}: {name}")
        G = slice(2 * n * m, 2 * n * m + m * m)
        np.testing.assert_array_equal(ws[offs[5] : offs[6]], w_want[G])  # G_0, which the dual controller reads


def test_patterns_hold_every_zero_of_the_controllers_models():
    """The entries a PATTERN marks zero (one) are exactly zero (one) in the models lqg.py and cautious.py build,
    at random beliefs, with a constant request and with one that changes within the horizon (the affine
    columns)."""
    from pmsm.controllers import cautious, lqg
    from pmsm.model.params import DriveConfig

    cfg = DriveConfig()
    rng = np.random.default_rng(5)
    pl = lqg.make_params(cfg)
    pc = cautious.make_params(cfg)
    a5, b5 = np.array(lqg.PATTERN[0]) > 0, np.array(lqg.PATTERN[1]) > 0
    a7, b7 = np.array(cautious.PATTERN[0]) > 0, np.array(cautious.PATTERN[1]) > 0
    u5, u7 = np.array(lqg.PATTERN[0]) == UNIT, np.array(cautious.PATTERN[0]) == UNIT
    assert u5.sum() == 2 and u7.sum() == 2
    assert not np.any(pl.B[~b5]) and not np.any(pc.B[~b7])
    for trial in range(40):
        xh = rng.normal(size=4) * [2.0, 2.0, 20.0, 3.0]
        R = rng.normal(size=(4, 4))
        Ph = R @ R.T * rng.choice([1e-4, 1.0, 10.0])
        ref = np.full(200, rng.normal() * 20.0)
        if trial % 2:
            ref[3:] = rng.normal() * 20.0
        ws = np.zeros(lqg.lq_work_size(pl))
        lqg.ce_action(pl, ws, xh, ref, 0)
        assert not np.any(ws[lqg._A].reshape(5, 5)[~a5])
        assert np.all(ws[lqg._A].reshape(5, 5)[u5] == 1.0)
        if trial % 2:
            assert not np.any(lqg.preview_work(ws, pl.h, 5)[:, ~a5[:, 4]])
            assert np.all(lqg.preview_work(ws, pl.h, 5)[:, u5[:, 4]] == 1.0)
        wc = np.zeros(cautious.CAUTIOUS_WORK + pc.lq.h * 7)
        _, _, aff = cautious.cautious_setup(pc, wc, xh, Ph, ref, 0)
        assert not np.any(wc[cautious._A].reshape(7, 7)[~a7])
        assert np.all(wc[cautious._A].reshape(7, 7)[u7] == 1.0)
        assert (aff >= 0) == bool(trial % 2)
        if trial % 2:
            assert aff == wc.size - pc.lq.h * 7
            assert not np.any(cautious.preview_work(wc, pc.lq.h, 7)[:, ~a7[:, 4]])
            assert np.all(cautious.preview_work(wc, pc.lq.h, 7)[:, u7[:, 4]] == 1.0)


def test_unrolled_source_rejects_unsupported_shapes():
    from riccati_codegen import unrolled_source

    from pmsm.controllers.lq import pattern

    with pytest.raises(ValueError, match="m <= 2"):
        unrolled_source("k", pattern("11", "11"), pattern("111", "111"), 0)
    with pytest.raises(ValueError, match="A's pattern only"):
        unrolled_source("k", pattern("11", "11"), pattern("u", "1"), 0)
    with pytest.raises(ValueError, match="0, 1 and u"):
        pattern("1x")


def test_work_array_views_are_the_reshapes_they_replace():
    """pmsm.numerics.linalg.view2 / view3 (the controllers' matrices in their work array) read and write ws in place."""
    from numba import njit

    from pmsm.numerics.linalg import view2, view3

    @njit
    def carve(ws):
        A = view2(ws, 3, 2, 5)
        T = view3(ws, 13, 2, 3, 4)
        A[1, 4] = -1.0
        T[1, 2, 3] = -2.0
        return A.copy(), T.copy()

    ws = np.arange(40.0)
    A, T = carve(ws)
    ref = np.arange(40.0)
    ref[3 + 9] = -1.0
    ref[13 + 12 + 8 + 3] = -2.0
    np.testing.assert_array_equal(ws, ref)
    np.testing.assert_array_equal(A, ref[3:13].reshape(2, 5))
    np.testing.assert_array_equal(T, ref[13:37].reshape(2, 3, 4))
