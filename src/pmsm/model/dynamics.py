"""Discrete drive models (docs/model.md), as compiled pure functions.

State order is fixed everywhere in the project: ``x = [i_alpha, i_beta, omega, theta]`` (indices
``I_ALPHA, I_BETA, OMEGA, THETA``); inputs ``u = [u_alpha, u_beta]``; ``omega`` is the electrical speed
and ``theta`` the electrical angle.

- :func:`g` is model (3), the Euler discretisation of the surface-magnet model (1), with the load torque.
- :func:`jacobian_A` is its Jacobian ``A = dg/dx`` (docs/model.md, 'The Euler model (3)'); ``B`` is constant,
  :func:`input_matrix`.
- :func:`reduced_g`, :func:`reduced_A`, :func:`reduced_h`, :func:`reduced_C` are the reduced-order
  model (8)-(9) (docs/model.md, 'The reduced model (8)-(9)') with state ``[omega, theta]`` and the measured currents as
  inputs.
- :func:`g_dq` is the salient d-q model (docs/model.md, 'The d-q frame and the salient machine'), Euler in the rotor
  frame, written over the alpha-beta state so that plants, estimators and metrics share one state vector.

The seed's A (docs/model.md, 'Corrections to the seed') has ``-e (i_beta sin + i_alpha cos)`` in row 3, column 4, which
is the derivative of ``e (i_beta cos - i_alpha sin)``; the tests check every entry against finite differences.
"""

from __future__ import annotations

import math

import numpy as np

from pmsm.model.params import Coeffs
from pmsm.numerics.jit import inline_kernel, kernel

__all__ = [
    "I_ALPHA",
    "I_BETA",
    "OMEGA",
    "STATE_NAMES",
    "THETA",
    "g",
    "g_dq",
    "g_sc",
    "input_matrix",
    "jacobian_A",
    "reduced_A",
    "reduced_A_into",
    "reduced_C",
    "reduced_C_into",
    "reduced_g",
    "reduced_h",
]

I_ALPHA, I_BETA, OMEGA, THETA = 0, 1, 2, 3
STATE_NAMES = ("i_alpha", "i_beta", "omega", "theta")


@inline_kernel
def g_sc(
    co: Coeffs, i_a: float, i_b: float, w: float, th: float, s: float, c: float, u_a: float, u_b: float, T_L: float
) -> tuple[float, float, float, float]:
    """Model (3) on scalars, with ``s, c`` the sine and cosine of ``th`` (computed once by the caller).

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    i_a, i_b : float
        Stator currents [A].
    w : float
        Electrical speed [rad/s].
    th : float
        Electrical angle [rad].
    s, c : float
        ``sin(th)``, ``cos(th)`` [-].
    u_a, u_b : float
        Stator voltages [V].
    T_L : float
        Load torque [N m] (the estimators' models take 0).

    Returns
    -------
    tuple of float
        ``(i_alpha, i_beta, omega, theta)`` at t+1 [A, A, rad/s, rad].
    """
    return (
        co.a * i_a + co.b * w * s + co.c * u_a,
        co.a * i_b - co.b * w * c + co.c * u_b,
        co.d * w + co.e * (i_b * c - i_a * s) - co.load * T_L,
        th + co.dt * w,
    )


@inline_kernel
def g_into(co: Coeffs, x: np.ndarray, u_alpha: float, u_beta: float, T_L: float, out: np.ndarray) -> None:
    """Model (3): ``out = g(x, u)`` (``out`` may not alias ``x``)."""
    s = math.sin(x[3])
    c = math.cos(x[3])
    out[0], out[1], out[2], out[3] = g_sc(co, x[0], x[1], x[2], x[3], s, c, u_alpha, u_beta, T_L)


@kernel
def g(co: Coeffs, x: np.ndarray, u: np.ndarray, T_L: float = 0.0) -> np.ndarray:
    """Model (3): ``x_{t+1} = g(x_t, u_t)`` (a new array).

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    x : ndarray
        The state ``[i_alpha, i_beta, omega, theta]`` [A, A, rad/s, rad], shape (4,).
    u : ndarray
        The voltage ``[u_alpha, u_beta]`` [V] applied during the step, shape (2,).
    T_L : float
        Load torque [N m] (the estimators' models take 0).

    Returns
    -------
    ndarray
        The state at t+1, shape (4,).
    """
    out = np.empty(4)
    g_into(co, x, u[0], u[1], T_L, out)
    return out


