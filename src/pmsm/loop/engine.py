"""The closed-loop Monte Carlo engine: plant -> sensor -> estimator -> controller -> inverter, compiled and batched.

Time convention (docs/model.md, 'Time convention'): at sample ``t`` the controller sees the belief ``x(t|t)`` and the
request profile, and outputs ``u_t`` (the engine then applies the voltage limit); the inverter delivers it to the
motor (delayed by a sample and with the dead-time error where the scenario's truth says so); the plant
moves to ``x_{t+1}`` under the load ``T_L,t``; the sensor gives ``y_{t+1}``; the estimator predicts with
``u_t`` and updates with ``y_{t+1}``. The prior is ``x(0|0)``; a first sample ``y_0`` is also taken, for
estimators that use the currents as inputs.

The request ``ref[t] = omega_bar_t`` (``t = 0..N``) and the load ``load[t] = T_L,t`` (``t = 0..N-1``) are
arrays sampled from the scenario's profiles, shared by all runs.

For each combination of plug-ins (:mod:`pmsm.plugins.contracts`), :func:`kernels` compiles one single-run loop,
closing over the plug-ins' functions, and a batch kernel over a slice of Monte Carlo runs that releases
the GIL, so :func:`run_parallel` spreads slices over threads. (numba's ``prange`` cannot take the
plug-ins' ``NamedTuple`` parameters, hence threads.) Run ``i`` draws all its randomness from its own
streams keyed by ``(seed, i)`` (:mod:`pmsm.numerics.rng`), so results do not depend on batch size, chunking or
threads. No trajectory is kept in a batch: each run accumulates its metrics (:data:`METRICS`) as it
goes. A run whose truth, belief or covariance becomes non-finite stops there and is flagged ``diverged``.

The single-run loop is made of the step's pieces (:func:`loop_parts`: the start of a run, the advance from
``u_t`` to the update with ``y_{t+1}``, the metrics of a step and of the run), compiled per plant, estimator
and sensor; a loop stepped from outside, one sample per call (:mod:`pmsm.gym`), is made of the same pieces.
"""

from __future__ import annotations

import itertools
import math
from concurrent.futures import ThreadPoolExecutor
from functools import cache
from typing import NamedTuple

import numba
import numpy as np

from pmsm.model.transforms import wrap_angle
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.numerics.linalg import chol_solve_quad
from pmsm.numerics.rng import ESTIMATOR, PLANT, new_stream, normals
from pmsm.plugins.contracts import AUX, Controller, Estimator, Plant
from pmsm.truth.inverter import compensate, dead_time_error, saturate
from pmsm.truth.sensor import measure, measure_ideal

__all__ = [
    "ACC",
    "ACC_ZERO",
    "BLOCK",
    "LOCK_ANGLE",
    "LOCK_MIN_S",
    "LOCK_START_S",
    "METRICS",
    "TRAJECTORY",
    "Kernels",
    "LoopParts",
    "LoopSpec",
    "diverging",
    "kernels",
    "loop_parts",
    "offline_kernel",
    "run_parallel",
]

#: Columns of the per-run metrics array filled by the batch kernel (new columns are appended, so stored
#: per-run rows keep their meaning).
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

#: Columns of a recorded trajectory (row t: truth x_t, belief x(t|t), input u_t, NIS of the update at t,
#: measured currents y_t, the request omega_bar_t and the plant's load T_L,t, and the estimator's AUX).
TRAJECTORY = (
    "t", "i_alpha", "i_beta", "omega", "theta",
    "i_alpha_hat", "i_beta_hat", "omega_hat", "theta_hat",
    "var_i_alpha", "var_i_beta", "var_omega", "var_theta", "cov_omega_theta",
    "u_alpha", "u_beta", "nis", "y_alpha", "y_beta",
    "omega_bar", "T_L", *AUX,
)  # fmt: skip


class LoopSpec(NamedTuple):
    """What a closed loop is made of."""

    plant: Plant
    estimator: Estimator
    controller: Controller
    ideal_sensor: bool = True  # compile model (4)'s sensor, without the gain, offset and quantization


