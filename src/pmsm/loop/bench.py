"""Closed-loop throughput measurements behind ``pmsm bench`` and ``benchmarks/``.

- single trajectory: runs one after another on one thread (a run is one trajectory; its 16,000 steps
  are sequential), best of ``repeats``;
- batch: ``runs`` trajectories spread over all threads, as a Monte Carlo study runs them, on the block path
  (:mod:`pmsm.loop.blocks`, ``block_size`` runs advanced together) or, with ``block_size=1``, the per-run path;
- Riccati: one 10-stage recursion of the LQ controllers' problems, loop kernel against the unrolled one;
- floor: what every run-step of the block path must still do one run at a time, whatever the block: the six
  standard normals of the plant and sensor noise (Marsaglia's polar method, a rejection loop) and the three
  sine-cosine pairs of the loop (plant, estimator, controller), all scalar C-library calls.

Compilation is excluded (a short warm-up run first). ``clock`` picks the timer of the single-trajectory figure:
wall time (default) or ``time.thread_time``, the CPU time of the timing thread, which a machine shared with
other jobs inflates less.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from pmsm.loop.engine import BLOCK, default_threads
from pmsm.loop.simulation import run_study
from pmsm.numerics.jit import kernel
from pmsm.numerics.rng import PLANT, new_stream, normals

__all__ = ["bench_batch", "bench_floor", "bench_riccati", "bench_single"]

_SCENARIO = "seed-ptheta-1"


def bench_single(
    controller: str = "pi",
    steps: int = 16000,
    estimator: str = "ekf",
    trajectories: int = 8,
    repeats: int = 3,
    scenario: str = _SCENARIO,
    clock: Callable[[], float] = time.perf_counter,
) -> float:
    """Steps per second of single trajectories on one thread (plant + estimator + controller).

    Parameters
    ----------
    controller, estimator : str
        The plug-ins.
    steps : int
        Samples per trajectory.
    trajectories : int
        Trajectories per repeat.
    repeats : int
        Repeats; the best counts.
    scenario : str
        The scenario.
    clock : callable
        The timer [s] (a test passes a fake one).

    Returns
    -------
    float
        The best rate [steps/s].
    """
    dt = 125e-6
    run_study(scenario, controller=controller, estimator=estimator, runs=1, horizon_s=4 * dt, threads=1, block_size=1)
    best = 0.0
    for r in range(repeats):
        t0 = clock()
        res = run_study(
            scenario,
            controller=controller,
            estimator=estimator,
            runs=trajectories,
            horizon_s=steps * dt,
            threads=1,
            seed=r,
            block_size=1,
        )
        wall = clock() - t0
        best = max(best, float(res.per_run["steps"].sum()) / wall)
    return best


def bench_batch(
    runs: int = 10000,
    steps: int = 16000,
    threads: int | None = None,
    block_size: int = BLOCK,
    controller: str = "pi",
    estimator: str = "ekf",
    repeats: int = 1,
    scenario: str = _SCENARIO,
) -> dict[str, float]:
    """Steps per second of a batch of ``runs`` trajectories on ``threads`` threads.

    Parameters
    ----------
    runs : int
        Trajectories.
    steps : int
        Samples per trajectory.
    threads : int, optional
        Threads (default: numba's thread count).
    block_size : int
        Runs per block (1: the per-run path).
    controller, estimator : str
        The plug-ins.
    repeats : int
        Repeats; the best counts.
    scenario : str
        The scenario.

    Returns
    -------
    dict of str to float
        ``steps_per_s`` [steps/s], ``wall_s`` [s] and ``threads`` of the best repeat.
    """
    dt = 125e-6
    threads = threads or default_threads()
    kw = {"controller": controller, "estimator": estimator, "threads": threads, "block_size": block_size}
    run_study(scenario, runs=threads, horizon_s=4 * dt, **kw)
    best = {"steps_per_s": 0.0}
    for r in range(repeats):
        t0 = time.perf_counter()
        res = run_study(scenario, runs=runs, horizon_s=steps * dt, chunk_size=max(runs, 1), seed=r, **kw)
        wall = time.perf_counter() - t0
        sps = float(res.per_run["steps"].sum()) / wall
        if sps > best["steps_per_s"]:
            best = {"steps_per_s": sps, "wall_s": wall, "threads": threads}
    return best


@kernel
def _normals_loop(block: int, steps: int) -> float:
    st = np.empty(1, dtype=np.uint64)
    ST = np.empty(block, dtype=np.uint64)
    z = np.empty(6)
    for b in range(block):
        ST[b] = new_stream(0, b, PLANT)[0]
    acc = 0.0
    for _ in range(steps):
        for b in range(block):
            st[0] = ST[b]
            normals(st, z)
            ST[b] = st[0]
            acc += z[0] + z[5]
    return acc


@kernel
def _sincos_loop(block: int, steps: int) -> float:
    th = np.linspace(-3.0, 3.0, block)
    acc = 0.0
    for _ in range(steps):
        for b in range(block):
            for k in range(3):
                a = th[b] + 0.25 * k
                acc += math.sin(a) + math.cos(a)
            th[b] += 1e-4
    return acc


def bench_floor(block: int = BLOCK, steps: int = 20000) -> dict[str, float]:
    """Nanoseconds per run-step (one thread) of the scalar work a block cannot vectorise.

    The six normals and the three sine-cosine pairs of a PI + EKF step, timed alone over a block of runs
    (best of 3).

    Parameters
    ----------
    block : int
        Runs per block.
    steps : int
        Samples.

    Returns
    -------
    dict of str to float
        Name of the work -> [ns] per run-step.
    """
    out = {}
    for name, fn in (("normals_ns", _normals_loop), ("sincos_ns", _sincos_loop)):
        fn(block, 2)
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            fn(block, steps)
            best = min(best, time.perf_counter() - t0)
        out[name] = best / (block * steps) * 1e9
    return out


@kernel
def _riccati_loop(ric, reps: int, A, B, Xi, U, h: int, L, K, S1, S0, work, aff) -> float:
    acc = 0.0
    for _ in range(reps):
        ric(A, B, Xi, U, h, L, K, S1, S0, work, aff, 4)
        acc += K[0, 0]
    return acc


@kernel
def _riccati_unrolled(ric, reps: int, ws, B, Xi, U, h: int, m: int, n: int) -> float:
    acc = 0.0
    o = n * n  # ws: A | L | K | S_1 | S_0 | G_0
    for _ in range(reps):
        ric(ws, 0, B, Xi, U, h, o, o + m * n, o + 2 * m * n, o + 2 * m * n + n * n, o + 2 * m * n + 2 * n * n, -1)
        acc += ws[o + m * n]
    return acc


def bench_riccati(reps: int = 100000) -> dict[str, tuple[float, float]]:
    """Microseconds per recursion of the LQ controllers' problems (their models at one belief, default horizon).

    Parameters
    ----------
    reps : int
        Recursions timed.

    Returns
    -------
    dict of str to tuple of float
        ``(loop kernel, unrolled kernel)`` [us] for ``lqg`` (5 states, also dual's) and ``cautious`` (7).
    """
    from pmsm.controllers import cautious, lqg, riccati_unrolled
    from pmsm.controllers.lq import NO_AFF, riccati_kernel, riccati_work_size
    from pmsm.model.params import DriveConfig

    cfg = DriveConfig()
    xh = np.array([0.3, -0.2, 10.0, 1.0])
    Ph = np.diag([0.01, 0.01, 1.0, 0.5])
    ref = np.full(64, 10.0)
    pl = lqg.make_params(cfg)
    wl = np.zeros(lqg.lq_work_size(pl))
    lqg.ce_action(pl, wl, xh, ref, 0)
    pc = cautious.make_params(cfg)
    wc = np.zeros(cautious.CAUTIOUS_WORK + pc.lq.h * cautious.N_C)
    cautious.cautious_setup(pc, wc, xh, Ph, ref, 0)
    cases = {
        "lqg": (wl[lqg._A].reshape(5, 5), pl.B, pl.Xi, pl.Upsilon, pl.h, riccati_unrolled.riccati_lqg),
        "cautious": (
            wc[cautious._A].reshape(7, 7), pc.B, wc[cautious._XI].reshape(7, 7), pc.lq.Upsilon, pc.lq.h,
            riccati_unrolled.riccati_cautious,
        ),
    }  # fmt: skip
    out = {}
    for name, (A, B, Xi, U, h, unrolled) in cases.items():
        n, m = B.shape
        args = (A, B, Xi, U, h, np.empty((m, n)), np.empty((m, n)), np.empty((n, n)), np.empty((n, n)))
        work = np.zeros(riccati_work_size(n, m))
        ws = np.zeros(n * n + 2 * m * n + 2 * n * n + m * m)
        ws[: n * n] = A.ravel()
        runs = (
            (_riccati_loop, (riccati_kernel(n, m), *args, work, NO_AFF)),
            (_riccati_unrolled, (unrolled, ws, B, Xi, U, h, m, n)),
        )
        figs = []
        for timer, (ric, *rest) in runs:
            timer(ric, 2, *rest)
            best = math.inf
            for _ in range(3):
                t0 = time.perf_counter()
                timer(ric, reps, *rest)
                best = min(best, time.perf_counter() - t0)
            figs.append(best / reps * 1e6)
        out[name] = (figs[0], figs[1])
    return out
