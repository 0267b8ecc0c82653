"""Marginalized (Rao-Blackwellized) particle filter: particles over ``(omega, theta)``, an exact Kalman
filter for the currents in each particle.

The model. Given the nonlinear states ``z = (omega, theta)``, model (3) is linear in the currents
``l = (i_alpha, i_beta)`` — but the speed equation depends on the currents as well::

    l_{t+1}     = a l_t + b omega_t [sin theta_t, -cos theta_t] + c u_t + w^l
    omega_{t+1} = d omega_t + e q(theta_t)' l_t + w^omega,       q(theta) = [-sin theta, cos theta]
    theta_{t+1} = theta_t + dt omega_t + w^theta
    y_{t+1}     = l_{t+1} + v

This is the mixed linear/nonlinear model of Schön, Gustafsson and Nordlund ("Marginalized particle
filters for mixed linear/nonlinear state-space models", IEEE TSP 53(7), 2005): the
particle's own transition ``z_t -> z_{t+1}`` is an extra measurement of its currents (through
``e q(theta_t)' l_t``, the q-axis current that makes the torque), and the noise ``w = [w^l; w^z]`` may be
correlated through ``Q`` (any PSD 4x4 in the state order, used as it is).

One step per particle, exact (no linearisation). Given the particle's ``z_t`` and its Kalman belief
``l_t ~ N(m, P)``, the next state ``x_{t+1} = [l_{t+1}; z_{t+1}]`` is jointly Gaussian with ``y_{t+1}``::

    mean = [a m + b omega [s, -c] + c u;  d omega + e q'm;  theta + dt omega]
    Sigma = F P F' + Q,   F = [a I; e q'; 0]              (the 4x4 predictive covariance)

so both the predictive likelihood ``p(y_{t+1} | z_t, Y_t) = N(y; mean_l, Sigma_ll + R)`` and the optimal
proposal ``p(z_{t+1} | z_t, Y_{t+1})`` (``Sigma`` conditioned on ``y``: mean ``mu'_z``, covariance
``C_zz = L L'``) are closed-form Gaussians. The filter is therefore *fully adapted* (Pitt and Shephard,
JASA 1999; the optimal importance density of Doucet, Godsill and Andrieu, Stat. Comput. 2000):

1. weights ``w_i <- w_i p(y_{t+1} | z_t^i, Y_t)``, normalised;
2. systematic resampling (Kitagawa 1996) when the effective sample size ``1 / sum w_i^2`` falls below
   ``ess_threshold * N``; the new weights are then ``1 / N``;
3. each particle draws ``xi ~ N(0, I_2)`` from the run's stream and moves to ``z_{t+1} = mu'_z + L xi``;
4. its Kalman filter conditions on that draw: ``m <- mu'_l + H xi``, ``P <- C_ll - H H'`` with
   ``H = C_lz L'^{-1}``, which is ``E[l_{t+1} | z_{t+1}, Y_{t+1}]`` written without ``C_zz^{-1}``.

Step 4 is the "z as a measurement of l" of Schön et al. and needs no inverse of the near-singular ``C_zz``
(its theta variance is ``Q[3, 3] = 1e-10``). Resampling before the move (step 2 before 3) gives each copy of
a heavy particle its own draw.

Sampling the near-deterministic angle. ``theta_{t+1}`` is drawn from the optimal proposal, whose angle
part is ``N(theta_t + dt omega_t (+ the y-correction, zero when Q is diagonal), Q[3, 3] + theta_jitter)``:
the data ``y_{t+1}`` say nothing about ``w^theta`` (it reaches the currents one sample later), so the
proposal keeps the model's variance. With the exact model (``theta_jitter = 0``) the angle behaves like a
static parameter: the cloud's angle diversity is refreshed only through the integrated speed noise, while
every resampling removes lineages, and in rare runs the cloud collapses early onto a wrong angle (sample
impoverishment; at ``P_theta = 10``, 1 % of the runs hold NEES above 27). The default therefore adds the
stated angle variance ``theta_jitter = 3e-7`` rad^2 per sample (artificial process noise, the roughening of
Gordon, Salmond and Smith, IEE Proc. F 140(2), 1993; 5.5e-4 rad per sample, 0.05 rad over a second), chosen
on the tuning seed 1000: at ``P_theta = 10`` it halves the 99th percentile of the NEES at no cost in RMSE,
and in the easy scenario the RMSE is unchanged (docs/estimators.md). ``theta_jitter = 0`` gives the exact
model. The test suite checks the draw against the closed-form conditional Gaussian (mean and covariance of
200,000 draws, the angle variance within its chi-square band, with the exact model and with the default).

Each particle needs its own current covariance ``P``: the speed measurement informs only the q-axis of the
particle's angle (``P <- P - P q q' P e^2 / (...)``), so ``P`` becomes anisotropic along a particle-
dependent direction; only with ``e = 0`` would one ``P`` serve all particles.

Published belief (second moments about the published estimate, the angle deviations wrapped):
``theta_hat = atan2(sum w sin theta, sum w cos theta)`` (circular mean), the weighted means of ``omega`` and
of the particles' current means, and ``Ph = sum w_i (blockdiag(P_i, 0) + d_i d_i')`` with
``d_i = [m_i - m_bar, omega_i - omega_bar, wrap(theta_i - theta_hat)]``. ``aux`` publishes
``mirror_mass``: the weight within pi/2 of ``theta_hat + pi`` (``cos(theta_i - theta_hat) < 0``). The returned
NIS is that of the moment-matched predictive density of ``y`` (a chi-square(2) variable for a consistent
filter whose predictive density is close to Gaussian).

Storage is structure-of-arrays (a row per field, a column per particle), all allocated in ``init``; a step
allocates nothing. Random numbers come from the stream ``init`` receives (``pmsm.numerics.rng.ESTIMATOR``), so a run
is fixed by ``(seed, run)``. Options: ``particles`` (default 256), ``ess_threshold`` (default 0.5) and
``theta_jitter`` (default 3e-7).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pmsm.model.params import Coeffs, DriveConfig, coeffs
from pmsm.model.transforms import wrap_angle
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.numerics.rng import normals, uniform
from pmsm.plugins.contracts import Estimator

__all__ = ["MPF", "MPFParams", "make_params", "mpf_init", "mpf_step", "systematic_resample"]

PARTICLES = 256
ESS_THRESHOLD = 0.5
THETA_JITTER = 3e-7  # rad^2 per sample, added to Q[3, 3] in the filter's model (module docstring)

# rows of the particle array X (one column per particle)
X_OM, X_TH, X_SN, X_CS, X_M0, X_M1, X_P00, X_P01, X_P11 = range(9)
N_X = 9
# rows of the per-step scratch array S: the particle's conditional Gaussian given y_{t+1}
S_MZ0, S_MZ1, S_L00, S_L10, S_L11, S_ML0, S_ML1, S_H00, S_H01, S_H10, S_H11, S_C00, S_C01, S_C11 = range(14)
S_NIS, S_IDET = 14, 15  # the particle's innovation: r' S^-1 r and 1 / det S
N_S = 16
# slots of the small state array: [theta_hat, ess, resampled (0/1), resample count]
PUB_THETA, PUB_ESS, PUB_RESAMPLED, PUB_COUNT = range(4)


class MPFParams(NamedTuple):
    """Parameters of the marginalised particle filter (module docstring).

    Attributes
    ----------
    co : Coeffs
        The drive's coefficients.
    Q : ndarray
        Process noise in the filter's model, shape (4, 4), state order ``[i_alpha, i_beta, omega, theta]``
        [A^2, A^2, (rad/s)^2, rad^2 on the diagonal]; ``theta_jitter`` added to the angle's.
    R : ndarray
        Sensor noise, shape (2, 2) [A^2].
    N : int
        Particles.
    ess_threshold : float
        Resample when the effective sample size < ``ess_threshold * N`` [-].
    """

    co: Coeffs
    Q: np.ndarray  # (4, 4) process noise, state order [i_alpha, i_beta, omega, theta]
    R: np.ndarray  # (2, 2)
    N: int  # particles
    ess_threshold: float  # resample when ESS < ess_threshold * N


def _real(v: object) -> bool:
    return not isinstance(v, bool) and isinstance(v, int | float | np.floating | np.integer)


def make_params(
    config: DriveConfig,
    *,
    particles: int = PARTICLES,
    ess_threshold: float = ESS_THRESHOLD,
    theta_jitter: float = THETA_JITTER,
) -> MPFParams:
    """Validated parameters of the particle filter (its estimator options).

    Parameters
    ----------
    config : DriveConfig
        The drive.
    particles : int
        Number of particles, 1 .. 1,000,000.
    ess_threshold : float
        Resampling threshold, a fraction of the particle count in [0, 1] [-].
    theta_jitter : float
        Angle variance added per sample to the filter's model [rad^2] (module docstring).

    Returns
    -------
    MPFParams
        The parameters.
    """
    if isinstance(particles, bool) or not isinstance(particles, int | np.integer) or not 1 <= particles <= 1_000_000:
        raise ValueError(f"particles must be an integer in [1, 1000000], got {particles!r}")
    if not _real(ess_threshold) or not 0.0 <= ess_threshold <= 1.0:
        raise ValueError(f"ess_threshold is a fraction of the particle count in [0, 1], got {ess_threshold!r}")
    if not _real(theta_jitter) or not 0.0 <= theta_jitter < math.inf:
        raise ValueError(f"theta_jitter is an added angle variance per sample, a number >= 0, got {theta_jitter!r}")
    Q = config.noise.Q_array
    Q[3, 3] += theta_jitter
    return MPFParams(coeffs(config), Q, config.noise.R_array, int(particles), float(ess_threshold))


@inline_kernel
def _chol2(c00: float, c01: float, c11: float) -> tuple[float, float, float, float, float]:
    """Lower factor ``[[L00, 0], [L10, L11]]`` of a 2x2 PSD matrix and the reciprocals of its pivots (a zero
    pivot gives a zero column and a zero reciprocal: that direction is deterministic and carries no information)."""
    L00 = math.sqrt(c00) if c00 > 0.0 else 0.0
    r00 = 1.0 / L00 if L00 > 0.0 else 0.0
    L10 = c01 * r00
    r = c11 - L10 * L10
    L11 = math.sqrt(r) if r > 0.0 else 0.0
    r11 = 1.0 / L11 if L11 > 0.0 else 0.0
    return L00, L10, L11, r00, r11


@inline_kernel
def _right_solve(c0: float, c1: float, L10: float, r00: float, r11: float) -> tuple[float, float]:
    """The row ``[c0, c1] L'^{-1}`` from :func:`_chol2`'s ``L10`` and pivot reciprocals."""
    h0 = c0 * r00
    return h0, (c1 - h0 * L10) * r11


@kernel
def systematic_resample(w, u0: float, anc) -> None:
    """Systematic resampling (Kitagawa 1996).

    ``anc[k]`` is the ancestor of slot ``k`` for the points ``(u0 + k) / N``. Particle ``i`` gets
    ``floor(N w_i)`` or ``ceil(N w_i)`` copies, ``N w_i`` on average; the last particle absorbs the rounding
    of the sum.

    Parameters
    ----------
    w : ndarray
        Normalised weights, shape (N,).
    u0 : float
        A uniform draw on [0, 1).
    anc : ndarray
        Output: the ancestors, shape (N,).
    """
    n = w.shape[0]
    inv = 1.0 / n
    j = 0
    cum = w[0]
    for k in range(n):
        t = (u0 + k) * inv
        while t >= cum and j < n - 1:
            j += 1
            cum += w[j]
        anc[k] = j


@kernel
def mpf_init(p: MPFParams, x0, P0, y0, xh, Ph, st):
    """Particles from the prior: ``z ~ N(x0_z, P0_zz)``, each with the exact conditional ``l | z``.

    Parameters
    ----------
    p : MPFParams
        The filter's parameters.
    x0 : ndarray
        Prior mean ``[i_alpha, i_beta, omega, theta]`` [A, A, rad/s, rad].
    P0 : ndarray
        Prior covariance, shape (4, 4).
    y0 : ndarray
        The measured currents at t = 0 [A].
    xh : ndarray
        Output: the belief's mean ``x(0|0)``, shape (4,).
    Ph : ndarray
        Output: its covariance, shape (4, 4).
    st : ndarray
        The run's own random stream (:data:`pmsm.numerics.rng.ESTIMATOR`).

    Returns
    -------
    tuple
        The work ``(X, w, S, anc, xi, pub, st)``: particles (rows ``X_OM`` .. ``X_P11``), normalised weights,
        the per-step scratch, ancestors, normal draws, published scalars and the random stream.
    """
    n = p.N
    X = np.empty((N_X, n))
    w = np.empty(n)
    S = np.empty((N_S, n))
    anc = np.empty(n, dtype=np.int64)
    xi = np.empty(2 * n)
    pub = np.zeros(4)
    L00, L10, L11, r00, r11 = _chol2(P0[2, 2], P0[2, 3], P0[3, 3])
    G00, G01 = _right_solve(P0[0, 2], P0[0, 3], L10, r00, r11)
    G10, G11 = _right_solve(P0[1, 2], P0[1, 3], L10, r00, r11)
    q00 = P0[0, 0] - G00 * G00 - G01 * G01
    q01 = P0[0, 1] - G00 * G10 - G01 * G11
    q11 = P0[1, 1] - G10 * G10 - G11 * G11
    normals(st, xi)
    for i in range(n):
        a0 = xi[2 * i]
        a1 = xi[2 * i + 1]
        th = wrap_angle(x0[3] + L10 * a0 + L11 * a1)
        X[X_OM, i] = x0[2] + L00 * a0
        X[X_TH, i] = th
        X[X_SN, i] = math.sin(th)
        X[X_CS, i] = math.cos(th)
        X[X_M0, i] = x0[0] + G00 * a0 + G01 * a1
        X[X_M1, i] = x0[1] + G10 * a0 + G11 * a1
        X[X_P00, i] = q00
        X[X_P01, i] = q01
        X[X_P11, i] = q11
        w[i] = 1.0 / n
    pub[PUB_ESS] = n
    _publish(X, w, xh, Ph, pub)
    return (X, w, S, anc, xi, pub, st)


@kernel
def _publish(X, w, xh, Ph, pub) -> None:
    """Circular mean of the angle, weighted means of the rest, second moments about them (module docstring)."""
    n = w.shape[0]
    ss = 0.0
    sc = 0.0
    om = 0.0
    m0 = 0.0
    m1 = 0.0
    q00 = 0.0
    q01 = 0.0
    q11 = 0.0
    for i in range(n):
        wi = w[i]
        ss += wi * X[X_SN, i]
        sc += wi * X[X_CS, i]
        om += wi * X[X_OM, i]
        m0 += wi * X[X_M0, i]
        m1 += wi * X[X_M1, i]
        q00 += wi * X[X_P00, i]
        q01 += wi * X[X_P01, i]
        q11 += wi * X[X_P11, i]
    th = math.atan2(ss, sc)
    c00 = c01 = c02 = c03 = c11 = c12 = c13 = c22 = c23 = c33 = 0.0
    for i in range(n):
        wi = w[i]
        d0 = X[X_M0, i] - m0
        d1 = X[X_M1, i] - m1
        d2 = X[X_OM, i] - om
        d3 = wrap_angle(X[X_TH, i] - th)
        wd0 = wi * d0
        wd1 = wi * d1
        wd2 = wi * d2
        c00 += wd0 * d0
        c01 += wd0 * d1
        c02 += wd0 * d2
        c03 += wd0 * d3
        c11 += wd1 * d1
        c12 += wd1 * d2
        c13 += wd1 * d3
        c22 += wd2 * d2
        c23 += wd2 * d3
        c33 += wi * d3 * d3
    xh[0] = m0
    xh[1] = m1
    xh[2] = om
    xh[3] = th
    Ph[0, 0] = c00 + q00
    Ph[0, 1] = Ph[1, 0] = c01 + q01
    Ph[1, 1] = c11 + q11
    Ph[0, 2] = Ph[2, 0] = c02
    Ph[0, 3] = Ph[3, 0] = c03
    Ph[1, 2] = Ph[2, 1] = c12
    Ph[1, 3] = Ph[3, 1] = c13
    Ph[2, 2] = c22
    Ph[2, 3] = Ph[3, 2] = c23
    Ph[3, 3] = c33
    pub[PUB_THETA] = th


@kernel
def mpf_condition(p: MPFParams, X, S, u, y, w) -> float:
    """Pass 1: each particle's predictive likelihood of ``y_{t+1}`` (``S[S_NIS]``, ``S[S_IDET]``) and its Gaussian
    ``x_{t+1} | z_t, Y_{t+1}`` in factored form (``S[S_MZ0]`` .. ``S[S_C11]``); returns the NIS of the
    moment-matched predictive density of ``y`` under the weights ``w`` (before this update)."""
    co = p.co
    a, b, cu, d, e, dt = co.a, co.b, co.c, co.d, co.e, co.dt
    a2 = a * a
    ae = a * e
    e2 = e * e
    Q = p.Q
    R = p.R
    Q00, Q01, Q02, Q03 = Q[0, 0], Q[0, 1], Q[0, 2], Q[0, 3]
    Q11, Q12, Q13 = Q[1, 1], Q[1, 2], Q[1, 3]
    Q22, Q23, Q33 = Q[2, 2], Q[2, 3], Q[3, 3]
    R00, R01, R11 = R[0, 0], R[0, 1], R[1, 1]
    cu0 = cu * u[0]
    cu1 = cu * u[1]
    y0 = y[0]
    y1 = y[1]
    n = X.shape[1]
    # moment-matched predictive of y, accumulated as deviations from y itself (no cancellation)
    sm0 = sm1 = sv00 = sv01 = sv11 = 0.0
    for i in range(n):
        s = X[X_SN, i]
        c = X[X_CS, i]
        om = X[X_OM, i]
        m0 = X[X_M0, i]
        m1 = X[X_M1, i]
        p00 = X[X_P00, i]
        p01 = X[X_P01, i]
        p11 = X[X_P11, i]
        # predictive mean of [l, z]
        mu0 = a * m0 + b * om * s + cu0
        mu1 = a * m1 - b * om * c + cu1
        mu2 = d * om + e * (c * m1 - s * m0)
        mu3 = X[X_TH, i] + dt * om
        # predictive covariance F P F' + Q (F = [a I; e q'; 0], q = [-s, c])
        Pq0 = c * p01 - s * p00
        Pq1 = c * p11 - s * p01
        s00 = a2 * p00 + Q00
        s01 = a2 * p01 + Q01
        s11 = a2 * p11 + Q11
        s02 = ae * Pq0 + Q02
        s12 = ae * Pq1 + Q12
        s22 = e2 * (c * Pq1 - s * Pq0) + Q22
        # innovation y - mean_l, its covariance and inverse
        S00 = s00 + R00
        S01 = s01 + R01
        S11 = s11 + R11
        det = S00 * S11 - S01 * S01
        idet = 1.0 / det
        i00 = S11 * idet
        i01 = -S01 * idet
        i11 = S00 * idet
        r0 = y0 - mu0
        r1 = y1 - mu1
        nis = r0 * (i00 * r0 + i01 * r1) + r1 * (i01 * r0 + i11 * r1)
        S[S_NIS, i] = nis
        S[S_IDET, i] = idet
        # gains K_k = Sigma[k, :2] S^-1 for the four states
        k00 = s00 * i00 + s01 * i01
        k01 = s00 * i01 + s01 * i11
        k10 = s01 * i00 + s11 * i01
        k11 = s01 * i01 + s11 * i11
        k20 = s02 * i00 + s12 * i01
        k21 = s02 * i01 + s12 * i11
        k30 = Q03 * i00 + Q13 * i01
        k31 = Q03 * i01 + Q13 * i11
        # conditional covariance given y: C = Sigma - K Sigma[:2, :]
        C00 = s00 - k00 * s00 - k01 * s01
        C01 = s01 - k00 * s01 - k01 * s11
        C11 = s11 - k10 * s01 - k11 * s11
        C02 = s02 - k00 * s02 - k01 * s12
        C12 = s12 - k10 * s02 - k11 * s12
        C03 = Q03 - k00 * Q03 - k01 * Q13
        C13 = Q13 - k10 * Q03 - k11 * Q13
        C22 = s22 - k20 * s02 - k21 * s12
        C23 = Q23 - k20 * Q03 - k21 * Q13
        C33 = Q33 - k30 * Q03 - k31 * Q13
        La, Lb, Lc, ra, rc = _chol2(C22, C23, C33)
        h00, h01 = _right_solve(C02, C03, Lb, ra, rc)
        h10, h11 = _right_solve(C12, C13, Lb, ra, rc)
        S[S_MZ0, i] = mu2 + k20 * r0 + k21 * r1
        S[S_MZ1, i] = mu3 + k30 * r0 + k31 * r1
        S[S_L00, i] = La
        S[S_L10, i] = Lb
        S[S_L11, i] = Lc
        S[S_ML0, i] = mu0 + k00 * r0 + k01 * r1
        S[S_ML1, i] = mu1 + k10 * r0 + k11 * r1
        S[S_H00, i] = h00
        S[S_H01, i] = h01
        S[S_H10, i] = h10
        S[S_H11, i] = h11
        S[S_C00, i] = C00 - h00 * h00 - h01 * h01
        S[S_C01, i] = C01 - h00 * h10 - h01 * h11
        S[S_C11, i] = C11 - h10 * h10 - h11 * h11
        wi = w[i]
        dm0 = -r0
        dm1 = -r1
        sm0 += wi * dm0
        sm1 += wi * dm1
        sv00 += wi * (S00 + dm0 * dm0)
        sv01 += wi * (S01 + dm0 * dm1)
        sv11 += wi * (S11 + dm1 * dm1)
    v00 = sv00 - sm0 * sm0
    v01 = sv01 - sm0 * sm1
    v11 = sv11 - sm1 * sm1
    r0 = -sm0  # y minus the predictive mean
    r1 = -sm1
    return (r0 * (v11 * r0 - v01 * r1) + r1 * (v00 * r1 - v01 * r0)) / (v00 * v11 - v01 * v01)


@kernel
def mpf_reweight(p: MPFParams, w, S, anc, pub, st) -> None:
    """Weights times the predictive likelihoods ``N(r; 0, S_i)``, normalised; resample (``anc``) when the
    ESS is low.

    In the linear domain, relative to the heaviest particle ``h`` (``w_h >= 1 / N``): the factor
    ``exp(-(nis_i - nis_h) / 2) sqrt(det S_h / det S_i)`` is 1 for ``h``, so the sum cannot underflow, and
    no logarithm is needed (a log per particle would cost a third of the step). The exponent is capped at
    700 so that a diverged heaviest particle cannot overflow it.
    """
    n = w.shape[0]
    h = 0
    for i in range(1, n):
        if w[i] > w[h]:
            h = i
    nis_h = S[S_NIS, h]
    idet_h = S[S_IDET, h]
    total = 0.0
    for i in range(n):
        x = min(0.5 * (nis_h - S[S_NIS, i]), 700.0)
        w[i] *= math.exp(x) * math.sqrt(S[S_IDET, i] / idet_h)
        total += w[i]
    inv = 1.0 / total
    sq = 0.0
    for i in range(n):
        w[i] *= inv
        sq += w[i] * w[i]
    ess = 1.0 / sq
    pub[PUB_ESS] = ess
    if ess < p.ess_threshold * n:
        systematic_resample(w, uniform(st), anc)
        for i in range(n):
            w[i] = 1.0 / n
        pub[PUB_RESAMPLED] = 1.0
        pub[PUB_COUNT] += 1.0
    else:
        for i in range(n):
            anc[i] = i
        pub[PUB_RESAMPLED] = 0.0


@kernel
def mpf_move(X, S, anc, xi) -> None:
    """Pass 2: each slot draws ``z_{t+1}`` from its ancestor's optimal proposal and conditions its KF on it."""
    n = X.shape[1]
    for i in range(n):
        j = anc[i]
        a0 = xi[2 * i]
        a1 = xi[2 * i + 1]
        th = wrap_angle(S[S_MZ1, j] + S[S_L10, j] * a0 + S[S_L11, j] * a1)
        X[X_OM, i] = S[S_MZ0, j] + S[S_L00, j] * a0
        X[X_TH, i] = th
        X[X_SN, i] = math.sin(th)
        X[X_CS, i] = math.cos(th)
        X[X_M0, i] = S[S_ML0, j] + S[S_H00, j] * a0 + S[S_H01, j] * a1
        X[X_M1, i] = S[S_ML1, j] + S[S_H10, j] * a0 + S[S_H11, j] * a1
        X[X_P00, i] = S[S_C00, j]
        X[X_P01, i] = S[S_C01, j]
        X[X_P11, i] = S[S_C11, j]


