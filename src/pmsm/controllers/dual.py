"""Poor-man's dual LQG (docs/model.md, 'LQG, cautious and dual control'): certainty-equivalent LQ plus a term that
rewards a smaller predicted ``P_{t+2}``.

Loss of the input ``u_t`` (the seed's dual loss with ``u_bar = 0``)::

    J(u) = (u - u*)' G (u - u*) + lam * P_{t+2}[omega, omega](u)

The first term is the certainty-equivalent LQ cost-to-go of ``u`` relative to the CE-LQG action ``u*``
(:mod:`pmsm.controllers.lqg`; the Q-function of the LQ problem is exactly quadratic with Hessian
``G = B~' S_1 B~ + Upsilon``). The dual term is the predicted variance of the speed two samples ahead.

Which function of ``P_{t+2}``. With the time convention (docs/model.md, 'Time convention'), ``u_t`` first moves
``x_{t+1}``, hence the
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
from pmsm.estimators.ekf import jacobian_sc
from pmsm.model.params import Coeffs, DriveConfig
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.numerics.linalg import inv2, view2
from pmsm.plugins.contracts import Controller

__all__ = ["DEFAULT_LAM", "DUAL", "DualParams", "dual_correction"]

DEFAULT_LAM = 100.0  # tuned on seeds >= 1000 (docs/controllers.md)


class DualParams(NamedTuple):
    """Parameters of the dual controller (module docstring).

    Attributes
    ----------
    lq : LQParams
        The certainty-equivalent LQ problem.
    lam : float
        Dual weight [-] (loss units per (rad/s)^2 of predicted speed variance).
    Q : ndarray
        Process noise of model (4), shape (4, 4) [A^2, A^2, (rad/s)^2, rad^2 on the diagonal].
    R : ndarray
        Sensor noise, shape (2, 2) [A^2].
    """

    lq: LQParams
    lam: float
    Q: np.ndarray  # (4, 4) process noise of model (4)
    R: np.ndarray  # (2, 2) sensor noise


def make_params(config: DriveConfig, v: float = DEFAULT_V, h: int = DEFAULT_H, lam: float = DEFAULT_LAM) -> DualParams:
    """The ``dual`` controller's parameters (its options ``v``, ``h`` and ``lam``).

    Parameters
    ----------
    config : DriveConfig
        The nominal drive (the filters' and controllers' model).
    v : float
        Input weight [(rad/s)^2/V^2] (``Upsilon = v I``), > 0.
    h : int
        Horizon [samples], 1 .. :data:`pmsm.controllers.lqg.H_MAX`.
    lam : float
        Dual weight [-] (loss units per (rad/s)^2 of predicted speed variance), >= 0; 0 is CE-LQG.

    Returns
    -------
    DualParams
        The parameters, with the drive's ``Q`` and ``R`` for the predicted covariance.
    """
    return DualParams(lq_params(config, v, h), check_lam(lam), config.noise.Q_array, config.noise.R_array)


DUAL_WORK = LQ_WORK  # the CE-LQG work: the dual term needs only scalars


@inline_kernel
def _updated_theta_entry(pi0: float, pi1: float, pi3: float, S, p03: float, p13: float) -> float:
    """``P_{t+1|t+1}[i, 3] = P[i, 3] - k0 P[0, 3] - k1 P[1, 3]``: the update ``P - K C P`` with ``C = [I 0]``
    and the gain row ``k = P[i, :2] S^-1``."""
    s00, s01, s10, s11 = S
    k0 = pi0 * s00 + pi1 * s10
    k1 = pi0 * s01 + pi1 * s11
    return pi3 - k0 * p03 - k1 * p13


@inline_kernel
def speed_variance_terms(co: Coeffs, Q, R, xh, Ph, s: float, c: float) -> tuple[float, float, float, float]:
    """The entries of ``P_{t+1|t+1}`` the dual term reads, ``[i_a, i_b, omega, theta]`` against ``theta``.

    ``P_{t+1|t} = A_t Ph A_t' + Q`` (``A_t`` the Jacobian at ``xh``; ``s, c`` the sine and cosine of its angle),
    then the update with ``C = [I 0]`` and ``R``. Only what the four entries need is computed (12 of ``A Ph``'s 16
    entries, 9 of the 10 of ``P_{t+1|t}``), with ``A_t``'s structural zeros left out; every sum keeps the order
    of :func:`pmsm.numerics.linalg.sandwich_add4` over the dense Jacobian, which this replaces: a dropped term is
    ``0 x = +-0`` for finite ``x``, and adding it changes no sum that starts from ``+0`` or a ``Q`` entry (Q's
    zeros are ``+0``), so the result is the dense product's bit for bit.
    """
    a = co.a
    d = co.d
    dt = co.dt
    A02, A03, A12, A13, A20, A21, A23 = jacobian_sc(co, xh[0], xh[1], xh[2], s, c)
    P = Ph
    # T = A Ph: rows 0 and 1 whole, row 2 at columns 2 and 3, row 3 at columns 2 and 3
    t00 = 0.0 + a * P[0, 0] + A02 * P[2, 0] + A03 * P[3, 0]
    t01 = 0.0 + a * P[0, 1] + A02 * P[2, 1] + A03 * P[3, 1]
    t02 = 0.0 + a * P[0, 2] + A02 * P[2, 2] + A03 * P[3, 2]
    t03 = 0.0 + a * P[0, 3] + A02 * P[2, 3] + A03 * P[3, 3]
    t10 = 0.0 + a * P[1, 0] + A12 * P[2, 0] + A13 * P[3, 0]
    t11 = 0.0 + a * P[1, 1] + A12 * P[2, 1] + A13 * P[3, 1]
    t12 = 0.0 + a * P[1, 2] + A12 * P[2, 2] + A13 * P[3, 2]
    t13 = 0.0 + a * P[1, 3] + A12 * P[2, 3] + A13 * P[3, 3]
    t22 = 0.0 + A20 * P[0, 2] + A21 * P[1, 2] + d * P[2, 2] + A23 * P[3, 2]
    t23 = 0.0 + A20 * P[0, 3] + A21 * P[1, 3] + d * P[2, 3] + A23 * P[3, 3]
    t32 = 0.0 + dt * P[2, 2] + P[3, 2]
    t33 = 0.0 + dt * P[2, 3] + P[3, 3]
    # P_{t+1|t} = T A' + Q (upper triangle, as sandwich_add4 mirrors it)
    p00 = Q[0, 0] + t00 * a + t02 * A02 + t03 * A03
    p01 = Q[0, 1] + t01 * a + t02 * A12 + t03 * A13
    p02 = Q[0, 2] + t00 * A20 + t01 * A21 + t02 * d + t03 * A23
    p03 = Q[0, 3] + t02 * dt + t03
    p11 = Q[1, 1] + t11 * a + t12 * A12 + t13 * A13
    p12 = Q[1, 2] + t10 * A20 + t11 * A21 + t12 * d + t13 * A23
    p13 = Q[1, 3] + t12 * dt + t13
    p23 = Q[2, 3] + t22 * dt + t23
    p33 = Q[3, 3] + t32 * dt + t33
    s00, s01, s10, s11, _ = inv2(p00 + R[0, 0], p01 + R[0, 1], p01 + R[1, 0], p11 + R[1, 1])
    S = (s00, s01, s10, s11)
    return (
        _updated_theta_entry(p00, p01, p03, S, p03, p13),
        _updated_theta_entry(p01, p11, p13, S, p03, p13),
        _updated_theta_entry(p02, p12, p23, S, p03, p13),
        _updated_theta_entry(p03, p13, p33, S, p03, p13),
    )


@kernel
def dual_correction(p: DualParams, ws, xh, Ph, ud: float, uq: float, c: float, s: float) -> tuple[float, float]:
    """Minimise ``J`` of the module docstring around the CE input ``(ud, uq)``.

    Closed form (Sherman-Morrison), since ``J`` is quadratic in ``u``.

    Parameters
    ----------
    p : DualParams
        The controller's parameters.
    ws : ndarray
        The work array, holding ``G_0`` where :func:`pmsm.controllers.lqg.ce_action` left it.
    xh : ndarray
        The estimate ``[i_alpha, i_beta, omega, theta]`` [A, A, rad/s, rad].
    Ph : ndarray
        Its covariance, shape (4, 4).
    ud, uq : float
        The CE-LQG input [V] in the frame of ``theta_hat``.
    c, s : float
        Cosine and sine of ``theta_hat`` [-].

    Returns
    -------
    tuple of float
        The dual input ``(u_d, u_q)`` [V], before the limit.
    """
    co = p.lq.co
    P1_03, P1_13, P1_23, P1_33 = speed_variance_terms(co, p.Q, p.R, xh, Ph, s, c)
    th1 = xh[3] + co.dt * xh[2]
    c1 = math.cos(th1)
    s1 = math.sin(th1)
    r0 = -co.e * s1
    r1 = co.e * c1
    gamma = co.e * co.e * P1_33
    beta = -2.0 * co.e * (r0 * P1_03 + r1 * P1_13 + co.d * P1_23)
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
        ud, uq = dual_correction(p, ws, xh, Ph, ud, uq, c, s)
    apply_dq(p.lq.co, c, s, ud, uq, u)


DUAL = Controller(
    "dual",
    f"poor-man's dual LQG: CE-LQG plus lam * predicted speed variance P_t+2[omega, omega], "
    f"v={DEFAULT_V:g} h={DEFAULT_H} lam={DEFAULT_LAM:g}",
    dual_init,
    dual_step,
    make_params,
    lambda params: DUAL_WORK + params.lq.h * N_Z,
    ("v", "h", "lam"),
)
