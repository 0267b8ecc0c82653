"""One closed-loop step of one run, in pieces, each defined once: every loop is made of these.

The per-run loop (:mod:`pmsm.loop.engine`), the block loop (:mod:`pmsm.loop.blocks`, which calls them lane by lane
over a block's runs) and the environments (:mod:`pmsm.gym`) compose the same scalar pieces (:class:`LoopParts`), so each
run does the same arithmetic in the same order whichever loop runs it. A step from sample ``t`` to ``t + 1``::

    command(ap, u, y, ue)              # the drive: u_t within the voltage limit, dead-time compensated
    count_input(acc, u0, u1) -> acc    # J_u
    actuate(tp, TS, u, x, ua)          # the truth's actuator stages: the voltage reaching the motor
    plant step                         # x_{t+1} (a plug-in)
    take(tp, TS, x, x_next, z, y)      # x_{t+1} (theta wrapped) and the truth's sensor stages: y_{t+1}
    estimator step                     # x(t+1|t+1) (a plug-in)
    diverging(X, XH, PH, U, b)         # stop where a value turned non-finite
    accumulate(acc, ..., b) -> acc     # the metrics of step t + 1
    finish(acc, out, ...)              # the run's METRICS row

The truth's stages (:class:`pmsm.plugins.contracts.Stage`) are composed into one chain per kind (:func:`chain`), in the
order of :data:`pmsm.plugins.registry.STAGES`, each stage getting its own parameters (``tp.actuator[k]``,
``tp.sensor[k]``) and its slice of the runs' stage state ``TS`` (one column per run; one run alone is lane 0).
"""

from __future__ import annotations

import math
from functools import cache
from typing import NamedTuple

from pmsm.model.transforms import wrap_angle
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.numerics.linalg import chol_solve_quad
from pmsm.numerics.rng import normals
from pmsm.plugins.contracts import Estimator, Plant, Stage
from pmsm.truth.inverter import compensate, limit

__all__ = [
    "ACC",
    "ACC_ZERO",
    "J_U",
    "LOCK_ANGLE",
    "LOCK_MIN_S",
    "LOCK_START_S",
    "METRICS",
    "LoopParts",
    "TruthParams",
    "block_chain",
    "chain",
    "count_input",
    "diverging",
    "drive",
    "finish",
    "input_energy",
    "loop_parts",
    "stage_key",
    "state_size",
]

#: Columns of the per-run metrics array (new columns are appended, so stored per-run rows keep their meaning).
METRICS = (
    "speed_loss",  # J_omega = sum_{t=1..N} (omega_t - omega_bar_t)^2
    "input_energy",  # J_u = sum_{t=0..N-1} |u_t|^2
    "rmse_omega",  # over t = 1..N, estimate x(t|t) against the truth
    "rmse_theta",  # wrapped
    "nees_mean",  # mean over t = 1..N of e' P^-1 e over the estimated states (NaN without a covariance)
    "nis_mean",
    "omega_tail_mean",  # mean true omega over the last quarter of the horizon
    "wrong_direction",  # 1.0 if omega_tail_mean has the opposite sign to the mean request there
    "diverged",  # 1.0 if a non-finite value appeared
    "steps",  # steps completed
    "lost_lock",  # 1.0 if |wrapped theta error| > pi/2 for >= 50 ms after the first 0.25 s
    "lost_lock_s",  # time [s] spent in such episodes (after 0.25 s)
)

LOCK_ANGLE = 0.5 * math.pi  # docs/metrics.md: lost lock is an angle error above pi/2 ...
LOCK_MIN_S = 0.05  # ... held for 50 ms or more ...
LOCK_START_S = 0.25  # ... after the first 0.25 s

#: A run's metric accumulators, summed over steps ``t = 1..N`` (``J_u`` over ``t = 0..N-1``), all float64 (the
#: counts are exact): a tuple in registers in the per-run loop, a column of a (len(ACC), B) array in a block.
ACC = ("J_w", "J_u", "se_w", "se_th", "s_nees", "n_nees", "s_nis", "tail", "ref_tail", "lock_run", "lock_steps")

#: The row of ``J_u`` in a block's accumulators.
J_U = ACC.index("J_u")

#: The accumulators of a run that has not started.
ACC_ZERO = (0.0,) * len(ACC)