class Kernels(NamedTuple):
    run_one: object  # (pp, sp, ap, ep, cp, x0, P0, F0, ref, load, n_steps, seed, run, cw, out_metrics, traj, record)
    run_batch: object  # (pp, sp, ap, ep, cp, x0, P0, F0, ref, load, n_steps, seed, runs, cw_size, out_metrics)
    # the block kernel (pmsm.loop.blocks), compiled when first used:
    blocks: object = None  # () -> run_blocks(pp, sp, ap, ep, cp, x0, P0, F0, ref, load, n_steps, seed, runs, cw_size,
    #                                        block, out)
    prefer_blocks: bool = False  # whether run_parallel runs in blocks by default (pmsm.loop.blocks.use_blocks)


def kernels(spec: LoopSpec) -> Kernels:
    """Compile the single-run and batch kernels of one plug-in combination (cached per process).

    The cache is keyed on the plug-ins' compiled functions only, so variants that differ in their
    parameters (options, names) share one compilation.
    """
    p, e, c, ideal = spec
    key = (p.step, p.n_noise, e.init, e.step, e.aux, e.nees_start, e.covariance, c.init, c.step, ideal)
    key += (p.block_step, p.block_init, e.block_init, e.block_step, c.block_init, c.block_step)
    if key not in _KERNELS:
        _KERNELS[key] = _compile(spec)
    return _KERNELS[key]


_KERNELS: dict[tuple, Kernels] = {}


#: A run's metric accumulators (:class:`LoopParts`), summed over steps ``t = 1..N`` (``J_u`` over ``t = 0..N-1``),
#: all float64 (the counts are exact): a loop stepped from outside (:mod:`pmsm.gym`) keeps them between calls.
ACC = ("J_w", "J_u", "se_w", "se_th", "s_nees", "n_nees", "s_nis", "tail", "ref_tail", "lock_run", "lock_steps")


class LoopParts(NamedTuple):
    """The compiled pieces of one closed loop's step, shared by :func:`kernels`' ``run_one`` and by loops
    stepped from outside (:mod:`pmsm.gym`), so both do the same arithmetic in the same order.

    ``start(sp, ep, x0, P0, F0, st, est_st, z, x, y, xh, Ph) -> ws``: the true ``x_0 ~ N(x0, F0 F0')`` (theta
    wrapped) and ``y_0`` from the plant stream ``st``, then the estimator's ``x(0|0)`` and work ``ws``.
    ``advance(pp, sp, ap, ep, ws, st, z, x, x_next, y, u, ue, ua, u_prev, xh, Ph, T_L) -> NIS``: the command
    ``u_t`` (limited and compensated, :func:`pmsm.truth.inverter.compensate`) delivered by the inverter (delay, dead
    time), the plant to ``x_{t+1}``, the sensor's ``y_{t+1}``, the estimator's update with ``ue``, the voltage
    the drive believes reached the motor. The metrics accumulate in a tuple of :data:`ACC` (kept in registers;
    :data:`ACC_ZERO` at the start): ``count_input(acc, u) -> acc`` counts ``u_t`` in ``J_u``, ``accumulate(acc, x,
    xh, Ph, err, L, wv, nis, omega_bar, t, tail_start, lock_start, lock_min) -> acc`` step ``t``'s metrics, and
    ``finish(acc, out, t, diverged, tail_start, lock_min, dt)`` writes the :data:`METRICS` row.
    """

    start: object
    advance: object
    count_input: object
    accumulate: object
    finish: object
    n_noise: int  # normals drawn per step (at least 6)


def loop_parts(plant: Plant, estimator: Estimator, ideal_sensor: bool) -> LoopParts:
    """Compile (cached per process) the pieces of a closed loop's step for one plant, estimator and sensor."""
    key = (plant.step, plant.n_noise, estimator.init, estimator.step, estimator.nees_start, estimator.covariance)
    key += (ideal_sensor,)
    if key not in _PARTS:
        _PARTS[key] = _compile_parts(plant, estimator, ideal_sensor)
    return _PARTS[key]


_PARTS: dict[tuple, LoopParts] = {}


