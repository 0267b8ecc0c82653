"""Interacting multiple models for a load that is mostly constant and sometimes jumps (``ekf-imm``).

Why. A load-aware EKF (:mod:`pmsm.estimators.ekf_load`) models the load torque as one random walk, and its
variance ``q_load`` is a compromise: small, and the filter follows a load step slowly; large, and it lets
noise into the speed estimate where there is no load at all (docs/load.md: the random walk that follows a
0.5 N m step costs several times the no-load loss). A drive's load is neither: it is constant for long
stretches and jumps when the machine it drives changes its work. The interacting multiple-model filter
(Blom and Bar-Shalom, "The interacting multiple model algorithm for systems with Markovian switching
coefficients", IEEE TAC 33(8), 1988; Bar-Shalom, Li and Kirubarajan, "Estimation with Applications to
Tracking and Navigation", Wiley 2001, on the IMM estimator) runs one load-aware EKF per *mode* of the load, here two:

- *slow*: the load's random walk of variance ``q_slow`` per sample (nearly constant);
- *fast*: variance ``q_fast`` (a jump under way),

and a Markov chain between them, ``P(slow -> fast) = p_up`` and ``P(fast -> slow) = p_down`` per sample. Each
step (``mu`` the mode probabilities, ``Pi[i, j] = P(mode j at t+1 | mode i at t)``):

1. mixing: ``c_j = sum_i Pi[i, j] mu_i``, ``mu_(i|j) = Pi[i, j] mu_i / c_j``; model ``j`` starts from the
   moment-matched mixture ``x0_j = sum_i mu_(i|j) x_i``, ``P0_j = sum_i mu_(i|j) (P_i + d d')`` with
   ``d = x_i - x0_j`` (angle differences wrapped);
2. each model's EKF predicts with ``u_t`` and its own ``q`` and updates with ``y_{t+1}`` (the 5-state EKF of
   :mod:`pmsm.estimators.ekf_load`, unchanged), with likelihood ``N(r_j; 0, S_j)``;
3. ``mu_j = c_j N(r_j; 0, S_j) / sum``.

Published belief: the moment-matched mixture of the two posteriors, its 4-state marginal to the controllers
and its load mean and variance to :data:`pmsm.plugins.contracts.AUX`. The NIS returned is the modes' NIS weighted by
the predicted mode probabilities ``c`` (for diagnostics).
Without a load the slow mode holds nearly all the probability and the filter is the nearly-constant-load EKF;
a load step raises the fast mode's likelihood within a few samples, the load estimate follows at the fast
model's rate, and the probability returns to the slow mode once the innovations are small again.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pmsm.estimators import ekf_load
from pmsm.estimators.ekf import ekf_scratch, ekf_update
from pmsm.estimators.ekf_load import ekf_load_predict, load_prior, publish4
from pmsm.model.params import DriveConfig
from pmsm.model.transforms import wrap_angle
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.plugins.contracts import Estimator

__all__ = ["EKF_IMM", "IMMParams", "imm_cycle", "imm_init", "imm_modes_prior", "imm_step", "imm_work", "make_params"]

Q_SLOW = 1e-10  # (N m)^2 per sample: a load that stays put
Q_FAST = 3e-5  # (N m)^2 per sample: ekf-load's walk, which follows a step (docs/load.md)
# Defaults tuned on seed 1000 (PI, 30 runs each of seed-ptheta-0.01 and load-step; docs/load.md): p_up 1e-7
# to 1e-4, p_down 3e-4 to 1e-2, mu_fast 0.001 to 0.5, P0_load 1e-4 to 1e-2, q_fast 1e-5 or 3e-5. These gave
# 405 (no load) and 1,611 (the step): the lowest step loss; the lowest no-load loss, 353, cost 1,707 there.
P_UP = 1e-5  # per sample: slow -> fast (a jump expected every 12.5 s of running; a step overrules it)
P_DOWN = 1e-3  # per sample: fast -> slow (a jump settles within about 1000 samples, 0.125 s)
MU_FAST = 0.01  # prior probability of the fast mode
P0_LOAD = 1e-4  # (N m)^2: prior variance of the load (std 0.01 N m); a larger load is a jump to follow
N_MODES = 2


class IMMParams(NamedTuple):
    """The two modes' filters (the same 5-state EKF with its own load walk) and the Markov chain.

    Blom and Bar-Shalom 1988: the mode is a Markov chain, each mode's filter is matched to it.

    Attributes
    ----------
    models : tuple of EKFLoadParams
        ``(slow, fast)``, the modes' :class:`pmsm.estimators.ekf_load.EKFLoadParams`: a homogeneous tuple,
        indexed at run time.
    Pi : ndarray
        Transition probabilities, shape (2, 2) [-]: ``Pi[i, j] = P(mode j at t+1 | mode i at t)``; rows sum to 1.
    mu0 : ndarray
        Prior mode probabilities ``[slow, fast]``, shape (2,) [-].
    R : ndarray
        The sensor noise, shape (2, 2) [A^2], as the models': kept here for the mode likelihoods.
    """

    models: tuple
    Pi: np.ndarray
    mu0: np.ndarray
    R: np.ndarray


def _check(name: str, v: float, low: float, high: float, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or not low <= v <= high:
        raise ValueError(f"{name} ({what}) must be a number in [{low:g}, {high:g}], got {v!r}")
    return float(v)


def make_params(
    config: DriveConfig,
    *,
    q_slow: float = Q_SLOW,
    q_fast: float = Q_FAST,
    p_up: float = P_UP,
    p_down: float = P_DOWN,
    mu_fast: float = MU_FAST,
    P0_load: float = P0_LOAD,
    P0_load_fast: float | None = None,
) -> IMMParams:
    """Parameters of ``ekf-imm``.

    Parameters
    ----------
    config : DriveConfig
        The nominal drive (motor, noise) the filters use.
    q_slow, q_fast : float
        Variances of the load's random walk per sample in the slow and the fast mode [(N m)^2], ``q_slow <=
        q_fast``.
    p_up, p_down : float
        Probabilities per sample of a switch slow -> fast and fast -> slow [-], in [0, 0.999].
    mu_fast : float
        Prior probability of the fast mode [-], in [0, 1].
    P0_load : float
        Prior variance of the load [(N m)^2], > 0 (the slow mode's, and the fast mode's unless given).
    P0_load_fast : float or None
        The fast mode's prior load variance [(N m)^2], > 0; None: ``P0_load``. A broad one lets a load
        present from the start be found by the fast mode while the slow mode expects none.

    Returns
    -------
    IMMParams
        The two modes' :class:`pmsm.estimators.ekf_load.EKFLoadParams` and the Markov chain.
    """
    q_slow = _check("q_slow", q_slow, 0.0, 1.0, "the slow mode's load variance per sample, (N m)^2")
    q_fast = _check("q_fast", q_fast, q_slow, 1.0, "the fast mode's load variance per sample, (N m)^2, >= q_slow")
    p_up = _check("p_up", p_up, 0.0, 0.999, "probability per sample of a switch slow -> fast")
    p_down = _check("p_down", p_down, 0.0, 0.999, "probability per sample of a switch fast -> slow")
    mu_fast = _check("mu_fast", mu_fast, 0.0, 1.0, "prior probability of the fast mode")
    if P0_load_fast is None:
        P0_load_fast = P0_load
    for name, v in (("P0_load", P0_load), ("P0_load_fast", P0_load_fast)):
        if not (isinstance(v, int | float) and not isinstance(v, bool) and 0.0 < v < math.inf):
            raise ValueError(f"{name} (the load's prior variance, (N m)^2) must be > 0, got {v!r}")
    slow = ekf_load.make_params(config, q_load=q_slow, P0_load=float(P0_load))
    fast = ekf_load.make_params(config, q_load=q_fast, P0_load=float(P0_load_fast))
    Pi = np.array([[1.0 - p_up, p_up], [p_down, 1.0 - p_down]])
    return IMMParams((slow, fast), Pi, np.array([1.0 - mu_fast, mu_fast]), slow.R)


@kernel
def _moments(X, P, w, x, Px, d) -> None:
    """Moment-matched mixture of ``X`` (m, n), ``P`` (m, n, n) with weights ``w`` (m,) into ``x``, ``Px``: the
    angle (index 3) averaged as wrapped offsets from the first component's."""
    m, n = X.shape
    for i in range(n):
        x[i] = 0.0
    for k in range(m):
        for i in range(n):
            x[i] += w[k] * (X[k, i] if i != 3 else wrap_angle(X[k, 3] - X[0, 3]))
    x[3] = wrap_angle(X[0, 3] + x[3])
    for i in range(n):
        for j in range(n):
            Px[i, j] = 0.0
    for k in range(m):
        for i in range(n):
            d[i] = X[k, i] - x[i]
        d[3] = wrap_angle(X[k, 3] - x[3])
        for i in range(n):
            for j in range(n):
                Px[i, j] += w[k] * (P[k, i, j] + d[i] * d[j])