class TruthParams(NamedTuple):
    """The parameters of a loop's truth stages, one entry per stage of its chains (:class:`LoopParts`).

    Attributes
    ----------
    actuator : tuple
        Each actuator stage's parameter record, in chain order (``tp.actuator[k]`` for stage ``k``).
    sensor : tuple
        Each sensor stage's parameter record, in chain order.
    """

    actuator: tuple
    sensor: tuple


# --- the truth's stages, chained ---------------------------------------------------------------------------------


@inline_kernel
def _no_stage(p, TS, b: int, a0: float, a1: float, b0: float, b1: float):
    return a0, a1


def _link(prev, step, k: int, lo: int, hi: int):
    if hi == lo:  # a stage without state reads none: it gets the runs' whole state, no view made per run and step

        @inline_kernel
        def stateless(tp, TS, b, a0, a1, b0, b1):
            a0, a1 = prev(tp, TS, b, a0, a1, b0, b1)
            return step(tp[k], TS, a0, a1, b0, b1)

        return stateless

    @inline_kernel
    def link(tp, TS, b, a0, a1, b0, b1):
        a0, a1 = prev(tp, TS, b, a0, a1, b0, b1)
        return step(tp[k], TS[lo:hi, b], a0, a1, b0, b1)

    return link


@cache
def _chain(steps: tuple, sizes: tuple, first: int):
    f, lo = _no_stage, first
    for k, (step, size) in enumerate(zip(steps, sizes, strict=True)):
        f = _link(f, step, k, lo, lo + size)
        lo += size
    return f


def chain(stages: tuple[Stage, ...], first: int = 0):
    """The stages' single forms one after the other on lane ``b``: ``f(params, TS, b, a0, a1, b0, b1) -> (a0, a1)``,
    where ``params[k]`` is stage ``k``'s parameters and its state is ``TS[first + ..., b]`` (the stages' slices in
    order; one run's state is lane 0 of a column). The lane is an index, not a view, so that a truth without
    stages costs a block nothing per run.

    Parameters
    ----------
    stages : tuple of Stage
        The stages of one kind, in the order they act.
    first : int
        Where the chain's state begins in the runs' stage state ``TS`` (the sensor chain follows the actuator's).

    Returns
    -------
    callable
        The chain as an inline kernel (cached per process for the same steps and sizes).
    """
    return _chain(tuple(s.step for s in stages), tuple(s.state_size for s in stages), first)


def stage_key(actuator: tuple[Stage, ...], sensor: tuple[Stage, ...]) -> tuple:
    """What distinguishes two truths' compiled chains (part of every compile-cache key).

    Parameters
    ----------
    actuator, sensor : tuple of Stage
        The truth's stages of each kind, in chain order.

    Returns
    -------
    tuple
        Each stage's step and state size, the actuator's and the sensor's separated by ``None``.
    """
    return (*((s.step, s.state_size) for s in actuator), None, *((s.step, s.state_size) for s in sensor))


def state_size(stages: tuple[Stage, ...]) -> int:
    """Per-run state values of ``stages`` together.

    Parameters
    ----------
    stages : tuple of Stage
        The stages of a chain.

    Returns
    -------
    int
        The sum of their ``state_size`` (0 for no stage).
    """
    return sum(s.state_size for s in stages)


@cache
def _block_chain(f):
    @kernel
    def block(params, TS, A, B_):
        for b in range(A.shape[1]):
            A[0, b], A[1, b] = f(params, TS, b, A[0, b], A[1, b], B_[0, b], B_[1, b])

    return block


def block_chain(stages: tuple[Stage, ...]):
    """The block form of :func:`chain` (a stage's block form is its single form lane by lane):
    ``block(params, TS, A, B)`` with ``TS`` (state size, B), ``A`` (2, B) transformed in place, ``B`` (2, B).

    Parameters
    ----------
    stages : tuple of Stage
        The stages of one kind, in the order they act.

    Returns
    -------
    callable
        The block kernel (cached per process for the same chain).
    """
    return _block_chain(chain(stages))


# --- the pieces shared by every path ---------------------------------------------------------------------------