def _compile_parts(plant: Plant, estimator: Estimator, ideal_sensor: bool) -> LoopParts:
    plant_step = plant.step
    est_init = estimator.init
    est_step = estimator.step
    nees_start = estimator.nees_start
    has_cov = estimator.covariance
    sense = measure_ideal if ideal_sensor else measure

    @inline_kernel
    def start(sp, ep, x0, P0, F0, st, est_st, z, x, y, xh, Ph):
        normals(st, z[:6])
        for i in range(4):
            x[i] = x0[i] + F0[i, 0] * z[0] + F0[i, 1] * z[1] + F0[i, 2] * z[2] + F0[i, 3] * z[3]
        x[3] = wrap_angle(x[3])
        sense(sp, x, z[4:6], y)
        return est_init(ep, x0, P0, y, xh, Ph, est_st)

    @inline_kernel
    def advance(pp, sp, ap, ep, ws, st, z, x, x_next, y, u, ue, ua, u_prev, xh, Ph, T_L):
        normals(st, z)
        if ap.delay > 0:
            ua[0] = u_prev[0]
            ua[1] = u_prev[1]
            u_prev[0] = u[0]
            u_prev[1] = u[1]
        else:
            ua[0] = u[0]
            ua[1] = u[1]
        if ap.U_dt > 0.0:
            e0, e1 = dead_time_error(ap.U_dt, x[0], x[1])
            ua[0] += e0
            ua[1] += e1
        plant_step(pp, x, ua, T_L, z, x_next)
        for i in range(3):
            x[i] = x_next[i]
        x[3] = wrap_angle(x_next[3])
        sense(sp, x, z[4:6], y)
        return est_step(ep, xh, Ph, ws, ue, y)

    @inline_kernel
    def accumulate(acc, x, xh, Ph, err, L, wv, nis, omega_bar, t, tail_start, lock_start, lock_min):
        J_w, J_u, se_w, se_th, s_nees, n_nees, s_nis, tail, ref_tail, lock_run, lock_steps = acc
        dw = x[2] - omega_bar
        J_w += dw * dw
        for i in range(4):
            err[i] = xh[i] - x[i]
        err[3] = wrap_angle(err[3])
        se_w += err[2] * err[2]
        se_th += err[3] * err[3]
        if has_cov:
            q = chol_solve_quad(Ph, err, nees_start, L, wv)
            if math.isfinite(q):
                s_nees += q
                n_nees += 1.0
        s_nis += nis
        if t >= tail_start:
            tail += x[2]
            ref_tail += omega_bar
        if t > lock_start and abs(err[3]) > LOCK_ANGLE:
            lock_run += 1.0
        else:
            if lock_run >= lock_min:
                lock_steps += lock_run
            lock_run = 0.0
        return J_w, J_u, se_w, se_th, s_nees, n_nees, s_nis, tail, ref_tail, lock_run, lock_steps

    return LoopParts(start, advance, count_input, accumulate, _finish, max(plant.n_noise, 6))


@inline_kernel
def diverging(x, xh, Ph, u) -> bool:
    """Whether the truth ``x``, the belief ``xh, Ph`` or the input ``u`` holds a non-finite value (a run stops)."""
    chk = x[0] + x[1] + x[2] + x[3] + xh[0] + xh[1] + xh[2] + xh[3]
    for i in range(4):
        chk += Ph[i, i] + Ph[i, 3]
    return not math.isfinite(chk + u[0] + u[1])


#: The accumulators (:data:`ACC`) of a run that has not started.
ACC_ZERO = (0.0,) * len(ACC)


@inline_kernel
def count_input(acc, u):
    """``acc`` with the input ``u_t`` counted in ``J_u``."""
    J_w, J_u, se_w, se_th, s_nees, n_nees, s_nis, tail, ref_tail, lock_run, lock_steps = acc
    J_u += u[0] * u[0] + u[1] * u[1]
    return J_w, J_u, se_w, se_th, s_nees, n_nees, s_nis, tail, ref_tail, lock_run, lock_steps


@inline_kernel
def _finish(acc, out, t, diverged, tail_start, lock_min, dt) -> None:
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


