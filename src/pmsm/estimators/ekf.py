"""The 4-state extended Kalman filter, with the update sign corrected (docs/model.md, 'The extended Kalman filter').

Per step, with ``u_t`` and ``y_{t+1}``::

    predict  x- = g(x, u),  P- = A P A' + Q,  A = dg/dx at x(t|t)
    update   S = C P- C' + R,  K = P- C' S^-1,  x = x- + K (y - C x-)
             P = (I - K C) P- (I - K C)' + K R K'     (Joseph form: symmetric and PSD by construction)

``C = [I 0]`` picks the currents, so the innovation ``y - C x-`` holds no angle; the angle estimate is
wrapped to (-pi, pi] after each update. The normalised innovation squared ``r' S^-1 r`` (NIS) is returned.
"""

from __future__ import annotations

import math
from functools import cache
from typing import NamedTuple

import numpy as np

from pmsm.model.dynamics import g_into, g_sc
from pmsm.model.params import Coeffs, DriveConfig, coeffs
from pmsm.model.transforms import wrap_angle
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.numerics.linalg import inv2, symmetrize
from pmsm.plugins.contracts import Estimator

__all__ = [
    "EKF",
    "EKFParams",
    "apply_A",
    "block_update",
    "ekf_block_predict",
    "ekf_block_update",
    "ekf_predict",
    "ekf_scratch",
    "ekf_update",
    "jacobian_sc",
    "jacobian_terms",
    "predict4",
    "predict4_lane",
    "sincos_rows",
]


class EKFParams(NamedTuple):
    """Parameters of the 4-state EKF: the model's coefficients and the noise of model (4).

    Attributes
    ----------
    co : Coeffs
        The drive's coefficients.
    Q : ndarray
        Process noise, shape (4, 4) [A^2, A^2, (rad/s)^2, rad^2 on the diagonal].
    R : ndarray
        Sensor noise, shape (2, 2) [A^2].
    """

    co: Coeffs
    Q: np.ndarray  # (4, 4)
    R: np.ndarray  # (2, 2)


def make_params(config: DriveConfig) -> EKFParams:
    """The EKF's parameters: the drive's coefficients and the noise model (4).

    Parameters
    ----------
    config : DriveConfig
        The nominal drive (the filters' and controllers' model).

    Returns
    -------
    EKFParams
        The parameters.
    """
    return EKFParams(coeffs(config), config.noise.Q_array, config.noise.R_array)


@kernel
def ekf_scratch(n: int):
    """Scratch arrays of an ``n``-state filter built on these pieces: x- (4,), T (n, n), K (n, 2).

    Parameters
    ----------
    n : int
        States of the filter.

    Returns
    -------
    tuple of ndarray
        ``(x-, T, K)``, uninitialised.
    """
    return (np.empty(4), np.empty((n, n)), np.empty((n, 2)))


@kernel
def ekf_init(p: EKFParams, x0, P0, y0, xh, Ph, st):
    """``x(0|0)`` = the prior; returns the scratch arrays (x-, T 4x4, K 4x2)."""
    for i in range(4):
        xh[i] = x0[i]
        for j in range(4):
            Ph[i, j] = P0[i, j]
    xh[3] = wrap_angle(xh[3])
    return ekf_scratch(4)


@inline_kernel
def jacobian_sc(
    co: Coeffs, i_a: float, i_b: float, w: float, s: float, c: float
) -> tuple[float, float, float, float, float, float, float]:
    """The state-dependent entries of ``A = dg/dx`` on scalars (:func:`pmsm.model.dynamics.jacobian_A_into`).

    docs/model.md, 'The Euler model (3)'. The other entries are ``a``, ``d``, ``dt``, 1 and 0.

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    i_a, i_b : float
        Currents [A].
    w : float
        Electrical speed [rad/s].
    s, c : float
        Sine and cosine of the angle [-].

    Returns
    -------
    tuple of float
        ``(A02, A03, A12, A13, A20, A21, A23)``.
    """
    return (
        co.b * s,
        co.b * w * c,
        -co.b * c,
        co.b * w * s,
        -co.e * s,
        co.e * c,
        -co.e * (i_b * s + i_a * c),
    )


