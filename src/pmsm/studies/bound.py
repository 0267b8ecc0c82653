"""The posterior Cramér-Rao bound (PCRB) of the filters' model (3)/(4) along the true closed-loop trajectories.

Tichavsky, Muravchik and Nehorai, "Posterior Cramér-Rao bounds for discrete-time nonlinear filtering",
IEEE Trans. Signal Processing 46(5), 1998: for ``x_{t+1} = g(x_t, u_t) + w_t``, ``w ~ N(0, Q)``,
``y_t = C x_t + v_t``, ``v ~ N(0, R)``, ``C = [I 0]``, the information ``J_t`` of ``x_t`` obeys ::

    J_{t+1} = D22 - D21 (J_t + D11)^-1 D12,    A_t = dg/dx at the true x_t,
    D11 = E[A_t' Q^-1 A_t],  D12 = D21' = -E[A_t]' Q^-1,  D22 = Q^-1 + C' R^-1 C,

and every estimator of ``x_t`` from ``y_0 .. y_t`` has an error covariance of at least ``B_t = J_t^-1``.

The seed's ``Q(4,4) = 1e-10`` puts ``1e10`` into ``Q^-1``, so the information form is ill-conditioned (it
loses about seven digits in float64, docs/bound.md) and undefined for a singular ``Q`` or ``P0``. The
covariance form used here inverts neither. The angle's row of ``A`` is ``[0, 0, dt, 1]`` at every state, so
``A - E[A]`` is zero there and
``D11 = A_bar' Q^-1 A_bar + V_t`` with ``A_bar = E[A_t]`` and ``V_t = E[(A - A_bar)' Q^-1 (A - A_bar)]``, which
reads ``Q^-1`` on the current and speed rows only (:func:`information_weight`). The matrix inversion lemma
then turns the recursion into ::

    B_{t+1|t} = Q + A_bar (B_t^-1 + V_t)^-1 A_bar',    (B^-1 + V)^-1 = B - B F (I + F' B F)^-1 F' B,  V = F F',
    B_{t+1}   = B_{t+1|t} - B_{t+1|t} C' (C B_{t+1|t} C' + R)^-1 C B_{t+1|t}    (the EKF's Joseph update),

a Kalman covariance recursion on the mean Jacobian, with ``V_t`` (the spread of the Jacobian over the true
trajectories) as extra information. ``B_0`` is the prior ``P0`` updated with ``y_0``: the engine gives every
estimator ``y_0`` (the reduced EKF uses it), so a bound that left it out would not hold for all of them.

The expectations are Monte Carlo means over the runs of a closed-loop study (a scenario, a controller and
the estimator in the loop): each run is simulated by the engine with its trajectory recorded, and a small
compiled kernel folds the run's Jacobians into per-step running means and centred second moments (Welford;
Chan, Golub and LeVeque's pairwise combination across groups), so no trajectory is kept. Runs are dealt to
:data:`GROUPS` groups by index, each group accumulates its runs in order, and the groups are combined in a
fixed order: the bound depends on ``(seed, runs)`` only, not on threads. The groups also give jackknife
standard errors of the time-averaged figures. Feedback is allowed: ``u_t`` depends on ``y_0 .. y_t`` only,
so the derivatives of the joint density in ``x`` are those of known inputs, and the recursion holds with
the expectations over the closed loop; it bounds estimators of ``x_t`` from ``y_0 .. y_t`` given that the
inputs were produced by this loop (docs/bound.md states the approximations, and how to read the angle's
bound, which is on the unwrapped angle).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from pmsm.estimators.ekf import EKFParams, ekf_update
from pmsm.io.checks import check_count, check_seed
from pmsm.loop.columns import per_run_rows, summarize
from pmsm.loop.engine import LOCK_START_S, METRICS, TRAJECTORY, default_threads, kernels
from pmsm.loop.simulation import horizon_steps, loop_steps, prepare_loop
from pmsm.model.dynamics import STATE_NAMES, jacobian_A, jacobian_A_into
from pmsm.model.params import Coeffs, DriveConfig, check_covariance, coeffs
from pmsm.model.transforms import wrap_angle
from pmsm.numerics.jit import kernel
from pmsm.numerics.linalg import lower_solve_into, psd_sqrt_into, sandwich_add4
from pmsm.truth.scenarios import Scenario, get_scenario

__all__ = [
    "GROUPS",
    "VARYING",
    "BoundResult",
    "crb_recursion",
    "information_weight",
    "initial_bound",
    "posterior_crb",
    "spread_information",
]

#: The entries ``(row, column)`` of ``A = dg/dx`` (:func:`pmsm.model.dynamics.jacobian_A`) that depend on the state;
#: the others are the constants ``a``, ``d``, ``dt``, 1 and 0, and the angle's row (3) has none.
VARYING = ((0, 2), (0, 3), (1, 2), (1, 3), (2, 0), (2, 1), (2, 3))
N_ROWS = 3  # the rows of A that vary: currents and speed
_ROW = np.array([r for r, _ in VARYING], dtype=np.int64)
_COL = np.array([c for _, c in VARYING], dtype=np.int64)
_NV = len(VARYING)
_P, _Q = np.triu_indices(_NV)  # the packed upper triangle of the 7x7 second moment
#: Runs are dealt to this many groups by index (run i to group i mod GROUPS); see the module docstring.
GROUPS = 8
_CHUNK = 16 * GROUPS  # runs per progress report
_X = TRAJECTORY.index("i_alpha")  # the truth x_t: 4 columns from here
_XH = TRAJECTORY.index("i_alpha_hat")  # the belief x(t|t)
_DIVERGED = METRICS.index("diverged")


def bound_memory(scenario: str | Scenario, runs: int, horizon_s: float | None = None) -> int:
    """Bytes :func:`posterior_crb` needs: the per-run metrics, and per sample the groups' moments, a recorded
    trajectory per thread and the recursion's inputs and result."""
    sc = get_scenario(scenario)
    n = horizon_steps(sc.horizon_s if horizon_s is None else horizon_s, DriveConfig().motor.dt)
    per_step = GROUPS * (7 + 28 + 8) + 2 * len(TRAJECTORY) + 4 * 16 + 49
    return 8 * (2 * int(runs) * len(METRICS) + (n + 1) * per_step)


