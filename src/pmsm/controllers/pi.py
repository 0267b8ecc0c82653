"""Classical cascaded PI control in d-q (docs/model.md, 'The PI cascade'), sensorless, and its oracle twin.

Speed loop ``i_q* = PI(omega_bar - omega, Pi, Ii)``; current loops ``u_d = PI(-i_d, Pu, Iu)``,
``u_q = PI(i_q* - i_q, Pu, Iu)`` with ``PI(eps) = P eps + I (S_{t-1} + eps)``, ``S_t = S_{t-1} + eps``
(the integral gain acts on the running sum of samples). The seed's decoupling
``u_d -= Ls omega i_q*``, ``u_q += Psi_pm omega`` is applied on the reference currents (``i_d* = 0``), which
for a salient machine reads ``u_d -= omega Lq i_q*``, ``u_q += omega (Psi_pm + Ld i_d*)``. The inverse Park
transform gives ``u_alpha, u_beta``, then the voltage limit. No anti-windup: the seed has none.

``pi`` works on the estimate (the belief ``xh``: with the reduced EKF, the measured currents and the
estimated ``omega``, ``theta``); ``oracle`` runs the same law on the true state, the reference for what
perfect knowledge gives.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pmsm.model.params import Coeffs, DriveConfig, coeffs
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.plugins.contracts import Controller
from pmsm.truth.inverter import limit_dq

__all__ = ["ORACLE", "PI", "PIParams"]


class PIParams(NamedTuple):
    """Parameters of the PI cascade (module docstring).

    Attributes
    ----------
    co : Coeffs
        The drive's coefficients (decoupling, voltage limit).
    Pi : float
        Speed-loop proportional gain [A/(rad/s)]: q current requested per speed error.
    Ii : float
        Speed-loop integral gain [A/(rad/s)] on the running sum of the speed error, per sample.
    Pu : float
        Current-loop proportional gain [V/A].
    Iu : float
        Current-loop integral gain [V/A] on the running sum of the current error, per sample.
    """

    co: Coeffs
    Pi: float
    Ii: float
    Pu: float
    Iu: float


def make_params(
    config: DriveConfig, Pi: float = 3.0, Ii: float = 0.00375, Pu: float = 20.0, Iu: float = 0.5
) -> PIParams:
    """The PI cascade's gains, validated (each finite and >= 0); the controller options of ``pi`` and ``oracle``.

    The defaults are the seed's (docs/model.md, 'The PI cascade').

    Parameters
    ----------
    config : DriveConfig
        The nominal drive (the filters' and controllers' model).
    Pi : float
        Speed-loop proportional gain [A/(rad/s)].
    Ii : float
        Speed-loop integral gain per sample [A/(rad/s)].
    Pu : float
        Current-loop proportional gain [V/A].
    Iu : float
        Current-loop integral gain per sample [V/A].

    Returns
    -------
    PIParams
        The parameters.
    """
    for name, v in (("Pi", Pi), ("Ii", Ii), ("Pu", Pu), ("Iu", Iu)):
        if not (math.isfinite(v) and v >= 0.0):
            raise ValueError(f"PI gain {name} must be a finite number >= 0, got {v}")
    return PIParams(coeffs(config), float(Pi), float(Ii), float(Pu), float(Iu))


@inline_kernel
def pi_dq(
    p: PIParams,
    S0: float,
    S1: float,
    S2: float,
    i_alpha: float,
    i_beta: float,
    omega: float,
    c: float,
    s: float,
    omega_bar: float,
) -> tuple[float, float, float, float, float]:
    """The cascade's d-q voltage on scalars (``c, s`` the cosine and sine of the angle): returns the updated
    running sums ``S_omega, S_d, S_q`` and ``u_d, u_q`` [V] before the inverse Park transform and the limit."""
    co = p.co
    i_d = c * i_alpha + s * i_beta
    i_q = -s * i_alpha + c * i_beta
    eps = omega_bar - omega
    S0 += eps
    i_q_ref = p.Pi * eps + p.Ii * S0
    eps_d = -i_d
    S1 += eps_d
    u_d = p.Pu * eps_d + p.Iu * S1
    eps_q = i_q_ref - i_q
    S2 += eps_q
    u_q = p.Pu * eps_q + p.Iu * S2
    u_d -= omega * co.Lq * i_q_ref
    u_q += omega * co.Psi_pm
    return S0, S1, S2, u_d, u_q


@inline_kernel
def pi_law_sc(
    p: PIParams,
    S0: float,
    S1: float,
    S2: float,
    i_alpha: float,
    i_beta: float,
    omega: float,
    c: float,
    s: float,
    omega_bar: float,
) -> tuple[float, float, float, float, float]:
    """One step of the cascade on scalars (``c, s`` the cosine and sine of the angle): returns the updated
    running sums ``S_omega, S_d, S_q`` and the limited ``u_alpha, u_beta``."""
    S0, S1, S2, u_d, u_q = pi_dq(p, S0, S1, S2, i_alpha, i_beta, omega, c, s, omega_bar)
    u_a, u_b = limit_dq(p.co, c, s, u_d, u_q)
    return S0, S1, S2, u_a, u_b


@inline_kernel
def pi_law(p: PIParams, S, i_alpha: float, i_beta: float, omega: float, theta: float, omega_bar: float, u) -> None:
    """One step of the cascade; ``S`` = [S_omega, S_d, S_q] are the running sums, updated in place."""
    c = math.cos(theta)
    s = math.sin(theta)
    S[0], S[1], S[2], u[0], u[1] = pi_law_sc(p, S[0], S[1], S[2], i_alpha, i_beta, omega, c, s, omega_bar)


@kernel
def pi_init(p: PIParams, ws) -> None:
    ws[:3] = 0.0


@kernel
def pi_step(p: PIParams, ws, xh, Ph, x, ref, t, u) -> None:
    pi_law(p, ws, xh[0], xh[1], xh[2], xh[3], ref[t], u)


@kernel
def oracle_step(p: PIParams, ws, xh, Ph, x, ref, t, u) -> None:
    pi_law(p, ws, x[0], x[1], x[2], x[3], ref[t], u)


@kernel
def pi_block_init(p: PIParams, CW):
    """Block form of :func:`pi_init`: the running sums ``CW[:3]`` zeroed; scratch for the angle's cosine and
    sine (B,)."""
    CW[:3] = 0.0
    B = CW.shape[1]
    return np.empty(B), np.empty(B)


@inline_kernel
def _pi_block(p: PIParams, CW, W, Xs, omega_bar: float, U) -> None:
    C, S = W
    B = CW.shape[1]
    for b in range(B):
        C[b] = math.cos(Xs[3, b])
        S[b] = math.sin(Xs[3, b])
    for b in range(B):
        CW[0, b], CW[1, b], CW[2, b], U[0, b], U[1, b] = pi_law_sc(
            p, CW[0, b], CW[1, b], CW[2, b], Xs[0, b], Xs[1, b], Xs[2, b], C[b], S[b], omega_bar
        )


@kernel
def pi_block_step(p: PIParams, CW, W, XH, PH, X, ref, t, U) -> None:
    _pi_block(p, CW, W, XH, ref[t], U)


@kernel
def oracle_block_step(p: PIParams, CW, W, XH, PH, X, ref, t, U) -> None:
    _pi_block(p, CW, W, X, ref[t], U)


_OPTIONS = ("Pi", "Ii", "Pu", "Iu")
PI = Controller(
    "pi",
    "cascaded PI in d-q on the estimate, gains Pi=3 Ii=0.00375 Pu=20 Iu=0.5",
    pi_init,
    pi_step,
    make_params,
    lambda params: 3,
    _OPTIONS,
    pi_block_init,
    pi_block_step,
)
ORACLE = Controller(
    "oracle",
    "the same PI cascade fed the true state: the perfect-knowledge reference",
    pi_init,
    oracle_step,
    make_params,
    lambda params: 3,
    _OPTIONS,
    pi_block_init,
    oracle_block_step,
)
