"""Square-root EKFs: the 4-state EKF (``srekf``) and the reduced 2-state EKF (``reduced-srekf``) carried as a
lower-triangular factor ``S`` of the covariance, ``P = S S'``.

Why. The seed's authors run the EKF (docs/model.md, 'The extended Kalman filter') on fixed-point DSPs in square-root
form (V. Smidl and
Z. Peroutka, "Advantages of square-root extended Kalman filter for sensorless control of AC drives", IEEE
Trans. Industrial Electronics 59(11), 2012): a covariance held as ``S S'`` cannot lose symmetry or positive
semi-definiteness, and ``S`` has the square root of ``P``'s condition number, so the same word length
carries about twice the dynamic range. The filters here are the ``ekf`` and ``reduced-ekf`` recursions
(the same model, Jacobians, noise model and time convention; :mod:`pmsm.estimators.ekf`,
:mod:`pmsm.estimators.reduced_ekf`), equal to them in exact arithmetic; the tests check they agree to
1e-9 on recorded closed-loop data. ``examples/sqrt_filters.py`` measures what the form buys on this drive
(docs/estimators.md, with the figures): in float32 its covariance stays several times more accurate than
the Joseph-form EKF's (neither loses definiteness: ``P`` is well conditioned here), and a plain update that
assumes the symmetry that rounding breaks loses definiteness within milliseconds, which this form cannot.

Both updates are *array algorithms* (M. Morf and T. Kailath, "Square-root algorithms for least-squares
estimation", IEEE TAC 20(4), 1975; T. Kailath, A. H. Sayed and B. Hassibi, "Linear Estimation", Prentice
Hall, 2000): a pre-array is reduced to lower-triangular form by an orthogonal transformation (compiled
Householder reflections, :func:`pmsm.numerics.linalg.tria_lower`), and the factors are read off the post-array.
Orthogonal transformations are backward stable (M. Verhaegen and P. Van Dooren, "Numerical aspects of
different Kalman filter implementations", IEEE TAC 31(10), 1986), and ``P`` is never formed inside a step:

- time update, :func:`sr_predict`: ``[A S, N] Theta = [S- 0]`` so that ``S- S-' = A P A' + N N'``. ``N`` is a
  PSD factor of the process noise (:func:`pmsm.model.params.psd_factor`, an eigen-factor: ``Q`` is only
  semi-definite in general, and its ``Q(4,4) = 1e-10`` is near-singular), so no Cholesky of ``Q`` is needed;
- measurement update, :func:`sr_update` (the array form of the covariance filter, Kailath et al.)::

      [ R^1/2  C S- ]          [ Re^1/2   0  ]      Re = C P- C' + R,
      [   0     S-  ] Theta =  [   Kb     S+ ]      K = Kb Re^-1/2,  P+ = S+ S+'

  The mean moves by ``Kb e`` with ``e = Re^-1/2 r`` (forward substitution), and the NIS is ``e'e``. It takes a
  full ``R`` (no decorrelation into scalar updates, as Potter's or Carlson's sequential forms would need).

Published belief: ``Ph = S S'`` (formed for the controllers only). The 4-state filter starts from the lower
Cholesky factor of ``P0``; the reduced filter, whose measurement update comes first (docs/model.md, 'The reduced model
(8)-(9)'), uses ``R_z`` and ``Q_red + G R G'`` of :mod:`pmsm.estimators.reduced_ekf`, the latter as the factor
``[Q_red^1/2, G R^1/2]``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pmsm.estimators.ekf import EKFParams, ekf_init
from pmsm.estimators.ekf import make_params as ekf_make_params
from pmsm.estimators.reduced_ekf import ReducedEKFParams, reduced_init
from pmsm.estimators.reduced_ekf import make_params as reduced_make_params
from pmsm.model.dynamics import g_into, jacobian_A_into, reduced_A_into, reduced_C_into, reduced_g, reduced_h
from pmsm.model.params import DriveConfig, psd_factor
from pmsm.model.transforms import wrap_angle
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.numerics.linalg import lower_gram, psd_sqrt_into, tria_lower
from pmsm.plugins.contracts import Estimator

__all__ = ["REDUCED_SREKF", "SREKF", "ReducedSREKFParams", "SREKFParams", "sr_predict", "sr_update"]


class SREKFParams(NamedTuple):
    """Parameters of the square-root 4-state EKF.

    Attributes
    ----------
    ekf : EKFParams
        Model coefficients and noise.
    Qf : ndarray
        A factor of Q, ``Qf Qf' = Q``, shape (4, 4) [A, A, rad/s, rad by row].
    Rf : ndarray
        Lower Cholesky factor of R [A], shape (2, 2).
    C : ndarray
        The observation matrix ``[I 0]``, shape (2, 4).
    """

    ekf: EKFParams
    Qf: np.ndarray  # (4, 4) a factor of Q: Qf Qf' = Q
    Rf: np.ndarray  # (2, 2) lower Cholesky factor of R
    C: np.ndarray  # (2, 4) [I 0]


class ReducedSREKFParams(NamedTuple):
    """Parameters of the square-root reduced EKF.

    Attributes
    ----------
    red : ReducedEKFParams
        The reduced filter's model and noise.
    Qf : ndarray
        A factor of ``Q_red``, shape (2, 2) [rad/s, rad by row].
    Rzf : ndarray
        Lower Cholesky factor of ``R_z`` [A], shape (2, 2).
    Rf : ndarray
        Lower Cholesky factor of ``R`` [A] (the sensor noise on the currents driving (8)), shape (2, 2).
    """

    red: ReducedEKFParams
    Qf: np.ndarray  # (2, 2) a factor of Q_red
    Rzf: np.ndarray  # (2, 2) lower Cholesky factor of R_z
    Rf: np.ndarray  # (2, 2) lower Cholesky factor of R (the sensor noise on the currents driving (8))


def make_params(config: DriveConfig) -> SREKFParams:
    """The square-root EKF's parameters: the EKF's, with factors of ``Q`` and ``R`` computed once.

    Parameters
    ----------
    config : DriveConfig
        The nominal drive (the filters' and controllers' model).

    Returns
    -------
    SREKFParams
        The parameters.
    """
    ekf = ekf_make_params(config)
    C = np.zeros((2, 4))
    C[0, 0] = C[1, 1] = 1.0
    return SREKFParams(ekf, psd_factor(ekf.Q), np.linalg.cholesky(ekf.R), C)


def make_reduced_params(config: DriveConfig) -> ReducedSREKFParams:
    """The square-root reduced EKF's parameters: the reduced EKF's, with factors of its covariances.

    Parameters
    ----------
    config : DriveConfig
        The nominal drive (the filters' and controllers' model).

    Returns
    -------
    ReducedSREKFParams
        The parameters.
    """
    red = reduced_make_params(config)
    return ReducedSREKFParams(red, psd_factor(red.Q_red), np.linalg.cholesky(red.R_z), np.linalg.cholesky(red.R))


@inline_kernel
def sr_predict(A: np.ndarray, S: np.ndarray, N: np.ndarray, M: np.ndarray) -> None:
    """Time update of the factor in place: ``S <- tria([A S, N])``, so ``S S' = A S S' A' + N N'``.

    Parameters
    ----------
    A : ndarray
        The transition's Jacobian, shape (n, n).
    S : ndarray
        Lower-triangular factor of the covariance, shape (n, n), updated in place.
    N : ndarray
        Any factor of the process-noise covariance, shape (n, q).
    M : ndarray
        Scratch, at least (n, n + q).
    """
    n = S.shape[0]
    q = N.shape[1]
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(j, n):  # S is lower triangular
                s += A[i, k] * S[k, j]
            M[i, j] = s
        for j in range(q):
            M[i, n + j] = N[i, j]
    tria_lower(M, n, n + q)
    for i in range(n):
        for j in range(n):
            S[i, j] = M[i, j]


@inline_kernel
def sr_update(
    S: np.ndarray, C: np.ndarray, Rf: np.ndarray, r: np.ndarray, x: np.ndarray, M: np.ndarray, e: np.ndarray
) -> float:
    """Array-form measurement update (module docstring) in place; returns the NIS ``r' Re^-1 r``.

    Parameters
    ----------
    S : ndarray
        The predicted lower-triangular factor, shape (n, n); becomes the posterior factor.
    C : ndarray
        The observation matrix, shape (p, n).
    Rf : ndarray
        A factor of R, shape (p, p).
    r : ndarray
        The innovation, shape (p,).
    x : ndarray
        The state, shape (n,); gets ``+= K r``.
    M : ndarray
        Scratch, at least (p + n, p + n).
    e : ndarray
        Scratch, shape (p,).

    Returns
    -------
    float
        The normalised innovation squared [-].
    """
    n = S.shape[0]
    p = Rf.shape[0]
    for i in range(p):
        for j in range(p):
            M[i, j] = Rf[i, j]
        for j in range(n):
            s = 0.0
            for k in range(j, n):
                s += C[i, k] * S[k, j]
            M[i, p + j] = s
    for i in range(n):
        for j in range(p):
            M[p + i, j] = 0.0
        for j in range(n):
            M[p + i, p + j] = S[i, j]
    tria_lower(M, p + n, p + n)
    nis = 0.0
    for i in range(p):  # e = Re^-1/2 r
        s = r[i]
        for k in range(i):
            s -= M[i, k] * e[k]
        e[i] = s / M[i, i]
        nis += e[i] * e[i]
    for i in range(n):
        s = 0.0
        for k in range(p):
            s += M[p + i, k] * e[k]
        x[i] += s
        for j in range(n):
            S[i, j] = M[p + i, p + j]
    return nis


# --- the 4-state filter -----------------------------------------------------------------------------


@kernel
def srekf_init(p: SREKFParams, x0, P0, y0, xh, Ph, st):
    """``x(0|0)`` = the prior (as :func:`ekf_init`), ``S`` its Cholesky factor; returns the work arrays."""
    ekf_init(p.ekf, x0, P0, y0, xh, Ph, st)
    S = np.empty((4, 4))
    psd_sqrt_into(Ph, S)
    return (S, np.empty((6, 8)), np.empty((4, 4)), np.empty(4), np.empty(2), np.empty(2))


@kernel
def srekf_step(p: SREKFParams, xh, Ph, ws, u, y) -> float:
    """Predict with ``u_t`` (model (3), its Jacobian at ``x(t|t)``), update with ``y_{t+1}``; returns the NIS."""
    S, M, A, xp, r, e = ws
    co = p.ekf.co
    jacobian_A_into(co, xh, A)
    g_into(co, xh, u[0], u[1], 0.0, xp)
    sr_predict(A, S, p.Qf, M)
    r[0] = y[0] - xp[0]
    r[1] = y[1] - xp[1]
    nis = sr_update(S, p.C, p.Rf, r, xp, M, e)
    for i in range(4):
        xh[i] = xp[i]
    xh[3] = wrap_angle(xh[3])
    lower_gram(S, Ph)
    return nis


# --- the reduced 2-state filter ---------------------------------------------------------------------


@kernel
def reduced_srekf_init(p: ReducedSREKFParams, x0, P0, y0, xh, Ph, st):
    """The reduced EKF's initial belief (:func:`reduced_init`), ``S`` the Cholesky factor of ``P0[2:, 2:]``."""
    reduced_init(p.red, x0, P0, y0, xh, Ph, st)
    S = np.empty((2, 2))
    psd_sqrt_into(Ph[2:, 2:], S)
    # S, pre-array, A, C, noise factor [Qf, G Rf], [omega, theta], innovation, whitened innovation
    return (S, np.empty((4, 6)), np.empty((2, 2)), np.empty((2, 2)), np.zeros((2, 4)), np.empty(2), np.empty(2),
            np.empty(2))  # fmt: skip


