"""Certainty-equivalent receding-horizon LQG (docs/model.md, 'LQG, cautious and dual control') and the LQ machinery the
cautious and dual controllers share.

At every sample the controller takes the estimator's mean ``xh = x(t|t)`` (the first moment only: certainty
equivalence), linearises model (3) there, solves the ``h``-step LQ problem of docs/model.md, 'LQG, cautious and dual
control', for the loss
``(omega - omega_bar)^2 + v |u|^2`` and applies the first input (receding horizon), then the voltage limit.

Tracking and the affine term (docs/model.md, 'Corrections to the seed'). With ``A = jacobian_A(xh)`` and the constant
``B`` the model about
``xh`` is ``x_{t+1} = g(xh, 0) + A (x - xh) + B u``. In ``z = x - x_bar`` it reads ``z_{t+1} = A z + B u + k``
with ``k = g(xh, 0) - x_bar + A (x_bar - xh)``, so the augmented state ``z~ = [z; 1]`` has the linear model
``z~_{t+1} = [[A, k], [0, 1]] z~ + [B; 0] u``: the affine term and the reference enter exactly. ``Xi`` weights
``z_omega`` only (weight 1, as in the loss) and ``Upsilon = v I``. Only ``omega`` is weighted, so the other
components of ``x_bar`` are free: any choice gives the same optimal ``u`` (it is an affine change of the
coordinates of the augmented state). We take ``x_bar = [0, 0, omega_bar, theta_hat]``.

Structure (speed). For the surface machine ``A(x) = T A_dq T'`` with ``T = blockdiag(R(theta), 1, 1)`` and
``R`` the inverse Park rotation, ``B = T B R'`` and ``Xi``, ``Upsilon`` are rotation invariant. So the LQ problem
is solved in the d-q frame of ``theta_hat`` and the input rotated back, ``u = R(theta_hat) u_dq``; this is
exactly the alpha-beta problem (the tests check it against ``jacobian_A`` and :func:`pmsm.controllers.lq.dlq_gain`).
In that frame, with ``x_bar = [0, 0, omega_bar, theta_hat]``::

    state  z~ = [i_d, i_q, omega - omega_bar, theta - theta_hat, 1]
    A~ = [[a, 0,  0,  b omega_hat,  0                 ],
          [0, a, -b,  0,           -b omega_bar       ],
          [0, e,  d, -e i_d,        (d - 1) omega_bar ],
          [0, 0, dt,  1,            dt omega_bar      ],
          [0, 0,  0,  0,            1                 ]],   B~ = [[c, 0], [0, c], [0, 0], [0, 0], [0, 0]]

``A~`` depends on the estimate only through ``b omega_hat`` and ``-e i_d`` (the angle column): the
current, speed and affine structure is the same at every sample.

Well-posedness. The constant mode (eigenvalue 1) is uncontrollable and the angle (eigenvalue 1) has no weight,
so the infinite-horizon problem is not well posed: holding ``omega_bar`` takes a steady voltage whose cost grows
without bound with the horizon. The finite horizon has none of this: ``B' S B + Upsilon >= v I`` at every stage
and the recursion is run in a PSD-preserving form (:mod:`pmsm.controllers.lq`), so no regularisation is needed.
Note that ``h = 1`` gives ``u = 0`` (the input reaches ``omega`` after two steps); ``h >= 2`` is useful.

First step. The kernel returns ``K = -(B' S_1 B + Upsilon)^{-1} B' S_1``; ``u_dq = K E[z~_{t+1} | u = 0]``, which
for certainty equivalence is ``K A~ z~_t = L z~_t`` (docs/model.md, 'LQG, cautious and dual control'). The cautious
controller uses the same call with its own expectation (:mod:`pmsm.controllers.cautious`).

Known weakness. The d current has no weight and, in the CE model, no effect on the speed, so ``u_d = 0`` and
``i_d`` wanders with the current noise (std about 0.25 A); with an angle error that is a torque error, and the
speed estimate suffers: about 35 % more speed loss than PI in the easy scenario. The cautious and the dual
controllers remove it (docs/controllers.md).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pmsm.controllers.lq import pattern
from pmsm.controllers.riccati_unrolled import riccati_lqg
from pmsm.model.params import Coeffs, DriveConfig, coeffs
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.numerics.linalg import view2
from pmsm.plugins.contracts import Controller
from pmsm.truth.inverter import saturate

__all__ = [
    "H_MAX",
    "LQG",
    "LQ_WORK",
    "LQParams",
    "ce_action",
    "check_h",
    "check_lam",
    "check_v",
    "lq_params",
    "lq_work_size",
    "preview_columns",
    "preview_is_constant",
    "preview_offset",
    "preview_work",
]

N_Z = 5  # augmented state [i_d, i_q, omega - omega_bar, theta - theta_hat, 1]
N_U = 2
DEFAULT_V = 1e-4  # tuned on seeds >= 1000 (docs/controllers.md): the loss is flat in v and h for CE-LQG
DEFAULT_H = 10


class LQParams(NamedTuple):
    """Parameters of the d-q LQ problem (module docstring), built by :func:`lq_params`.

    Attributes
    ----------
    co : Coeffs
        The drive's coefficients.
    v : float
        Input weight [(rad/s)^2/V^2]: ``Upsilon = v I`` against the squared speed error.
    h : int
        Horizon [samples].
    B : ndarray
        Input matrix of the augmented d-q model [A/V], shape (5, 2).
    Xi : ndarray
        State weight, shape (5, 5): 1 on the speed-error entry.
    Upsilon : ndarray
        Input weight ``v I`` [(rad/s)^2/V^2], shape (2, 2).
    """

    co: Coeffs
    v: float  # Upsilon = v I
    h: int  # horizon in samples
    B: np.ndarray  # (5, 2) input matrix of the augmented d-q model
    Xi: np.ndarray  # (5, 5): 1 on the omega entry
    Upsilon: np.ndarray  # (2, 2)


def _number(x: object) -> bool:
    return not isinstance(x, bool) and isinstance(x, int | float | np.integer | np.floating) and math.isfinite(x)


def check_v(v: object) -> float:
    """``v`` as a float, or a one-line ``ValueError``: the input weight must be finite and > 0.

    Parameters
    ----------
    v : object
        The value given (a controller option).

    Returns
    -------
    float
        ``v`` [(rad/s)^2/V^2].
    """
    if not _number(v) or v <= 0:
        raise ValueError(f"v (input weight, Upsilon = v I) must be a finite number > 0, got {v!r}")
    return float(v)


#: The longest LQ horizon (samples, 0.125 s): the cost per step grows linearly with h, by about 0.06 us (CE, dual)
#: to 0.11 us (cautious) per sample of horizon (docs/controllers.md, h = 10 against 20), so h = 1000 takes 60 to
#: 110 us, most of the drive's 125 us sampling period.
H_MAX = 1000


def check_h(h: object) -> int:
    """``h`` as an int, or a one-line ``ValueError``: the horizon must be a whole number in 1 .. :data:`H_MAX`.

    Parameters
    ----------
    h : object
        The value given (a controller option).

    Returns
    -------
    int
        ``h`` [samples].
    """
    if not _number(h) or h != int(h) or not 1 <= h <= H_MAX:
        raise ValueError(f"h (horizon in samples) must be an integer from 1 to {H_MAX}, got {h!r}")
    return int(h)


def check_lam(lam: object) -> float:
    """``lam`` as a float, or a one-line ``ValueError``: the dual weight must be finite and >= 0.

    Parameters
    ----------
    lam : object
        The value given (a controller option).

    Returns
    -------
    float
        ``lam`` [-] (loss units per (rad/s)^2 of predicted speed variance).
    """
    if not _number(lam) or lam < 0:
        raise ValueError(f"lam (dual weight) must be a finite number >= 0, got {lam!r}")
    return float(lam)


def lq_params(config: DriveConfig, v: float = DEFAULT_V, h: int = DEFAULT_H) -> LQParams:
    """Validated parameters of the d-q LQ problem (``v > 0``, integer ``h >= 1``).

    Parameters
    ----------
    config : DriveConfig
        The drive.
    v : float
        Input weight [(rad/s)^2/V^2] (``Upsilon = v I``).
    h : int
        Horizon [samples].

    Returns
    -------
    LQParams
        The problem's matrices.
    """
    v = check_v(v)
    h = check_h(h)
    co = coeffs(config)
    B = np.zeros((N_Z, N_U))
    B[0, 0] = B[1, 1] = co.c
    Xi = np.zeros((N_Z, N_Z))
    Xi[2, 2] = 1.0
    return LQParams(co, v, h, B, Xi, v * np.eye(N_U))


def make_params(config: DriveConfig, v: float = DEFAULT_V, h: int = DEFAULT_H) -> LQParams:
    """The ``lqg`` controller's parameters (its options ``v`` and ``h``): :func:`lq_params`.

    Parameters
    ----------
    config : DriveConfig
        The nominal drive (the filters' and controllers' model).
    v : float
        Input weight [(rad/s)^2/V^2] (``Upsilon = v I``), > 0.
    h : int
        Horizon [samples], 1 .. :data:`pmsm.controllers.lqg.H_MAX`.

    Returns
    -------
    LQParams
        The parameters.
    """
    return lq_params(config, v, h)


#: Zero pattern of the d-q LQ problem (:func:`hypothesis_model`, whose affine column 4 a varying preview replaces;
#: ``u``: the angle's and the constant's self-coupling, exactly one in every stage;
#: ``B~`` acts on the currents only), from which :mod:`pmsm.controllers.riccati_unrolled` is generated.
PATTERN = (pattern("10111", "01111", "11111", "001u1", "0000u"), pattern("10", "01", "00", "00", "00"), 4)
_riccati = riccati_lqg

# work-array layout: model A~ | z~_t | E z~_{t+1} | L | K | S_1 | S_0 | G_0
_A = slice(0, 25)
_Z0 = slice(25, 30)
_Z1 = slice(30, 35)
_L = slice(35, 45)
_K = slice(45, 55)
_S1 = slice(55, 80)
_S0 = slice(80, 105)
_G0 = slice(105, 105 + N_U * N_U)
RW_G = _G0.start  # where the Riccati kernel leaves G_0 = B' S_1 B + Upsilon (2x2), which dual.py reads
LQ_WORK = _G0.stop  # a controller's work array ends with the h x 5 affine columns of a varying preview


def lq_work_size(p: LQParams) -> int:
    """Length of the work array of the CE-LQG controller: the fixed layout plus a varying preview's columns.

    Parameters
    ----------
    p : LQParams
        The controller's parameters.

    Returns
    -------
    int
        Number of float entries.
    """
    return LQ_WORK + p.h * N_Z


@inline_kernel
def preview_offset(ws, h: int, n: int) -> int:
    """Where the ``(h, n)`` affine columns of a varying preview start: the last ``h n`` entries of the work.

    Parameters
    ----------
    ws : ndarray
        The controller's work array.
    h : int
        Horizon [samples].
    n : int
        States of the LQ problem.

    Returns
    -------
    int
        The offset in ``ws``.
    """
    return ws.shape[0] - h * n


@inline_kernel
def preview_work(ws, h: int, n: int):
    """The ``(h, n)`` affine columns of a varying preview, as a view (:func:`preview_offset`).

    Parameters
    ----------
    ws : ndarray
        The controller's work array.
    h : int
        Horizon [samples].
    n : int
        States of the LQ problem.

    Returns
    -------
    ndarray
        A view of ``ws``, shape (h, n).
    """
    o = preview_offset(ws, h, n)
    return view2(ws, o, h, n)


@inline_kernel
def preview_is_constant(ref, t: int, h: int) -> bool:
    """Whether the request is the same over the preview ``t .. t + h`` (read ``ref[min(k, N)]``).

    A constant preview makes the LQ model time-invariant, which skips the per-stage affine columns.

    Parameters
    ----------
    ref : ndarray
        The speed request ``omega_bar_k`` [rad/s] for k = 0..N; read as ``ref[min(k, N)]``.
    t : int
        The present sample.
    h : int
        Horizon [samples].

    Returns
    -------
    bool
        True where every request of the preview equals ``ref[t]``.
    """
    n = ref.shape[0]
    r0 = ref[t]
    for k in range(1, h + 1):
        if ref[min(t + k, n - 1)] != r0:
            return False
    return True


@inline_kernel
def preview_columns(co: Coeffs, sd_mean: float, cd_mean: float, ref, t: int, h: int, aff) -> None:
    """The affine column of every stage ``k`` of a varying preview into ``aff[k, :5]``.

    With ``x_bar_k = [0, 0, omega_bar_{t+k}, theta_hat]`` the stage ``k -> k+1`` of the tracking model has
    ``[omega_bar_k b sd, -omega_bar_k b cd, d omega_bar_k - omega_bar_{k+1}, dt omega_bar_k, 1]`` (the
    hypothesis' back-EMF, the speed's step to the next request, the angle's drift); ``sd, cd`` are the
    (mean) sine and cosine of the angle hypothesis. Rows beyond 5 (accumulators) are zero.

    Parameters
    ----------
    co : Coeffs
        The drive's discrete coefficients (:func:`pmsm.model.params.coeffs`).
    sd_mean, cd_mean : float
        Mean sine and cosine of the angle error ``delta`` [-].
    ref : ndarray
        The speed request ``omega_bar_k`` [rad/s] for k = 0..N; read as ``ref[min(k, N)]``.
    t : int
        The present sample.
    h : int
        Horizon [samples].
    aff : ndarray
        Output, shape (h, n) with n >= 5.
    """
    n = ref.shape[0]
    for k in range(h):
        wk = ref[min(t + k, n - 1)]
        wk1 = ref[min(t + k + 1, n - 1)]
        aff[k, 0] = wk * co.b * sd_mean
        aff[k, 1] = -wk * co.b * cd_mean
        aff[k, 2] = co.d * wk - wk1
        aff[k, 3] = co.dt * wk
        aff[k, 4] = 1.0
        for i in range(5, aff.shape[1]):
            aff[k, i] = 0.0


@inline_kernel
def hypothesis_model(co: Coeffs, cd: float, sd: float, omega: float, i_d_h: float, omega_bar: float, A) -> None:
    """Write the 5x5 ``A~`` of the hypothesis "true angle = theta_hat + delta" (``cd, sd = cos, sin delta``) in
    the frame of ``theta_hat`` into ``A`` (any 5x5 view): model (3) linearised at that hypothesis' state (speed
    ``omega``, d current ``i_d_h`` in its own frame), ``x_bar = [0, 0, omega_bar, theta_hat + delta]``.
    ``delta = 0`` is the certainty-equivalent model of the module docstring; a hypothesis rotates the back-EMF
    column, its affine term and the torque row by ``delta``.
    """
    b = co.b
    e = co.e
    A[0, 0] = co.a
    A[0, 1] = 0.0
    A[0, 2] = b * sd
    A[0, 3] = b * omega * cd
    A[0, 4] = omega_bar * b * sd
    A[1, 0] = 0.0
    A[1, 1] = co.a
    A[1, 2] = -b * cd
    A[1, 3] = b * omega * sd
    A[1, 4] = -omega_bar * b * cd
    A[2, 0] = -e * sd
    A[2, 1] = e * cd
    A[2, 2] = co.d
    A[2, 3] = -e * i_d_h
    A[2, 4] = (co.d - 1.0) * omega_bar
    A[3, 0] = 0.0
    A[3, 1] = 0.0
    A[3, 2] = co.dt
    A[3, 3] = 1.0
    A[3, 4] = co.dt * omega_bar
    for j in range(4):
        A[4, j] = 0.0
    A[4, 4] = 1.0


@inline_kernel
def frame(xh) -> tuple[float, float, float, float]:
    """``cos, sin theta_hat`` and the estimated currents ``i_d, i_q`` in the frame of ``theta_hat``."""
    c = math.cos(xh[3])
    s = math.sin(xh[3])
    return c, s, c * xh[0] + s * xh[1], -s * xh[0] + c * xh[1]


@inline_kernel
def free_state(i_d: float, i_q: float, omega: float, omega_bar: float, z0) -> None:
    """``z~ = [i_d, i_q, omega - omega_bar, 0, 1]`` of a hypothesis (angle measured from its own estimate)."""
    z0[0] = i_d
    z0[1] = i_q
    z0[2] = omega - omega_bar
    z0[3] = 0.0
    z0[4] = 1.0


@inline_kernel
def matvec_add(A, z, w: float, out) -> None:
    """``out[:5] += w A[:5, :5] z[:5]``."""
    for i in range(N_Z):
        s = 0.0
        for j in range(N_Z):
            s += A[i, j] * z[j]
        out[i] += w * s


@inline_kernel
def gain_action(ws, k: int, z1) -> tuple[float, float]:
    """``u_dq = K E[z~_{t+1} | u = 0]`` (``K`` is 2 x n, row-major at ``ws[k]``, ``z1`` has n entries)."""
    n = z1.shape[0]
    ud = 0.0
    uq = 0.0
    for j in range(n):
        ud += ws[k + j] * z1[j]
        uq += ws[k + n + j] * z1[j]
    return ud, uq


@inline_kernel
def apply_dq(co: Coeffs, c: float, s: float, ud: float, uq: float, u) -> None:
    """``u = R(theta_hat) u_dq``, then the voltage limit."""
    u[0] = c * ud - s * uq
    u[1] = s * ud + c * uq
    saturate(co, u)


@inline_kernel
def ce_action(p: LQParams, ws, xh, ref, t: int) -> tuple[float, float, float, float]:
    """Certainty-equivalent LQ input in the frame of ``theta_hat``; returns ``u_d, u_q, cos, sin theta_hat``.

    The request ``ref[t .. t + h]`` is the preview; when it is constant the model is time-invariant,
    otherwise each stage has its own affine column (:func:`preview_columns`). Leaves the model, ``K``,
    ``S_1`` and ``G_0`` in ``ws`` (the dual controller reuses ``G_0``).

    Parameters
    ----------
    p : LQParams
        The controller's parameters.
    ws : ndarray
        The controller's work array (:func:`lq_work_size`).
    xh : ndarray
        The estimate ``[i_alpha, i_beta, omega, theta]`` [A, A, rad/s, rad].
    ref : ndarray
        The speed request ``omega_bar_k`` [rad/s] for k = 0..N; read as ``ref[min(k, N)]``.
    t : int
        The present sample.

    Returns
    -------
    tuple of float
        ``u_d, u_q`` [V] before the limit, and ``cos, sin`` of ``theta_hat`` [-].
    """
    omega_bar = ref[t]
    c, s, i_d, i_q = frame(xh)
    A = view2(ws, _A.start, N_Z, N_Z)
    z0 = ws[_Z0]
    z1 = ws[_Z1]
    hypothesis_model(p.co, 1.0, 0.0, xh[2], i_d, omega_bar, A)
    aff = -1  # time-invariant
    if not preview_is_constant(ref, t, p.h):
        aff = preview_offset(ws, p.h, N_Z)
        cols = preview_work(ws, p.h, N_Z)
        preview_columns(p.co, 0.0, 1.0, ref, t, p.h, cols)
        for i in range(N_Z):
            A[i, 4] = cols[0, i]
    free_state(i_d, i_q, xh[2], omega_bar, z0)
    z1[:] = 0.0
    matvec_add(A, z0, 1.0, z1)
    _riccati(ws, _A.start, p.B, p.Xi, p.Upsilon, p.h, _L.start, _K.start, _S1.start, _S0.start, RW_G, aff)
    ud, uq = gain_action(ws, _K.start, z1)
    return ud, uq, c, s


@kernel
def lqg_init(p: LQParams, ws) -> None:
    ws[:] = 0.0


@kernel
def lqg_step(p: LQParams, ws, xh, Ph, x, ref, t, u) -> None:
    ud, uq, c, s = ce_action(p, ws, xh, ref, t)
    apply_dq(p.co, c, s, ud, uq, u)


LQG = Controller(
    "lqg",
    f"certainty-equivalent receding-horizon LQG on the linearisation at the estimate, v={DEFAULT_V:g} h={DEFAULT_H}",
    lqg_init,
    lqg_step,
    make_params,
    lq_work_size,
    ("v", "h"),
)
