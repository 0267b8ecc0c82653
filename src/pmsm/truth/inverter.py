"""The inverter: the voltage limit, and on the truth's side the dead-time error and a computation delay.

The limit (the circle ``|u| <= u_max`` or the box ``|u_alpha|, |u_beta| <= u_max``) is part of the nominal
drive: the engine applies it to every controller output, so the estimator sees the voltage that was
commanded within the limit; controllers may also call it to plan with it. What a real inverter adds on the
way to the motor (a one-sample delay, the dead-time error) belongs to the scenario's truth: each is a
:class:`pmsm.plugins.contracts.Stage` of kind ``"actuator"`` (:data:`DELAY`, :data:`DEAD_TIME`), in a loop only
where the truth has it; the estimators do not know it. What the drive knows of it, a nominal dead-time voltage,
it uses as real drives do (:func:`compensate`): to correct the command and the voltage its estimator is given.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pmsm.model.params import Coeffs
from pmsm.numerics.jit import inline_kernel
from pmsm.plugins.contracts import Stage

__all__ = [
    "DEAD_TIME",
    "DELAY",
    "ActuatorParams",
    "DeadTimeParams",
    "DelayParams",
    "compensate",
    "dead_time_error",
    "dead_time_estimate",
    "limit",
    "limit_dq",
    "saturate",
]


@inline_kernel
def limit(co: Coeffs, u_alpha: float, u_beta: float) -> tuple[float, float]:
    """The voltage limit on scalars: the box clips each axis, the circle keeps the direction of ``u``.

    Parameters
    ----------
    co : Coeffs
        The nominal drive's coefficients: ``u_max`` [V] and ``limit_box`` (nonzero: the box, else the circle).
    u_alpha, u_beta : float
        The command [V].

    Returns
    -------
    u_alpha, u_beta : float
        The command within the limit [V] (unchanged where it is within).
    """
    m = co.u_max
    if co.limit_box != 0.0:
        return min(max(u_alpha, -m), m), min(max(u_beta, -m), m)
    r2 = u_alpha * u_alpha + u_beta * u_beta
    if r2 > m * m:
        f = m / math.sqrt(r2)
        return u_alpha * f, u_beta * f
    return u_alpha, u_beta


@inline_kernel
def limit_dq(co: Coeffs, c: float, s: float, u_d: float, u_q: float) -> tuple[float, float]:
    """The alpha-beta voltage of ``u_d, u_q`` given in the frame at the angle whose cosine and sine are ``c, s``
    (the inverse Park transform), within the limit (:func:`limit`). The last stage of the PI cascade, and how an
    agent's d-q action becomes a voltage (:mod:`pmsm.gym`).

    Parameters
    ----------
    co : Coeffs
        The nominal drive's coefficients: ``u_max`` [V] and ``limit_box`` (nonzero: the box, else the circle).
    c, s : float
        Cosine and sine of the frame's angle [-].
    u_d, u_q : float
        The voltage in that frame [V].

    Returns
    -------
    u_alpha, u_beta : float
        The alpha-beta voltage within the limit [V].
    """
    return limit(co, c * u_d - s * u_q, s * u_d + c * u_q)


@inline_kernel
def saturate(co: Coeffs, u: np.ndarray) -> None:
    """Project ``u`` (2,) onto the voltage limit, in place (:func:`limit`).

    Parameters
    ----------
    co : Coeffs
        The nominal drive's coefficients: ``u_max`` [V] and ``limit_box`` (nonzero: the box, else the circle).
    u : ndarray
        The voltage (2,) [V], overwritten.
    """
    u[0], u[1] = limit(co, u[0], u[1])


class ActuatorParams(NamedTuple):
    """The drive's side of the actuator: the voltage limit and the dead-time compensation (:func:`compensate`),
    with the scenario's truth values (``U_dt``, ``delay``) that its stages (:data:`DELAY`, :data:`DEAD_TIME`) get
    as their own parameters.

    Attributes
    ----------
    co : Coeffs
        The nominal drive: the voltage limit and ``dt``.
    U_dt : float
        The truth's dead-time voltage error per phase [V].
    delay : int
        Computation delay in samples (1: the voltage computed at ``t`` is applied from ``t + 1`` to ``t + 2``).
    U_comp : float
        The drive's nominal dead-time voltage [V] (0: no compensation).
    i_band : float
        Half-width of the band in which the compensation's sign is linear [A], so noise near a zero crossing
        does not flip it.
    precompensate : bool
        Whether the estimated error is subtracted from the command (else only the estimator is told of it).
    """

    co: Coeffs  # the nominal drive: the voltage limit and dt
    U_dt: float  # the truth's dead-time voltage error per phase [V]
    delay: int  # 1: the voltage computed at t is applied from t + 1 to t + 2 (computation delay)
    U_comp: float = 0.0  # the drive's nominal dead-time voltage [V] (0: no compensation)
    i_band: float = 0.05  # [A]: the compensation's sign is linear within +-i_band
    precompensate: bool = True  # subtract the estimated error from the command


@inline_kernel
def _phase_currents(i_alpha: float, i_beta: float) -> tuple[float, float]:
    """Phases b and c of the amplitude-invariant inverse Clarke transform (phase a is ``i_alpha``)."""
    return -0.5 * i_alpha + 0.5 * math.sqrt(3.0) * i_beta, -0.5 * i_alpha - 0.5 * math.sqrt(3.0) * i_beta


@inline_kernel
def _clarke(v_a: float, v_b: float, v_c: float) -> tuple[float, float]:
    return (2.0 * v_a - v_b - v_c) / 3.0, (v_b - v_c) / math.sqrt(3.0)


@inline_kernel
def dead_time_error(U_dt: float, i_alpha: float, i_beta: float) -> tuple[float, float]:
    """The alpha-beta voltage error of phase errors ``-U_dt sign(i_phase)`` (amplitude-invariant Clarke).

    The dead time between the switching of a leg's two transistors makes the phase voltage lag the
    command by about ``U_dt = V_dc t_dead / T_s`` against the phase current (Holtz, Proc. IEEE 1994).

    Parameters
    ----------
    U_dt : float
        The dead-time voltage error per phase [V].
    i_alpha, i_beta : float
        The phase currents in alpha-beta [A], whose signs set the error's.

    Returns
    -------
    e_alpha, e_beta : float
        The voltage error [V].
    """
    i_b, i_c = _phase_currents(i_alpha, i_beta)
    return _clarke(-U_dt * np.sign(i_alpha), -U_dt * np.sign(i_b), -U_dt * np.sign(i_c))


@inline_kernel
def _smooth_sign(i: float, band: float) -> float:
    return min(1.0, max(-1.0, i / band))


@inline_kernel
def dead_time_estimate(U: float, band: float, i_alpha: float, i_beta: float) -> tuple[float, float]:
    """:func:`dead_time_error` as a drive estimates it from measured currents: each phase's sign smoothed
    linearly over ``+-band`` [A], so that measurement noise near a zero crossing does not flip the correction
    (as phobia does; VESC uses the plain sign).

    Parameters
    ----------
    U : float
        The drive's nominal dead-time voltage per phase [V].
    band : float
        Half-width of the linear band of each phase's sign [A].
    i_alpha, i_beta : float
        The measured currents [A].

    Returns
    -------
    e_alpha, e_beta : float
        The estimated voltage error ``e_hat`` [V].
    """
    i_b, i_c = _phase_currents(i_alpha, i_beta)
    return _clarke(-U * _smooth_sign(i_alpha, band), -U * _smooth_sign(i_b, band), -U * _smooth_sign(i_c, band))


@inline_kernel
def compensate(ap: ActuatorParams, u_alpha: float, u_beta: float, y_alpha: float, y_beta: float):
    """The drive's dead-time compensation of the limited command ``u`` with the measured currents ``y``.

    Returns ``(c_alpha, c_beta, v_alpha, v_beta)``: the command sent to the inverter (``u - e_hat`` within the
    voltage limit where ``precompensate``, else ``u``) and the voltage the estimator is told reaches the motor,
    the command plus ``e_hat`` (:func:`dead_time_estimate`). Without compensation both are ``u``.

    Parameters
    ----------
    ap : ActuatorParams
        The drive's limit and compensation.
    u_alpha, u_beta : float
        The command, already within the limit [V].
    y_alpha, y_beta : float
        The measured currents [A].

    Returns
    -------
    c_alpha, c_beta : float
        The command sent to the inverter [V].
    v_alpha, v_beta : float
        The voltage the estimator is told reaches the motor [V].
    """
    if ap.U_comp <= 0.0:
        return u_alpha, u_beta, u_alpha, u_beta
    e0, e1 = dead_time_estimate(ap.U_comp, ap.i_band, y_alpha, y_beta)
    if ap.precompensate:
        u_alpha, u_beta = limit(ap.co, u_alpha - e0, u_beta - e1)
    return u_alpha, u_beta, u_alpha + e0, u_beta + e1


# --- the truth's stages on the way to the motor (pmsm.plugins.contracts.Stage, kind "actuator") -------------------


class DelayParams(NamedTuple):
    """The parameters of :data:`DELAY`.

    Attributes
    ----------
    samples : int
        The delay in samples (1: the voltage computed at ``t`` reaches the motor from ``t + 1`` to ``t + 2``).
    """

    samples: int  # 1: the voltage computed at t reaches the motor from t + 1 to t + 2


class DeadTimeParams(NamedTuple):
    """The parameters of :data:`DEAD_TIME`.

    Attributes
    ----------
    U_dt : float
        The truth's dead-time voltage error per phase [V].
    """

    U_dt: float  # the truth's dead-time voltage error per phase [V]


@inline_kernel
def delay(p: DelayParams, s, u_alpha: float, u_beta: float, i_alpha: float, i_beta: float):
    """The computation delay: the motor gets the previous sample's voltage (``s``: it, zero at the start)."""
    v_alpha, v_beta = s[0], s[1]
    s[0] = u_alpha
    s[1] = u_beta
    return v_alpha, v_beta


@inline_kernel
def dead_time(p: DeadTimeParams, s, u_alpha: float, u_beta: float, i_alpha: float, i_beta: float):
    """The dead-time error of the true currents added to the voltage (:func:`dead_time_error`)."""
    e0, e1 = dead_time_error(p.U_dt, i_alpha, i_beta)
    return u_alpha + e0, u_beta + e1


def _delay_params(scenario, config) -> DelayParams | None:
    n = int(scenario.truth.delay_samples)
    return DelayParams(n) if n > 0 else None


def _dead_time_params(scenario, config) -> DeadTimeParams | None:
    U = float(scenario.truth.inverter.dead_time_voltage)
    return DeadTimeParams(U) if U > 0.0 else None


DELAY = Stage("computation-delay", "one-sample computation delay of the voltage (truth.delay_samples)", "actuator",
              delay, _delay_params, state_size=2)  # fmt: skip
DEAD_TIME = Stage("dead-time", "the inverter's dead-time voltage error -U_dt sign(i) per phase (truth.inverter)",
                  "actuator", dead_time, _dead_time_params)  # fmt: skip