@inline_kernel
def jacobian_terms(co: Coeffs, x) -> tuple[float, float, float, float, float, float, float]:
    """:func:`jacobian_sc` at the state ``x``.

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    x : ndarray
        The state ``[i_alpha, i_beta, omega, theta]`` [A, A, rad/s, rad].

    Returns
    -------
    tuple of float
        ``(A02, A03, A12, A13, A20, A21, A23)``.
    """
    return jacobian_sc(co, x[0], x[1], x[2], math.sin(x[3]), math.cos(x[3]))


@inline_kernel
def apply_A(co: Coeffs, J, v0: float, v1: float, v2: float, v3: float) -> tuple[float, float, float, float]:
    """``A v`` with A's sparsity.

    Rows ``[a, 0, A02, A03]``, ``[0, a, A12, A13]``, ``[A20, A21, d, A23]``, ``[0, 0, dt, 1]``.

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    J : tuple of float
        The state-dependent entries (:func:`jacobian_terms`).
    v0, v1, v2, v3 : float
        The vector.

    Returns
    -------
    tuple of float
        ``A v``.
    """
    A02, A03, A12, A13, A20, A21, A23 = J
    return (
        co.a * v0 + A02 * v2 + A03 * v3,
        co.a * v1 + A12 * v2 + A13 * v3,
        A20 * v0 + A21 * v1 + co.d * v2 + A23 * v3,
        co.dt * v2 + v3,
    )


@inline_kernel
def predict4(p, J, xh, Ph, ws, u, T_L: float) -> None:
    """Time update of the 4-state part in place: ``xh[:4] <- g(xh, u, T_L)``, ``Ph[:4, :4] <- A Ph A' + Q``.

    ``J`` is :func:`jacobian_terms` at the old ``xh``. ``xh`` and ``Ph`` may be longer (a filter that
    appends states after the angle): only their 4-state part is predicted (the whole of ``Ph`` is symmetrised).
    The product uses A's sparsity (:func:`apply_A`): 96 multiply-adds instead of 128, and a shorter
    dependency chain, which is what bounds a single trajectory's speed.

    Parameters
    ----------
    p : EKFParams
        Anything with the fields ``co`` and ``Q``.
    J : tuple of float
        :func:`jacobian_terms` at the old estimate.
    xh : ndarray
        The estimate, shape (n,) with n >= 4, updated in place.
    Ph : ndarray
        Its covariance, shape (n, n), updated in place.
    ws : tuple
        Scratch (:func:`ekf_scratch`).
    u : ndarray
        The input ``u_t = [u_alpha, u_beta]`` [V].
    T_L : float
        The load torque [N m] the filter assumes.
    """
    xp, T, _ = ws
    g_into(p.co, xh, u[0], u[1], T_L, xp)
    for j in range(4):  # T = A P
        T[0, j], T[1, j], T[2, j], T[3, j] = apply_A(p.co, J, Ph[0, j], Ph[1, j], Ph[2, j], Ph[3, j])
    Q = p.Q
    for i in range(4):  # P = T A' + Q
        r0, r1, r2, r3 = apply_A(p.co, J, T[i, 0], T[i, 1], T[i, 2], T[i, 3])
        Ph[i, 0] = r0 + Q[i, 0]
        Ph[i, 1] = r1 + Q[i, 1]
        Ph[i, 2] = r2 + Q[i, 2]
        Ph[i, 3] = r3 + Q[i, 3]
    symmetrize(Ph)
    for i in range(4):
        xh[i] = xp[i]