@kernel
def imm_modes_prior(p: IMMParams, x, Px, X, P) -> None:
    """Each mode's prior: the 5-state prior ``N(x, Px)`` with the mode's own load variance.

    Mode ``k`` starts at ``N(x, Px)`` with the load variance ``Px[4, 4]`` replaced by its own ``P0_load`` when
    the modes' differ (the load uncorrelated with the rest); ``Px[4, 4]`` becomes the mixture's under ``mu0``,
    so that the published prior is the modes' mixture. Equal priors leave ``Px`` as it is.

    Parameters
    ----------
    p : IMMParams
        The modes' filters (their ``P0_load``) and ``mu0``.
    x : ndarray
        The 5-state prior mean, shape (5,) [A, A, rad/s, rad, N m].
    Px : ndarray
        Its covariance, shape (5, 5); its load variance is overwritten with the mixture's.
    X : ndarray
        The modes' means, shape (2, 5), written.
    P : ndarray
        The modes' covariances, shape (2, 5, 5), written.
    """
    for k in range(N_MODES):
        X[k] = x
        P[k] = Px
    p_slow, p_fast = p.models[0].P0_load, p.models[1].P0_load
    if p_fast != p_slow:
        P[0, 4, 4] = p_slow
        P[1, 4, 4] = p_fast
        Px[4, 4] = p.mu0[0] * p_slow + p.mu0[1] * p_fast