@inline_kernel
def jacobian_A_into(co: Coeffs, x: np.ndarray, A: np.ndarray) -> None:
    """``A = dg/dx`` at ``x`` (docs/model.md, 'The Euler model (3)'), written into ``A`` (4x4)."""
    s = math.sin(x[3])
    c = math.cos(x[3])
    A[0, 0] = co.a
    A[0, 1] = 0.0
    A[0, 2] = co.b * s
    A[0, 3] = co.b * x[2] * c
    A[1, 0] = 0.0
    A[1, 1] = co.a
    A[1, 2] = -co.b * c
    A[1, 3] = co.b * x[2] * s
    A[2, 0] = -co.e * s
    A[2, 1] = co.e * c
    A[2, 2] = co.d
    A[2, 3] = -co.e * (x[1] * s + x[0] * c)
    A[3, 0] = 0.0
    A[3, 1] = 0.0
    A[3, 2] = co.dt
    A[3, 3] = 1.0


@kernel
def jacobian_A(co: Coeffs, x: np.ndarray) -> np.ndarray:
    """``A = dg/dx`` at ``x`` (docs/model.md, 'The Euler model (3)').

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    x : ndarray
        The state ``[i_alpha, i_beta, omega, theta]`` [A, A, rad/s, rad], shape (4,).

    Returns
    -------
    ndarray
        The Jacobian of :func:`g` in the state, shape (4, 4).
    """
    A = np.empty((4, 4))
    jacobian_A_into(co, x, A)
    return A


def input_matrix(co: Coeffs) -> np.ndarray:
    """``B = dg/du``: ``c`` on the two current rows.

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).

    Returns
    -------
    ndarray
        The input matrix of model (3) [A/V], shape (4, 2); constant, since (3) is linear in ``u``.
    """
    B = np.zeros((4, 2))
    B[0, 0] = B[1, 1] = co.c
    return B


@inline_kernel
def reduced_g(co: Coeffs, omega: float, theta: float, i_alpha: float, i_beta: float) -> tuple[float, float]:
    """Model (8): ``[omega, theta]_{t+1}`` given the currents at t.

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    omega : float
        Electrical speed [rad/s].
    theta : float
        Electrical angle [rad].
    i_alpha, i_beta : float
        The measured stator currents [A] at t.

    Returns
    -------
    tuple of float
        ``(omega, theta)`` at t+1 [rad/s, rad].
    """
    return (
        co.d * omega + co.e * (i_beta * math.cos(theta) - i_alpha * math.sin(theta)),
        theta + co.dt * omega,
    )


@inline_kernel
def reduced_A_into(co: Coeffs, omega: float, theta: float, i_alpha: float, i_beta: float, A: np.ndarray) -> None:
    """Jacobian of model (8) in ``[omega, theta]`` (docs/model.md, 'The reduced model (8)-(9)'), written into ``A``.

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    omega : float
        Electrical speed [rad/s].
    theta : float
        Electrical angle [rad].
    i_alpha, i_beta : float
        The measured stator currents [A] at t.
    A : ndarray
        Output, shape (2, 2).
    """
    A[0, 0] = co.d
    A[0, 1] = -co.e * (i_beta * math.sin(theta) + i_alpha * math.cos(theta))
    A[1, 0] = co.dt
    A[1, 1] = 1.0


@kernel
def reduced_A(co: Coeffs, omega: float, theta: float, i_alpha: float, i_beta: float) -> np.ndarray:
    """Jacobian of model (8) in ``[omega, theta]`` (docs/model.md, 'The reduced model (8)-(9)').

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    omega : float
        Electrical speed [rad/s].
    theta : float
        Electrical angle [rad].
    i_alpha, i_beta : float
        The measured stator currents [A] at t.

    Returns
    -------
    ndarray
        Shape (2, 2).
    """
    A = np.empty((2, 2))
    reduced_A_into(co, omega, theta, i_alpha, i_beta, A)
    return A


