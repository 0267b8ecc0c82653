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

The single-run loop is made of the step's pieces (:mod:`pmsm.loop.step`: the start of a run, the drive's command,
the truth's stages, the advance from ``u_t`` to the update with ``y_{t+1}``, the metrics of a step and of the
run), compiled per plant, estimator and truth; the block loop (:mod:`pmsm.loop.blocks`) and the loops stepped from
outside, one sample per call (:mod:`pmsm.gym`), are made of the same pieces.
"""

from __future__ import annotations

import itertools
import math
from concurrent.futures import ThreadPoolExecutor
from functools import cache
from typing import NamedTuple

import numba
import numpy as np

from pmsm.loop.step import (
    ACC,
    ACC_ZERO,
    LOCK_ANGLE,
    LOCK_MIN_S,
    LOCK_START_S,
    METRICS,
    LoopParts,
    TruthParams,
    count_input,
    diverging,
    finish,
    loop_parts,
    stage_key,
)
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.numerics.rng import ESTIMATOR, PLANT, new_stream
from pmsm.plugins.contracts import AUX, Controller, Estimator, Plant, Stage
from pmsm.truth.inverter import ActuatorParams
from pmsm.truth.sensor import NOISE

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
    "LoopArgs",
    "LoopParts",
    "LoopSpec",
    "diverging",
    "kernels",
    "loop_parts",
    "offline_kernel",
    "run_parallel",
]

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
    """What a closed loop is made of: the plug-ins and the truth's stages (:class:`pmsm.plugins.contracts.Stage`) of
    each kind, in chain order (the default: model (4)'s sensor and an ideal actuator).

    Attributes
    ----------
    plant : Plant
        The truth's motor.
    estimator : Estimator
        The estimator plug-in.
    controller : Controller
        The controller plug-in.
    actuator : tuple of Stage
        The truth's actuator stages (delay, dead time), in chain order.
    sensor : tuple of Stage
        The truth's sensor stages (noise, gain and offset, quantization), in chain order.
    """

    plant: Plant
    estimator: Estimator
    controller: Controller
    actuator: tuple[Stage, ...] = ()
    sensor: tuple[Stage, ...] = (NOISE,)


class LoopArgs(NamedTuple):
    """The arguments every compiled loop takes first, as one record (:meth:`pmsm.loop.simulation.Loop.args`): a
    kernel unpacks it, so a new loop argument is one field here and one line in ``Loop.args``.

    Attributes
    ----------
    pp : tuple
        The plant's parameters (the truth).
    tp : TruthParams
        The truth stages' parameters.
    ap : ActuatorParams
        The drive's voltage limit and dead-time compensation.
    ep : tuple
        The estimator's parameters (nominal).
    cp : tuple
        The controller's parameters (nominal).
    x0 : ndarray
        (4,) prior mean ``[i_alpha, i_beta, omega, theta]`` [A, A, rad/s, rad].
    P0 : ndarray
        (4, 4) prior covariance.
    F0 : ndarray
        (4, 4) with ``F0 F0' = P0``, to draw the true initial state.
    ref : ndarray
        (N + 1,) the speed request ``omega_bar_t`` [rad/s].
    load : ndarray
        (N,) the load torque ``T_L,t`` [N m].
    n_steps : int
        Steps ``N`` per run.
    seed : int
        The study's seed; run ``r``'s streams are ``(seed, r)``'s.
    """

    pp: tuple  # plant (truth)
    tp: TruthParams  # the truth's stages
    ap: ActuatorParams  # the drive's voltage limit and dead-time compensation
    ep: tuple  # estimator (nominal)
    cp: tuple  # controller (nominal)
    x0: np.ndarray  # (4,) prior mean
    P0: np.ndarray  # (4, 4) prior covariance
    F0: np.ndarray  # (4, 4) F0 F0' = P0
    ref: np.ndarray  # (N + 1,) the request omega_bar_t [rad/s]
    load: np.ndarray  # (N,) the load T_L,t [N m]
    n_steps: int
    seed: int


class Kernels(NamedTuple):
    """A loop's compiled kernels; each takes the :class:`LoopArgs` record ``la`` first (one argument, unpacked
    inside the kernel), then what is shown.

    Attributes
    ----------
    run_one : callable
        ``(la, run, cw, out_metrics, traj, record)``: one run, its trajectory recorded where ``record``.
    run_batch : callable
        ``(la, runs, cw_size, out_metrics)``: runs one after another, without the GIL.
    blocks : callable or None
        ``() -> run_blocks(la, runs, cw_size, block, out)``: the block kernel (:mod:`pmsm.loop.blocks`),
        compiled when first asked for.
    prefer_blocks : bool
        Whether :func:`run_parallel` runs in blocks by default (:func:`pmsm.loop.blocks.use_blocks`).
    """

    run_one: object  # (la, run, cw, out_metrics, traj, record)
    run_batch: object  # (la, runs, cw_size, out_metrics)
    # the block kernel (pmsm.loop.blocks), compiled when first used:
    blocks: object = None  # () -> run_blocks(la, runs, cw_size, block, out)
    prefer_blocks: bool = False  # whether run_parallel runs in blocks by default (pmsm.loop.blocks.use_blocks)


def kernels(spec: LoopSpec) -> Kernels:
    """Compile the single-run and batch kernels of one plug-in combination (cached per process).

    The cache is keyed on the plug-ins' and the truth stages' compiled functions only, so variants that differ in
    their parameters (options, names) share one compilation.

    Parameters
    ----------
    spec
        The plug-ins and the truth's stages.

    Returns
    -------
    Kernels
        The loop's kernels (the block kernel compiled when first asked for).
    """
    p, e, c, actuator, sensor = spec
    key = (p.step, p.n_noise, e.init, e.step, e.aux, e.nees_start, e.covariance, c.init, c.step)
    key += (p.block_step, p.block_init, e.block_init, e.block_step, c.block_init, c.block_step)
    key += stage_key(actuator, sensor)
    if key not in _KERNELS:
        _KERNELS[key] = _compile(spec)
    return _KERNELS[key]


_KERNELS: dict[tuple, Kernels] = {}


def _compile(spec: LoopSpec) -> Kernels:
    parts = loop_parts(spec.plant, spec.estimator, spec.actuator, spec.sensor)
    start, command, advance, accumulate = parts.start, parts.command, parts.advance, parts.accumulate
    n_z, n_ts = parts.n_noise, max(parts.n_state, 1)
    est_aux = spec.estimator.aux
    ctrl_init = spec.controller.init
    ctrl_step = spec.controller.step
    n_aux = len(AUX)

    @kernel
    def run_one(la, run, cw, out, traj, record):
        pp, tp, ap, ep, cp, x0, P0, F0, ref, load, n_steps, seed = la
        st = new_stream(seed, run, PLANT)
        z = np.empty(n_z)
        x = np.empty(4)
        x_next = np.empty(4)
        y = np.empty(2)
        u = np.zeros(2)
        ue = np.zeros(2)  # the voltage the estimator is told reaches the motor (pmsm.truth.inverter.compensate)
        ua = np.zeros(2)  # the voltage reaching the motor
        TS = np.empty((n_ts, 1))  # the truth stages' state (a delay's memory), lane 0 of a block's
        xh = np.empty(4)
        Ph = np.empty((4, 4))
        # one run as lane 0 of a block (the metrics' pieces index lanes: pmsm.loop.step), viewed once per run
        X, XH, PH, U = x.reshape((4, 1)), xh.reshape((4, 1)), Ph.reshape((4, 4, 1)), u.reshape((2, 1))
        E = np.empty((4, 1))
        L = np.empty((4, 4))
        wv = np.empty(4)
        aux = np.full(n_aux, np.nan)
        acc = ACC_ZERO
        co = ap.co
        ew = start(tp, ep, x0, P0, F0, st, new_stream(seed, run, ESTIMATOR), z, x, y, TS, xh, Ph)
        ctrl_init(cp, cw)
        tail_start = n_steps - n_steps // 4
        lock_start = round(LOCK_START_S / co.dt)
        lock_min = round(LOCK_MIN_S / co.dt)
        nis = math.nan
        diverged = False
        t = 0
        while t < n_steps:
            ctrl_step(cp, cw, xh, Ph, x, ref, t, u)
            command(ap, u, y, ue)
            if record:
                est_aux(ep, ew, aux)
                _record_row(traj, t, co.dt, x, xh, Ph, u, nis, y, ref[t], load[t], aux)
            acc = count_input(acc, u[0], u[1])
            nis = advance(pp, tp, ap, ep, ew, st, z, x, x_next, y, u, ue, ua, TS, xh, Ph, load[t])
            t += 1
            if diverging(X, XH, PH, U, 0):
                diverged = True
                break
            acc = accumulate(acc, X, XH, PH, E, L, wv, nis, ref[t], t, tail_start, lock_start, lock_min, 0)
        if record:
            u[:] = math.nan
            est_aux(ep, ew, aux)
            _record_row(traj, t, co.dt, x, xh, Ph, u, nis, y, ref[t], math.nan, aux)
        finish(acc, out, t, diverged, tail_start, lock_min, co.dt)

    @kernel(nogil=True)
    def run_batch(la, runs, cw_size, out):
        no_traj = np.empty((0, len(TRAJECTORY)))
        for k in range(runs.shape[0]):
            cw = np.zeros(cw_size)
            run_one(la, runs[k], cw, out[k], no_traj, False)

    from pmsm.loop.blocks import compile_blocks, use_blocks  # pmsm.loop.blocks imports this module's constants

    return Kernels(run_one, run_batch, cache(lambda: compile_blocks(spec)), use_blocks(spec))


def default_threads() -> int:
    return max(1, int(numba.config.NUMBA_NUM_THREADS))


#: Runs per block of the block kernel (pmsm.loop.blocks): enough independent runs to keep a core busy, few
#: enough that a block's state stays in the L1 cache (benchmarks/closed_loop.py --block-sizes).
BLOCK = 32


def run_parallel(
    k: Kernels,
    la: LoopArgs,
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

    Parameters
    ----------
    k : Kernels
        The loop's kernels.
    la : LoopArgs
        The loop's arguments, passed before the runs.
    runs : ndarray
        (R,) int64, the run indices.
    args_after_runs : tuple
        What the kernel takes after the runs (``(cw_size,)``).
    out : ndarray
        (R, len(METRICS)) metrics, one row per run, written.
    threads : int or None
        Threads to split over (None: numba's thread count); at most one per run.
    block : int or None
        Runs per block; 1: one run after another; None: the loop's preference.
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
        fn(la, runs, *extra, out)
        return
    bounds = np.linspace(0, n, threads + 1).astype(int)
    with ThreadPoolExecutor(max_workers=threads) as pool:
        futures = [
            pool.submit(fn, la, runs[lo:hi], *extra, out[lo:hi]) for lo, hi in itertools.pairwise(bounds) if hi > lo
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
