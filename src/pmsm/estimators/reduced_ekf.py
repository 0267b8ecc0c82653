"""The reduced-order 2-state EKF (docs/model.md, 'The reduced model (8)-(9)'): state ``[omega, theta]``, currents as
measured inputs.

On receiving ``y_{t+1}`` with ``u_t`` and the previous sample ``y_t``:

1. update ``[omega_t, theta_t]`` with the observation (9) written as the back-EMF
   ``z = y_{t+1} - a y_t - c u_t = b omega_t [sin theta_t, -cos theta_t] + n_z``;
2. predict ``[omega_{t+1}, theta_{t+1}]`` with model (8) driven by the measured currents ``y_t``.

Noise (the project's choice, stated here as the seed leaves it open). The exact ``n_z = w_i,t + v_{t+1} - a v_t`` is
correlated with ``n_z`` of the next step (through ``v_{t+1}``, covariance ``-a R``) and with the
prediction noise (the measured ``y_t`` that drives (8) carries ``v_t``). Modelling that exactly means
carrying ``v_t`` as a state, which is the 4-state filter again. This filter uses the white
approximation with the right marginal variances instead:

- ``R_z = Q_ii + (1 + a^2) R`` (process noise on the currents plus both sensor samples);
- ``Q_red = Q[2:, 2:] + G R G'`` with ``G = d(8)/d i = [e (-sin theta), e cos theta; 0, 0]``, the
  sensor noise on the currents that drive (8).

The belief it publishes is the measured currents ``y_t`` (zero variance) and ``[omega, theta]`` with their
2x2 covariance; NEES is taken over ``[omega, theta]`` only.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pmsm.estimators.ekf import sincos_rows
from pmsm.model.params import Coeffs, DriveConfig, coeffs
from pmsm.model.transforms import wrap_angle
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.numerics.linalg import inv2
from pmsm.plugins.contracts import Estimator

__all__ = ["REDUCED_EKF", "ReducedEKFParams"]


class ReducedEKFParams(NamedTuple):
    """Parameters of the reduced 2-state EKF (module docstring, 'Noise').

    Attributes
    ----------
    co : Coeffs
        The drive's coefficients.
    Q_red : ndarray
        Process noise on ``[omega, theta]`` without the current-noise part, shape (2, 2) [(rad/s)^2, rad^2 on
        the diagonal].
    R_z : ndarray
        Covariance of the back-EMF observation, shape (2, 2) [A^2].
    R : ndarray
        Sensor noise on the currents driving (8), shape (2, 2) [A^2].
    """

    co: Coeffs
    Q_red: np.ndarray  # (2, 2) process noise on [omega, theta], without the current-noise part
    R_z: np.ndarray  # (2, 2) covariance of the back-EMF observation
    R: np.ndarray  # (2, 2) sensor noise on the currents driving (8)


def make_params(config: DriveConfig) -> ReducedEKFParams:
    """The reduced EKF's parameters and its white-noise approximation (module docstring, 'Noise').

    Parameters
    ----------
    config : DriveConfig
        The nominal drive (the filters' and controllers' model).

    Returns
    -------
    ReducedEKFParams
        ``Q_red = Q[2:, 2:]``, ``R_z = Q[:2, :2] + (1 + a^2) R`` and ``R``.
    """
    co = coeffs(config)
    Q = config.noise.Q_array
    R = config.noise.R_array
    return ReducedEKFParams(co, Q[2:, 2:].copy(), Q[:2, :2] + (1.0 + co.a**2) * R, R)


@kernel
def reduced_init(p: ReducedEKFParams, x0, P0, y0, xh, Ph, st):
    xh[0] = y0[0]
    xh[1] = y0[1]
    xh[2] = x0[2]
    xh[3] = wrap_angle(x0[3])
    Ph[:, :] = 0.0
    Ph[2:, 2:] = P0[2:, 2:]
    return 0  # no work arrays


@inline_kernel
def _update_sc(p: ReducedEKFParams, i_a, i_b, w, th, s, c, p00, p01, p11, u0, u1, y0, y1):
    """Update ``[omega_t, theta_t]`` with ``z_{t+1}`` (``s, c`` of ``th``): ``(w, th, p00, p01, p11, nis)``."""
    co = p.co
    z0 = y0 - co.a * i_a - co.c * u0
    z1 = y1 - co.a * i_b - co.c * u1
    r0 = z0 - co.b * w * s
    r1 = z1 + co.b * w * c
    C00, C01 = co.b * s, co.b * w * c
    C10, C11 = -co.b * c, co.b * w * s
    # PC' (2x2) and S = C P C' + R_z
    PC00 = p00 * C00 + p01 * C01
    PC01 = p00 * C10 + p01 * C11
    PC10 = p01 * C00 + p11 * C01
    PC11 = p01 * C10 + p11 * C11
    S00 = C00 * PC00 + C01 * PC10 + p.R_z[0, 0]
    S01 = C00 * PC01 + C01 * PC11 + p.R_z[0, 1]
    S11 = C10 * PC01 + C11 * PC11 + p.R_z[1, 1]
    i00, i01, i10, i11, _ = inv2(S00, S01, S01, S11)
    nis = r0 * (i00 * r0 + i01 * r1) + r1 * (i10 * r0 + i11 * r1)
    K00 = PC00 * i00 + PC01 * i10
    K01 = PC00 * i01 + PC01 * i11
    K10 = PC10 * i00 + PC11 * i10
    K11 = PC10 * i01 + PC11 * i11
    w += K00 * r0 + K01 * r1
    th += K10 * r0 + K11 * r1
    # Joseph form (I - K C) P (I - K C)' + K R_z K'
    M00 = 1.0 - (K00 * C00 + K01 * C10)
    M01 = -(K00 * C01 + K01 * C11)
    M10 = -(K10 * C00 + K11 * C10)
    M11 = 1.0 - (K10 * C01 + K11 * C11)
    T00 = M00 * p00 + M01 * p01
    T01 = M00 * p01 + M01 * p11
    T10 = M10 * p00 + M11 * p01
    T11 = M10 * p01 + M11 * p11
    Rz = p.R_z
    KR00 = K00 * Rz[0, 0] + K01 * Rz[1, 0]
    KR01 = K00 * Rz[0, 1] + K01 * Rz[1, 1]
    KR10 = K10 * Rz[0, 0] + K11 * Rz[1, 0]
    KR11 = K10 * Rz[0, 1] + K11 * Rz[1, 1]
    p00 = T00 * M00 + T01 * M01 + KR00 * K00 + KR01 * K01
    p01 = T00 * M10 + T01 * M11 + KR00 * K10 + KR01 * K11
    p11 = T10 * M10 + T11 * M11 + KR10 * K10 + KR11 * K11
    return w, th, p00, p01, p11, nis


@inline_kernel
def _predict_sc(p: ReducedEKFParams, i_a, i_b, w, th, s, c, p00, p01, p11):
    """Predict with model (8) driven by the measured currents (``s, c`` of ``th``): ``(w, th, n00, n01, n11)``
    with ``th`` not yet wrapped."""
    co = p.co
    A00 = co.d
    A01 = -co.e * (i_b * s + i_a * c)
    A10 = co.dt
    w_next = co.d * w + co.e * (i_b * c - i_a * s)
    th_next = th + co.dt * w
    # A P A' + Q_red + G R G'
    g0 = -co.e * s
    g1 = co.e * c
    GRG = g0 * (p.R[0, 0] * g0 + p.R[0, 1] * g1) + g1 * (p.R[1, 0] * g0 + p.R[1, 1] * g1)
    AP00 = A00 * p00 + A01 * p01
    AP01 = A00 * p01 + A01 * p11
    n00 = AP00 * A00 + AP01 * A01 + p.Q_red[0, 0] + GRG
    n01 = AP00 * A10 + AP01 + p.Q_red[0, 1]
    n11 = A10 * (A10 * p00 + p01) + (A10 * p01 + p11) + p.Q_red[1, 1]
    return w_next, th_next, n00, n01, n11


@kernel
def reduced_step(p: ReducedEKFParams, xh, Ph, ws, u, y) -> float:
    th = xh[3]
    w, th, p00, p01, p11, nis = _update_sc(
        p, xh[0], xh[1], xh[2], th, math.sin(th), math.cos(th), Ph[2, 2], Ph[2, 3], Ph[3, 3], u[0], u[1], y[0], y[1]
    )
    w, th, n00, n01, n11 = _predict_sc(p, xh[0], xh[1], w, th, math.sin(th), math.cos(th), p00, p01, p11)
    Ph[2, 2] = n00
    Ph[2, 3] = n01
    Ph[3, 2] = n01
    Ph[3, 3] = n11
    xh[0] = y[0]
    xh[1] = y[1]
    xh[2] = w
    xh[3] = wrap_angle(th)
    return nis


@kernel
def reduced_block_init(p: ReducedEKFParams, x0, P0, Y0, XH, PH, streams):
    """Block form of :func:`reduced_init`; returns scratch for the angle's sine and cosine (B,)."""
    B = XH.shape[1]
    for b in range(B):
        XH[0, b] = Y0[0, b]
        XH[1, b] = Y0[1, b]
        XH[2, b] = x0[2]
        XH[3, b] = wrap_angle(x0[3])
        for i in range(4):
            for j in range(4):
                PH[i, j, b] = P0[i, j] if i >= 2 and j >= 2 else 0.0
    return np.empty(B), np.empty(B)