def _compile(spec: LoopSpec) -> Kernels:
    parts = loop_parts(spec.plant, spec.estimator, spec.ideal_sensor)
    start, advance, count_input, accumulate, finish, n_z = parts
    est_aux = spec.estimator.aux
    ctrl_init = spec.controller.init
    ctrl_step = spec.controller.step
    n_aux = len(AUX)

    @kernel
    def run_one(pp, sp, ap, ep, cp, x0, P0, F0, ref, load, n_steps, seed, run, cw, out, traj, record):
        st = new_stream(seed, run, PLANT)
        z = np.empty(n_z)
        x = np.empty(4)
        x_next = np.empty(4)
        y = np.empty(2)
        u = np.zeros(2)
        ue = np.zeros(2)  # the voltage the estimator is told reaches the motor (pmsm.truth.inverter.compensate)
        ua = np.zeros(2)  # the voltage reaching the motor
        u_prev = np.zeros(2)  # the previous command (computation delay)
        xh = np.empty(4)
        Ph = np.empty((4, 4))
        err = np.empty(4)
        L = np.empty((4, 4))
        wv = np.empty(4)
        aux = np.full(n_aux, np.nan)
        acc = ACC_ZERO
        co = ap.co
        ew = start(sp, ep, x0, P0, F0, st, new_stream(seed, run, ESTIMATOR), z, x, y, xh, Ph)
        ctrl_init(cp, cw)
        tail_start = n_steps - n_steps // 4
        lock_start = round(LOCK_START_S / co.dt)
        lock_min = round(LOCK_MIN_S / co.dt)
        nis = math.nan
        diverged = False
        t = 0
        while t < n_steps:
            ctrl_step(cp, cw, xh, Ph, x, ref, t, u)
            saturate(co, u)
            u[0], u[1], ue[0], ue[1] = compensate(ap, u[0], u[1], y[0], y[1])
            if record:
                est_aux(ep, ew, aux)
                _record_row(traj, t, co.dt, x, xh, Ph, u, nis, y, ref[t], load[t], aux)
            acc = count_input(acc, u)
            nis = advance(pp, sp, ap, ep, ew, st, z, x, x_next, y, u, ue, ua, u_prev, xh, Ph, load[t])
            t += 1
            if diverging(x, xh, Ph, u):
                diverged = True
                break
            acc = accumulate(acc, x, xh, Ph, err, L, wv, nis, ref[t], t, tail_start, lock_start, lock_min)
        if record:
            u[:] = math.nan
            est_aux(ep, ew, aux)
            _record_row(traj, t, co.dt, x, xh, Ph, u, nis, y, ref[t], math.nan, aux)
        finish(acc, out, t, diverged, tail_start, lock_min, co.dt)

    @kernel(nogil=True)
    def run_batch(pp, sp, ap, ep, cp, x0, P0, F0, ref, load, n_steps, seed, runs, cw_size, out):
        no_traj = np.empty((0, len(TRAJECTORY)))
        for k in range(runs.shape[0]):
            cw = np.zeros(cw_size)
            run_one(pp, sp, ap, ep, cp, x0, P0, F0, ref, load, n_steps, seed, runs[k], cw, out[k], no_traj, False)

    from pmsm.loop.blocks import compile_blocks, use_blocks  # pmsm.loop.blocks imports this module's constants

    return Kernels(run_one, run_batch, cache(lambda: compile_blocks(spec)), use_blocks(spec))


def default_threads() -> int:
    return max(1, int(numba.config.NUMBA_NUM_THREADS))


#: Runs per block of the block kernel (pmsm.loop.blocks): enough independent runs to keep a core busy, few
#: enough that a block's state stays in the L1 cache (benchmarks/closed_loop.py --block-sizes).
BLOCK = 32