@inline_kernel
def reduced_h(co: Coeffs, omega: float, theta: float) -> tuple[float, float]:
    """Observation (9) as the back-EMF part: ``i_{t+1} - a i_t - c u_t = b omega [sin, -cos]``.

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    omega : float
        Electrical speed [rad/s].
    theta : float
        Electrical angle [rad].

    Returns
    -------
    tuple of float
        The two predicted back-EMF current increments [A].
    """
    return co.b * omega * math.sin(theta), -co.b * omega * math.cos(theta)


@inline_kernel
def reduced_C_into(co: Coeffs, omega: float, theta: float, C: np.ndarray) -> None:
    """Jacobian of :func:`reduced_h` in ``[omega, theta]`` (docs/model.md, 'The reduced model (8)-(9)'), into ``C``.

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    omega : float
        Electrical speed [rad/s].
    theta : float
        Electrical angle [rad].
    C : ndarray
        Output, shape (2, 2).
    """
    s = math.sin(theta)
    c = math.cos(theta)
    C[0, 0] = co.b * s
    C[0, 1] = co.b * omega * c
    C[1, 0] = -co.b * c
    C[1, 1] = co.b * omega * s


@kernel
def reduced_C(co: Coeffs, omega: float, theta: float) -> np.ndarray:
    """Jacobian of :func:`reduced_h` in ``[omega, theta]`` (docs/model.md, 'The reduced model (8)-(9)').

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    omega : float
        Electrical speed [rad/s].
    theta : float
        Electrical angle [rad].

    Returns
    -------
    ndarray
        Shape (2, 2).
    """
    C = np.empty((2, 2))
    reduced_C_into(co, omega, theta, C)
    return C


@inline_kernel
def g_dq_into(co: Coeffs, x: np.ndarray, u_alpha: float, u_beta: float, T_L: float, out: np.ndarray) -> None:
    """Salient d-q model (docs/model.md, 'The d-q frame and the salient machine'), Euler in the rotor frame, over the
    alpha-beta state.

    The currents are rotated to d-q at ``theta_t``, stepped with ``Ld``, ``Lq``, and rotated back at
    ``theta_{t+1}``. With ``Ld = Lq = Ls`` it agrees with :func:`g` to first order in ``dt``.
    """
    th = x[3]
    w = x[2]
    ct = math.cos(th)
    st = math.sin(th)
    i_d = ct * x[0] + st * x[1]
    i_q = -st * x[0] + ct * x[1]
    u_d = ct * u_alpha + st * u_beta
    u_q = -st * u_alpha + ct * u_beta
    Ld = co.Ld
    Lq = co.Lq
    dt = co.dt
    i_d1 = (1.0 - co.Rs * dt / Ld) * i_d + (Lq / Ld) * dt * w * i_q + u_d * dt / Ld
    i_q1 = -(Ld / Lq) * dt * w * i_d + (1.0 - co.Rs * dt / Lq) * i_q - co.Psi_pm / Lq * dt * w + u_q * dt / Lq
    w1 = co.d * w + dt * co.kp * co.p**2 / co.J * ((Ld - Lq) * i_d + co.Psi_pm) * i_q - co.load * T_L
    th1 = th + dt * w
    c1 = math.cos(th1)
    s1 = math.sin(th1)
    out[0] = c1 * i_d1 - s1 * i_q1
    out[1] = s1 * i_d1 + c1 * i_q1
    out[2] = w1
    out[3] = th1


@kernel
def g_dq(co: Coeffs, x: np.ndarray, u: np.ndarray, T_L: float = 0.0) -> np.ndarray:
    """Salient d-q model (a new array); see :func:`g_dq_into`.

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    x : ndarray
        The state ``[i_alpha, i_beta, omega, theta]`` [A, A, rad/s, rad], shape (4,).
    u : ndarray
        The voltage ``[u_alpha, u_beta]`` [V] applied during the step, shape (2,).
    T_L : float
        Load torque [N m] (the estimators' models take 0).

    Returns
    -------
    ndarray
        The state at t+1, shape (4,).
    """
    out = np.empty(4)
    g_dq_into(co, x, u[0], u[1], T_L, out)
    return out
