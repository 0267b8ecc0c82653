"""Poor-man's dual LQG (section 2.4): certainty-equivalent LQ plus a term that rewards a smaller predicted ``P_{t+2}``.

Loss of the input ``u_t`` (section 2.4 with ``u_bar = 0``)::

    J(u) = (u - u*)' G (u - u*) + lam * P_{t+2}[omega, omega](u)

The first term is the certainty-equivalent LQ cost-to-go of ``u`` relative to the CE-LQG action ``u*``
(:mod:`pmsm.controllers.lqg`; the Q-function of the LQ problem is exactly quadratic with Hessian
``G = B~' S_1 B~ + Upsilon``). The dual term is the predicted variance of the speed two samples ahead.

Which function of ``P_{t+2}``. With the time convention of NOTES.md, ``u_t`` first moves ``x_{t+1}``, hence the
Jacobian ``A_{t+1}`` at ``x_{t+1} = g(xh, u_t)``, hence ``P_{t+2} = A_{t+1} P_{t+1|t+1} A_{t+1}' + Q`` where
``P_{t+1|t+1}`` is the filter's covariance after predicting with ``A_t = jacobian_A(xh)`` and updating with
``C = [I 0]`` and ``R`` (neither depends on ``u_t``). Only the currents of ``x_{t+1}`` depend on ``u_t``, and they
enter ``A_{t+1}`` in a single entry: ``dOmega_{t+2} / dtheta_{t+1} = -e i_d,t+1`` (the d current, in the frame of
the predicted angle ``theta_{t+1}``). Hence ``P_{t+2}[theta, theta]`` does not depend on ``u_t`` at all and the
log-det of the ``[omega, theta]`` block depends on it only through an almost linear term (a bias towards one
sign of ``i_d``, no trade-off). The speed variance does::

    P_{t+2}[omega, omega] = const + beta i_d,t+1 + gamma i_d,t+1^2,
    gamma = e^2 P_{t+1|t+1}[theta, theta],   beta = -2 e (r0 P_{t+1|t+1})[theta],   r0 = [-e s1, e c1, d, 0]

(``s1, c1`` the sine and cosine of ``theta_{t+1}``). It is also the natural choice for this loss: the expected
speed loss is ``(omega_hat - omega_bar)^2 + P[omega, omega]``, and certainty equivalence ignores the second part.
``gamma`` makes a d current expensive when the angle is uncertain (it turns angle error into torque error:
caution), ``beta`` rewards the d current ``-beta / (2 gamma)`` that uses the angle-speed correlation to make the
next speed better known (the dual effect available one step ahead; information about the angle itself only
reaches the filter at ``t + 3`` and is orders of magnitude smaller per step).

How ``u`` is optimised. ``i_d,t+1 = d0 + c n' u_dq`` is affine in the input (``d0`` the free prediction,
``n = [cos(dt omega_hat), sin(dt omega_hat)]`` the predicted d axis in the frame of ``theta_hat``), so ``J`` is a
quadratic in ``u`` and its minimiser is closed form (Sherman-Morrison)::

    u = u* - lam c (beta/2 + gamma y*) G^{-1} n / (1 + lam gamma c^2 n' G^{-1} n),   y* = i_d,t+1(u*)

then the voltage limit. With ``lam = 0`` the dual term vanishes and ``u = u*`` exactly (CE-LQG; tested).
``lam`` is in loss units per (rad/s)^2 of predicted variance: ``lam = 1`` is the one-step weight of the loss
itself; since the angle error persists over many samples, useful values are much larger.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pmsm.controllers.lqg import (
    DEFAULT_H,
    DEFAULT_V,
    LQ_WORK,
    N_Z,
    RW_G,
    LQParams,
    apply_dq,
    ce_action,
    check_lam,
    lq_params,
)
from pmsm.jit import kernel
from pmsm.linalg import inv2, sandwich_add4, view2
from pmsm.model import jacobian_A_into
from pmsm.params import DriveConfig
from pmsm.plugins import Controller

__all__ = ["DEFAULT_LAM", "DUAL", "DualParams", "dual_correction"]

DEFAULT_LAM = 100.0  # tuned on seeds >= 1000 (docs/controllers.md)


class DualParams(NamedTuple):
    lq: LQParams
    lam: float
    Q: np.ndarray  # (4, 4) process noise of model (4)
    R: np.ndarray  # (2, 2) sensor noise


def make_params(config: DriveConfig, v: float = DEFAULT_V, h: int = DEFAULT_H, lam: float = DEFAULT_LAM) -> DualParams:
    return DualParams(lq_params(config, v, h), check_lam(lam), config.noise.Q_array, config.noise.R_array)


# work-array layout: the CE-LQG work | A_t | P_{t+1|t} | P_{t+1|t+1} | scratch
_AT = slice(LQ_WORK, LQ_WORK + 16)
_PP = slice(_AT.stop, _AT.stop + 16)
_P1 = slice(_PP.stop, _PP.stop + 16)
_TMP = slice(_P1.stop, _P1.stop + 16)
DUAL_WORK = _TMP.stop


@kernel
def dual_correction(p: DualParams, ws, xh, Ph, ud: float, uq: float) -> tuple[float, float]:
    """Minimise ``J`` of the module docstring around the CE input ``(ud, uq)`` (frame of ``theta_hat``)."""
    co = p.lq.co
    A = view2(ws, _AT.start, 4, 4)
    Pp = view2(ws, _PP.start, 4, 4)
    P1 = view2(ws, _P1.start, 4, 4)
    jacobian_A_into(co, xh, A)
    sandwich_add4(A, Ph, p.Q, view2(ws, _TMP.start, 4, 4), Pp)
    R = p.R
    s00, s01, s10, s11, _ = inv2(Pp[0, 0] + R[0, 0], Pp[0, 1] + R[0, 1], Pp[1, 0] + R[1, 0], Pp[1, 1] + R[1, 1])
    for i in range(4):  # P1 = Pp - Pp C' S^-1 C Pp
        k0 = Pp[i, 0] * s00 + Pp[i, 1] * s10
        k1 = Pp[i, 0] * s01 + Pp[i, 1] * s11
        for j in range(4):
            P1[i, j] = Pp[i, j] - k0 * Pp[0, j] - k1 * Pp[1, j]
    c = math.cos(xh[3])
    s = math.sin(xh[3])
    th1 = xh[3] + co.dt * xh[2]
    c1 = math.cos(th1)
    s1 = math.sin(th1)
    r0 = -co.e * s1
    r1 = co.e * c1
    gamma = co.e * co.e * P1[3, 3]
    beta = -2.0 * co.e * (r0 * P1[0, 3] + r1 * P1[1, 3] + co.d * P1[2, 3])
    # free prediction of the currents and the d axis of theta_{t+1} in the frame of theta_hat
    ia = co.a * xh[0] + co.b * xh[2] * s
    ib = co.a * xh[1] - co.b * xh[2] * c
    n0 = math.cos(th1 - xh[3])
    n1 = math.sin(th1 - xh[3])
    y = c1 * ia + s1 * ib + co.c * (n0 * ud + n1 * uq)  # i_d,t+1 at u*
    G = view2(ws, RW_G, 2, 2)
    g00, g01, g10, g11, _ = inv2(G[0, 0], G[0, 1], G[1, 0], G[1, 1])
    gn0 = g00 * n0 + g01 * n1
    gn1 = g10 * n0 + g11 * n1
    lam = p.lam
    f = lam * co.c * (0.5 * beta + gamma * y) / (1.0 + lam * gamma * co.c * co.c * (n0 * gn0 + n1 * gn1))
    return ud - f * gn0, uq - f * gn1


@kernel
def dual_init(p: DualParams, ws) -> None:
    ws[:] = 0.0


@kernel
def dual_step(p: DualParams, ws, xh, Ph, x, ref, t, u) -> None:
    ud, uq, c, s = ce_action(p.lq, ws, xh, ref, t)
    if p.lam > 0.0:
        ud, uq = dual_correction(p, ws, xh, Ph, ud, uq)
    apply_dq(p.lq.co, c, s, ud, uq, u)


DUAL = Controller(
    "dual",
    f"poor-man's dual LQG (section 2.4): CE-LQG plus lam * predicted speed variance P_t+2[omega, omega], "
    f"v={DEFAULT_V:g} h={DEFAULT_H} lam={DEFAULT_LAM:g}",
    dual_init,
    dual_step,
    make_params,
    lambda params: DUAL_WORK + params.lq.h * N_Z,
    ("v", "h", "lam"),
)
