"""Gaussian-sum EKF: a bank of EKFs over angle hypotheses that keeps the ``theta + pi`` branch alive.

Why. With the position unknown (``P_theta = 10``) one EKF linearises at one angle and its ``P_theta``
collapses within tens of samples whether that angle is right or not; in about 1% of the runs it is off by
about pi and the controller, trusting it, turns the rotor backwards into the mirror solution (docs/model.md, 'The
mirror ambiguity'). A Gaussian sum (Alspach and Sorenson, "Nonlinear Bayesian estimation using Gaussian sum
approximations", IEEE TAC 1972) represents the multimodal belief by ``M`` components, each an EKF
(:mod:`pmsm.estimators.ekf`, unchanged) with a weight updated by its own innovation likelihood::

    w_k <- w_k N(r_k; 0, S_k),  normalised,   r_k = y - C x-_k,  S_k = C P-_k C' + R

so that an angle hypothesis whose predicted back-EMF disagrees with the currents loses weight, while the
mixture's covariance stays large as long as hypotheses of different angle keep weight.

Prior split. ``N(x0, P0)`` is split along the angle into ``M`` components at
``theta_k = mu + Delta (k - (M - 1) / 2)``, spaced ``Delta`` to cover the circle when ``6 sigma >= 2 pi``
and ``mu +- 3 sigma`` otherwise, each of angle variance ``sigma_c^2 = min((Delta / 2)^2, sigma^2 / 2)`` and
weighted by the wrapped normal density of ``N(mu, sigma^2 - sigma_c^2)`` at ``theta_k``: a grid over that
density convolved with the component's own spread reproduces ``N(mu, sigma^2)``. (A grid on
``mu +- 3 sigma`` is stretched so that its variance is ``sigma^2 - sigma_c^2`` exactly: the mixture then has
the prior's mean and covariance.) The other states take their conditional mean and covariance given the
component angle (linear-Gaussian regression on ``P0[:, theta]``).

A prior whose angle std is at most ``split_sigma`` (0.25 rad) is not split: one EKF linearises well over
it, and components closer than their own spread would only cost time (the filter is then the EKF, bit for
bit). With ``P_theta = 1`` or ``10`` the prior is split.

Bookkeeping (fixed cost, nothing allocated per step):

- *pruning*: a component whose weight falls below ``prune`` is dropped for good (its EKF no longer runs);
- *merging*: every ``merge_every`` steps, two components whose angle and speed differ by less than
  ``merge_gate`` in the Mahalanobis sense of their summed covariances are replaced by their moment-matched
  sum (angle differences wrapped), so that the bank shrinks to one EKF once the angle is resolved.

Defaults (``M = 9``, ``merge_gate = 0.5``, ``prune = 1e-6``) were checked on the tuning seed 1000, disjoint
from the study's seed 0: PI at ``P_theta = 10``, 2,000 runs, had no wrong-direction run and a mean loss
within 0.1 % of 179.2 for every one of ``M = 5, 9, 15`` and ``merge_gate = 0.05, 0.5, 2`` (NEES 4.01 to
4.03); the gate trades nothing measurable for speed (2.4 to 3.2 M steps/s on 2 cores).

Checked against a particle filter with the optimal proposal (100,000 particles, ``tests/unit/test_gsf.py``):
over the first 100 samples at ``P_theta = 10``, while the angle is still ambiguous, the posterior mass within
pi/2 of the true angle agrees to within 0.02 and the mean angle to within 0.04 rad.

Component filters. The bank is generic over its component: :func:`bank_init` splits an n-state prior (the
angle at index 3), :func:`bank_step` runs the component's ``predict`` and ``update`` kernels on each live
component, and merging matches moments over all n states. ``gsf`` is the bank over the 4-state EKF;
``gsf-load`` the bank over the load-aware EKF (:mod:`pmsm.estimators.ekf_load`, 5 states, the load at
index 4), which publishes the mixture's load mean and variance as its AUX output; ``gsf-imm`` the bank
whose components are the load IMM (:mod:`pmsm.estimators.imm`, two 5-state modes per angle hypothesis): each
component's IMM cycle (:func:`pmsm.estimators.imm.imm_cycle`) writes its mixture into the bank's ``X[k]``,
``P[k]`` and returns the IMM's own likelihood ``sum_j c_j N(r_j; 0, S_j)``, which weighs it; merging
pairs the components as for the others (gated on their mixtures) and matches moments mode by mode, mode
``m`` of component ``k`` weighted by ``w_k mu_k,m``. The bank's weighing (:func:`bank_weigh`) and
publishing (:func:`bank_publish`) are shared by all three. All publish ``mirror_mass``, the weight of the
components whose angle lies within pi/2 of ``theta_hat + pi``.

Published belief. The mean and covariance the controllers see are the moments of the mixture taken in the
chart centred on the heaviest component ``theta_ref``: ``d_k = x_k - xh`` with the angle part
``wrap(theta_k - theta_ref) - (theta_hat - theta_ref)``, ``xh = sum w_k x_k`` (in that chart),
``Ph = sum w_k (P_k + d_k d_k')``. While two angle hypotheses a radian or more apart keep weight, ``Ph``'s
angle variance is large, which is what a cautious controller needs to hold its torque. The returned NIS
is the weighted mean of the components' NIS (for diagnostics).
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import numpy as np

from pmsm.estimators import ekf_load, imm
from pmsm.estimators.ekf import ekf_predict, ekf_scratch, ekf_update
from pmsm.estimators.ekf import make_params as ekf_make_params
from pmsm.model.params import DriveConfig
from pmsm.model.transforms import wrap_angle
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.plugins.contracts import Estimator

__all__ = [
    "GSF",
    "GSF_IMM",
    "GSF_LOAD",
    "GSFParams",
    "bank_init",
    "bank_publish",
    "bank_step",
    "bank_weigh",
    "gaussian_sum_ekf",
    "gaussian_sum_ekf_load",
    "gaussian_sum_imm",
    "make_imm_params",
    "split_prior",
]

N_COMPONENTS = 9  # odd: the grid holds the prior mean and no point sits pi away from it
M_MAX = 10_000  # the largest Gaussian sum accepted
PRUNE = 1e-6
MERGE_GATE = 0.5
SPLIT_SIGMA = 0.25  # rad: a prior angle std up to this is one EKF (the linearisation holds over it)
MERGE_EVERY = 8
# gsf-imm's load IMM, tuned on seed 1000 (docs/load.md, 'gsf-imm'; PI, 50 runs per cell): the slow mode expects no
# load (prior std 1 mN m), the fast mode may find one present from the start (prior std 1 N m: with ekf-imm's
# single prior of 1e-4 (N m)^2, 20 of 50 load-constant runs turned backwards), jumps rarer than ekf-imm's.
IMM_P0_LOAD = 1e-6  # (N m)^2: the slow mode's prior load variance
IMM_P0_LOAD_FAST = 1.0  # (N m)^2: the fast mode's
IMM_P_UP = 1e-6  # per sample: slow -> fast
IMM_MU_FAST = 1e-3  # prior probability of the fast mode


class GSFParams(NamedTuple):
    """Parameters of a Gaussian sum (Alspach and Sorenson 1972): its component filter's and the bank's.

    Attributes
    ----------
    comp : tuple
        The component filter's parameters (``EKFParams``, ``EKFLoadParams``, ``IMMParams``): any NamedTuple
        with the sensor noise ``R`` (2, 2) [A^2].
    M : int
        Number of components at the start, in [1, 10000]. The default, 9, is odd: the grid then holds the
        prior mean and no point sits pi away from it.
    split_sigma : float
        Prior angle std up to which the prior is not split [rad], >= 0: one EKF linearises well over it.
    prune : float
        Weight below which a component is dropped for good [-], in [0, 1/M).
    merge_gate : float
        Squared distance in angle and speed, against the pair's summed variances, below which two components
        are merged [-], >= 0.
    merge_every : int
        Samples between merge passes, >= 1.
    """

    comp: tuple
    M: int
    split_sigma: float
    prune: float
    merge_gate: float
    merge_every: int


@kernel
def split_prior(x0, P0, M: int, split_sigma: float, X, P, w) -> None:
    """Split ``N(x0, P0)`` (n states, the angle at index 3) along the angle into ``M`` components.

    The grid, its weights and the components' conditional moments are those of the module docstring: the
    mixture has the prior's mean and covariance. A prior with angle std ``<= split_sigma`` stays one component
    (the others get weight 0), so that the bank is then the component filter, bit for bit.

    Parameters
    ----------
    x0 : ndarray
        Prior mean, shape (n,), the angle at index 3 [rad].
    P0 : ndarray
        Prior covariance, shape (n, n).
    M : int
        Number of components.
    split_sigma : float
        Angle std up to which the prior is not split [rad].
    X : ndarray
        The components' means, shape (M, n), written.
    P : ndarray
        The components' covariances, shape (M, n, n), written.
    w : ndarray
        The components' normalised weights, shape (M,), written [-].
    """
    ns = X.shape[1]
    var = P0[3, 3]
    sigma = math.sqrt(var)
    if M == 1 or sigma <= split_sigma:
        for k in range(M):
            w[k] = 1.0 if k == 0 else 0.0
            for i in range(ns):
                X[k, i] = x0[i]
                for j in range(ns):
                    P[k, i, j] = P0[i, j]
        X[0, 3] = wrap_angle(x0[3])
        return
    span = min(2.0 * math.pi, 6.0 * sigma)
    full_circle = span >= 2.0 * math.pi
    delta = span / M
    var_c = min(0.25 * delta * delta, 0.5 * var)
    var_g = var - var_c  # variance carried by the grid
    shrink = var_g / var  # share of the angle covariance explained by the component means
    offs = np.empty(M)
    total = 0.0
    for k in range(M):
        offs[k] = delta * (k - 0.5 * (M - 1))  # symmetric about mu
        dens = 0.0  # wrapped normal density of N(0, var_g) at the offset
        for n in range(-3, 4):
            z = offs[k] + 2.0 * math.pi * n
            dens += math.exp(-0.5 * z * z / var_g)
        w[k] = dens
        total += dens
    second = 0.0
    for k in range(M):
        w[k] /= total
        second += w[k] * offs[k] * offs[k]
    if not full_circle:  # stretch the symmetric grid so that its variance is var_g exactly
        stretch = math.sqrt(var_g / second)
        for k in range(M):
            offs[k] *= stretch
    for k in range(M):
        off = offs[k]
        for i in range(ns):
            X[k, i] = x0[i] + P0[i, 3] / var * off
            for j in range(ns):
                P[k, i, j] = P0[i, j] - P0[i, 3] * P0[3, j] / var * shrink
        X[k, 3] = wrap_angle(x0[3] + off)


def _not_int(v: object) -> bool:
    return isinstance(v, bool) or not isinstance(v, int | np.integer)


def _bank_params(comp: tuple, M: int, split_sigma: float, prune: float, merge_gate: float, merge_every: int):
    if _not_int(M):
        raise ValueError(f"M (the number of components) must be an integer, got {M!r}")
    if not 1 <= M <= M_MAX:  # beyond, a particle filter (mpf) is the tool
        raise ValueError(f"the Gaussian sum takes M in [1, {M_MAX}] components, got M = {M}")
    if not 0.0 <= split_sigma < math.inf:
        raise ValueError(f"split_sigma must be a finite angle >= 0 rad, got {split_sigma}")
    if not 0.0 <= prune < 1.0 / M:
        raise ValueError(f"prune must lie in [0, 1/M) = [0, {1.0 / M:g}), got {prune}")
    if not merge_gate >= 0.0:
        raise ValueError(f"merge_gate must be >= 0, got {merge_gate}")
    if _not_int(merge_every) or merge_every < 1:
        raise ValueError(f"merge_every (samples between merges) must be an integer >= 1, got {merge_every!r}")
    return GSFParams(comp, int(M), float(split_sigma), float(prune), float(merge_gate), int(merge_every))


def make_params(
    config: DriveConfig,
    *,
    M: int = N_COMPONENTS,
    split_sigma: float = SPLIT_SIGMA,
    prune: float = PRUNE,
    merge_gate: float = MERGE_GATE,
    merge_every: int = MERGE_EVERY,
) -> GSFParams:
    """``gsf``: the Gaussian sum over the 4-state EKF.

    Parameters
    ----------
    config : DriveConfig
        The nominal drive (motor, noise) the filters use.
    M : int
        Number of components at the start, in [1, 10000]. The default, 9, is odd: the grid then holds the
        prior mean and no point sits pi away from it.
    split_sigma : float
        Prior angle std up to which the prior is not split [rad], >= 0: one EKF linearises well over it.
    prune : float
        Weight below which a component is dropped for good [-], in [0, 1/M).
    merge_gate : float
        Squared distance in angle and speed, against the pair's summed variances, below which two components
        are merged [-], >= 0.
    merge_every : int
        Samples between merge passes, >= 1.

    Returns
    -------
    GSFParams
        The bank's parameters, ``comp`` the components' :class:`pmsm.estimators.ekf.EKFParams`.

    Raises
    ------
    ValueError
        Where an option lies outside its range (one line saying what to pass instead).
    """
    return _bank_params(ekf_make_params(config), M, split_sigma, prune, merge_gate, merge_every)


def make_load_params(
    config: DriveConfig,
    *,
    M: int = N_COMPONENTS,
    split_sigma: float = SPLIT_SIGMA,
    prune: float = PRUNE,
    merge_gate: float = MERGE_GATE,
    merge_every: int = MERGE_EVERY,
    q_load: float = ekf_load.Q_LOAD,
    P0_load: float = ekf_load.P0_LOAD,
) -> GSFParams:
    """``gsf-load``: the Gaussian sum over the load-aware EKF (:mod:`pmsm.estimators.ekf_load`).

    Parameters
    ----------
    config : DriveConfig
        The nominal drive (motor, noise) the filters use.
    M : int
        Number of components at the start, in [1, 10000]. The default, 9, is odd: the grid then holds the
        prior mean and no point sits pi away from it.
    split_sigma : float
        Prior angle std up to which the prior is not split [rad], >= 0: one EKF linearises well over it.
    prune : float
        Weight below which a component is dropped for good [-], in [0, 1/M).
    merge_gate : float
        Squared distance in angle and speed, against the pair's summed variances, below which two components
        are merged [-], >= 0.
    merge_every : int
        Samples between merge passes, >= 1.
    q_load : float
        Variance of each component's load random walk per step [(N m)^2].
    P0_load : float
        Prior variance of the load [(N m)^2]; the load is not split, every component starts with it.

    Returns
    -------
    GSFParams
        The bank's parameters, ``comp`` the components' :class:`pmsm.estimators.ekf_load.EKFLoadParams`.

    Raises
    ------
    ValueError
        Where an option lies outside its range (one line saying what to pass instead).
    """
    comp = ekf_load.make_params(config, q_load=q_load, P0_load=P0_load)
    return _bank_params(comp, M, split_sigma, prune, merge_gate, merge_every)


def make_imm_params(
    config: DriveConfig,
    *,
    M: int = N_COMPONENTS,
    split_sigma: float = SPLIT_SIGMA,
    prune: float = PRUNE,
    merge_gate: float = MERGE_GATE,
    merge_every: int = MERGE_EVERY,
    q_slow: float = imm.Q_SLOW,
    q_fast: float = imm.Q_FAST,
    p_up: float = IMM_P_UP,
    p_down: float = imm.P_DOWN,
    mu_fast: float = IMM_MU_FAST,
    P0_load: float = IMM_P0_LOAD,
    P0_load_fast: float | None = IMM_P0_LOAD_FAST,
) -> GSFParams:
    """``gsf-imm``: the Gaussian sum over angle hypotheses whose components are ``ekf-imm`` filters.

    Parameters
    ----------
    config : DriveConfig
        The nominal drive (motor, noise) the filters use.
    M : int
        Number of components at the start, in [1, 10000].
    split_sigma : float
        Prior angle std up to which the prior is not split [rad], >= 0.
    prune : float
        Weight below which a component is dropped [-], in [0, 1/M).
    merge_gate : float
        Squared distance in angle and speed, against the pair's summed variances, below which two components
        are merged [-], >= 0.
    merge_every : int
        Samples between merge passes, >= 1.
    q_slow, q_fast, p_up, p_down, mu_fast, P0_load, P0_load_fast : float
        Each component's IMM (:func:`pmsm.estimators.imm.make_params`): the slow and the fast load walk
        [(N m)^2 per sample], the switching probabilities per sample, the fast mode's prior probability and
        the load's prior variance in the slow and the fast mode [(N m)^2] (``P0_load_fast`` None: ``P0_load``).
        The defaults are ekf-imm's walks and ``p_down``, with ``p_up``, ``mu_fast`` and the two priors
        tuned for the sum (``IMM_*`` above).

    Returns
    -------
    GSFParams
        The bank's parameters, ``comp`` the components' :class:`pmsm.estimators.imm.IMMParams`.
    """
    comp = imm.make_params(
        config,
        q_slow=q_slow,
        q_fast=q_fast,
        p_up=p_up,
        p_down=p_down,
        mu_fast=mu_fast,
        P0_load=P0_load,
        P0_load_fast=P0_load_fast,
    )
    return _bank_params(comp, M, split_sigma, prune, merge_gate, merge_every)


@inline_kernel
def _chart(X, w, alive) -> tuple[float, float]:
    """The heaviest component's angle ``theta_ref`` and the mixture's mean angle offset from it."""
    ref = 0
    for k in range(w.shape[0]):
        if alive[k] and w[k] > w[ref]:
            ref = k
    t_ref = X[ref, 3]
    shift = 0.0
    for k in range(w.shape[0]):
        if alive[k]:
            shift += w[k] * wrap_angle(X[k, 3] - t_ref)
    return t_ref, shift


@kernel
def _publish(X, P, w, alive, xh, Ph, d) -> None:
    """Mixture moments of the 4 belief states in the chart of the heaviest component (module docstring);
    components of more states (a load after the angle) publish their 4-state marginal."""
    M = w.shape[0]
    t_ref, shift = _chart(X, w, alive)
    for i in range(3):
        xh[i] = 0.0
    for k in range(M):
        if alive[k]:
            for i in range(3):
                xh[i] += w[k] * X[k, i]
    xh[3] = wrap_angle(t_ref + shift)
    for i in range(4):
        for j in range(4):
            Ph[i, j] = 0.0
    for k in range(M):
        if alive[k]:
            for i in range(3):
                d[i] = X[k, i] - xh[i]
            d[3] = wrap_angle(X[k, 3] - t_ref) - shift
            for i in range(4):
                for j in range(4):
                    Ph[i, j] += w[k] * (P[k, i, j] + d[i] * d[j])


@inline_kernel
def _near(X, P, i: int, j: int, gate: float) -> bool:
    """Whether components ``i`` and ``j`` lie within ``gate`` of each other in angle and speed (the squared
    differences against their summed variances)."""
    dth = wrap_angle(X[j, 3] - X[i, 3])
    dom = X[j, 2] - X[i, 2]
    return not (dth * dth > gate * (P[i, 3, 3] + P[j, 3, 3]) or dom * dom > gate * (P[i, 2, 2] + P[j, 2, 2]))


@inline_kernel
def _merge_pair(xi, Pi, xj, Pj, a: float, b: float, di) -> None:
    """Moment-match ``a N(xi, Pi) + b N(xj, Pj)`` (``a + b = 1``) into ``xi``, ``Pi`` in place, the angle
    (index 3) difference wrapped; ``di`` is an n-vector of scratch."""
    n = xi.shape[0]
    dth = wrap_angle(xj[3] - xi[3])
    for r in range(n):
        di[r] = xj[r] - xi[r]
    di[3] = dth
    # merged mean = x_i + b * delta; covariance = a P_i + b P_j + a b delta delta'
    for r in range(n):
        for c in range(n):
            Pi[r, c] = a * Pi[r, c] + b * Pj[r, c] + a * b * di[r] * di[c]
    for r in range(n):
        if r != 3:
            xi[r] += b * di[r]
    xi[3] = wrap_angle(xi[3] + b * dth)


@kernel
def _merge(X, P, w, alive, gate: float, di) -> None:
    """Merge pairs of live components closer than ``gate`` in angle and speed (moment matching over all
    their states)."""
    M = w.shape[0]
    for i in range(M):
        if not alive[i]:
            continue
        for j in range(i + 1, M):
            if not alive[j] or not _near(X, P, i, j, gate):
                continue
            wi, wj = w[i], w[j]
            ws = wi + wj
            _merge_pair(X[i], P[i], X[j], P[j], wi / ws, wj / ws, di)
            w[i] = ws
            w[j] = 0.0
            alive[j] = False


@kernel
def bank_init(p: GSFParams, x0, P0, xh, Ph, scratch):
    """Split the component filter's prior ``N(x0, P0)`` (n states) and publish it.

    Components split off with a weight at or below ``p.prune`` start dead; the others are renormalised.

    Parameters
    ----------
    p : GSFParams
        The bank's parameters.
    x0 : ndarray
        The component filter's prior mean, shape (n,), the angle at index 3 [rad].
    P0 : ndarray
        Its prior covariance, shape (n, n).
    xh : ndarray
        The published estimate, shape (4,) [A, A, rad/s, rad], written.
    Ph : ndarray
        Its covariance, shape (4, 4), written.
    scratch : object
        The component filter's own work arrays, shared by the components (they run one after the other).

    Returns
    -------
    tuple
        The bank ``(X, P, w, alive, scratch, work)``: means (M, n), covariances (M, n, n), weights (M,),
        live flags (M,), ``scratch`` and ``work = (log-likelihoods (M,), an n-vector, the step counter (1,))``.
    """
    M = p.M
    n = x0.shape[0]
    X = np.empty((M, n))
    P = np.empty((M, n, n))
    w = np.empty(M)
    split_prior(x0, P0, M, p.split_sigma, X, P, w)
    alive = np.empty(M, dtype=np.bool_)
    for k in range(M):
        alive[k] = w[k] > p.prune
    total = 0.0
    for k in range(M):
        if not alive[k]:
            w[k] = 0.0
        total += w[k]
    for k in range(M):
        w[k] /= total
    d = np.empty(n)
    _publish(X, P, w, alive, xh, Ph, d)
    work = (np.empty(M), d, np.zeros(1))  # log-likelihoods, an n-vector, the step counter
    return (X, P, w, alive, scratch, work)


@inline_kernel
def bank_step(p: GSFParams, xh, Ph, ws, u, y, predict, update) -> float:
    """One step of the bank: each live component's filter, then the weights, pruning, merging and publishing.

    Each live component runs its filter's ``predict(comp, x, P, scratch, u)`` and
    ``update(comp, x, P, scratch, y) -> NIS`` (both in place; ``C = [I 0]`` on the currents, so the
    innovation covariance is ``P-[:2, :2] + R``), then the weights, pruning, merging and the published
    moments (module docstring). ``predict`` and ``update`` are kernels; this one is inlined into its caller
    (passed to a compiled call instead, a kernel from another module is a runtime pointer, which numba
    will not cache).

    Parameters
    ----------
    p : GSFParams
        The bank's parameters.
    xh : ndarray
        The published estimate, shape (4,) [A, A, rad/s, rad], overwritten.
    Ph : ndarray
        Its covariance, shape (4, 4), overwritten.
    ws : tuple
        The bank (:func:`bank_init`), updated in place.
    u : ndarray
        The applied voltage ``[u_alpha, u_beta]``, shape (2,) [V].
    y : ndarray
        The measured currents ``[i_alpha, i_beta]``, shape (2,) [A].
    predict : kernel
        The component filter's time update.
    update : kernel
        The component filter's measurement update, returning its NIS.

    Returns
    -------
    float
        The weighted mean of the components' NIS [-] (for diagnostics).
    """
    X, P, w, alive, scratch, work = ws
    loglik, d, _ = work
    M = w.shape[0]
    R = p.comp.R
    nis_mean = 0.0
    for k in range(M):
        if not alive[k]:
            loglik[k] = -np.inf
            continue
        xk = X[k]
        Pk = P[k]
        predict(p.comp, xk, Pk, scratch, u)
        det = (Pk[0, 0] + R[0, 0]) * (Pk[1, 1] + R[1, 1]) - (Pk[0, 1] + R[0, 1]) * (Pk[1, 0] + R[1, 0])  # |S|
        nis = update(p.comp, xk, Pk, scratch, y)
        nis_mean += w[k] * nis
        loglik[k] = math.log(w[k]) - 0.5 * (nis + math.log(det))
    if bank_weigh(p, ws):
        _merge(X, P, w, alive, p.merge_gate, d)
    bank_publish(ws, xh, Ph)
    return nis_mean


@inline_kernel
def bank_weigh(p: GSFParams, ws) -> bool:
    """The Gaussian-sum update from the components' ``log w_k + log N(r_k; 0, S_k)``.

    The log-likelihoods are read from ``ws``'s work row (``-inf`` for the dead) and exponentiated against
    their maximum, so that no weight underflows merely because every likelihood is small.

    Parameters
    ----------
    p : GSFParams
        The bank's parameters (``prune``, ``merge_every``).
    ws : tuple
        The bank (:func:`bank_init`): its weights, live flags and step counter are updated in place.

    Returns
    -------
    bool
        Whether a merge pass is due at this step.
    """
    _, _, w, alive, _, work = ws
    loglik, _, count = work
    M = w.shape[0]
    lmax = -np.inf
    for k in range(M):
        if alive[k] and loglik[k] > lmax:
            lmax = loglik[k]
    total = 0.0
    for k in range(M):
        if alive[k]:
            w[k] = math.exp(loglik[k] - lmax)
            total += w[k]
    for k in range(M):
        if alive[k]:
            w[k] /= total
            if w[k] < p.prune:
                alive[k] = False
                w[k] = 0.0
    count[0] += 1.0
    return int(count[0]) % p.merge_every == 0


@inline_kernel
def bank_publish(ws, xh, Ph) -> None:
    """Renormalise the weights (after pruning and merging) and publish the mixture's moments.

    Parameters
    ----------
    ws : tuple
        The bank (:func:`bank_init`); its weights are renormalised in place.
    xh : ndarray
        The published estimate, shape (4,) [A, A, rad/s, rad], overwritten.
    Ph : ndarray
        Its covariance, shape (4, 4), overwritten (the mixture's, in the heaviest component's chart).
    """
    X, P, w, alive, _, work = ws
    total = 0.0
    for k in range(w.shape[0]):
        total += w[k]
    for k in range(w.shape[0]):
        w[k] /= total
    _publish(X, P, w, alive, xh, Ph, work[1])


@kernel
def mirror_mass(ws) -> float:
    """Weight of the components whose angle lies within pi/2 of the mirror ``theta_hat + pi``."""
    X, _, w, alive, _, _ = ws
    t_ref, shift = _chart(X, w, alive)
    mirror = t_ref + shift + math.pi
    mass = 0.0
    for k in range(w.shape[0]):
        if alive[k] and abs(wrap_angle(X[k, 3] - mirror)) < 0.5 * math.pi:
            mass += w[k]
    return mass


@kernel
def state_moments(ws, i: int) -> tuple[float, float]:
    """Mixture mean and variance of component state ``i`` (not the angle)."""
    X, P, w, alive, _, _ = ws
    mean = 0.0
    for k in range(w.shape[0]):
        if alive[k]:
            mean += w[k] * X[k, i]
    var = 0.0
    for k in range(w.shape[0]):
        if alive[k]:
            dk = X[k, i] - mean
            var += w[k] * (P[k, i, i] + dk * dk)
    return mean, var


# --- gsf: the bank over the 4-state EKF ------------------------------------------------------------


@kernel
def gsf_init(p: GSFParams, x0, P0, y0, xh, Ph, st):
    """Split the prior; returns the bank (X, P, w, alive, EKF scratch, work)."""
    return bank_init(p, x0, P0, xh, Ph, ekf_scratch(4))


@kernel
def gsf_step(p: GSFParams, xh, Ph, ws, u, y) -> float:
    return bank_step(p, xh, Ph, ws, u, y, ekf_predict, ekf_update)


@kernel
def gsf_aux(p: GSFParams, ws, out) -> None:
    out[0] = math.nan
    out[1] = math.nan
    out[2] = mirror_mass(ws)


# --- gsf-load: the bank over the load-aware EKF (5 states, the load at index 4) ----------------------


@kernel
def gsf_load_init(p: GSFParams, x0, P0, y0, xh, Ph, st):
    """Split the 5-state prior (no load expected, variance ``P0_load``); returns the bank."""
    x5, P5 = ekf_load.load_prior(p.comp, x0, P0)
    return bank_init(p, x5, P5, xh, Ph, ekf_scratch(5))


@kernel
def gsf_load_step(p: GSFParams, xh, Ph, ws, u, y) -> float:
    return bank_step(p, xh, Ph, ws, u, y, ekf_load.ekf_load_predict, ekf_update)


@kernel
def gsf_load_aux(p: GSFParams, ws, out) -> None:
    out[0], out[1] = state_moments(ws, 4)
    out[2] = mirror_mass(ws)


# --- gsf-imm: the bank over the load IMM (each angle hypothesis carries the two load modes) -----------


@kernel
def _merge_imm(X, P, w, alive, gate: float, di, XM, PM, MU, iw) -> None:
    """:func:`_merge` for IMM components: a pair close in its mixtures' angle and speed is merged mode by mode
    (mode ``m``'s posteriors weighted by ``w_k mu_k,m``), the mode probabilities pooled, and the merged IMM's
    mixture recomputed into ``X[i]``, ``P[i]``."""
    M = w.shape[0]
    d = iw[3]
    for i in range(M):
        if not alive[i]:
            continue
        for j in range(i + 1, M):
            if not alive[j] or not _near(X, P, i, j, gate):
                continue
            wi, wj = w[i], w[j]
            ws = wi + wj
            for m in range(imm.N_MODES):
                a, b = wi * MU[i, m], wj * MU[j, m]
                if a + b > 0.0:
                    _merge_pair(XM[i, m], PM[i, m], XM[j, m], PM[j, m], a / (a + b), b / (a + b), di)
                MU[i, m] = (a + b) / ws
            imm._moments(XM[i], PM[i], MU[i], X[i], P[i], d)
            w[i] = ws
            w[j] = 0.0
            alive[j] = False


@kernel
def gsf_imm_init(p: GSFParams, x0, P0, y0, xh, Ph, st):
    """Split the 5-state prior (no load expected, variance ``P0_load``); every component's two modes start at
    its part of the prior with the probabilities ``mu0``. Returns the bank, its component scratch
    ``(XM (M, 2, 5), PM (M, 2, 5, 5), MU (M, 2), IMM work)``."""
    x5, P5 = ekf_load.load_prior(p.comp.models[0], x0, P0)
    M = p.M
    XM = np.empty((M, imm.N_MODES, 5))
    PM = np.empty((M, imm.N_MODES, 5, 5))
    MU = np.empty((M, imm.N_MODES))
    ws = bank_init(p, x5, P5, xh, Ph, (XM, PM, MU, imm.imm_work()))
    X, P = ws[0], ws[1]
    for k in range(M):
        imm.imm_modes_prior(p.comp, X[k], P[k], XM[k], PM[k])  # the load is not split: its variance is P0_load
        for m in range(imm.N_MODES):
            MU[k, m] = p.comp.mu0[m]
    return ws


@kernel
def gsf_imm_step(p: GSFParams, xh, Ph, ws, u, y) -> float:
    """One step: each live component runs its IMM cycle (:func:`pmsm.estimators.imm.imm_cycle`), its mixture
    into ``X[k]``, ``P[k]``; its weight is multiplied by the IMM's own likelihood ``sum_j c_j N(r_j; 0, S_j)``;
    then the bank's pruning, merging (mode by mode) and the published moments."""
    X, P, w, alive, modes, work = ws
    XM, PM, MU, iw = modes
    loglik, d, _ = work
    nis_mean = 0.0
    for k in range(w.shape[0]):
        if not alive[k]:
            loglik[k] = -np.inf
            continue
        nis, ll = imm.imm_cycle(p.comp, XM[k], PM[k], MU[k], X[k], P[k], iw, u, y)
        nis_mean += w[k] * nis
        loglik[k] = math.log(w[k]) + ll
    if bank_weigh(p, ws):
        _merge_imm(X, P, w, alive, p.merge_gate, d, XM, PM, MU, iw)
    bank_publish(ws, xh, Ph)
    return nis_mean


GSF_OPTIONS = ("M", "split_sigma", "prune", "merge_gate", "merge_every")


def _bank(name: str, description: str, init, step, make, options: tuple[str, ...], aux, **values: float) -> Estimator:
    """A Gaussian-sum plug-in over one component filter; ``values`` are validated by ``make`` now, not inside
    a study."""
    make(DriveConfig(), **values)
    return Estimator(
        name=name,
        description=description.format(M=values.get("M", N_COMPONENTS)),
        init=init,
        step=step,
        make_params=partial(make, **values),
        nees_start=0,
        options=options,
        aux=aux,
    )


def gaussian_sum_ekf(name: str = "gsf", **options: float) -> Estimator:
    """A Gaussian-sum EKF plug-in (Alspach and Sorenson 1972): a bank of 4-state EKFs over angle hypotheses.

    Parameters
    ----------
    name : str
        The plug-in's name.
    **options : float
        :func:`make_params`'s options (``M``, ``split_sigma``, ``prune``, ``merge_gate``, ``merge_every``),
        checked now, not inside a study. The registered ``gsf`` uses the defaults.

    Returns
    -------
    Estimator
        The plug-in; it publishes ``mirror_mass`` as AUX.
    """
    description = "Gaussian-sum EKF: up to {M} EKFs over angle hypotheses, likelihood-weighted, pruned, merged"
    return _bank(name, description, gsf_init, gsf_step, make_params, GSF_OPTIONS, gsf_aux, **options)


def gaussian_sum_ekf_load(name: str = "gsf-load", **options: float) -> Estimator:
    """The Gaussian sum over load-aware EKFs (:mod:`pmsm.estimators.ekf_load`, 5 states).

    Parameters
    ----------
    name : str
        The plug-in's name.
    **options : float
        :func:`make_load_params`'s options: the bank's and ``q_load``, ``P0_load`` [(N m)^2], checked now.
        The registered ``gsf-load`` uses the defaults.

    Returns
    -------
    Estimator
        The plug-in; it publishes the mixture's load mean and variance and ``mirror_mass`` as AUX.
    """
    description = "Gaussian sum of up to {M} load-aware EKFs (ekf-load) over angle hypotheses; publishes T_L_hat"
    options_ = GSF_OPTIONS + ekf_load.OPTIONS
    return _bank(name, description, gsf_load_init, gsf_load_step, make_load_params, options_, gsf_load_aux, **options)


def gaussian_sum_imm(name: str = "gsf-imm", **options: float) -> Estimator:
    """The Gaussian sum over angle hypotheses whose components are load IMMs (``ekf-imm``).

    Parameters
    ----------
    name : str
        The plug-in's name.
    **options : float
        :func:`make_imm_params`'s options: the bank's (``M``, ``split_sigma``, ``prune``, ``merge_gate``,
        ``merge_every``) and the IMM's (``q_slow``, ``q_fast``, ``p_up``, ``p_down``, ``mu_fast``, ``P0_load``),
        checked now. The registered ``gsf-imm`` uses the defaults.

    Returns
    -------
    Estimator
        The plug-in; it publishes the mixture's load mean and variance and ``mirror_mass`` as AUX.
    """
    description = "Gaussian sum of up to {M} load IMMs (ekf-imm) over angle hypotheses; publishes T_L_hat"
    options_ = GSF_OPTIONS + imm.OPTIONS
    return _bank(name, description, gsf_imm_init, gsf_imm_step, make_imm_params, options_, gsf_load_aux, **options)


GSF = gaussian_sum_ekf()
GSF_LOAD = gaussian_sum_ekf_load()
GSF_IMM = gaussian_sum_imm()