@kernel
def imm_init(p: IMMParams, x0, P0, y0, xh, Ph, st):
    """``x(0|0)``: both modes at the 5-state prior ``N([x0, 0], blkdiag(P0, P0_load))``, probabilities ``mu0``.

    Each mode takes its own ``P0_load`` (:func:`imm_modes_prior`); the mixture's 4-state marginal is published.

    Parameters
    ----------
    p : IMMParams
        The modes' filters and the Markov chain.
    x0 : ndarray
        Prior mean of the 4 motor states, shape (4,) [A, A, rad/s, rad].
    P0 : ndarray
        Its covariance, shape (4, 4).
    y0 : ndarray
        The currents sampled at t = 0, shape (2,) [A]; unused (the prior is the state's belief at t = 0).
    xh : ndarray
        The published estimate, shape (4,) [A, A, rad/s, rad], written.
    Ph : ndarray
        Its covariance, shape (4, 4), written.
    st : ndarray
        The run's own random stream state (:data:`pmsm.numerics.rng.ESTIMATOR`); unused: nothing is drawn.

    Returns
    -------
    tuple
        The filter's work ``(X (2, 5), P (2, 5, 5), mu (2,), x (5,), Px (5, 5), work)``, ``work`` from
        :func:`imm_work`.
    """
    x, Px = load_prior(p.models[0], x0, P0)
    X = np.empty((N_MODES, 5))
    P = np.empty((N_MODES, 5, 5))
    imm_modes_prior(p, x, Px, X, P)
    mu = p.mu0.copy()
    publish4(x, Px, xh, Ph)
    return (X, P, mu, x, Px, imm_work())


