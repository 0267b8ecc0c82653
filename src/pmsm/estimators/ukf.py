"""The unscented Kalman filter on the 4-state model (3), with an angle-aware unscented transform.

Time update: the scaled unscented transform (S. J. Julier, "The scaled unscented transformation", Proc.
American Control Conference, 2002; E. A. Wan and R. van der Merwe, "The unscented Kalman filter for
nonlinear estimation", Proc. IEEE AS-SPCC, 2000). With ``n = 4`` and ``lambda = alpha^2 (n + kappa) - n``
the ``2n + 1`` sigma points are ``x``, ``x +- sqrt(n + lambda) L_i`` (``L_i`` the columns of the lower
Cholesky factor of ``P``, :func:`pmsm.numerics.linalg.psd_sqrt_into`, which drops a direction whose pivot is not
positive: ``P`` can lose definiteness only through a negative ``Wc_0``, with ``alpha < 1``), with weights::

    Wm_0 = lambda / (n + lambda),   Wc_0 = Wm_0 + 1 - alpha^2 + beta,   Wm_i = Wc_i = 1 / (2 (n + lambda))

Each point is propagated through model (3) (:func:`pmsm.model.dynamics.g_into`). The predicted mean of the currents
and speed is the weighted sum; the angle's is the *circular* mean ``atan2(sum Wm_i sin theta_i, sum Wm_i
cos theta_i)``, so that points on both sides of the -pi/pi seam average to an angle near the seam and not
to its opposite. The predicted covariance is ``sum Wc_i d_i d_i' + Q`` with ``d_i`` the points' deviations
from that mean, the angle deviation wrapped to (-pi, pi].

Measurement update: the measurement is linear (``y = C x + v``, ``C = [I 0]``), so the filter uses the
exact linear Kalman update, the EKF's (:func:`pmsm.estimators.ekf.ekf_update`, Joseph form). An unscented
update with sigma points redrawn from the predicted ``(x-, P-)`` gives the same result up to rounding as
long as no angle deviation is wrapped (see below); this one costs nothing extra and needs no angle handling.

Defaults: ``alpha = 1``, ``beta = 2`` (optimal for a Gaussian prior, Julier 2002), ``kappa = 0``: the points
lie ``sqrt(n + lambda) = 2`` standard deviations out along each Cholesky direction and every weight is
non-negative (``Wm_0 = 0``, ``Wc_0 = 2``, ``Wm_i = Wc_i = 1/8``). Non-negative weights matter for the angle:
the circular mean is the direction of the weighted resultant ``sum Wm_i (cos, sin) theta_i``; with these
weights its component along the mean is an average of the points' cosines about it, positive while the
angle points lie within pi/2 of the mean (for a diagonal prior at least 1/2 whatever ``P_theta``). With a
negative centre weight (``alpha < 1`` with ``kappa = 0``; Wan and van der Merwe suggest ``alpha = 1e-3``,
i.e. ``Wm_0 = 1 - 1/alpha^2``) that component is about ``1 - P_theta / 2`` for a small spread, so beyond
``P_theta = 2`` it points backwards and the predicted mean angle jumps by pi (tests/unit/test_ukf.py).

The angle and ``P_theta = 10`` (aliasing). Sigma points are placed in the chart of the mean angle; a point
whose angle offset ``sqrt(n + lambda) L_i[3]`` exceeds pi lands, on the circle, on the other side of the mean,
and its wrapped deviation is ``offset - 2 pi``: the transform then under-reports the angle variance. With the
defaults this happens beyond ``P_theta = (pi/2)^2 = 2.47``; at ``P_theta = 10`` the angle points are
+-6.32 rad, which wrap to -+0.04 rad, and the first prediction reports ``P_theta = 4.3e-4`` instead of 10
(:func:`aliased_angle_variance`). The UKF then acts as a filter that is sure of the prior angle: in the loop
with PI it turns the rotor backwards in a large share of the runs, far more often than the EKF
(docs/estimators.md). No choice of ``alpha`` or ``kappa`` fixes this (the weights depend on them only
through the spread ``sqrt(n + lambda)``): a spread that does not alias at ``P_theta = 10`` is below 1, so
``Wm_0 < 0`` and the circular mean flips (above). A Gaussian in one chart cannot hold a belief that covers
the circle, which is what the Gaussian sum (``gsf``) and particle filters are for.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import numpy as np

from pmsm.estimators.ekf import EKFParams, ekf_init, ekf_update
from pmsm.estimators.ekf import make_params as ekf_make_params
from pmsm.model.dynamics import g_into
from pmsm.model.params import DriveConfig
from pmsm.model.transforms import wrap_angle
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.numerics.linalg import psd_sqrt_into
from pmsm.plugins.contracts import Estimator

__all__ = ["UKF", "UKFParams", "aliased_angle_variance", "circular_mean", "sigma_weights", "unscented_kf"]

N_STATE = 4
ALPHA = 1.0  # all weights >= 0 (module docstring)
BETA = 2.0
KAPPA = 0.0


class UKFParams(NamedTuple):
    """Parameters of the UKF: the EKF's model and noise, and the scaled sigma points (module docstring).

    Attributes
    ----------
    ekf : EKFParams
        Model coefficients and noise (the update is the EKF's, exact for the linear observation).
    alpha : float
        Spread of the points [-], in (0, 1].
    beta : float
        Prior-distribution weight [-] (2 is optimal for a Gaussian).
    kappa : float
        Secondary scaling [-].
    gamma : float
        ``sqrt(n + lambda)`` [-]: the points' distance in standard deviations.
    Wm, Wc : ndarray
        Mean and covariance weights [-], shape (2n + 1,).
    """

    ekf: EKFParams
    alpha: float
    beta: float
    kappa: float
    gamma: float  # sqrt(n + lambda): the points' distance in standard deviations
    Wm: np.ndarray  # (2n + 1,) mean weights
    Wc: np.ndarray  # (2n + 1,) covariance weights


def sigma_weights(alpha: float, beta: float, kappa: float, n: int = N_STATE) -> tuple[float, np.ndarray, np.ndarray]:
    """``sqrt(n + lambda)`` and the mean and covariance weights of the scaled sigma points (module docstring).

    Parameters
    ----------
    alpha, beta, kappa : float
        The scaled unscented transform's parameters [-].
    n : int
        States.

    Returns
    -------
    gamma : float
        ``sqrt(n + lambda)`` [-].
    Wm, Wc : ndarray
        Mean and covariance weights, shape (2n + 1,).
    """
    lam = alpha**2 * (n + kappa) - n
    Wm = np.full(2 * n + 1, 0.5 / (n + lam))
    Wc = Wm.copy()
    Wm[0] = lam / (n + lam)
    Wc[0] = Wm[0] + 1.0 - alpha**2 + beta
    return math.sqrt(n + lam), Wm, Wc


def make_params(config: DriveConfig, *, alpha: float = ALPHA, beta: float = BETA, kappa: float = KAPPA) -> UKFParams:
    """The UKF's parameters, validated (its estimator options ``alpha``, ``beta``, ``kappa``).

    Parameters
    ----------
    config : DriveConfig
        The nominal drive (the filters' and controllers' model).
    alpha : float
        Spread of the sigma points [-], in (0, 1].
    beta : float
        Prior-distribution weight [-], >= 0 (2 is optimal for a Gaussian).
    kappa : float
        Secondary scaling [-], > -4 so that ``n + kappa > 0``.

    Returns
    -------
    UKFParams
        The parameters, with the weights of :func:`sigma_weights`.
    """
    for name, v in (("alpha", alpha), ("beta", beta), ("kappa", kappa)):
        if not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"ukf option {name} must be a finite number, got {v!r}")
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"ukf option alpha must lie in (0, 1] (the sigma points' spread), got {alpha}")
    if beta < 0.0:
        raise ValueError(f"ukf option beta must be >= 0 (2 is optimal for a Gaussian), got {beta}")
    if kappa <= -N_STATE:
        raise ValueError(f"ukf option kappa must be > -{N_STATE} so that n + kappa > 0, got {kappa}")
    gamma, Wm, Wc = sigma_weights(float(alpha), float(beta), float(kappa))
    return UKFParams(ekf_make_params(config), float(alpha), float(beta), float(kappa), gamma, Wm, Wc)


def aliased_angle_variance(p_theta: float, gamma: float, Wc: np.ndarray) -> float:
    """The angle variance the unscented transform sees for an uncorrelated angle of variance ``p_theta``.

    The two angle points sit ``+-gamma sqrt(p_theta)`` from the mean; their deviations are wrapped to
    (-pi, pi], so beyond ``gamma sqrt(p_theta) = pi`` they alias. Without aliasing this is ``p_theta``.

    Parameters
    ----------
    p_theta : float
        Variance of the angle [rad^2].
    gamma : float
        ``sqrt(n + lambda)`` (:func:`sigma_weights`).
    Wc : ndarray
        Covariance weights.

    Returns
    -------
    float
        The variance the points carry [rad^2].
    """
    off = gamma * math.sqrt(p_theta)
    w = math.remainder(off, 2.0 * math.pi)  # the offset wrapped to [-pi, pi]
    return float(2.0 * Wc[1] * w * w)


@inline_kernel
def circular_mean(W: np.ndarray, angles: np.ndarray) -> float:
    """Weighted circular mean ``atan2(sum W sin, sum W cos)`` in (-pi, pi].

    Parameters
    ----------
    W : ndarray
        Weights, shape (m,).
    angles : ndarray
        Angles [rad], shape (m,).

    Returns
    -------
    float
        The mean angle [rad].
    """
    s = 0.0
    c = 0.0
    for i in range(W.shape[0]):
        s += W[i] * math.sin(angles[i])
        c += W[i] * math.cos(angles[i])
    return wrap_angle(math.atan2(s, c))


@kernel
def ukf_init(p: UKFParams, x0, P0, y0, xh, Ph, st):
    """``x(0|0)`` = the prior (as :func:`ekf_init`); returns the work arrays."""
    scratch = ekf_init(p.ekf, x0, P0, y0, xh, Ph, st)
    m = 2 * N_STATE + 1
    # sigma points, propagated points, their angles, Cholesky factor, a deviation vector, EKF scratch
    return (np.empty((m, 4)), np.empty((m, 4)), np.empty(m), np.empty((4, 4)), np.empty(4), scratch)


@kernel
def ukf_predict(p: UKFParams, xh, Ph, ws, u) -> None:
    """Unscented time update in place (module docstring)."""
    X, Xf, th, L, d, _ = ws
    co = p.ekf.co
    n = N_STATE
    psd_sqrt_into(Ph, L)
    for j in range(4):
        X[0, j] = xh[j]
    for i in range(n):
        for j in range(4):
            off = p.gamma * L[j, i]
            X[1 + i, j] = xh[j] + off
            X[1 + n + i, j] = xh[j] - off
    m = 2 * n + 1
    for k in range(m):
        g_into(co, X[k], u[0], u[1], 0.0, Xf[k])
        th[k] = Xf[k, 3]
    Wm = p.Wm
    Wc = p.Wc
    for j in range(3):
        s = 0.0
        for k in range(m):
            s += Wm[k] * Xf[k, j]
        xh[j] = s
    xh[3] = circular_mean(Wm, th)
    Q = p.ekf.Q
    for i in range(4):
        for j in range(4):
            Ph[i, j] = Q[i, j]
    for k in range(m):
        for j in range(3):
            d[j] = Xf[k, j] - xh[j]
        d[3] = wrap_angle(Xf[k, 3] - xh[3])
        w = Wc[k]
        for i in range(4):
            for j in range(i, 4):
                Ph[i, j] += w * d[i] * d[j]
    for i in range(4):
        for j in range(i + 1, 4):
            Ph[j, i] = Ph[i, j]


@kernel
def ukf_step(p: UKFParams, xh, Ph, ws, u, y) -> float:
    ukf_predict(p, xh, Ph, ws, u)
    return ekf_update(p.ekf, xh, Ph, ws[5], y)


def unscented_kf(name: str = "ukf", **options: float) -> Estimator:
    """A UKF plug-in with its own sigma-point parameters.

    The registered ``ukf`` uses the defaults and takes the same names as estimator options.

    Parameters
    ----------
    name : str
        The plug-in's name.
    **options : float
        :func:`make_params`'s ``alpha``, ``beta``, ``kappa``, validated now rather than inside a study.

    Returns
    -------
    Estimator
        The plug-in record.
    """
    make_params(DriveConfig(), **options)  # validate now, not inside a study
    return Estimator(
        name=name,
        description="unscented KF on model (3): scaled sigma points, circular angle mean, exact linear update",
        init=ukf_init,
        step=ukf_step,
        make_params=partial(make_params, **options),
        nees_start=0,
        options=("alpha", "beta", "kappa"),
    )


UKF = unscented_kf()