# ekf_predict and ekf_update are inlined where they are called: a call between compiled kernels costs the array
# structures passed, a pair of atomic reference-count updates for every array the caller holds across it (the
# Gaussian sum's views of a component), and the two sides optimised apart. Inlined, PI + ekf runs about 320 ->
# 250 ns a step on one trajectory and PI + gsf about 595 -> 450 (same arithmetic, every result bit for bit).
@inline_kernel
def ekf_predict(p: EKFParams, xh, Ph, ws, u) -> None:
    """Time update in place: ``xh <- g(xh, u)``, ``Ph <- A Ph A' + Q`` with A at the old ``xh``.

    Parameters
    ----------
    p : EKFParams
        The filter's parameters.
    xh : ndarray
        The estimate ``[i_alpha, i_beta, omega, theta]`` [A, A, rad/s, rad], updated in place.
    Ph : ndarray
        Its covariance, shape (4, 4), updated in place.
    ws : tuple
        Scratch (:func:`ekf_scratch`).
    u : ndarray
        The input ``u_t = [u_alpha, u_beta]`` [V].
    """
    predict4(p, jacobian_terms(p.co, xh), xh, Ph, ws, u, 0.0)


@inline_kernel
def ekf_update(p: EKFParams, xh, Ph, ws, y) -> float:
    """Measurement update in place with ``y = [i_alpha, i_beta]``; returns the NIS.

    Any state dimension ``n >= 2`` whose first two states are the currents (``C = [I 0]``) and whose
    index 3 is the angle (wrapped after the update); ``p`` needs ``R``, ``ws`` holds ``T`` (n, n) and
    ``K`` (n, 2) (:func:`ekf_scratch`). Joseph form ``(I - K C) P (I - K C)' + K R K'`` evaluated with
    ``C = [I 0]``: ``T = P - K P[:2, :]``, then ``P = T - T[:, :2] K' + K R K'``.

    Parameters
    ----------
    p : EKFParams
        Anything with the field ``R``, the sensor noise [A^2].
    xh : ndarray
        The estimate, shape (n,), updated in place.
    Ph : ndarray
        Its covariance, shape (n, n), updated in place.
    ws : tuple
        Scratch (:func:`ekf_scratch`).
    y : ndarray
        The measured currents ``y_{t+1} = [i_alpha, i_beta]`` [A].

    Returns
    -------
    float
        The normalised innovation squared ``r' S^-1 r`` [-] of the update.
    """
    R = p.R
    _, T, K = ws
    n = xh.shape[0]
    s00, s01, s10, s11, _ = inv2(Ph[0, 0] + R[0, 0], Ph[0, 1] + R[0, 1], Ph[1, 0] + R[1, 0], Ph[1, 1] + R[1, 1])
    r0 = y[0] - xh[0]
    r1 = y[1] - xh[1]
    nis = r0 * (s00 * r0 + s01 * r1) + r1 * (s10 * r0 + s11 * r1)
    for i in range(n):  # K = P C' S^-1
        k0 = Ph[i, 0] * s00 + Ph[i, 1] * s10
        k1 = Ph[i, 0] * s01 + Ph[i, 1] * s11
        xh[i] += k0 * r0 + k1 * r1
        K[i, 0] = k0
        K[i, 1] = k1
    for i in range(n):
        for j in range(n):
            T[i, j] = Ph[i, j] - K[i, 0] * Ph[0, j] - K[i, 1] * Ph[1, j]
    for i in range(n):
        a0 = K[i, 0] * R[0, 0] + K[i, 1] * R[1, 0]
        a1 = K[i, 0] * R[0, 1] + K[i, 1] * R[1, 1]
        for j in range(i, n):
            v = T[i, j] - T[i, 0] * K[j, 0] - T[i, 1] * K[j, 1] + a0 * K[j, 0] + a1 * K[j, 1]
            Ph[i, j] = v
            Ph[j, i] = v
    xh[3] = wrap_angle(xh[3])
    return nis