def information_weight(Q: np.ndarray) -> np.ndarray:
    """``W = (Q^-1)`` on the rows of ``A`` that vary (currents and speed), without inverting ``Q(4,4)``.

    ``W`` is the inverse of the Schur complement ``Q_ss - Q_s3 Q_33^+ Q_3s`` (``s`` = rows 0..2): the
    information of the noise on those rows given the angle's noise. For a diagonal ``Q`` it is
    ``diag(1/Q_00, 1/Q_11, 1/Q_22)``; ``Q_33 = 0`` (an exact angle model) is allowed. Raises ``ValueError``
    when that complement is not positive definite: a noise-free row whose Jacobian varies would carry
    unbounded information, and the bound degenerates.

    Parameters
    ----------
    Q : ndarray
        Process noise, shape (4, 4).

    Returns
    -------
    ndarray
        ``W``, shape (3, 3).
    """
    Q = check_covariance(Q, 4, "Q", definite=False)
    s = slice(0, N_ROWS)
    q33 = Q[3, 3]
    S = Q[s, s] - (np.outer(Q[s, 3], Q[3, s]) / q33 if q33 > 0.0 else 0.0)
    eig = np.linalg.eigvalsh(S)
    if eig[0] <= 1e-12 * max(float(eig[-1]), 1e-300):
        raise ValueError(
            "the bound needs process noise on the current and speed rows of Q (given the angle's noise the "
            f"3x3 block has eigenvalue {eig[0]:.3g}); give Q positive variances there"
        )
    return np.linalg.inv(S)


