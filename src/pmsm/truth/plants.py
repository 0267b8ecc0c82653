"""Plants: the simulated truth's dynamics, which the estimators and controllers never see directly.

- ``euler-ab``: the seed's Euler alpha-beta model (3), ``x_{t+1} = g(x_t, u_t) + w_t``.
- ``salient-dq``: the salient d-q model (docs/model.md, 'The d-q frame and the salient machine') with ``Ld``, ``Lq``,
  plus the same ``w_t``.
- ``continuous``: the continuous model (1) integrated with classical RK4 over ``n_sub`` substeps of the
  sample, the voltage and the load held over the sample (zero-order hold, as an inverter applies them),
  plus the same ``w_t``. With it the Euler model (3) the estimators use is a model of the plant, as on a
  real drive, not the plant itself.

A plant gets the voltage that reaches the motor (after the limit, the computation delay and the dead-time
error, :mod:`pmsm.truth.inverter`) and the load torque ``T_L`` of the sample, and adds process noise
``w_t ~ N(0, Q)`` in the alpha-beta state. The noise comes in as standard normals ``z[:4]`` (drawn by the
engine from the run's own stream) shaped by a factor ``F_Q F_Q' = Q``, so a singular ``Q`` is fine. The
current sensor is not part of the plant (:mod:`pmsm.truth.sensor`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pmsm.model.dynamics import g_dq_into, g_into, g_sc
from pmsm.model.params import Coeffs, DriveConfig, coeffs, psd_factor
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.plugins.contracts import Plant
from pmsm.plugins.registry import PLANTS  # plants are registered there, so that their names load without numba

__all__ = ["CONTINUOUS", "EULER_AB", "PLANTS", "SALIENT_DQ", "ContinuousParams", "PlantParams", "continuous_f"]


class PlantParams(NamedTuple):
    """Parameters of the discrete plants (``euler-ab``, ``salient-dq``): the truth's own model and noise.

    Attributes
    ----------
    co : Coeffs
        The plant's coefficients (the scenario's truth, which may differ from the estimators' model).
    F_Q : ndarray
        A factor of the process noise, ``F_Q F_Q' = Q``, shape (4, 4) [A, A, rad/s, rad by row].
    """

    co: Coeffs  # the plant's own coefficients (the scenario's truth)
    F_Q: np.ndarray  # (4, 4)


class ContinuousParams(NamedTuple):
    """Parameters of the continuous plant: model (1) integrated by RK4 between samples.

    Attributes
    ----------
    co : Coeffs
        The plant's coefficients.
    F_Q : ndarray
        A factor of the process noise per sample, shape (4, 4) [A, A, rad/s, rad by row].
    n_sub : int
        RK4 substeps per sample.
    """

    co: Coeffs
    F_Q: np.ndarray
    n_sub: int  # RK4 substeps per sample


def make_params(config: DriveConfig) -> PlantParams:
    """The discrete plants' parameters: the truth's coefficients and a factor of its process noise.

    Parameters
    ----------
    config : DriveConfig
        The truth's drive (:meth:`pmsm.truth.scenarios.Truth.plant_config`).

    Returns
    -------
    PlantParams
        The parameters.
    """
    return PlantParams(coeffs(config), psd_factor(config.noise.Q_array))


def make_continuous_params(config: DriveConfig, n_sub: int = 10) -> ContinuousParams:
    """The continuous plant's parameters (its plant option ``n_sub``).

    Parameters
    ----------
    config : DriveConfig
        The truth's drive.
    n_sub : int
        RK4 substeps per sample, 1 .. 1000.

    Returns
    -------
    ContinuousParams
        The parameters.
    """
    if not (isinstance(n_sub, int) and 1 <= n_sub <= 1000):
        raise ValueError(f"n_sub (RK4 substeps per sample) must be an integer in [1, 1000], got {n_sub!r}")
    return ContinuousParams(coeffs(config), psd_factor(config.noise.Q_array), int(n_sub))


@inline_kernel
def _add_process_noise(F, z, x_next) -> None:
    for i in range(4):
        x_next[i] += F[i, 0] * z[0] + F[i, 1] * z[1] + F[i, 2] * z[2] + F[i, 3] * z[3]


@kernel
def euler_ab_step(p: PlantParams, x, u, T_L, z, x_next) -> None:
    g_into(p.co, x, u[0], u[1], T_L, x_next)
    _add_process_noise(p.F_Q, z, x_next)


@kernel
def euler_ab_block_step(p: PlantParams, X, U, T_L, Z, Xn, W) -> None:
    """Block form of :func:`euler_ab_step`, run by run."""
    co = p.co
    F = p.F_Q
    for b in range(X.shape[1]):
        th = X[3, b]
        n = g_sc(co, X[0, b], X[1, b], X[2, b], th, math.sin(th), math.cos(th), U[0, b], U[1, b], T_L)
        z0 = Z[0, b]
        z1 = Z[1, b]
        z2 = Z[2, b]
        z3 = Z[3, b]
        for i in range(4):
            Xn[i, b] = n[i] + (F[i, 0] * z0 + F[i, 1] * z1 + F[i, 2] * z2 + F[i, 3] * z3)


@kernel
def salient_dq_step(p: PlantParams, x, u, T_L, z, x_next) -> None:
    g_dq_into(p.co, x, u[0], u[1], T_L, x_next)
    _add_process_noise(p.F_Q, z, x_next)


@inline_kernel
def continuous_f(
    co: Coeffs, i_a: float, i_b: float, w: float, th: float, u_a: float, u_b: float, T_L: float
) -> tuple[float, float, float, float]:
    """Model (1): the time derivatives of ``[i_alpha, i_beta, omega, theta]``.

    The reference form; the plant's kernel evaluates the same expressions with the angle's sine and cosine by
    rotation.

    Parameters
    ----------
    co : Coeffs
        The plant's coefficients.
    i_a, i_b : float
        Stator currents [A].
    w : float
        Electrical speed [rad/s].
    th : float
        Electrical angle [rad].
    u_a, u_b : float
        Stator voltages [V].
    T_L : float
        Load torque [N m].

    Returns
    -------
    tuple of float
        The derivatives [A/s, A/s, rad/s^2, rad/s].
    """
    return _f_sc(co, i_a, i_b, w, math.sin(th), math.cos(th), u_a, u_b, T_L)


@inline_kernel
def _f_sc(co: Coeffs, i_a, i_b, w, s, c, u_a, u_b, T_L) -> tuple[float, float, float, float]:
    r = co.Rs / co.Ls
    f = co.Psi_pm / co.Ls
    return (
        -r * i_a + f * w * s + u_a / co.Ls,
        -r * i_b - f * w * c + u_b / co.Ls,
        co.kp * co.p * co.p * co.Psi_pm / co.J * (i_b * c - i_a * s) - co.B / co.J * w - co.p / co.J * T_L,
        w,
    )


@inline_kernel
def _rotated(s0: float, c0: float, d: float) -> tuple[float, float]:
    """``sin, cos`` of ``theta_0 + d`` from those of ``theta_0``: the angle moves by at most a few
    milliradians within a sample, so ``sin d``, ``cos d`` come from their Taylor series (truncation below
    1e-20: four terms for ``|d| < 0.01``, six for ``|d| < 0.1``; ``math`` beyond), which saves 80
    transcendental calls per sample."""
    if abs(d) < 0.01:
        z = d * d
        sd = d * (1.0 - z / 6.0 * (1.0 - z / 20.0 * (1.0 - z / 42.0)))
        cd = 1.0 - z / 2.0 * (1.0 - z / 12.0 * (1.0 - z / 30.0 * (1.0 - z / 56.0)))
    elif abs(d) < 0.1:
        z = d * d
        sd = d * (1.0 - z / 6.0 * (1.0 - z / 20.0 * (1.0 - z / 42.0 * (1.0 - z / 72.0 * (1.0 - z / 110.0)))))
        cd = 1.0 - z / 2.0 * (1.0 - z / 12.0 * (1.0 - z / 30.0 * (1.0 - z / 56.0 * (1.0 - z / 90.0))))
    else:
        sd = math.sin(d)
        cd = math.cos(d)
    return s0 * cd + c0 * sd, c0 * cd - s0 * sd


@kernel
def continuous_step(p: ContinuousParams, x, u, T_L, z, x_next) -> None:
    """``n_sub`` classical RK4 steps of model (1) over the sample, then the process noise.

    The angle is integrated as its offset ``d`` from the sample's start, whose sine and cosine give every
    stage's by rotation (:func:`_rotated`).
    """
    co = p.co
    h = co.dt / p.n_sub
    a, b, w = x[0], x[1], x[2]
    s0 = math.sin(x[3])
    c0 = math.cos(x[3])
    d = 0.0
    ua, ub = u[0], u[1]
    for _ in range(p.n_sub):
        s, c = _rotated(s0, c0, d)
        k1a, k1b, k1w, k1t = _f_sc(co, a, b, w, s, c, ua, ub, T_L)
        s, c = _rotated(s0, c0, d + 0.5 * h * k1t)
        k2a, k2b, k2w, k2t = _f_sc(co, a + 0.5 * h * k1a, b + 0.5 * h * k1b, w + 0.5 * h * k1w, s, c, ua, ub, T_L)
        s, c = _rotated(s0, c0, d + 0.5 * h * k2t)
        k3a, k3b, k3w, k3t = _f_sc(co, a + 0.5 * h * k2a, b + 0.5 * h * k2b, w + 0.5 * h * k2w, s, c, ua, ub, T_L)
        s, c = _rotated(s0, c0, d + h * k3t)
        k4a, k4b, k4w, k4t = _f_sc(co, a + h * k3a, b + h * k3b, w + h * k3w, s, c, ua, ub, T_L)
        a += h / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
        b += h / 6.0 * (k1b + 2.0 * k2b + 2.0 * k3b + k4b)
        w += h / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
        d += h / 6.0 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
    x_next[0] = a
    x_next[1] = b
    x_next[2] = w
    x_next[3] = x[3] + d
    _add_process_noise(p.F_Q, z, x_next)


# rows of the continuous plant's block work: the integration state, the sample's sine and cosine, k1..k4
_A, _B, _W, _D, _S0, _C0, _K1, _K2, _K3, _K4 = 0, 1, 2, 3, 4, 5, 6, 10, 14, 18


@kernel
def continuous_block_init(p: ContinuousParams, B: int):
    return np.empty((22, B))


@inline_kernel
def _stage(co, W, U, T_L: float, b: int, h: float, k_in: int, k_out: int, f: float) -> None:
    """One RK4 stage of run ``b``: ``k_out = f(state + f h k_in)`` (:func:`continuous_step`'s expressions)."""
    s, c = _rotated(W[_S0, b], W[_C0, b], W[_D, b] + f * h * W[k_in + 3, b])
    k = _f_sc(
        co, W[_A, b] + f * h * W[k_in, b], W[_B, b] + f * h * W[k_in + 1, b], W[_W, b] + f * h * W[k_in + 2, b],
        s, c, U[0, b], U[1, b], T_L,
    )  # fmt: skip
    for i in range(4):
        W[k_out + i, b] = k[i]


@kernel
def continuous_block_step(p: ContinuousParams, X, U, T_L, Z, Xn, W) -> None:
    """Block form of :func:`continuous_step`: each RK4 stage of all the block's runs in turn (the runs' stages
    overlap in the core), the same arithmetic run by run."""
    co = p.co
    h = co.dt / p.n_sub
    B = X.shape[1]
    for b in range(B):
        W[_A, b] = X[0, b]
        W[_B, b] = X[1, b]
        W[_W, b] = X[2, b]
        W[_D, b] = 0.0
        W[_S0, b] = math.sin(X[3, b])
        W[_C0, b] = math.cos(X[3, b])
    for _ in range(p.n_sub):
        for b in range(B):
            s, c = _rotated(W[_S0, b], W[_C0, b], W[_D, b])
            k = _f_sc(co, W[_A, b], W[_B, b], W[_W, b], s, c, U[0, b], U[1, b], T_L)
            for i in range(4):
                W[_K1 + i, b] = k[i]
        for b in range(B):
            _stage(co, W, U, T_L, b, h, _K1, _K2, 0.5)
        for b in range(B):
            _stage(co, W, U, T_L, b, h, _K2, _K3, 0.5)
        for b in range(B):
            _stage(co, W, U, T_L, b, h, _K3, _K4, 1.0)
        for b in range(B):
            for i in range(4):
                W[i, b] += h / 6.0 * (W[_K1 + i, b] + 2.0 * W[_K2 + i, b] + 2.0 * W[_K3 + i, b] + W[_K4 + i, b])
    F = p.F_Q
    for b in range(B):
        Xn[0, b] = W[_A, b]
        Xn[1, b] = W[_B, b]
        Xn[2, b] = W[_W, b]
        Xn[3, b] = X[3, b] + W[_D, b]
        for i in range(4):
            Xn[i, b] += F[i, 0] * Z[0, b] + F[i, 1] * Z[1, b] + F[i, 2] * Z[2, b] + F[i, 3] * Z[3, b]


EULER_AB = Plant(
    "euler-ab",
    "the seed's Euler alpha-beta model (3) with N(0, Q) process noise",
    euler_ab_step,
    make_params,
    block_step=euler_ab_block_step,
)
SALIENT_DQ = Plant("salient-dq", "salient d-q model (Ld, Lq) with N(0, Q) process noise", salient_dq_step, make_params)
CONTINUOUS = Plant(
    "continuous",
    "the continuous model (1), RK4 with n_sub substeps per sample (voltage and load held), N(0, Q) process noise",
    continuous_step,
    make_continuous_params,
    options=("n_sub",),
    block_step=continuous_block_step,
    block_init=continuous_block_init,
)
