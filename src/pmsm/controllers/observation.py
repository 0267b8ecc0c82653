"""What a learning controller observes: one definition for the Gymnasium environment (:mod:`pmsm.gym`) and for
the controller that runs a learned policy in the engine (:mod:`pmsm.controllers.linear`).

The observation of sample ``t`` (float32 values; :func:`observation_names`). ``belief``: the belief's mean as
``i_d, i_q`` (the currents in the estimated frame), ``omega``, ``cos theta``, ``sin theta``; the covariance
entries the controllers use, ``P[omega, omega]``, ``P[theta, theta]``, ``P[omega, theta]``; the request
``omega_bar_t`` and ``preview`` samples of it ahead (``omega_bar_{t+k}``, held at the horizon). ``true``: the
true state in the same form, without covariance (the oracle's view). Each value is clipped to finite bounds
(:func:`observation_bounds`); a non-finite one (a diverged run) reads 0.
"""

from __future__ import annotations

import math

import numpy as np

from pmsm.model.bounds import BOUNDS
from pmsm.numerics.jit import inline_kernel, kernel

__all__ = ["OBSERVE", "observation_bounds", "observation_names", "write_observation"]

#: What the agent observes: the estimator's belief, or the true state (the oracle's view).
OBSERVE = ("belief", "true")

I_MAX = 1e3  # [A] bound of the observed currents
W_MAX = 1e4  # [rad/s] bound of the observed speed
VAR_MAX = 1e6  # bound of the observed covariance entries


def observation_names(observe: str = "belief", preview: int = 0) -> tuple[str, ...]:
    """The entries of an observation, in order.

    Parameters
    ----------
    observe
        ``"belief"`` or ``"true"``.
    preview
        Samples of the request ahead.

    Returns
    -------
    tuple of str
        ``i_d_hat, i_q_hat, omega_hat, ..., omega_bar, omega_bar+1, ...``.
    """
    names = ["i_d", "i_q", "omega", "cos_theta", "sin_theta"]
    if observe == "belief":
        names = [n + "_hat" for n in names] + ["var_omega", "var_theta", "cov_omega_theta"]
    return (*names, "omega_bar", *(f"omega_bar+{k}" for k in range(1, preview + 1)))


def observation_bounds(observe: str = "belief", preview: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The low and high bounds (float32) of each entry of :func:`observation_names`.

    Currents within ``+-1000 A``, speed ``+-1e4 rad/s``, variances ``[0, 1e6]``, the request within its
    physical range (:data:`pmsm.model.bounds.BOUNDS`).

    Parameters
    ----------
    observe : {"belief", "true"}
        What the agent observes.
    preview : int
        Samples of the request ahead.

    Returns
    -------
    lo, hi : ndarray
        float32, one entry per observed value.
    """
    hi = [I_MAX, I_MAX, W_MAX, 1.0, 1.0]
    lo = [-v for v in hi]
    if observe == "belief":
        hi += [VAR_MAX, VAR_MAX, VAR_MAX]
        lo += [0.0, 0.0, -VAR_MAX]
    hi += [BOUNDS["reference"].high] * (1 + preview)
    lo += [BOUNDS["reference"].low] * (1 + preview)
    return np.array(lo, dtype=np.float32), np.array(hi, dtype=np.float32)


@inline_kernel
def _put(obs, k: int, v: float, lo, hi) -> None:
    if not math.isfinite(v):
        v = 0.0
    obs[k] = np.float32(min(max(v, lo[k]), hi[k]))  # float32 values whatever obs holds them in


@kernel
def write_observation(obs, x, xh, Ph, ref, t: int, belief: bool, n_preview: int, lo, hi) -> tuple[float, float]:
    """The observation of sample ``t`` into ``obs`` (float32, or float64 holding float32 values).

    Of the belief ``xh, Ph`` or the truth ``x``, with the request ``ref``; each value clipped to its bounds
    (a non-finite one reads 0), so a diverged run cannot hand an agent NaN.

    Parameters
    ----------
    obs : ndarray
        Output, one entry per :func:`observation_names`.
    x : ndarray
        The true state ``[i_alpha, i_beta, omega, theta]`` [A, A, rad/s, rad].
    xh : ndarray
        The belief's mean, same order.
    Ph : ndarray
        The belief's covariance, shape (4, 4).
    ref : ndarray
        The speed request [rad/s], ``N + 1`` values, ``t = 0..N``.
    t : int
        The sample.
    belief : bool
        Observe the belief (else the truth).
    n_preview : int
        Samples of the request ahead.
    lo, hi : ndarray
        The bounds (:func:`observation_bounds`).

    Returns
    -------
    tuple of float
        Cosine and sine of the observed angle in float64 (the frame of the action taken on this observation).
    """
    s_ = xh if belief else x
    c = math.cos(s_[3])
    s = math.sin(s_[3])
    _put(obs, 0, c * s_[0] + s * s_[1], lo, hi)
    _put(obs, 1, -s * s_[0] + c * s_[1], lo, hi)
    _put(obs, 2, s_[2], lo, hi)
    _put(obs, 3, c, lo, hi)
    _put(obs, 4, s, lo, hi)
    k = 5
    if belief:
        _put(obs, 5, Ph[2, 2], lo, hi)
        _put(obs, 6, Ph[3, 3], lo, hi)
        _put(obs, 7, Ph[2, 3], lo, hi)
        k = 8
    n_steps = ref.shape[0] - 1
    for j in range(n_preview + 1):
        _put(obs, k + j, ref[min(t + j, n_steps)], lo, hi)
    return c, s