@inline_kernel
def imm_cycle(p: IMMParams, X, P, mu, x, Px, work, u, y) -> tuple[float, float]:
    """One IMM cycle in place (module docstring): mixing, each mode's EKF with ``u_t`` and ``y_{t+1}``, mode
    probabilities, the moment-matched mixture into ``x``, ``Px``.

    Parameters
    ----------
    p : IMMParams
        The modes' filters and the Markov chain.
    X, P : ndarray
        The modes' posteriors, (2, 5) and (2, 5, 5), updated in place (states in A, rad/s, rad, N m).
    mu : ndarray
        (2,) the mode probabilities, updated in place.
    x, Px : ndarray
        (5,) and (5, 5): the mixture's moments, written.
    work : tuple
        The scratch of :func:`imm_work`.
    u, y : ndarray
        (2,) the applied voltage ``u_t`` [V] and the measured currents ``y_{t+1}`` [A].

    Returns
    -------
    nis : float
        The modes' NIS weighted by the predicted mode probabilities ``c`` (diagnostics).
    loglik : float
        ``log sum_j c_j N(r_j; 0, S_j)`` without the constant ``-log 2 pi``: the log-likelihood of ``y_{t+1}``
        under the whole IMM, which weighs it as a component of a Gaussian sum (``gsf-imm``).
    """
    scratch, X0, P0, d, v = work
    c, mix, loglik = v[0], v[1], v[2]
    R = p.R
    # 1. mixing
    for j in range(N_MODES):
        c[j] = 0.0
        for i in range(N_MODES):
            c[j] += p.Pi[i, j] * mu[i]
    for j in range(N_MODES):
        for i in range(N_MODES):
            mix[i] = p.Pi[i, j] * mu[i] / c[j] if c[j] > 0.0 else mu[i]
        _moments(X, P, mix, X0[j], P0[j], d)
    # 2. each mode's EKF, its log-likelihood
    lmax = -np.inf
    out = 0.0
    for j in range(N_MODES):
        xj = X[j]
        Pj = P[j]
        for i in range(5):
            xj[i] = X0[j, i]
            for k in range(5):
                Pj[i, k] = P0[j, i, k]
        ekf_load_predict(p.models[j], xj, Pj, scratch, u)
        det = (Pj[0, 0] + R[0, 0]) * (Pj[1, 1] + R[1, 1]) - (Pj[0, 1] + R[0, 1]) * (Pj[1, 0] + R[1, 0])
        nis_j = ekf_update(p.models[j], xj, Pj, scratch, y)
        out += c[j] * nis_j  # weighted by the predicted mode probabilities
        loglik[j] = math.log(c[j]) - 0.5 * (nis_j + math.log(det)) if c[j] > 0.0 else -np.inf
        lmax = max(lmax, loglik[j])
    # 3. mode probabilities
    total = 0.0
    for j in range(N_MODES):
        mu[j] = math.exp(loglik[j] - lmax)
        total += mu[j]
    for j in range(N_MODES):
        mu[j] /= total
    _moments(X, P, mu, x, Px, d)
    return out, lmax + math.log(total)


@kernel
def imm_work():
    """Scratch of one IMM cycle, allocated once so that a step allocates nothing.

    Returns
    -------
    tuple of ndarray
        ``(EKF scratch, mixed means (2, 5), mixed covariances (2, 5, 5), a 5-vector, rows (3, 2))``, the rows
        holding the predicted mode probabilities ``c``, the mixing weights and the modes' log-likelihoods.
    """
    return (ekf_scratch(5), np.empty((N_MODES, 5)), np.empty((N_MODES, 5, 5)), np.empty(5), np.empty((3, N_MODES)))


@kernel
def imm_step(p: IMMParams, xh, Ph, ws, u, y) -> float:
    """One IMM cycle (:func:`imm_cycle`) with ``u_t`` and ``y_{t+1}``, the mixture's 4-state marginal published.

    Parameters
    ----------
    p : IMMParams
        The modes' filters and the Markov chain.
    xh : ndarray
        The published estimate, shape (4,) [A, A, rad/s, rad], overwritten.
    Ph : ndarray
        Its covariance, shape (4, 4), overwritten.
    ws : tuple
        The filter's work (:func:`imm_init`), updated in place.
    u : ndarray
        The applied voltage ``u_t = [u_alpha, u_beta]``, shape (2,) [V].
    y : ndarray
        The measured currents ``y_{t+1} = [i_alpha, i_beta]``, shape (2,) [A].

    Returns
    -------
    float
        The modes' NIS weighted by the predicted mode probabilities [-] (diagnostics).
    """
    X, P, mu, x, Px, work = ws
    nis, _ = imm_cycle(p, X, P, mu, x, Px, work, u, y)
    publish4(x, Px, xh, Ph)
    return nis


@kernel
def imm_aux(p: IMMParams, ws, out) -> None:
    _, _, _, x, Px, _ = ws
    out[0] = x[4]
    out[1] = Px[4, 4]
    out[2] = math.nan


OPTIONS = ("q_slow", "q_fast", "p_up", "p_down", "mu_fast", "P0_load", "P0_load_fast")

EKF_IMM = Estimator(
    name="ekf-imm",
    description="IMM of two load-aware EKFs (a nearly constant load and a jumping one); publishes T_L_hat",
    init=imm_init,
    step=imm_step,
    make_params=make_params,
    nees_start=0,
    options=OPTIONS,
    aux=imm_aux,
)