@kernel
def reduced_srekf_step(p: ReducedSREKFParams, xh, Ph, ws, u, y) -> float:
    """Update ``[omega_t, theta_t]`` with ``z_{t+1}`` (observation (9)), then predict with (8) driven by ``y_t``."""
    S, M, A, C, N, v, r, e = ws
    co = p.red.co
    w = xh[2]
    th = xh[3]
    reduced_C_into(co, w, th, C)
    h0, h1 = reduced_h(co, w, th)
    r[0] = (y[0] - co.a * xh[0] - co.c * u[0]) - h0
    r[1] = (y[1] - co.a * xh[1] - co.c * u[1]) - h1
    v[0] = w
    v[1] = th
    nis = sr_update(S, C, p.Rzf, r, v, M, e)
    w = v[0]
    th = v[1]
    ia = xh[0]
    ib = xh[1]
    reduced_A_into(co, w, th, ia, ib, A)
    g0 = -co.e * math.sin(th)  # G = d(8)/d i = [e (-sin), e cos; 0, 0]; noise factor [Qf, G Rf]
    g1 = co.e * math.cos(th)
    Qf = p.Qf
    Rf = p.Rf
    for i in range(2):
        for j in range(2):
            N[i, j] = Qf[i, j]
    N[0, 2] = g0 * Rf[0, 0] + g1 * Rf[1, 0]
    N[0, 3] = g0 * Rf[0, 1] + g1 * Rf[1, 1]
    sr_predict(A, S, N, M)
    w_next, th_next = reduced_g(co, w, th, ia, ib)
    xh[0] = y[0]
    xh[1] = y[1]
    xh[2] = w_next
    xh[3] = wrap_angle(th_next)
    lower_gram(S, Ph[2:, 2:])
    return nis


SREKF = Estimator(
    name="srekf",
    description="square-root 4-state EKF: Householder (array) time and measurement updates of P = S S'",
    init=srekf_init,
    step=srekf_step,
    make_params=make_params,
    nees_start=0,
)

REDUCED_SREKF = Estimator(
    name="reduced-srekf",
    description="square-root reduced 2-state EKF on [omega, theta], array updates of P = S S'",
    init=reduced_srekf_init,
    step=reduced_srekf_step,
    make_params=make_reduced_params,
    nees_start=2,
)