@inline_kernel
def drive(ap, u_alpha: float, u_beta: float, y_alpha: float, y_beta: float):
    """The drive on scalars: the command within the voltage limit, dead-time compensated with the reading ``y``.
    Returns the command sent and the voltage the estimator is told reaches the motor
    (:func:`pmsm.truth.inverter.compensate`).

    Parameters
    ----------
    ap : ActuatorParams
        The drive's limit and compensation (:class:`pmsm.truth.inverter.ActuatorParams`).
    u_alpha, u_beta : float
        The controller's command [V].
    y_alpha, y_beta : float
        The current reading that decides the compensation's sign [A].

    Returns
    -------
    u_alpha, u_beta : float
        The command sent, within the limit [V].
    ue_alpha, ue_beta : float
        The voltage the estimator is told reaches the motor [V].
    """
    u_alpha, u_beta = limit(ap.co, u_alpha, u_beta)
    return compensate(ap, u_alpha, u_beta, y_alpha, y_beta)


@inline_kernel
def command(ap, u, y, ue) -> None:
    """:func:`drive` on one run's arrays: ``u`` (2,) in place, ``ue`` written."""
    u[0], u[1], ue[0], ue[1] = drive(ap, u[0], u[1], y[0], y[1])


@inline_kernel
def diverging(X, XH, PH, U, b: int) -> bool:
    """Whether lane ``b``'s truth ``X``, belief ``XH, PH`` or input ``U`` holds a non-finite value (a run stops).

    One sum is tested rather than each value: a NaN or an infinity anywhere makes it non-finite. The arrays are
    a block's (:mod:`pmsm.loop.blocks`), every signal ``[component, run]``; one run's are their reshaped lane 0.

    Parameters
    ----------
    X : ndarray
        The true states (4, lanes).
    XH : ndarray
        The estimates (4, lanes).
    PH : ndarray
        The estimates' covariances (4, 4, lanes); the diagonal and the last column are tested.
    U : ndarray
        The inputs (2, lanes) [V].
    b : int
        The lane.

    Returns
    -------
    bool
        True where a value is non-finite.
    """
    chk = X[0, b] + X[1, b] + X[2, b] + X[3, b] + XH[0, b] + XH[1, b] + XH[2, b] + XH[3, b]
    for i in range(4):
        chk += PH[i, i, b] + PH[i, 3, b]
    return not math.isfinite(chk + U[0, b] + U[1, b])


@inline_kernel
def input_energy(u_alpha: float, u_beta: float) -> float:
    """The input's term of ``J_u``: ``|u_t|^2``.

    Parameters
    ----------
    u_alpha, u_beta : float
        The input ``u_t`` [V].

    Returns
    -------
    float
        ``u_alpha**2 + u_beta**2`` [V^2].
    """
    return u_alpha * u_alpha + u_beta * u_beta


@inline_kernel
def count_input(acc, u_alpha: float, u_beta: float):
    """``acc`` with the input ``u_t`` counted in ``J_u`` (a block adds :func:`input_energy` to its row
    :data:`J_U` in place: loading and storing every accumulator of every run would cost it more than the sum).

    Parameters
    ----------
    acc : tuple of float
        The run's accumulators (:data:`ACC`).
    u_alpha, u_beta : float
        The input ``u_t`` [V].

    Returns
    -------
    tuple of float
        ``acc`` with :func:`input_energy` added to ``J_u`` [V^2].
    """
    J_w, J_u, se_w, se_th, s_nees, n_nees, s_nis, tail, ref_tail, lock_run, lock_steps = acc
    J_u += input_energy(u_alpha, u_beta)
    return J_w, J_u, se_w, se_th, s_nees, n_nees, s_nis, tail, ref_tail, lock_run, lock_steps


@inline_kernel
def finish(acc, out, t, diverged, tail_start, lock_min, dt) -> None:
    """The :data:`METRICS` row ``out`` of a run that stopped after ``t`` steps (``diverged``: at step ``t``).

    Parameters
    ----------
    acc : tuple of float
        The run's accumulators (:data:`ACC`).
    out : ndarray
        The run's metrics row (len(METRICS),), written.
    t : int
        Steps completed.
    diverged : bool
        Whether step ``t`` turned a value non-finite (its sums are then left out).
    tail_start : int
        The first step of the horizon's last quarter.
    lock_min : int
        Steps an angle error above :data:`LOCK_ANGLE` must last to count as lost lock.
    dt : float
        Sampling period [s].
    """
    lock_run, lock_steps = acc[9], acc[10]
    if lock_run >= lock_min:
        lock_steps += lock_run
    n_ok = t - 1 if diverged else t  # the sums hold steps 1..n_ok
    n = max(n_ok, 1)
    tail_n = max(n_ok - tail_start + 1, 1) if n_ok >= tail_start else 1
    out[0] = acc[0]
    out[1] = acc[1]
    out[2] = math.sqrt(acc[2] / n)
    out[3] = math.sqrt(acc[3] / n)
    out[4] = acc[4] / acc[5] if acc[5] > 0 else math.nan
    out[5] = acc[6] / n
    out[6] = acc[7] / tail_n
    out[7] = 1.0 if (not diverged and out[6] * acc[8] < 0.0) else 0.0
    out[8] = 1.0 if diverged else 0.0
    out[9] = t
    out[10] = 1.0 if lock_steps > 0 else 0.0
    out[11] = lock_steps * dt