@kernel
def mpf_step(p: MPFParams, xh, Ph, ws, u, y) -> float:
    """Predict with ``u_t``, update with ``y_{t+1}``; returns the NIS (module docstring).

    Parameters
    ----------
    p : MPFParams
        The filter's parameters.
    xh : ndarray
        The estimate ``[i_alpha, i_beta, omega, theta]`` [A, A, rad/s, rad], updated in place.
    Ph : ndarray
        Its covariance, shape (4, 4), updated in place.
    ws : tuple
        The run's work, as the init returned it.
    u : ndarray
        The input ``u_t = [u_alpha, u_beta]`` [V].
    y : ndarray
        The measured currents ``y_{t+1} = [i_alpha, i_beta]`` [A].

    Returns
    -------
    float
        The normalised innovation squared ``r' S^-1 r`` [-] of the update.
    """
    X, w, S, anc, xi, pub, st = ws
    nis = mpf_condition(p, X, S, u, y, w)
    mpf_reweight(p, w, S, anc, pub, st)
    normals(st, xi)
    mpf_move(X, S, anc, xi)
    _publish(X, w, xh, Ph, pub)
    return nis


@kernel
def mpf_aux(p: MPFParams, ws, out) -> None:
    """AUX: no load estimate; ``mirror_mass`` = the weight within pi/2 of ``theta_hat + pi``."""
    X, w, _, _, _, pub, _ = ws
    th = pub[PUB_THETA]
    s = math.sin(th)
    c = math.cos(th)
    mass = 0.0
    for i in range(X.shape[1]):
        if X[X_CS, i] * c + X[X_SN, i] * s < 0.0:  # cos(theta_i - theta_hat) < 0
            mass += w[i]
    out[0] = math.nan
    out[1] = math.nan
    out[2] = mass


MPF = Estimator(
    name="mpf",
    description="marginalized particle filter: particles over (omega, theta), an exact KF for the currents in each",
    init=mpf_init,
    step=mpf_step,
    make_params=make_params,
    nees_start=0,
    options=("particles", "ess_threshold", "theta_jitter"),
    aux=mpf_aux,
)
