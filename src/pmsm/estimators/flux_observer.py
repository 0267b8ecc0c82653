"""The nonlinear flux observer for surface PMSMs with a PLL, as industrial and open drive firmware run it.

Observer (Ortega, Praly, Astolfi, Lee and Nam, "Estimation of rotor position and speed of permanent magnet
synchronous motors with guaranteed stability", IEEE TCST 19(3), 2011; Lee, Hong, Nam, Ortega, Praly and
Astolfi, "Sensorless control of surface-mount permanent-magnet synchronous motors based on a nonlinear
observer", IEEE Trans. Power Electronics 25(2), 2010). The stator flux ``lambda = Ls i + Psi_pm [cos theta,
sin theta]`` obeys ``lambda' = u - Rs i`` (model (1) rewritten), and the magnet part
``eta = lambda - Ls i`` has the known norm ``Psi_pm``. The observer integrates the flux and pulls ``eta`` back
onto that circle::

    x_hat' = u - Rs i + (gamma / 2) eta_hat (Psi_pm^2 - |eta_hat|^2),   eta_hat = x_hat - Ls i

discretised here by forward Euler at ``dt`` with the measured currents ``y_t`` (for the Euler plant (3) the
flux recursion ``lambda_{t+1} = lambda_t + dt (u_t - Rs i_t)`` is then exact up to ``Psi_pm (omega dt)^2 / 2``
per sample). The angle is ``phi = atan2(eta_hat)``: no speed and no mechanical model are needed.

PLL (the tracking loop of VESC's ``pll_run``): a type-2 loop on the wrapped angle error, here in the
predict-correct form that uses ``phi_{t+1}`` at once::

    theta_pred = theta_hat + dt omega_hat,   e = wrap(phi_{t+1} - theta_pred)
    theta_hat <- theta_pred + kp dt e,       omega_hat <- omega_hat + ki dt e

with ``kp = 2 zeta omega_n``, ``ki = omega_n^2``: for small errors it follows ``phi`` through
``(kp s + ki) / (s^2 + kp s + ki)``, a second-order system of natural frequency ``omega_n`` and damping
``zeta``, with no steady-state error at constant speed.

Defaults and why (measured with PI on the tuning seed 1000, docs/estimators.md):

- ``gamma = 30 / Psi_pm^2``. The correction acts along ``eta_hat`` only; linearised, the flux error in the
  rotor frame obeys ``r' = -k r + omega alpha``, ``alpha' = -omega r`` (``r`` radial, ``alpha`` tangential,
  ``k = gamma Psi_pm^2``), whose slowest mode decays at ``(k - sqrt(k^2 - 4 omega^2)) / 2``: about
  ``omega^2 / k`` when ``k >> omega``, at best ``|omega|`` when ``k = 2 |omega|``. A large gain therefore
  freezes the angle error at low speed. ``k = 30 1/s`` suits the project's 1 to 30 rad/s; ``k = 100`` and
  above lost runs at 10 rad/s, ``k = 300`` and above at 30 rad/s. VESC's motor configurations use
  ``k = 1000 1/s`` (``foc_observer_gain * flux_linkage^2``), for electrical speeds of thousands of rad/s, and
  scale it down at low duty cycle (``foc_observer_gain_slow``).
- ``pll_bandwidth = 1000`` rad/s, ``pll_damping = 1`` (critically damped). The seed's PI speed loop
  (``Pi = 3`` A per rad/s, 119 rad/s^2 per A of ``i_q``) crosses over near 360 rad/s, and a speed estimate
  slower than that destabilises it; of 300, 1000 and 2000 rad/s, 300 doubled the loss and 2000 raised the
  speed error by a fifth. (VESC's defaults, ``kp = 2000``, ``ki = 30000``, are a 173 rad/s loop damped at 5.8,
  whose fast pole is near 2000 rad/s.)
- Published belief: the measured currents (zero variance, as the reduced EKF), ``omega_hat`` and
  ``theta_hat`` from the PLL. The observer has no covariance: ``Ph`` is the stated fixed
  ``diag(0, 0, var_omega, var_theta)``, defaults ``1.0`` and ``0.01`` (a 1 rad/s and 0.1 rad standard
  deviation: the order of its errors at the seed's 1 rad/s), and the plug-in is marked ``covariance=False``
  so that NEES is reported as not applicable (NaN). It returns NaN for the NIS (no innovation covariance).

At the seed's 1 rad/s it struggles, as a back-EMF method must: the seed's current process noise
(``Q_ii = 0.0013 A^2`` per sample, a 1 V voltage noise) moves the integrated flux as much as the back-EMF
(0.2 V) does, and only the rotation turns the resulting angle error into the radial error that the observer
corrects.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pmsm.model.params import Coeffs, DriveConfig, coeffs
from pmsm.model.transforms import wrap_angle
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.plugins.contracts import Estimator

__all__ = ["FLUX_OBSERVER", "FluxObserverParams", "flux_init", "flux_step", "make_params", "pll_update"]

GAMMA_PSI2 = 30.0  # 1/s: k = gamma Psi_pm^2, the rate at which the radial flux error decays
PLL_BANDWIDTH = 1000.0  # rad/s
PLL_DAMPING = 1.0
VAR_OMEGA = 1.0
VAR_THETA = 0.01

# slots of the work array
W_XA, W_XB, W_TH, W_OM, W_YA, W_YB, W_PHI = range(7)


class FluxObserverParams(NamedTuple):
    """Parameters of the flux observer and its PLL (module docstring).

    Attributes
    ----------
    co : Coeffs
        The drive's coefficients.
    gamma : float
        Observer gain [1/(Wb^2 s)]: the radial flux error decays at ``gamma Psi_pm^2``.
    kp : float
        PLL proportional gain ``2 zeta omega_n`` [1/s].
    ki : float
        PLL integral gain ``omega_n^2`` [1/s^2].
    var_omega : float
        The stated speed variance of the belief [(rad/s)^2].
    var_theta : float
        The stated angle variance of the belief [rad^2].
    """

    co: Coeffs
    gamma: float
    kp: float  # PLL proportional gain 2 zeta omega_n [1/s]
    ki: float  # PLL integral gain omega_n^2 [1/s^2]
    var_omega: float
    var_theta: float


def _positive(name: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"flux-observer option {name} must be a finite number > 0, got {v!r}")
    return float(v)


def make_params(
    config: DriveConfig,
    *,
    gamma: float | None = None,
    pll_bandwidth: float = PLL_BANDWIDTH,
    pll_damping: float = PLL_DAMPING,
    var_omega: float = VAR_OMEGA,
    var_theta: float = VAR_THETA,
) -> FluxObserverParams:
    """Validated parameters of the flux observer (its estimator options).

    Parameters
    ----------
    config : DriveConfig
        The drive.
    gamma : float, optional
        Observer gain [1/(Wb^2 s)]; default ``30 / Psi_pm^2``. ``gamma Psi_pm^2 dt < 2`` (stability).
    pll_bandwidth : float
        The PLL's natural frequency ``omega_n`` [rad/s], at most ``0.5 / dt``.
    pll_damping : float
        The PLL's damping ``zeta`` [-].
    var_omega : float
        The stated speed variance [(rad/s)^2].
    var_theta : float
        The stated angle variance [rad^2].

    Returns
    -------
    FluxObserverParams
        The parameters.
    """
    co = coeffs(config)
    g = GAMMA_PSI2 / co.Psi_pm**2 if gamma is None else _positive("gamma", gamma)
    if g * co.Psi_pm**2 * co.dt >= 2.0:
        raise ValueError(
            f"flux-observer gamma = {g:.4g} makes gamma Psi_pm^2 dt = {g * co.Psi_pm**2 * co.dt:.3g} >= 2 "
            f"(the discretised observer is unstable); use gamma < {2.0 / (co.Psi_pm**2 * co.dt):.4g}"
        )
    wn = _positive("pll_bandwidth", pll_bandwidth)
    zeta = _positive("pll_damping", pll_damping)
    if wn * co.dt > 0.5:
        raise ValueError(
            f"flux-observer pll_bandwidth = {wn:g} rad/s is too wide for dt = {co.dt:g} s; use <= {0.5 / co.dt:g}"
        )
    return FluxObserverParams(
        co, g, 2.0 * zeta * wn, wn * wn, _positive("var_omega", var_omega), _positive("var_theta", var_theta)
    )


@inline_kernel
def pll_update(kp: float, ki: float, dt: float, theta: float, omega: float, phi: float) -> tuple[float, float]:
    """One PLL step towards the measured angle ``phi``: returns the new ``(theta_hat, omega_hat)``.

    Parameters
    ----------
    kp : float
        Proportional gain [1/s].
    ki : float
        Integral gain [1/s^2].
    dt : float
        Sampling period [s].
    theta : float
        The PLL's angle [rad].
    omega : float
        Its speed [rad/s].
    phi : float
        The measured angle [rad].

    Returns
    -------
    tuple of float
        The new angle [rad] and speed [rad/s].
    """
    pred = theta + dt * omega
    err = wrap_angle(phi - pred)
    return wrap_angle(pred + kp * dt * err), omega + ki * dt * err


@inline_kernel
def _publish(p: FluxObserverParams, ws, y, xh, Ph) -> None:
    xh[0] = y[0]
    xh[1] = y[1]
    xh[2] = ws[W_OM]
    xh[3] = ws[W_TH]
    for i in range(4):
        for j in range(4):
            Ph[i, j] = 0.0
    Ph[2, 2] = p.var_omega
    Ph[3, 3] = p.var_theta


@kernel
def flux_init(p: FluxObserverParams, x0, P0, y0, xh, Ph, st):
    """The flux estimate from the prior angle: ``x_hat = Ls y_0 + Psi_pm [cos, sin](theta_0)``; PLL at the prior.

    Parameters
    ----------
    p : FluxObserverParams
        The observer's parameters.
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
    ndarray
        The work: flux estimate, PLL state, last measured currents and angle.
    """
    co = p.co
    th = wrap_angle(x0[3])
    ws = np.empty(7)
    ws[W_XA] = co.Ls * y0[0] + co.Psi_pm * math.cos(th)
    ws[W_XB] = co.Ls * y0[1] + co.Psi_pm * math.sin(th)
    ws[W_TH] = th
    ws[W_OM] = x0[2]
    ws[W_YA] = y0[0]
    ws[W_YB] = y0[1]
    ws[W_PHI] = th
    _publish(p, ws, y0, xh, Ph)
    return ws


@inline_kernel
def _observe_sc(p: FluxObserverParams, xa, xb, ya, yb, u0, u1, y0, y1) -> tuple[float, float, float]:
    """The flux observer's step on scalars, with ``u_t``, the stored ``y_t`` and the new ``y_{t+1}``: returns
    the new flux estimate and the angle ``phi`` it gives."""
    co = p.co
    Ls = co.Ls
    ea = xa - Ls * ya
    eb = xb - Ls * yb
    corr = 0.5 * p.gamma * (co.Psi_pm * co.Psi_pm - (ea * ea + eb * eb))
    xa += co.dt * (u0 - co.Rs * ya + corr * ea)
    xb += co.dt * (u1 - co.Rs * yb + corr * eb)
    return xa, xb, math.atan2(xb - Ls * y1, xa - Ls * y0)


@kernel
def flux_step(p: FluxObserverParams, xh, Ph, ws, u, y) -> float:
    """Observer step with ``u_t`` and the stored ``y_t``, angle from ``y_{t+1}``, then the PLL.

    Parameters
    ----------
    p : FluxObserverParams
        The observer's parameters.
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
        NaN: the observer has no innovation covariance, hence no NIS.
    """
    ws[W_XA], ws[W_XB], phi = _observe_sc(p, ws[W_XA], ws[W_XB], ws[W_YA], ws[W_YB], u[0], u[1], y[0], y[1])
    ws[W_PHI] = phi
    ws[W_TH], ws[W_OM] = pll_update(p.kp, p.ki, p.co.dt, ws[W_TH], ws[W_OM], phi)
    ws[W_YA] = y[0]
    ws[W_YB] = y[1]
    _publish(p, ws, y, xh, Ph)
    return math.nan


@kernel
def flux_block_init(p: FluxObserverParams, x0, P0, Y0, XH, PH, streams):
    """Block form of :func:`flux_init`: the runs' work arrays as the rows of one (B, 7) array."""
    B = XH.shape[1]
    WS = np.empty((B, 7))
    xh = np.empty(4)
    Ph = np.empty((4, 4))
    y = np.empty(2)
    for b in range(B):
        y[0] = Y0[0, b]
        y[1] = Y0[1, b]
        WS[b] = flux_init(p, x0, P0, y, xh, Ph, streams)
        for i in range(4):
            XH[i, b] = xh[i]
            for j in range(4):
                PH[i, j, b] = Ph[i, j]
    return WS


