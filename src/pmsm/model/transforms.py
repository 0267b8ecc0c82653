"""Clarke and Park transforms and angle wrapping (docs/model.md, 'The d-q frame and the salient machine').

Amplitude-invariant Clarke transform (the Park constant kp = 3/2 in the torque equation matches it)
and the rotation to the rotor frame: ``[d, q] = [[cos, sin], [-sin, cos]] [alpha, beta]``.
"""

from __future__ import annotations

import math

import numpy as np

from pmsm.numerics.jit import inline_kernel

__all__ = ["clarke", "inv_clarke", "inv_park", "park", "wrap_angle"]


@inline_kernel
def wrap_angle(theta: float) -> float:
    """Wrap an angle to (-pi, pi].

    Parameters
    ----------
    theta : float
        Electrical angle [rad].

    Returns
    -------
    float
        The same angle [rad] in (-pi, pi]; exact (``fmod``), so a wrapped angle error is not biased.
    """
    if -math.pi < theta <= math.pi:
        return theta
    r = np.fmod(theta, 2.0 * math.pi)  # exact; math.fmod is not available in numba
    if r > math.pi:
        r -= 2.0 * math.pi
    elif r <= -math.pi:
        r += 2.0 * math.pi
    return r


@inline_kernel
def park(x_alpha: float, x_beta: float, theta: float) -> tuple[float, float]:
    """alpha-beta -> d-q at electrical angle ``theta``.

    Parameters
    ----------
    x_alpha, x_beta : float
        A stator-frame quantity (a current [A] or a voltage [V]).
    theta : float
        Electrical angle [rad].

    Returns
    -------
    tuple of float
        ``(x_d, x_q)`` in the rotor frame, in the unit of the input.
    """
    c = math.cos(theta)
    s = math.sin(theta)
    return c * x_alpha + s * x_beta, -s * x_alpha + c * x_beta


@inline_kernel
def inv_park(x_d: float, x_q: float, theta: float) -> tuple[float, float]:
    """d-q -> alpha-beta at electrical angle ``theta``.

    Parameters
    ----------
    x_d, x_q : float
        A rotor-frame quantity (a current [A] or a voltage [V]).
    theta : float
        Electrical angle [rad].

    Returns
    -------
    tuple of float
        ``(x_alpha, x_beta)`` in the stator frame, in the unit of the input.
    """
    c = math.cos(theta)
    s = math.sin(theta)
    return c * x_d - s * x_q, s * x_d + c * x_q


def clarke(x_abc: np.ndarray) -> np.ndarray:
    """Phase quantities ``[..., 3]`` -> ``[..., 2]`` alpha-beta (amplitude invariant).

    Parameters
    ----------
    x_abc : array_like
        Phase currents [A] or voltages [V], the phases on the last axis.

    Returns
    -------
    ndarray
        ``[alpha, beta]`` on the last axis, in the unit of the input.
    """
    x = np.asarray(x_abc, dtype=float)
    alpha = (2.0 * x[..., 0] - x[..., 1] - x[..., 2]) / 3.0
    beta = (x[..., 1] - x[..., 2]) / math.sqrt(3.0)
    return np.stack([alpha, beta], axis=-1)


def inv_clarke(x_ab: np.ndarray) -> np.ndarray:
    """alpha-beta ``[..., 2]`` -> balanced phase quantities ``[..., 3]``.

    Parameters
    ----------
    x_ab : array_like
        alpha-beta currents [A] or voltages [V] on the last axis.

    Returns
    -------
    ndarray
        ``[a, b, c]`` on the last axis, in the unit of the input.
    """
    x = np.asarray(x_ab, dtype=float)
    a = x[..., 0]
    b = -0.5 * x[..., 0] + 0.5 * math.sqrt(3.0) * x[..., 1]
    c = -0.5 * x[..., 0] - 0.5 * math.sqrt(3.0) * x[..., 1]
    return np.stack([a, b, c], axis=-1)