@kernel
def _recursion(A_bar, V, Q, kp, B) -> None:
    """Fill ``B[1:]`` from ``B[0]`` (module docstring); allocation-free per step."""
    F = np.empty((4, 4))
    G = np.empty((4, 4))
    S = np.empty((4, 4))
    L = np.empty((4, 4))
    Gt = np.empty((4, 4))
    H = np.empty((4, 4))
    M = np.empty((4, 4))
    xd = np.zeros(4)  # the Joseph update also moves a mean: a dummy one, with a zero innovation
    yd = np.zeros(2)
    ws = (np.empty(4), np.empty((4, 4)), np.empty((4, 2)))
    for t in range(A_bar.shape[0]):
        Bt = B[t]
        psd_sqrt_into(V[t], F)  # V = F F'
        for i in range(4):
            for j in range(4):
                s = 0.0
                for k in range(4):
                    s += Bt[i, k] * F[k, j]
                G[i, j] = s  # G = B F
        for i in range(4):
            for j in range(4):
                s = 1.0 if i == j else 0.0
                for k in range(4):
                    s += F[k, i] * G[k, j]
                S[i, j] = s  # S = I + F' B F >= I
                Gt[i, j] = G[j, i]
        psd_sqrt_into(S, L)
        lower_solve_into(L, Gt, H)  # H = L^-1 G', so G S^-1 G' = H' H
        for i in range(4):
            for j in range(i, 4):
                s = Bt[i, j]
                for k in range(4):
                    s -= H[k, i] * H[k, j]
                M[i, j] = s  # M = (B^-1 + V)^-1
                M[j, i] = s
        sandwich_add4(A_bar[t], M, Q, G, B[t + 1])  # B_{t+1|t} = A_bar M A_bar' + Q
        ekf_update(kp, xd, B[t + 1], ws, yd)


def _kalman_params(Q: np.ndarray, R: np.ndarray) -> EKFParams:
    # ekf_update reads R only; co is not used
    return EKFParams(coeffs(DriveConfig()), np.ascontiguousarray(Q, dtype=float), np.ascontiguousarray(R, dtype=float))


