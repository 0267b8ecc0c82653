"""The EKF (docs/model.md, 'The extended Kalman filter') with a fifth state, the load torque, as a random walk
(``ekf-load``).

Model (1)/(3) with the load kept: the state is ``x = [i_alpha, i_beta, omega, theta, T_L]`` and::

    omega_{t+1} = d omega_t + e (i_beta,t cos theta_t - i_alpha,t sin theta_t) - (p_p dt / J) T_L,t
    T_L,t+1     = T_L,t + w_L,t,     w_L ~ N(0, q_load)

(the other rows as in (3); ``p_p dt / J`` is ``Coeffs.load``), so ``A5 = [[A, -l e_omega], [0, 1]]`` with
``l = p_p dt / J`` and ``Q5 = blkdiag(Q, q_load)``. The time update reuses the 4-state one
(:func:`pmsm.estimators.ekf.predict4`, with the mean driven by the load estimate) and adds the load's cross
terms: writing ``P5 = [[P, p], [p', s]]`` and ``c = A p`` (A at ``x(t|t)``),

    P-     = A P A' + Q - l (e_omega c' + c e_omega') + l^2 s e_omega e_omega'
    p-     = c - l s e_omega,        s- = s + q_load

The measurement update is the EKF's (:func:`pmsm.estimators.ekf.ekf_update`, ``C = [I 0]`` on 5 states).
Prior: ``N([x0, 0], blkdiag(P0, P0_load))``: no load expected, ``P0_load`` saying how large one may be.

Published belief: ``x[:4]`` and the top-left 4x4 of ``P5``, the marginal of the 4 states the controllers
use; the load estimate and its variance go to :data:`pmsm.plugins.contracts.AUX` (``T_L_hat``, ``var_T_L``).

Why a random walk. A load is a slowly varying, unknown input; appending such an input to the state as a
random walk is the standard device for estimating it with a Kalman filter (Simon, "Optimal State
Estimation", Wiley 2006, on augmenting the state with unknown parameters and biases; Auger et al.,
"Industrial applications of the Kalman filter: a review", IEEE Trans. Ind. Electron. 60(12), 2013, for
load-torque estimation in drives). ``q_load`` sets how fast the estimate follows a change (the filter's
load variance grows by ``n q_load`` over ``n`` steps without information) against how much noise it lets
into the speed estimate; ``docs/load.md`` says how the defaults were tuned (on seed 1000).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pmsm.estimators.ekf import (
    apply_A,
    block_update,
    ekf_scratch,
    ekf_update,
    jacobian_sc,
    jacobian_terms,
    predict4,
    predict4_lane,
    sincos_rows,
)
from pmsm.model.bounds import problem
from pmsm.model.params import Coeffs, DriveConfig, coeffs
from pmsm.model.transforms import wrap_angle
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.plugins.contracts import Estimator

__all__ = ["EKF_LOAD", "P0_LOAD", "Q_LOAD", "EKFLoadParams", "ekf_load_predict", "load_prior", "make_params"]

Q_LOAD = 3e-5  # (N m)^2 per step: the random walk's variance (tuned on seed 1000, docs/load.md)
P0_LOAD = 1.0  # (N m)^2: prior variance of the load (std 1 N m, about 0.84 A of torque current)


class EKFLoadParams(NamedTuple):
    """The EKF's parameters (same field names, so the EKF's kernels take it) plus the load's model.

    Attributes
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    Q : ndarray
        Process noise of the 4 motor states, shape (4, 4) [A^2, A^2, (rad/s)^2, rad^2 on the diagonal].
    R : ndarray
        Sensor noise, shape (2, 2) [A^2].
    q_load : float
        Variance of the load's random walk per step [(N m)^2]: how fast the estimate follows a change.
    P0_load : float
        Prior variance of the load [(N m)^2]: how large a load may be at the start.
    """

    co: Coeffs
    Q: np.ndarray
    R: np.ndarray
    q_load: float
    P0_load: float


def check_load_options(q_load: float, P0_load: float) -> tuple[float, float]:
    """Validate the load model's options (one-line ValueError saying what to pass instead)."""
    for name, v in (("q_load", q_load), ("P0_load", P0_load)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v!r}")
    for name, v in (("q_load", q_load), ("P0_load", P0_load)):
        msg = problem(f"estimator.{name}", v)  # the physical range (pmsm.model.bounds): 1e300 would diverge every run
        if msg is not None:
            raise ValueError(f"{name}: {msg}")
    return float(q_load), float(P0_load)