class LoopParts(NamedTuple):
    """The compiled pieces of one closed loop's step on one run (module docstring), for one plant, estimator and
    truth; every argument is one run's (a 1-D array, or a view of a block's column), but for the stage state ``TS``
    and the metrics' arrays, indexed by lane (one run alone is lane 0 of arrays of one column).

    ``draw(tp, TS, b, x0, F0, st, z, x, y)``: the true ``x_0 ~ N(x0, F0 F0')`` (theta wrapped), lane ``b``'s
    stage state zeroed and ``y_0``, from the plant stream ``st``. ``start(tp, ep, x0, P0, F0, st, est_st, z, x, y,
    TS, xh, Ph) -> ws``: ``draw``, then the estimator's ``x(0|0)`` and work. ``advance(pp, tp, ap, ep, ws, st, z,
    x, x_next, y, u, ue, ua, TS, xh, Ph, T_L) -> NIS``: the step from the commanded ``u_t`` to the update with
    ``y_{t+1}``.
    ``accumulate(acc, X, XH, PH, E, L, wv, nis, omega_bar, t, tail_start, lock_start, lock_min, b) -> acc``:
    step ``t``'s metrics of lane ``b`` (``E`` the lanes' error scratch, ``L``, ``wv`` scratch; one run passes
    its arrays reshaped to lane 0).

    Attributes
    ----------
    draw : callable
        The initial truth, stage state and reading (above).
    start : callable
        ``draw`` and the estimator's initialisation (above).
    act : callable
        The actuator chain on scalars (:func:`chain`).
    sen : callable
        The sensor chain on scalars, its state after the actuator's.
    command : callable
        :func:`drive` on one run's arrays.
    actuate : callable
        ``act`` on one run's arrays: ``ua`` from ``u`` and the true current.
    take : callable
        The plant's next state into ``x`` (theta wrapped) and the reading ``y_{t+1}``.
    advance : callable
        One step (above).
    diverging : callable
        :func:`diverging`.
    count_input : callable
        :func:`count_input`.
    accumulate : callable
        Step ``t``'s metrics (above).
    finish : callable
        :func:`finish`.
    n_noise : int
        Normals drawn per step (at least 6: the plant's and the sensor's).
    n_state : int
        The truth stages' per-run state values.
    """

    draw: object
    start: object
    act: object  # the actuator chain (pmsm.loop.step.chain): (tp.actuator, TS, b, u0, u1, i0, i1) -> (u0, u1)
    sen: object  # the sensor chain on scalars: (tp.sensor, TS, b, i0, i1, z0, z1) -> (y0, y1)
    command: object
    actuate: object
    take: object
    advance: object
    diverging: object
    count_input: object
    accumulate: object
    finish: object
    n_noise: int  # normals drawn per step (at least 6: z[:4] the plant's, z[4:6] the sensor's)
    n_state: int  # the truth stages' per-run state values


def loop_parts(plant: Plant, estimator: Estimator, actuator: tuple, sensor: tuple) -> LoopParts:
    """Compile (cached per process) the pieces of a closed loop's step for one plant, estimator and truth.

    Parameters
    ----------
    plant, estimator
        The plug-ins.
    actuator, sensor
        The truth's :class:`pmsm.plugins.contracts.Stage` records of each kind, in chain order.

    Returns
    -------
    LoopParts
        The compiled pieces (inline kernels).
    """
    key = (plant.step, plant.n_noise, estimator.init, estimator.step, estimator.nees_start, estimator.covariance)
    key += stage_key(actuator, sensor)
    if key not in _PARTS:
        _PARTS[key] = _compile_parts(plant, estimator, actuator, sensor)
    return _PARTS[key]


