"""Cautious LQG (docs/model.md, 'LQG, cautious and dual control'): the LQ cost-to-go averaged over the estimator's
uncertainty about the angle.

Derivation. Under the belief ``N(xh, Ph)`` the linearised model is uncertain: at a plausible state ``x^(j)``
(a sigma point) the augmented model of :mod:`pmsm.controllers.lqg` is ``A~_j``. The seed's sketch replaces the
certainty-equivalent stage cost ``z' A' S A z`` by its expectation ``E[z' A(x)' S A(x) z]``, averaged over
sigma points. Model (3) is linear in the currents and the speed once the angle is fixed, so the hypotheses
differ through the angle error ``delta = theta - theta_hat``: it rotates the back-EMF column and the torque row,
``e [-sin delta, cos delta] . i_dq`` (the currents in the frame of ``theta_hat``). Write ``A~_j = Abar + D_j``.

1. Mean model ``Abar = sum_j w_j A~_j``: the expected torque ``e E[cos delta] i_q`` and back-EMF shrink with the
   uncertainty; the first input averages the exact free predictions of the hypotheses,
   ``E[z~_{t+1} | u = 0] = sum_j w_j A~_j z~^(j)`` (``A~_j z~^(j) = g(x^(j), 0) - x_bar^(j)``).
2. The uncertainty cost ``E[z' D' S D z]``. The torque error of a hypothesis is *persistent*: the true angle
   error does not change from one step of the horizon to the next, and the speed integrates it. A stage-wise
   average (independent draws of ``A`` at every stage, the textbook approximation) underrates it by a factor
   of order ``h``. The persistent part is carried exactly by two accumulator states
   ``eta_{k+1} = eta_k + e i_d``, ``xi_{k+1} = xi_k + e i_q``: the speed deviation of hypothesis ``j`` at stage
   ``k`` is ``-sin(delta_j) eta_k + (cos(delta_j) - m) xi_k`` (``m = E cos delta``), so its expected square is
   ``[eta, xi] W [eta, xi]'`` with the sigma-point moments ``W = sum_j w_j [-sin, cos - m]' [-sin, cos - m]``.
   This is the weight of ``eta, xi`` in ``Xi``. The back-EMF part of ``D`` only moves the currents, whose
   effect on the speed is then second order in the uncertainty; it is left out.

The LQ problem has the 7 states ``[i_d, i_q, omega - omega_bar, theta - theta_hat, 1, eta, xi]`` (``eta, xi``
start at ``e i_d``, ``e i_q`` of the present currents) and is solved with the same Riccati kernel. The
effect: a current whose torque direction is uncertain costs expected speed error, so the actions are
smaller and more careful while ``P_theta`` is large, and the d current (no torque on average, a torque error
when the angle is wrong) is held near zero even when the angle is well known, which the certainty-equivalent
controller leaves free (with ``v = 1e-4`` it lets ``i_d`` wander by about 0.25 A, which degrades the speed
estimate: about 30 % more speed loss than PI in the easy scenario; this controller matches PI there).

Sigma points. The angle is a circular variable: with ``P_theta = 10`` (docs/model.md, 'Seed scenarios': "position
unknown") the
textbook points ``xh +- sqrt((n + kappa) P)`` columns alias onto the mean (``sqrt(30) = 5.5 rad``) and would
report no uncertainty. The points are taken along the first column of the Cholesky factor of ``Ph`` ordered
angle first, which carries the angle and the regression of the currents and the speed on it:
``x^(0) = xh`` and ``x^(+-)`` with angle ``theta_hat +- s`` and the other states ``xh + k lambda_+-``,
``k = Ph[:, theta] / P_theta``. The remaining columns change neither the torque row nor the back-EMF
(they only enter the zero-weight angle column), so they are not needed. The spread ``s`` and the weights
``w_0, w_1 = w_-1`` match the exact trigonometric moments of the Gaussian, ``E cos delta = m1 = exp(-P/2)``,
``E cos 2 delta = m2 = exp(-2 P)`` (the sine moments vanish by symmetry): ``cos s = (1 - m2) / (2 (1 - m1)) - 1``,
``w_1 = (1 - m1) / (2 (1 - cos s))``, so every product of ``cos``, ``sin`` above is averaged exactly. For small
``P`` this is the unscented transform with ``n + kappa = 3`` (``s = sqrt(3 P)``, ``w_0 = 2/3``, ``w_1 = 1/6``);
for ``P -> infinity`` three equal weights at ``0, +-2 pi / 3``. The offsets ``lambda = +- sqrt(P_theta / (2 w_1))``
keep the covariance of the currents and the speed with the angle exact.

As ``P -> 0`` all sigma points tend to ``xh`` and ``W -> 0``: ``eta, xi`` then have no weight and do not feed
back, and the controller is certainty-equivalent LQG (tested).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pmsm.controllers.lq import pattern
from pmsm.controllers.lqg import (
    N_U,
    N_Z,
    LQParams,
    apply_dq,
    free_state,
    gain_action,
    hypothesis_model,
    lq_params,
    matvec_add,
    preview_columns,
    preview_is_constant,
    preview_offset,
    preview_work,
)
from pmsm.controllers.riccati_unrolled import riccati_cautious
from pmsm.model.params import DriveConfig
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.numerics.linalg import view2, view3
from pmsm.plugins.contracts import Controller

__all__ = ["CAUTIOUS", "DEFAULT_H", "DEFAULT_V", "CautiousParams", "angle_nodes"]

N_C = N_Z + 2  # augmented with the torque-error accumulators eta, xi
N_NODES = 3
DEFAULT_V = 1e-5  # tuned on seeds >= 1000 (docs/controllers.md)
DEFAULT_H = 10


class CautiousParams(NamedTuple):
    """Parameters of the cautious controller (module docstring).

    Attributes
    ----------
    lq : LQParams
        The d-q LQ problem (weights, horizon) it extends.
    B : ndarray
        Input matrix of the 7-state problem [A/V], shape (7, 2): the LQ one, zero on the accumulators.
    """

    lq: LQParams
    B: np.ndarray  # (7, 2)


def make_params(config: DriveConfig, v: float = DEFAULT_V, h: int = DEFAULT_H) -> CautiousParams:
    """The ``cautious`` controller's parameters (its options ``v`` and ``h``): the LQ problem with the accumulators.

    Parameters
    ----------
    config : DriveConfig
        The nominal drive (the filters' and controllers' model).
    v : float
        Input weight [(rad/s)^2/V^2] (``Upsilon = v I``), > 0.
    h : int
        Horizon [samples], 1 .. :data:`pmsm.controllers.lqg.H_MAX`.

    Returns
    -------
    CautiousParams
        The parameters.
    """
    lq = lq_params(config, v, h)
    B = np.zeros((N_C, N_U))
    B[:N_Z] = lq.B
    return CautiousParams(lq, B)


#: Zero pattern of the 7-state problem (:func:`cautious_setup`: the mean of the hypotheses' models, whose affine
#: column 4 a varying preview replaces, and the accumulators, whose self-coupling ``u`` is exactly one), from
#: which the unrolled kernel is generated. (The mean model's angle and constant diagonals are sums of weights:
#: one up to rounding, so not units.)
PATTERN = (
    pattern("1011100", "0111100", "1111100", "0011100", "0000100", "10000u0", "010000u"),
    pattern("10", "01", "00", "00", "00", "00", "00"),
    4,
)
_riccati = riccati_cautious

# work-array layout: hypotheses' 5x5 models | A~ (7x7) | Xi (7x7) | z~^(j) | E z~_{t+1} | L | K | S_1 | S_0 | G_0
_AI = slice(0, N_NODES * N_Z * N_Z)
_A = slice(_AI.stop, _AI.stop + N_C * N_C)
_XI = slice(_A.stop, _A.stop + N_C * N_C)
_Z0 = slice(_XI.stop, _XI.stop + N_Z)
_Z1 = slice(_Z0.stop, _Z0.stop + N_C)
_L = slice(_Z1.stop, _Z1.stop + N_U * N_C)
_K = slice(_L.stop, _L.stop + N_U * N_C)
_S1 = slice(_K.stop, _K.stop + N_C * N_C)
_S0 = slice(_S1.stop, _S1.stop + N_C * N_C)
_G0 = slice(_S0.stop, _S0.stop + N_U * N_U)
CAUTIOUS_WORK = _G0.stop


@kernel
def angle_nodes(P: float) -> tuple[float, float, float]:
    """The 3-point rule for ``N(0, P)`` on the circle (module docstring, 'Sigma points').

    ``w_0 + 2 w_1 cos s = exp(-P/2)``, ``w_0 + 2 w_1 cos 2s = exp(-2P)``, ``w_0 = 1 - 2 w_1``: the rule averages
    the trigonometric moments of the angle error exactly, where the textbook points alias for a large ``P``.

    Parameters
    ----------
    P : float
        Variance of the angle [rad^2].

    Returns
    -------
    tuple of float
        Spread ``s`` [rad], side weight ``w_1`` [-] and linear offset ``lambda`` [rad].
    """
    if not P > 0.0:
        return 0.0, 1.0 / 6.0, 0.0
    one_m1 = -math.expm1(-0.5 * P)
    if P < 1e-3:  # 4 (1 - m1) - (1 - m2) by its series: the direct form cancels
        num = P * P * (1.5 + P * (-1.25 + P * 0.65625))
    else:
        num = 4.0 * one_m1 + math.expm1(-2.0 * P)
    one_mc = num / (2.0 * one_m1)  # 1 - cos s, in (0, 3/2]
    s = 2.0 * math.asin(min(1.0, math.sqrt(0.5 * one_mc)))
    w1 = one_m1 / (2.0 * one_mc)
    return s, w1, math.sqrt(P / (2.0 * w1))


@inline_kernel
def cautious_setup(p: CautiousParams, ws, xh, Ph, ref, t: int):
    """Mean model, uncertainty weights and averaged free prediction into ``ws``; returns ``cos, sin theta_hat``
    and where the affine columns of a varying preview start in ``ws`` (-1 when the request is constant over the
    horizon)."""
    omega_bar = ref[t]
    lq = p.lq
    co = lq.co
    c = math.cos(xh[3])
    s_ = math.sin(xh[3])
    Pt = Ph[3, 3]
    s, w1, lam = angle_nodes(Pt)
    k0 = k1 = k2 = 0.0
    if Pt > 0.0:
        k0 = Ph[0, 3] / Pt
        k1 = Ph[1, 3] / Pt
        k2 = Ph[2, 3] / Pt
    Ai = view3(ws, _AI.start, N_NODES, N_Z, N_Z)
    A = view2(ws, _A.start, N_C, N_C)
    Xi = view2(ws, _XI.start, N_C, N_C)
    z0 = ws[_Z0]
    z1 = ws[_Z1]
    A[:, :] = 0.0
    Xi[:, :] = 0.0
    z1[:] = 0.0
    cos_s = math.cos(s)
    sin_s = math.sin(s)
    m = 0.0  # E cos delta over the nodes
    m_s = 0.0  # E sin delta (zero by symmetry, kept for the preview's exact mean)
    for j in range(N_NODES):
        sign = 0.0 if j == 0 else (1.0 if j == 1 else -1.0)
        w = 1.0 - 2.0 * w1 if j == 0 else w1
        cd = 1.0 if j == 0 else cos_s
        sd = sign * sin_s
        ia = xh[0] + k0 * sign * lam
        ib = xh[1] + k1 * sign * lam
        om = xh[2] + k2 * sign * lam
        i_d = c * ia + s_ * ib  # the hypothesis' currents in the frame of theta_hat
        i_q = -s_ * ia + c * ib
        Aj = Ai[j]
        hypothesis_model(co, cd, sd, om, cd * i_d + sd * i_q, omega_bar, Aj)
        free_state(i_d, i_q, om, omega_bar, z0)
        matvec_add(Aj, z0, w, z1)
        for r in range(N_Z):
            for q in range(N_Z):
                A[r, q] += w * Aj[r, q]
        m += w * cd
        m_s += w * sd
    W_ss = W_sc = W_cc = 0.0  # moments of the torque-row deviation [-sin delta, cos delta - m]
    for j in range(N_NODES):
        sign = 0.0 if j == 0 else (1.0 if j == 1 else -1.0)
        w = 1.0 - 2.0 * w1 if j == 0 else w1
        ds = -sign * sin_s
        dc = (1.0 if j == 0 else cos_s) - m
        W_ss += w * ds * ds
        W_sc += w * ds * dc
        W_cc += w * dc * dc
    # accumulators eta = sum e i_d, xi = sum e i_q and their weights
    A[5, 0] = co.e
    A[5, 5] = 1.0
    A[6, 1] = co.e
    A[6, 6] = 1.0
    for i in range(N_Z):
        for j in range(N_Z):
            Xi[i, j] = lq.Xi[i, j]
    Xi[5, 5] = W_ss
    Xi[5, 6] = Xi[6, 5] = W_sc
    Xi[6, 6] = W_cc
    z1[5] = co.e * (c * xh[0] + s_ * xh[1])
    z1[6] = co.e * (-s_ * xh[0] + c * xh[1])
    aff = -1  # time-invariant
    if not preview_is_constant(ref, t, lq.h):
        # stage k's affine column is linear in (omega_bar_k, omega_bar_k+1), so the mean model's is that of
        # the mean hypothesis; the free prediction moves by the change of the first stage's column
        aff = preview_offset(ws, lq.h, N_C)
        cols = preview_work(ws, lq.h, N_C)
        preview_columns(co, m_s, m, ref, t, lq.h, cols)
        for r in range(N_Z):
            z1[r] += cols[0, r] - A[r, 4]
            A[r, 4] = cols[0, r]
    return c, s_, aff


@kernel
def cautious_init(p: CautiousParams, ws) -> None:
    ws[:] = 0.0


@kernel
def cautious_step(p: CautiousParams, ws, xh, Ph, x, ref, t, u) -> None:
    c, s, aff = cautious_setup(p, ws, xh, Ph, ref, t)
    lq = p.lq
    _riccati(
        ws, _A.start, p.B, view2(ws, _XI.start, N_C, N_C), lq.Upsilon, lq.h, _L.start, _K.start, _S1.start, _S0.start,
        _G0.start, aff,
    )  # fmt: skip
    ud, uq = gain_action(ws, _K.start, ws[_Z1])
    apply_dq(lq.co, c, s, ud, uq, u)


CAUTIOUS = Controller(
    "cautious",
    f"cautious LQG: LQ cost averaged over the angle uncertainty (trigonometric sigma points, "
    f"persistent torque error), v={DEFAULT_V:g} h={DEFAULT_H}",
    cautious_init,
    cautious_step,
    make_params,
    lambda params: CAUTIOUS_WORK + params.lq.h * N_C,
    ("v", "h"),
)