def initial_bound(P0: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``B_0``: the prior ``P0`` updated with ``y_0 = C x_0 + v_0`` (the EKF's Joseph update).

    Parameters
    ----------
    P0 : ndarray
        The prior covariance, shape (4, 4).
    R : ndarray
        Sensor noise, shape (2, 2) [A^2].

    Returns
    -------
    ndarray
        ``B_0``, shape (4, 4).
    """
    B0 = np.array(check_covariance(P0, 4, "P0", definite=False))
    ws = (np.empty(4), np.empty((4, 4)), np.empty((4, 2)))
    ekf_update(_kalman_params(np.zeros((4, 4)), R), np.zeros(4), B0, ws, np.zeros(2))
    return B0


def crb_recursion(A_bar: np.ndarray, V: np.ndarray, Q: np.ndarray, R: np.ndarray, B0: np.ndarray) -> np.ndarray:
    """The bound ``B_t`` for ``t = 0..N`` (``(N+1, 4, 4)``) from ``B_0``, the mean Jacobians ``A_bar`` (N, 4, 4)
    and the Jacobians' spread ``V`` (N, 4, 4), in covariance form (module docstring): neither ``Q`` nor ``B``
    is inverted, so a singular ``Q`` or ``P0`` is fine. With ``V = 0`` this is the Kalman filter's covariance
    recursion for the linear model ``x_{t+1} = A_bar_t x_t + w_t``.

    Parameters
    ----------
    A_bar : ndarray
        Mean Jacobians, shape (N, 4, 4).
    V : ndarray
        The Jacobians' spread (:func:`spread_information`), shape (N, 4, 4).
    Q : ndarray
        Process noise, shape (4, 4) [A^2, A^2, (rad/s)^2, rad^2 on the diagonal].
    R : ndarray
        Sensor noise, shape (2, 2) [A^2].
    B0 : ndarray
        The bound at t = 0 (:func:`initial_bound`).

    Returns
    -------
    ndarray
        ``B_t``, shape (N + 1, 4, 4).
    """
    A_bar = np.ascontiguousarray(A_bar, dtype=float)
    V = np.ascontiguousarray(V, dtype=float)
    if A_bar.ndim != 3 or A_bar.shape[1:] != (4, 4) or V.shape != A_bar.shape:
        raise ValueError(f"A_bar and V must both be (N, 4, 4) arrays, got {A_bar.shape} and {V.shape}")
    Q = check_covariance(Q, 4, "Q", definite=False)
    R = check_covariance(R, 2, "R", definite=True)
    B = np.empty((A_bar.shape[0] + 1, 4, 4))
    B[0] = check_covariance(B0, 4, "B0", definite=False)
    _recursion(A_bar, V, Q, _kalman_params(Q, R), B)
    return B


# --------------------------------------------------------------------------------------------------------------
# Monte Carlo moments of the Jacobian along the true trajectories


def _accumulator(run_one):
    """A batch kernel over the runs of one group: each run simulated and recorded by the engine's ``run_one``,
    then folded into the group's per-step moments (Welford), the estimator's squared errors, and the Kalman
    covariance along the run's own true trajectory (the diagnostic ``riccati`` of :class:`BoundResult`)."""

    @kernel(cache=False, nogil=True)
    def accumulate(la, runs, cw_size, co, kp, B0, met, acc, mean, m2, se, ric):
        n_steps = la.n_steps
        traj = np.empty((n_steps + 1, len(TRAJECTORY)))
        A = np.empty((4, 4))
        P = np.empty((4, 4))
        x = np.empty(4)
        dv = np.empty(_NV)
        xd = np.zeros(4)
        yd = np.zeros(2)
        ws = (np.empty(4), np.empty((4, 4)), np.empty((4, 2)))
        T = ws[1]
        for r in range(runs.shape[0]):
            cw = np.zeros(cw_size)
            run_one(la, runs[r], cw, met[r], traj, True)
            if met[r, _DIVERGED] != 0.0:
                continue  # counted by the caller; the expectations are over the runs that stayed finite
            acc[0] += 1
            n = float(acc[0])
            f = (n - 1.0) / n
            P[:, :] = B0
            for t in range(n_steps + 1):
                row = traj[t]
                for i in range(4):
                    x[i] = row[_X + i]
                    e = row[_XH + i] - x[i]
                    if i == 3:
                        e = wrap_angle(e)
                    se[t, i] += e * e
                    ric[t, i] += P[i, i]
                if t == n_steps:
                    break
                jacobian_A_into(co, x, A)
                for p in range(_NV):
                    d = A[_ROW[p], _COL[p]] - mean[t, p]
                    dv[p] = d
                    mean[t, p] += d / n
                j = 0
                for p in range(_NV):
                    for q in range(p, _NV):
                        m2[t, j] += f * dv[p] * dv[q]  # sum of (A - mean)(A - mean)', Welford's update
                        j += 1
                sandwich_add4(A, P, kp.Q, T, P)  # the Kalman covariance with A at this run's truth
                ekf_update(kp, xd, P, ws, yd)

    return accumulate


_ACCUMULATORS: dict[object, object] = {}


@dataclass
class _Moments:
    """Per-step moments over a set of runs: count, means of the varying entries of ``A_t`` (N, 7), their
    centred second-moment sums (N, 28, packed upper triangle), sums of the estimator's squared errors and of
    the per-run Kalman variances (N+1, 4 each)."""

    n: int
    mean: np.ndarray
    m2: np.ndarray
    se: np.ndarray
    ric: np.ndarray  # sums of the diagonal of each run's Kalman covariance along its true trajectory (N+1, 4)

    @classmethod
    def empty(cls, n_steps: int) -> _Moments:
        z = np.zeros((n_steps + 1, 4))
        return cls(0, np.zeros((n_steps, _NV)), np.zeros((n_steps, len(_P))), z, z.copy())

    def merge(self, other: _Moments) -> _Moments:
        """Both sets together (Chan, Golub and LeVeque 1979)."""
        if other.n == 0:
            return self
        if self.n == 0:
            return other
        n = self.n + other.n
        d = other.mean - self.mean
        mean = self.mean + d * (other.n / n)
        m2 = self.m2 + other.m2 + d[:, _P] * d[:, _Q] * (self.n * other.n / n)
        return _Moments(n, mean, m2, self.se + other.se, self.ric + other.ric)

    def bound_inputs(self, co: Coeffs) -> tuple[np.ndarray, np.ndarray]:
        """``A_bar_t = E[A_t]`` (N, 4, 4) and the covariance of the varying entries of ``A_t`` (N, 7, 7)."""
        n_steps = self.mean.shape[0]
        A_bar = np.repeat(jacobian_A(co, np.zeros(4))[None], n_steps, axis=0)  # the constant entries
        A_bar[:, _ROW, _COL] = self.mean
        cov = np.zeros((n_steps, _NV, _NV))
        cov[:, _P, _Q] = self.m2 / self.n
        cov[:, _Q, _P] = self.m2 / self.n
        return A_bar, cov


def spread_information(A_cov: np.ndarray, W: np.ndarray, entries: tuple = VARYING) -> np.ndarray:
    """``V_t = E[(A_t - A_bar_t)' Q^-1 (A_t - A_bar_t)]`` (N, 4, 4) from the covariance ``A_cov`` (N, 7, 7) of the
    entries :data:`VARYING` of ``A_t`` and ``W`` (:func:`information_weight`); only the spread of ``entries`` is
    counted (all by default; a subset shows which entries the bound's extra information comes from).

    Parameters
    ----------
    A_cov : ndarray
        Covariance of the varying entries of ``A_t``, shape (N, 7, 7).
    W : ndarray
        :func:`information_weight`, shape (3, 3).
    entries : tuple of (int, int)
        The entries whose spread counts.

    Returns
    -------
    ndarray
        ``V_t``, shape (N, 4, 4).
    """
    keep = np.array([e in entries for e in VARYING], dtype=float)
    E = np.eye(4)[_COL]  # entry p sits in column _COL[p] of A, row _ROW[p]
    return np.einsum("pi,tpq,qj->tij", E, A_cov * (W[np.ix_(_ROW, _ROW)] * np.outer(keep, keep)), E)


def _combine(groups: list[_Moments], skip: int = -1) -> _Moments:
    total = _Moments.empty(groups[0].mean.shape[0])
    for g, m in enumerate(groups):
        if g != skip:
            total = total.merge(m)
    return total


def _figures(B: np.ndarray, mse: np.ndarray, riccati: np.ndarray, dt: float) -> dict[str, float]:
    """Root time-averaged variances over t = 1..N (the steps of the engine's RMSE) and over the settled part
    t >= LOCK_START_S: the bound, the estimator's RMSE, their ratio (the efficiency) and the diagnostic."""
    t = np.arange(B.shape[0])
    out = {}
    for suffix, sel in (("", t >= 1), ("_settled", (t >= 1) & (t * dt >= LOCK_START_S))):
        for k, name in ((2, "omega"), (3, "theta")):

            def root_mean(v: np.ndarray, sel=sel) -> float:
                return math.sqrt(float(np.mean(v[sel]))) if sel.any() else math.nan

            bound = root_mean(B[:, k, k])
            rmse = root_mean(mse[:, k])
            out[f"rmse_{name}_bound{suffix}"] = bound
            out[f"rmse_{name}{suffix}"] = rmse
            out[f"efficiency_{name}{suffix}"] = rmse / bound if bound > 0 else math.nan
            out[f"rmse_{name}_riccati{suffix}"] = root_mean(riccati[:, k])
    return out


@dataclass
class BoundResult:
    """The bound along one closed-loop study, and the estimator in the loop measured on the same runs.

    ``B[t]`` (t = 0..N) bounds the error covariance of any estimator of ``x_t`` (unwrapped angle);
    ``mse[t]`` is the loop estimator's mean squared error per state (angle error wrapped). ``riccati[t]`` is
    a diagnostic, not a bound: the mean over runs of the Kalman variances along each run's own true
    trajectory (the EKF's covariance linearised at the truth), what a filter whose posterior is Gaussian
    along every trajectory reaches; the bound lies below it because it averages the information
    ``E[A' Q^-1 A]`` over the runs, not the covariance (docs/bound.md). All are over the ``used`` runs that
    did not diverge; ``per_run`` holds the engine's per-run metrics of all runs.

    Attributes
    ----------
    scenario, controller, estimator : str
        The study's names.
    runs : int
        Runs simulated.
    seed : int
        The study seed.
    horizon_s : float
        Horizon [s].
    dt : float
        Sampling period [s].
    model_is_truth : bool
        False: the plant differs from model (3)/(4), and the bound is the model's.
    B : ndarray
        The bound, shape (N + 1, 4, 4) [A^2, (rad/s)^2, rad^2 on the diagonal].
    mse : ndarray
        The loop estimator's mean squared error per state, shape (N + 1, 4).
    riccati : ndarray
        The diagnostic Kalman variances, shape (N + 1, 4).
    A_bar : ndarray
        ``E[A_t]``, shape (N, 4, 4): the recursion's inputs, so it can be rerun (:func:`crb_recursion`).
    A_cov : ndarray
        The covariance of the entries :data:`VARYING` of ``A_t`` over the runs, shape (N, 7, 7).
    V : ndarray
        ``E[(A_t - A_bar_t)' Q^-1 (A_t - A_bar_t)]``, shape (N, 4, 4) (:func:`spread_information`).
    B0 : ndarray
        The prior updated with ``y_0``, shape (4, 4).
    used : int
        Runs that did not diverge.
    per_run : dict of str to ndarray
        The engine's per-run metrics of all runs.
    figures, figures_se : dict of str to float
        Time-averaged figures and their jackknife standard errors over the run groups.
    """

    scenario: str
    controller: str
    estimator: str
    runs: int
    seed: int
    horizon_s: float
    dt: float
    model_is_truth: bool  # False: the plant differs from model (3)/(4), and the bound is the model's
    B: np.ndarray
    mse: np.ndarray
    riccati: np.ndarray
    A_bar: np.ndarray  # (N, 4, 4): E[A_t], the recursion's inputs, so it can be rerun (crb_recursion)
    A_cov: np.ndarray  # (N, 7, 7): the covariance of the entries VARYING of A_t over the runs
    V: np.ndarray  # (N, 4, 4): E[(A_t - A_bar_t)' Q^-1 (A_t - A_bar_t)] (spread_information)
    B0: np.ndarray  # (4, 4): the prior updated with y_0
    used: int
    per_run: dict[str, np.ndarray]
    figures: dict[str, float]
    figures_se: dict[str, float] = field(default_factory=dict)  # jackknife over the run groups

    @property
    def t(self) -> np.ndarray:
        """The sample times ``0, dt, .., N dt`` [s]."""
        return np.arange(self.B.shape[0]) * self.dt

    def columns(self) -> dict[str, np.ndarray]:
        """The table ``pmsm bound`` writes: the bound's RMSE and variances over time, and the estimator's RMSE.

        Returns
        -------
        dict of str to ndarray
            Column name -> values over time (RMSE in [rad/s] and [rad], variances in their squares).
        """
        cols = {
            "t": self.t,
            "rmse_omega_bound": np.sqrt(self.B[:, 2, 2]),
            "rmse_theta_bound": np.sqrt(self.B[:, 3, 3]),
        }
        for k, name in enumerate(STATE_NAMES):
            cols[f"var_{name}_bound"] = self.B[:, k, k].copy()
        cols["cov_omega_theta_bound"] = self.B[:, 2, 3].copy()
        cols["rmse_omega_estimator"] = np.sqrt(self.mse[:, 2])
        cols["rmse_theta_estimator"] = np.sqrt(self.mse[:, 3])
        cols["rmse_omega_riccati"] = np.sqrt(self.riccati[:, 2])
        cols["rmse_theta_riccati"] = np.sqrt(self.riccati[:, 3])
        return cols

    def summary(self) -> dict[str, object]:
        """A flat record: the study's identity, the time-averaged figures with their jackknife standard errors.

        Returns
        -------
        dict
            The record (JSON-able).
        """
        rec: dict[str, object] = {
            "scenario": self.scenario, "controller": self.controller, "estimator": self.estimator,
            "runs": self.runs, "used_runs": self.used, "diverged": self.runs - self.used, "seed": self.seed,
            "horizon_s": self.horizon_s, "model_is_truth": self.model_is_truth,
        }  # fmt: skip
        for k, v in self.figures.items():
            rec[k] = v
            rec[f"{k}_se"] = self.figures_se.get(k, math.nan)
        study = summarize(self.per_run, 1e-4)
        for k in ("wrong_direction", "wrong_direction_rate", "nees_mean"):
            rec[k] = study[k]
        return rec


def posterior_crb(
    scenario: str | Scenario,
    *,
    controller: str = "pi",
    estimator: str = "ekf",
    runs: int = 2000,
    seed: int = 0,
    horizon_s: float | None = None,
    config: DriveConfig | None = None,
    controller_options: dict | None = None,
    estimator_options: dict | None = None,
    threads: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> BoundResult:
    """The PCRB of model (3)/(4) over ``runs`` closed-loop runs of ``scenario`` (run i: the noise of
    ``(seed, i)``, as in :func:`pmsm.loop.simulation.run_study`), with the estimator's measured MSE on the same runs.

    The bound uses the nominal drive (``config``: the filters' model, its ``Q`` and ``R``) and the scenario's
    prior; the trajectories come from the scenario's truth. ``progress(done, runs)`` is called as runs finish.

    Parameters
    ----------
    scenario : str or Scenario
        The scenario (a name, a file path, or the record).
    controller, estimator : str
        The loop's plug-ins; the estimator is measured against the bound.
    runs : int
        Monte Carlo runs.
    seed : int
        The study seed.
    horizon_s : float, optional
        Horizon [s]; default the scenario's.
    config : DriveConfig, optional
        The nominal drive (default the test system).
    controller_options, estimator_options : dict, optional
        The plug-ins' options.
    threads : int, optional
        Threads (default: numba's thread count).
    progress : callable, optional
        ``progress(done, runs)``.

    Returns
    -------
    BoundResult
        The bound and the estimator's error on the same runs.
    """
    runs = check_count(runs, "runs")
    if threads is not None:
        threads = check_count(threads, "threads")
    seed = check_seed(seed)
    config = config or DriveConfig()
    loop = prepare_loop(scenario, estimator, controller, None, config, controller_options, estimator_options)
    n_steps = loop_steps(loop, horizon_s)
    co = coeffs(config)
    Q, R = config.noise.Q_array, config.noise.R_array
    W = information_weight(Q)
    run_one = kernels(loop.spec).run_one
    if run_one not in _ACCUMULATORS:
        _ACCUMULATORS[run_one] = _accumulator(run_one)
    accumulate = _ACCUMULATORS[run_one]
    args = loop.args(n_steps, seed)
    groups = [_Moments.empty(n_steps) for _ in range(GROUPS)]
    counts = [np.zeros(1, dtype=np.int64) for _ in range(GROUPS)]
    B0 = initial_bound(loop.scenario.P0, R)
    kp = _kalman_params(Q, R)
    met = np.full((runs, len(METRICS)), np.nan)
    run_ids = np.arange(runs, dtype=np.int64)

    def work(g: int, lo: int, hi: int) -> None:
        ids = run_ids[lo + g : hi : GROUPS]
        if ids.size:
            m = np.empty((ids.size, len(METRICS)))
            gm = groups[g]
            accumulate(args, ids, loop.cw_size, co, kp, B0, m, counts[g], gm.mean, gm.m2, gm.se, gm.ric)
            met[lo + g : hi : GROUPS] = m

    with ThreadPoolExecutor(max_workers=min(threads or default_threads(), GROUPS)) as pool:
        for lo in range(0, runs, _CHUNK):
            hi = min(lo + _CHUNK, runs)
            for f in [pool.submit(work, g, lo, hi) for g in range(GROUPS)]:
                f.result()
            if progress is not None:
                progress(hi, runs)
    for g in range(GROUPS):
        groups[g].n = int(counts[g][0])

    def bound_of(m: _Moments) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        A_bar, A_cov = m.bound_inputs(co)
        return crb_recursion(A_bar, spread_information(A_cov, W), Q, R, B0), m.se / m.n, m.ric / m.n

    total = _combine(groups)
    if total.n == 0:
        raise ValueError(f"all {runs} runs diverged; no trajectory to take the bound's expectations over")
    A_bar, A_cov = total.bound_inputs(co)
    V = spread_information(A_cov, W)
    B, mse, riccati = crb_recursion(A_bar, V, Q, R, B0), total.se / total.n, total.ric / total.n
    figures = _figures(B, mse, riccati, loop.dt)
    filled = [g for g in range(GROUPS) if groups[g].n > 0]
    se: dict[str, float] = {}
    if len(filled) >= 2:  # jackknife: leave one group out
        reps = [_figures(*bound_of(_combine(groups, skip=g)), loop.dt) for g in filled]
        k = len(filled)
        for name in figures:
            v = np.array([r[name] for r in reps])
            se[name] = float(np.sqrt((k - 1) / k * np.sum((v - v.mean()) ** 2)))
    sc = loop.scenario
    return BoundResult(
        scenario=sc.name,
        controller=loop.spec.controller.name,
        estimator=loop.spec.estimator.name,
        runs=runs,
        seed=seed,
        horizon_s=n_steps * loop.dt,
        dt=loop.dt,
        model_is_truth=sc.truth.ideal and sc.load.is_constant and sc.load.points[0][1] == 0.0 and config.T_L == 0.0,
        B=B,
        mse=mse,
        riccati=riccati,
        A_bar=A_bar,
        A_cov=A_cov,
        V=V,
        B0=B0,
        used=total.n,
        per_run=per_run_rows(met, run_ids, 1e-4),
        figures=figures,
        figures_se=se,
    )