@kernel
def reduced_block_step(p: ReducedEKFParams, XH, PH, W, U, Y, NIS) -> None:
    """Block form of :func:`reduced_step`, run by run (update, then prediction, each after its sines)."""
    S, C = W
    B = XH.shape[1]
    sincos_rows(XH, 3, S, C)
    for b in range(B):
        w, th, p00, p01, p11, NIS[b] = _update_sc(
            p, XH[0, b], XH[1, b], XH[2, b], XH[3, b], S[b], C[b], PH[2, 2, b], PH[2, 3, b], PH[3, 3, b],
            U[0, b], U[1, b], Y[0, b], Y[1, b],
        )  # fmt: skip
        XH[2, b] = w
        XH[3, b] = th
        PH[2, 2, b] = p00
        PH[2, 3, b] = p01
        PH[3, 3, b] = p11
    sincos_rows(XH, 3, S, C)
    for b in range(B):
        w, th, n00, n01, n11 = _predict_sc(
            p, XH[0, b], XH[1, b], XH[2, b], XH[3, b], S[b], C[b], PH[2, 2, b], PH[2, 3, b], PH[3, 3, b]
        )
        PH[2, 2, b] = n00
        PH[2, 3, b] = n01
        PH[3, 2, b] = n01
        PH[3, 3, b] = n11
        XH[0, b] = Y[0, b]
        XH[1, b] = Y[1, b]
        XH[2, b] = w
        XH[3, b] = th
    for b in range(B):
        XH[3, b] = wrap_angle(XH[3, b])


REDUCED_EKF = Estimator(
    name="reduced-ekf",
    description="2-state EKF on [omega, theta] with measured currents as inputs",
    init=reduced_init,
    step=reduced_step,
    make_params=make_params,
    nees_start=2,
    block_init=reduced_block_init,
    block_step=reduced_block_step,
)