@kernel
def flux_block_step(p: FluxObserverParams, XH, PH, WS, U, Y, NIS) -> None:
    """Block form of :func:`flux_step`, run by run."""
    dt = p.co.dt
    for b in range(XH.shape[1]):
        ws = WS[b]
        ws[W_XA], ws[W_XB], phi = _observe_sc(
            p, ws[W_XA], ws[W_XB], ws[W_YA], ws[W_YB], U[0, b], U[1, b], Y[0, b], Y[1, b]
        )
        ws[W_PHI] = phi
        ws[W_TH], ws[W_OM] = pll_update(p.kp, p.ki, dt, ws[W_TH], ws[W_OM], phi)
        ws[W_YA] = Y[0, b]
        ws[W_YB] = Y[1, b]
        XH[0, b] = Y[0, b]
        XH[1, b] = Y[1, b]
        XH[2, b] = ws[W_OM]
        XH[3, b] = ws[W_TH]
        NIS[b] = math.nan


FLUX_OBSERVER = Estimator(
    name="flux-observer",
    description="nonlinear flux observer (Ortega et al. 2010) with a PLL, as VESC runs it; fixed stated covariance",
    init=flux_init,
    step=flux_step,
    make_params=make_params,
    nees_start=2,
    options=("gamma", "pll_bandwidth", "pll_damping", "var_omega", "var_theta"),
    covariance=False,
    block_init=flux_block_init,
    block_step=flux_block_step,
)