_PARTS: dict[tuple, LoopParts] = {}


def _compile_parts(plant: Plant, estimator: Estimator, actuator: tuple, sensor: tuple) -> LoopParts:
    plant_step = plant.step
    est_init = estimator.init
    est_step = estimator.step
    nees_start = estimator.nees_start
    has_cov = estimator.covariance
    act = chain(actuator)
    sen = chain(sensor, state_size(actuator))

    @inline_kernel
    def draw(tp, TS, b, x0, F0, st, z, x, y):
        normals(st, z[:6])
        for i in range(4):
            x[i] = x0[i] + F0[i, 0] * z[0] + F0[i, 1] * z[1] + F0[i, 2] * z[2] + F0[i, 3] * z[3]
        x[3] = wrap_angle(x[3])
        for i in range(TS.shape[0]):
            TS[i, b] = 0.0
        y[0], y[1] = sen(tp.sensor, TS, b, x[0], x[1], z[4], z[5])

    @inline_kernel
    def start(tp, ep, x0, P0, F0, st, est_st, z, x, y, TS, xh, Ph):
        draw(tp, TS, 0, x0, F0, st, z, x, y)
        return est_init(ep, x0, P0, y, xh, Ph, est_st)

    @inline_kernel
    def actuate(tp, TS, u, x, ua):
        ua[0], ua[1] = act(tp.actuator, TS, 0, u[0], u[1], x[0], x[1])

    @inline_kernel
    def take(tp, TS, x, x_next, z, y):
        for i in range(3):
            x[i] = x_next[i]
        x[3] = wrap_angle(x_next[3])
        y[0], y[1] = sen(tp.sensor, TS, 0, x[0], x[1], z[4], z[5])

    @inline_kernel
    def advance(pp, tp, ap, ep, ws, st, z, x, x_next, y, u, ue, ua, TS, xh, Ph, T_L):
        normals(st, z)
        actuate(tp, TS, u, x, ua)
        plant_step(pp, x, ua, T_L, z, x_next)
        take(tp, TS, x, x_next, z, y)
        return est_step(ep, xh, Ph, ws, ue, y)

    @inline_kernel
    def accumulate(acc, X, XH, PH, E, L, wv, nis, omega_bar, t, tail_start, lock_start, lock_min, b):
        J_w, J_u, se_w, se_th, s_nees, n_nees, s_nis, tail, ref_tail, lock_run, lock_steps = acc
        dw = X[2, b] - omega_bar
        J_w += dw * dw
        for i in range(4):
            E[i, b] = XH[i, b] - X[i, b]
        e_th = wrap_angle(E[3, b])
        E[3, b] = e_th
        se_w += E[2, b] * E[2, b]
        se_th += e_th * e_th
        if has_cov:
            q = chol_solve_quad(PH, E, b, nees_start, L, wv)
            if math.isfinite(q):
                s_nees += q
                n_nees += 1.0
        s_nis += nis
        if t >= tail_start:
            tail += X[2, b]
            ref_tail += omega_bar
        if t > lock_start and abs(e_th) > LOCK_ANGLE:
            lock_run += 1.0
        else:
            if lock_run >= lock_min:
                lock_steps += lock_run
            lock_run = 0.0
        return J_w, J_u, se_w, se_th, s_nees, n_nees, s_nis, tail, ref_tail, lock_run, lock_steps

    n_state = state_size(actuator) + state_size(sensor)
    return LoopParts(draw, start, act, sen, command, actuate, take, advance, diverging, count_input, accumulate, finish,
                     max(plant.n_noise, 6), n_state)  # fmt: skip


@inline_kernel
def load_acc(A, b: int):
    """Column ``b`` of a block's accumulators ``A`` (len(ACC), B) as the per-run tuple."""
    return (A[0, b], A[1, b], A[2, b], A[3, b], A[4, b], A[5, b], A[6, b], A[7, b], A[8, b], A[9, b],
            A[10, b])  # fmt: skip


@inline_kernel
def store_acc(A, b: int, acc) -> None:
    """The per-run tuple ``acc`` into column ``b`` of ``A``."""
    for k in range(len(acc)):
        A[k, b] = acc[k]