def make_params(config: DriveConfig, *, q_load: float = Q_LOAD, P0_load: float = P0_LOAD) -> EKFLoadParams:
    """The 5-state filter's parameters: the EKF's (:func:`pmsm.estimators.ekf.make_params`) plus the load's model.

    Parameters
    ----------
    config : DriveConfig
        The nominal drive (the filters' and controllers' model).
    q_load : float
        Variance of the load's random walk per step [(N m)^2]; the default is tuned on seed 1000
        (docs/load.md). Larger follows a load step faster and lets more noise into the speed estimate.
    P0_load : float
        Prior variance of the load [(N m)^2]; the default, std 1 N m, is about 0.84 A of torque current.

    Returns
    -------
    EKFLoadParams
        The parameters.

    Raises
    ------
    ValueError
        Where ``q_load`` or ``P0_load`` is not a finite number in its physical range (:mod:`pmsm.model.bounds`).
    """
    q_load, P0_load = check_load_options(q_load, P0_load)
    return EKFLoadParams(coeffs(config), config.noise.Q_array, config.noise.R_array, q_load, P0_load)


@kernel
def load_prior(p: EKFLoadParams, x0, P0):
    """The 5-state prior ``N([x0, 0], blkdiag(P0, P0_load))`` as new arrays (angle wrapped).

    No load is expected at the start; ``P0_load`` says how large one may be.

    Parameters
    ----------
    p : EKFLoadParams
        The filter's parameters (its ``P0_load``).
    x0 : ndarray
        Prior mean of the 4 motor states, shape (4,) [A, A, rad/s, rad].
    P0 : ndarray
        Prior covariance of the 4 motor states, shape (4, 4).

    Returns
    -------
    x : ndarray
        Mean ``[i_alpha, i_beta, omega, theta, T_L]``, shape (5,) [A, A, rad/s, rad, N m].
    P : ndarray
        Covariance, shape (5, 5).
    """
    x = np.zeros(5)
    P = np.zeros((5, 5))
    for i in range(4):
        x[i] = x0[i]
        for j in range(4):
            P[i, j] = P0[i, j]
    x[3] = wrap_angle(x[3])
    P[4, 4] = p.P0_load
    return x, P


@inline_kernel
def ekf_load_predict(p: EKFLoadParams, x, P, ws, u) -> None:
    """Time update of the 5-state filter in place (module docstring); ``ws`` = :func:`ekf_scratch` (5).

    The 4-state part is :func:`pmsm.estimators.ekf.predict4` driven by the load estimate; the load's cross
    terms are added after it, so the 5x5 product is never formed.

    Parameters
    ----------
    p : EKFLoadParams
        The filter's parameters.
    x : ndarray
        State ``x(t|t)``, shape (5,) [A, A, rad/s, rad, N m]; overwritten with ``x(t+1|t)``.
    P : ndarray
        Covariance, shape (5, 5); overwritten with the predicted one.
    ws : tuple of ndarray
        Scratch arrays, :func:`pmsm.estimators.ekf.ekf_scratch` ``(5)``.
    u : ndarray
        The applied voltage ``[u_alpha, u_beta]``, shape (2,) [V].
    """
    co = p.co
    J = jacobian_terms(co, x)
    l = co.load
    s = P[4, 4]
    c0, c1, c2, c3 = apply_A(co, J, P[0, 4], P[1, 4], P[2, 4], P[3, 4])  # A p at x(t|t)
    predict4(p, J, x, P, ws, u, x[4])  # x[:4] <- g(x, u, T_L_hat), P[:4, :4] <- A P A' + Q
    # the load's cross terms: P- = A P A' + Q - l (e_w c' + c e_w') + l^2 s e_w e_w', p- = c - l s e_w
    for j, cj in ((0, c0), (1, c1), (3, c3)):
        v = P[2, j] - l * cj
        P[2, j] = v
        P[j, 2] = v
    P[2, 2] += l * (l * s - 2.0 * c2)
    P[0, 4] = P[4, 0] = c0
    P[1, 4] = P[4, 1] = c1
    P[2, 4] = P[4, 2] = c2 - l * s
    P[3, 4] = P[4, 3] = c3
    P[4, 4] = s + p.q_load