@kernel
def ekf_step(p: EKFParams, xh, Ph, ws, u, y) -> float:
    ekf_predict(p, xh, Ph, ws, u)
    return ekf_update(p, xh, Ph, ws, y)


@kernel
def ekf_block_init(p: EKFParams, x0, P0, Y0, XH, PH, streams):
    """Block form of :func:`ekf_init`: every run starts at the prior; returns the block's scratch (the
    angle's sine and cosine (B,), ``T`` (4, 4, B), ``K`` (4, 2, B))."""
    B = XH.shape[1]
    for b in range(B):
        for i in range(4):
            XH[i, b] = x0[i]
            for j in range(4):
                PH[i, j, b] = P0[i, j]
        XH[3, b] = wrap_angle(XH[3, b])
    return np.empty(B), np.empty(B), np.empty((4, 4, B)), np.empty((4, 2, B))


@inline_kernel
def predict4_lane(co: Coeffs, Q, J, XH, PH, T, U, b: int, s: float, c: float, T_L: float) -> None:
    """Run ``b`` of a block: :func:`predict4`'s arithmetic on ``XH[:4, b]``, ``PH[:4, :4, b]``.

    The whole of ``PH[:, :, b]`` is symmetrised, as :func:`predict4` does.

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    Q : ndarray
        Process noise, shape (4, 4).
    J : tuple of float
        :func:`jacobian_sc` at the run's old estimate.
    XH : ndarray
        The runs' estimates, shape (n, B), updated in place.
    PH : ndarray
        Their covariances, shape (n, n, B), updated in place.
    T : ndarray
        Scratch, shape (4, 4, B).
    U : ndarray
        The runs' inputs [V], shape (2, B).
    b : int
        The run.
    s, c : float
        Sine and cosine of the run's old angle [-].
    T_L : float
        The load torque [N m] the filter assumes.
    """
    xp = g_sc(co, XH[0, b], XH[1, b], XH[2, b], XH[3, b], s, c, U[0, b], U[1, b], T_L)
    for j in range(4):
        t0, t1, t2, t3 = apply_A(co, J, PH[0, j, b], PH[1, j, b], PH[2, j, b], PH[3, j, b])
        T[0, j, b] = t0
        T[1, j, b] = t1
        T[2, j, b] = t2
        T[3, j, b] = t3
    for i in range(4):
        r0, r1, r2, r3 = apply_A(co, J, T[i, 0, b], T[i, 1, b], T[i, 2, b], T[i, 3, b])
        PH[i, 0, b] = r0 + Q[i, 0]
        PH[i, 1, b] = r1 + Q[i, 1]
        PH[i, 2, b] = r2 + Q[i, 2]
        PH[i, 3, b] = r3 + Q[i, 3]
    n = PH.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (PH[i, j, b] + PH[j, i, b])
            PH[i, j, b] = v
            PH[j, i, b] = v
    XH[0, b], XH[1, b], XH[2, b], XH[3, b] = xp


@inline_kernel
def sincos_rows(X, row: int, S, C) -> None:
    """``S, C`` = the sine and cosine of ``X[row, :]`` (the C library's, as the single step calls them).

    Parameters
    ----------
    X : ndarray
        Shape (n, B).
    row : int
        The row (3: the angle).
    S, C : ndarray
        Outputs, shape (B,).
    """
    for b in range(X.shape[1]):
        S[b] = math.sin(X[row, b])
        C[b] = math.cos(X[row, b])


@kernel
def ekf_block_predict(p: EKFParams, XH, PH, W, U) -> None:
    """Block form of :func:`ekf_predict`, run by run.

    Parameters
    ----------
    p : EKFParams
        The filter's parameters.
    XH : ndarray
        The runs' estimates, shape (4, B), updated in place.
    PH : ndarray
        Their covariances, shape (4, 4, B), updated in place.
    W : tuple
        The block's scratch (its ``block_init``).
    U : ndarray
        The runs' inputs [V], shape (2, B).
    """
    co = p.co
    S, C, T, _ = W
    sincos_rows(XH, 3, S, C)
    for b in range(XH.shape[1]):
        J = jacobian_sc(co, XH[0, b], XH[1, b], XH[2, b], S[b], C[b])
        predict4_lane(co, p.Q, J, XH, PH, T, U, b, S[b], C[b], 0.0)