def run_parallel(
    k: Kernels,
    args_before_runs: tuple,
    runs: np.ndarray,
    args_after_runs: tuple,
    out: np.ndarray,
    threads: int | None = None,
    block: int | None = None,
) -> None:
    """Run ``runs`` split into contiguous slices, one per thread, each in blocks of ``block`` runs
    (:mod:`pmsm.loop.blocks`), or with ``block=1`` one run after another (``k.run_batch``). ``None``: blocks of
    :data:`BLOCK` where the loop prefers them (``k.prefer_blocks``), else one run after another.

    Each run writes only its own row of ``out``, and its noise depends only on ``(seed, run)``, so neither
    the split nor the block size changes anything in the results.
    """
    n = runs.shape[0]
    threads = min(threads or default_threads(), n)
    if block is None:
        block = BLOCK if k.prefer_blocks else 1
    if block > 1:
        fn, extra = k.blocks(), (*args_after_runs, int(block))
    else:
        fn, extra = k.run_batch, args_after_runs
    if threads <= 1:
        fn(*args_before_runs, runs, *extra, out)
        return
    bounds = np.linspace(0, n, threads + 1).astype(int)
    with ThreadPoolExecutor(max_workers=threads) as pool:
        futures = [
            pool.submit(fn, *args_before_runs, runs[lo:hi], *extra, out[lo:hi])
            for lo, hi in itertools.pairwise(bounds)
            if hi > lo
        ]
        for f in futures:
            f.result()


@inline_kernel
def _record_row(traj, t, dt, x, xh, Ph, u, nis, y, omega_bar, T_L, aux) -> None:
    r = traj[t]
    r[0] = t * dt
    for i in range(4):
        r[1 + i] = x[i]
        r[5 + i] = xh[i]
        r[9 + i] = Ph[i, i]
    r[13] = Ph[2, 3]
    r[14] = u[0]
    r[15] = u[1]
    r[16] = nis
    r[17] = y[0]
    r[18] = y[1]
    r[19] = omega_bar
    r[20] = T_L
    for i in range(aux.shape[0]):
        r[21 + i] = aux[i]


@cache
def offline_kernel(estimator: Estimator):
    """Compile a loop that runs ``estimator`` over recorded ``y`` (N, 2) and ``u`` (N, 2).

    Row ``k`` holds ``y_k`` and the ``u_k`` applied from ``k`` to ``k + 1``. The filter starts at
    ``x(0|0)`` = the prior (``y_0`` goes to ``init`` for estimators that use it) and processes
    ``(u_{k-1}, y_k)`` for ``k >= 1``; an estimator that draws random numbers (particles) uses the stream of
    run 0 of ``seed``. Writes the beliefs ``xh`` (N, 4), ``Ph`` (N, 4, 4), NIS (N,) and AUX (N, len(AUX)).
    """
    est_init = estimator.init
    est_step = estimator.step
    est_aux = estimator.aux

    @kernel
    def run(ep, x0, P0, y, u, seed, xh_out, Ph_out, nis_out, aux_out):
        xh = np.empty(4)
        Ph = np.empty((4, 4))
        ew = est_init(ep, x0, P0, y[0], xh, Ph, new_stream(seed, 0, ESTIMATOR))
        xh_out[0] = xh
        Ph_out[0] = Ph
        nis_out[0] = math.nan
        est_aux(ep, ew, aux_out[0])
        for k in range(1, y.shape[0]):
            nis_out[k] = est_step(ep, xh, Ph, ew, u[k - 1], y[k])
            xh_out[k] = xh
            Ph_out[k] = Ph
            est_aux(ep, ew, aux_out[k])

    return run


@cache
def replay_kernel(controller: Controller):
    """Compile a loop that evaluates ``controller`` on recorded beliefs ``xh`` (N, 4), ``Ph`` (N, 4, 4) and
    the request ``ref`` (at least N values).

    The controller's own state evolves as in the closed loop; the true state it is given is NaN (oracles
    cannot be replayed). Writes ``u`` (N, 2) before the voltage limit. Used to compare the decisions of
    two controllers on the same beliefs (docs/hyperstate.md).
    """
    ctrl_init = controller.init
    ctrl_step = controller.step

    @kernel
    def run(cp, cw, xh, Ph, ref, u_out):
        ctrl_init(cp, cw)
        x = np.full(4, np.nan)
        u = np.zeros(2)
        for k in range(xh.shape[0]):
            ctrl_step(cp, cw, xh[k], Ph[k], x, ref, k, u)
            u_out[k, 0] = u[0]
            u_out[k, 1] = u[1]

    return run
