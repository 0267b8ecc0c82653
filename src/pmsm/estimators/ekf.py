"""The 4-state extended Kalman filter of section 1.2, with the sign fixed as in NOTES.md.

Per step, with ``u_t`` and ``y_{t+1}``::

    predict  x- = g(x, u),  P- = A P A' + Q,  A = dg/dx at x(t|t)
    update   S = C P- C' + R,  K = P- C' S^-1,  x = x- + K (y - C x-)
             P = (I - K C) P- (I - K C)' + K R K'     (Joseph form: symmetric and PSD by construction)

``C = [I 0]`` picks the currents, so the innovation ``y - C x-`` holds no angle; the angle estimate is
wrapped to (-pi, pi] after each update. The normalised innovation squared ``r' S^-1 r`` (NIS) is returned.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from pmsm.linalg import inv2, sandwich_add, symmetrize
from pmsm.model import g_into, jacobian_A_into
from pmsm.params import Coeffs, DriveConfig, coeffs
from pmsm.plugins import Estimator
from pmsm.transforms import wrap_angle

__all__ = ["EKF", "EKFParams"]


class EKFParams(NamedTuple):
    co: Coeffs
    Q: np.ndarray  # (4, 4)
    R: np.ndarray  # (2, 2)


def make_params(config: DriveConfig) -> EKFParams:
    return EKFParams(coeffs(config), config.noise.Q_array, config.noise.R_array)


# work-array layout: x- | A (then I - K C) | P- | K | K R K' | scratch
_XP, _A, _PP, _K, _KRK, _TMP = slice(0, 4), slice(4, 20), slice(20, 36), slice(36, 52), slice(52, 68), slice(68, 84)
WORK_SIZE = 84


@njit(cache=True)
def ekf_init(p: EKFParams, x0, P0, y0, xh, Ph, ws) -> None:
    xh[:] = x0
    xh[3] = wrap_angle(xh[3])
    Ph[:, :] = P0


@njit(cache=True)
def ekf_predict(p: EKFParams, xh, Ph, ws, u) -> None:
    """Time update in place: ``xh <- g(xh, u)``, ``Ph <- A Ph A' + Q``."""
    xp = ws[_XP]
    A = ws[_A].reshape(4, 4)
    tmp = ws[_TMP].reshape(4, 4)
    g_into(p.co, xh, u[0], u[1], 0.0, xp)
    jacobian_A_into(p.co, xh, A)
    sandwich_add(A, Ph, p.Q, tmp, Ph)
    xh[:] = xp


@njit(cache=True)
def ekf_update(p: EKFParams, xh, Ph, ws, y) -> float:
    """Measurement update in place with ``y = [i_alpha, i_beta]``; returns the NIS."""
    R = p.R
    Pp = ws[_PP].reshape(4, 4)
    M = ws[_A].reshape(4, 4)
    K = ws[_K].reshape(4, 4)
    KRK = ws[_KRK].reshape(4, 4)
    Pp[:, :] = Ph
    s00, s01, s10, s11, _ = inv2(Pp[0, 0] + R[0, 0], Pp[0, 1] + R[0, 1], Pp[1, 0] + R[1, 0], Pp[1, 1] + R[1, 1])
    r0 = y[0] - xh[0]
    r1 = y[1] - xh[1]
    nis = r0 * (s00 * r0 + s01 * r1) + r1 * (s10 * r0 + s11 * r1)
    # K = P- C' S^-1 (4x2, in K's first two columns) and M = I - K C
    for i in range(4):
        k0 = Pp[i, 0] * s00 + Pp[i, 1] * s10
        k1 = Pp[i, 0] * s01 + Pp[i, 1] * s11
        xh[i] += k0 * r0 + k1 * r1
        M[i, 0] = -k0
        M[i, 1] = -k1
        M[i, 2] = 0.0
        M[i, 3] = 0.0
        K[i, 0] = k0
        K[i, 1] = k1
    for i in range(4):
        M[i, i] += 1.0
    for i in range(4):
        a0 = K[i, 0] * R[0, 0] + K[i, 1] * R[1, 0]
        a1 = K[i, 0] * R[0, 1] + K[i, 1] * R[1, 1]
        for j in range(4):
            KRK[i, j] = a0 * K[j, 0] + a1 * K[j, 1]
    sandwich_add(M, Pp, KRK, ws[_TMP].reshape(4, 4), Ph)
    symmetrize(Ph)
    xh[3] = wrap_angle(xh[3])
    return nis


@njit(cache=True)
def ekf_step(p: EKFParams, xh, Ph, ws, u, y) -> float:
    ekf_predict(p, xh, Ph, ws, u)
    return ekf_update(p, xh, Ph, ws, y)


EKF = Estimator(
    name="ekf",
    description="4-state EKF on [i_alpha, i_beta, omega, theta] (section 1.2), Joseph-form update",
    init=ekf_init,
    step=ekf_step,
    make_params=make_params,
    work_size=lambda params: WORK_SIZE,
    nees_start=0,
)