@inline_kernel
def publish4(x, P, xh, Ph) -> None:
    """The belief the controllers see: the 4-state marginal of the 5-state posterior."""
    for i in range(4):
        xh[i] = x[i]
        for j in range(4):
            Ph[i, j] = P[i, j]


@kernel
def ekf_load_init(p: EKFLoadParams, x0, P0, y0, xh, Ph, st):
    """``x(0|0)`` = the prior with no load expected; returns ``(x, P, scratch)`` (5-state)."""
    x, P = load_prior(p, x0, P0)
    publish4(x, P, xh, Ph)
    return (x, P, ekf_scratch(5))


@kernel
def ekf_load_step(p: EKFLoadParams, xh, Ph, ws, u, y) -> float:
    x, P, scratch = ws
    ekf_load_predict(p, x, P, scratch, u)
    nis = ekf_update(p, x, P, scratch, y)
    publish4(x, P, xh, Ph)
    return nis


@kernel
def ekf_load_aux(p: EKFLoadParams, ws, out) -> None:
    x, P, _ = ws
    out[0] = x[4]
    out[1] = P[4, 4]
    out[2] = math.nan


@kernel
def ekf_load_block_init(p: EKFLoadParams, x0, P0, Y0, XH, PH, streams):
    """Block form of :func:`ekf_load_init`: returns ``(S, C, X5 (5, B), P5 (5, 5, B), T, K)``."""
    B = XH.shape[1]
    X5 = np.empty((5, B))
    P5 = np.empty((5, 5, B))
    for b in range(B):
        x, P = load_prior(p, x0, P0)
        for i in range(5):
            X5[i, b] = x[i]
            for j in range(5):
                P5[i, j, b] = P[i, j]
    _publish4_block(X5, P5, XH, PH)
    return np.empty(B), np.empty(B), X5, P5, np.empty((5, 5, B)), np.empty((5, 2, B))


@inline_kernel
def _publish4_block(X5, P5, XH, PH) -> None:
    for b in range(XH.shape[1]):
        for i in range(4):
            XH[i, b] = X5[i, b]
            for j in range(4):
                PH[i, j, b] = P5[i, j, b]


_update5 = block_update(5)


@kernel
def ekf_load_block_step(p: EKFLoadParams, XH, PH, W, U, Y, NIS) -> None:
    """Block form of :func:`ekf_load_step`: :func:`ekf_load_predict`'s arithmetic run by run, then the EKF's
    block update on 5 states."""
    co = p.co
    l = co.load
    S, C, X5, P5, T, _ = W
    sincos_rows(X5, 3, S, C)
    for b in range(X5.shape[1]):
        J = jacobian_sc(co, X5[0, b], X5[1, b], X5[2, b], S[b], C[b])
        s = P5[4, 4, b]
        c0, c1, c2, c3 = apply_A(co, J, P5[0, 4, b], P5[1, 4, b], P5[2, 4, b], P5[3, 4, b])
        predict4_lane(co, p.Q, J, X5, P5, T, U, b, S[b], C[b], X5[4, b])
        for j, cj in ((0, c0), (1, c1), (3, c3)):
            v = P5[2, j, b] - l * cj
            P5[2, j, b] = v
            P5[j, 2, b] = v
        P5[2, 2, b] += l * (l * s - 2.0 * c2)
        P5[0, 4, b] = P5[4, 0, b] = c0
        P5[1, 4, b] = P5[4, 1, b] = c1
        P5[2, 4, b] = P5[4, 2, b] = c2 - l * s
        P5[3, 4, b] = P5[4, 3, b] = c3
        P5[4, 4, b] = s + p.q_load
    _update5(p, X5, P5, W, Y, NIS)
    _publish4_block(X5, P5, XH, PH)


OPTIONS = ("q_load", "P0_load")

EKF_LOAD = Estimator(
    name="ekf-load",
    description="5-state EKF: the EKF plus the load torque as a random walk (model (1)); publishes T_L_hat",
    init=ekf_load_init,
    step=ekf_load_step,
    make_params=make_params,
    nees_start=0,
    options=OPTIONS,
    aux=ekf_load_aux,
    block_init=ekf_load_block_init,
    block_step=ekf_load_block_step,
)