@cache
def block_update(n: int):
    """Block form of :func:`ekf_update` for ``n`` states, compiled with ``n`` a constant (the loops unroll).

    Parameters
    ----------
    n : int
        States of the filter.

    Returns
    -------
    numba dispatcher
        ``(p, XH, PH, W, Y, NIS)``, the same Joseph-form arithmetic run by run; ``W`` holds ``T`` (n, n, B) and
        ``K`` (n, 2, B) as its last two entries.
    """

    @kernel
    def update(p, XH, PH, W, Y, NIS) -> None:
        """Block form of :func:`ekf_update`, run by run (:func:`block_update`).

        Parameters
        ----------
        p : EKFParams
            Anything with the field ``R``, the sensor noise [A^2].
        XH : ndarray
            The runs' estimates, shape (n, B), updated in place.
        PH : ndarray
            Their covariances, shape (n, n, B), updated in place.
        W : tuple
            The block's scratch, ending with ``T`` (n, n, B) and ``K`` (n, 2, B).
        Y : ndarray
            The runs' measured currents [A], shape (2, B).
        NIS : ndarray
            Output: each run's normalised innovation squared [-], shape (B,).
        """
        R = p.R
        T = W[-2]
        K = W[-1]
        B = XH.shape[1]
        for b in range(B):
            s00, s01, s10, s11, _ = inv2(
                PH[0, 0, b] + R[0, 0], PH[0, 1, b] + R[0, 1], PH[1, 0, b] + R[1, 0], PH[1, 1, b] + R[1, 1]
            )
            r0 = Y[0, b] - XH[0, b]
            r1 = Y[1, b] - XH[1, b]
            NIS[b] = r0 * (s00 * r0 + s01 * r1) + r1 * (s10 * r0 + s11 * r1)
            for i in range(n):
                k0 = PH[i, 0, b] * s00 + PH[i, 1, b] * s10
                k1 = PH[i, 0, b] * s01 + PH[i, 1, b] * s11
                XH[i, b] += k0 * r0 + k1 * r1
                K[i, 0, b] = k0
                K[i, 1, b] = k1
            for i in range(n):
                for j in range(n):
                    T[i, j, b] = PH[i, j, b] - K[i, 0, b] * PH[0, j, b] - K[i, 1, b] * PH[1, j, b]
            for i in range(n):
                a0 = K[i, 0, b] * R[0, 0] + K[i, 1, b] * R[1, 0]
                a1 = K[i, 0, b] * R[0, 1] + K[i, 1, b] * R[1, 1]
                for j in range(i, n):
                    v = T[i, j, b] - T[i, 0, b] * K[j, 0, b] - T[i, 1, b] * K[j, 1, b]
                    v += a0 * K[j, 0, b]  # the single step's order: ((T - TK0 - TK1) + a0 K0) + a1 K1
                    v += a1 * K[j, 1, b]
                    PH[i, j, b] = v
                    PH[j, i, b] = v
        for b in range(B):
            XH[3, b] = wrap_angle(XH[3, b])

    return update


ekf_block_update = block_update(4)


@kernel
def ekf_block_step(p: EKFParams, XH, PH, W, U, Y, NIS) -> None:
    ekf_block_predict(p, XH, PH, W, U)
    ekf_block_update(p, XH, PH, W, Y, NIS)


EKF = Estimator(
    name="ekf",
    description="4-state EKF on [i_alpha, i_beta, omega, theta], Joseph-form update",
    init=ekf_init,
    step=ekf_step,
    make_params=make_params,
    nees_start=0,
    block_init=ekf_block_init,
    block_step=ekf_block_step,
)
