"""The block engine: a block of B Monte Carlo runs advanced together, one step of all of them at a time.

The per-run batch kernel (:mod:`pmsm.loop.engine`) advances one run through its whole horizon, then the next: each
step waits on the one before (the filter's covariance recursion is a chain of dependent multiply-adds), so a
core spends most of its cycles waiting and runs at a fraction of its arithmetic throughput. Here a block of
runs is laid out structure-of-arrays, every signal indexed ``[component, run]`` (the covariance
``[i, j, run]``), and each stage of the loop (controller, inverter, plant, sensor, estimator, metrics) is a
loop over the block's runs: the runs are independent, so the core overlaps them and the compiler may pack
neighbouring runs into vector registers.

Bit for bit. Each run still executes exactly the arithmetic of the per-run path, in the same order (no
fast-math, so neither vectorisation nor interleaving may reassociate): a block kernel is checked against the
per-run kernel, run by run, for every plug-in that has one (tests/loop/test_blocks.py), and results depend neither
on the block size nor on the threads. A run that diverges is masked from then on (its metrics frozen at the
step where the per-run path stops) while the block's other runs go on.

What is not vectorised. The transcendental functions (``sin``, ``cos``, the ``log`` of the normal generator)
are the C library's scalar calls, the same as in the per-run path, and the normals come from Marsaglia's polar
method, a rejection loop per run: they are the floor of a block's cost (benchmarks/closed_loop.py).

Every plug-in runs in blocks. A plug-in that provides its block form (:mod:`pmsm.plugins.contracts`) is called once per
stage for the whole block; any other is run *lane by lane* from its single step, which is the one definition of
it: each run's belief, state and input are copied into contiguous scratch, the single step is called with that
run's own work (the estimator's tuple from its ``init``, a row of controller state), and the results copied
back. Lane mode is bit for bit the per-run path by construction; it gains only what the block's shared stages
(noise, plant, sensor, metrics) gain, so a loop whose estimator or controller lacks a block form stays on the
per-run path unless asked (:func:`use_blocks`).
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from pmsm.loop.engine import LOCK_ANGLE, LOCK_MIN_S, LOCK_START_S
from pmsm.model.transforms import wrap_angle
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.numerics.linalg import chol_solve_quad
from pmsm.numerics.rng import ESTIMATOR, PLANT, new_stream, normals
from pmsm.truth.inverter import compensate, dead_time_error, limit
from pmsm.truth.sensor import ideal_reading, reading

__all__ = ["compile_blocks", "has_block_form", "native_forms", "use_blocks"]


def native_forms(spec) -> tuple[bool, bool, bool]:
    """Whether the plant, the estimator and the controller of the loop ``spec`` provide their block forms."""
    p, e, c, _ = spec
    return (
        p.block_step is not None,
        e.block_init is not None and e.block_step is not None,
        c.block_init is not None and c.block_step is not None,
    )


def has_block_form(spec) -> bool:
    """Whether every plug-in of the loop ``spec`` provides its block form."""
    return all(native_forms(spec))


def use_blocks(spec) -> bool:
    """Whether the engine runs ``spec`` in blocks by default: where the estimator and the controller have their
    block forms. Run lane by lane, an estimator costs more in a block than alone (its work for B runs crowds the
    cache: pi + gsf 0.80 to 0.82x of the per-run path in runs of benchmarks/closed_loop.py, docs/results.md's speed)
    and a controller gains nothing (lqg 0.96 to 1.04x), so those loops stay on the per-run path (same results)
    unless a block size is asked for."""
    _, e, c = native_forms(spec)
    return e and c


@kernel
def _no_work(pp, B: int) -> int:
    return 0


@cache
def _lane_plant_work(n_noise: int):
    @kernel
    def work(pp, B: int):
        return np.empty(4), np.empty(2), np.empty(n_noise), np.empty(4)  # x, u, z, x_next of one run

    return work


def _lane_plant(step):
    """The block form of a plant from its single step, lane by lane (module docstring)."""

    @kernel
    def block_step(pp, X, U, T_L, Z, Xn, lane):
        x, u, z, xn = lane
        for b in range(X.shape[1]):
            for i in range(4):
                x[i] = X[i, b]
            u[0] = U[0, b]
            u[1] = U[1, b]
            for i in range(z.shape[0]):
                z[i] = Z[i, b]
            step(pp, x, u, T_L, z, xn)
            for i in range(4):
                Xn[i, b] = xn[i]

    return block_step


@inline_kernel
def _lane_in(XH, PH, b: int, xh, Ph) -> None:
    for i in range(4):
        xh[i] = XH[i, b]
        for j in range(4):
            Ph[i, j] = PH[i, j, b]


@inline_kernel
def _lane_out(xh, Ph, XH, PH, b: int) -> None:
    for i in range(4):
        XH[i, b] = xh[i]
        for j in range(4):
            PH[i, j, b] = Ph[i, j]


def _lane_estimator(init, step):
    """The block forms of an estimator from its single ``init`` and ``step``: one work tuple per run."""

    @kernel
    def block_init(ep, x0, P0, Y0, XH, PH, streams):
        xh = np.empty(4)
        Ph = np.empty((4, 4))
        y = np.empty(2)
        u = np.empty(2)
        st = np.empty(1, dtype=np.uint64)
        st[0] = streams[0]
        y[0] = Y0[0, 0]
        y[1] = Y0[1, 0]
        ws = [init(ep, x0, P0, y, xh, Ph, st)]
        _lane_out(xh, Ph, XH, PH, 0)
        for b in range(1, XH.shape[1]):
            st = np.empty(1, dtype=np.uint64)  # the run's own stream, kept by its work (particles draw from it)
            st[0] = streams[b]
            y[0] = Y0[0, b]
            y[1] = Y0[1, b]
            ws.append(init(ep, x0, P0, y, xh, Ph, st))
            _lane_out(xh, Ph, XH, PH, b)
        return ws, xh, Ph, y, u

    @kernel
    def block_step(ep, XH, PH, W, U, Y, NIS):
        ws, xh, Ph, y, u = W
        for b in range(XH.shape[1]):
            _lane_in(XH, PH, b, xh, Ph)
            u[0] = U[0, b]
            u[1] = U[1, b]
            y[0] = Y[0, b]
            y[1] = Y[1, b]
            NIS[b] = step(ep, xh, Ph, ws[b], u, y)
            _lane_out(xh, Ph, XH, PH, b)

    return block_init, block_step


def _lane_controller(init, step):
    """The block forms of a controller from its single ``init`` and ``step``: one row of state per run."""

    @kernel
    def block_init(cp, CW):
        rows = np.zeros((CW.shape[1], CW.shape[0]))
        for b in range(CW.shape[1]):
            init(cp, rows[b])
        return rows, np.empty(4), np.empty((4, 4)), np.empty(4), np.empty(2)

    @kernel
    def block_step(cp, CW, W, XH, PH, X, ref, t, U):
        rows, xh, Ph, x, u = W
        for b in range(XH.shape[1]):
            _lane_in(XH, PH, b, xh, Ph)
            for i in range(4):
                x[i] = X[i, b]
            u[0] = U[0, b]
            u[1] = U[1, b]
            step(cp, rows[b], xh, Ph, x, ref, t, u)
            U[0, b] = u[0]
            U[1, b] = u[1]

    return block_init, block_step


def compile_blocks(spec):
    """Compile the block kernel of one plug-in combination (plug-ins without a block form run lane by lane):

    ``run_blocks(pp, sp, ap, ep, cp, x0, P0, F0, ref, load, n_steps, seed, runs, cw_size, block, out)`` runs
    ``runs`` in consecutive blocks of ``block`` runs and writes each run's metrics row into ``out``, as the
    per-run ``run_batch`` does. Releases the GIL.
    """
    pl, es, ct, ideal = spec
    native_p, native_e, native_c = native_forms(spec)
    plant_step = pl.block_step if native_p else _lane_plant(pl.step)
    n_noise = max(pl.n_noise, 6)
    if not native_p:
        plant_init = _lane_plant_work(n_noise)
    else:
        plant_init = _no_work if pl.block_init is None else pl.block_init
    est_init, est_step = (es.block_init, es.block_step) if native_e else _lane_estimator(es.init, es.step)
    nees_start = es.nees_start
    has_cov = es.covariance
    ctrl_init, ctrl_step = (ct.block_init, ct.block_step) if native_c else _lane_controller(ct.init, ct.step)

    @kernel(nogil=True)
    def run_block(pp, sp, ap, ep, cp, x0, P0, F0, ref, load, n_steps, seed, runs, cw_size, out):
        B = runs.shape[0]
        co = ap.co
        z = np.empty(n_noise)
        st = np.empty(1, dtype=np.uint64)
        ST = np.empty(B, dtype=np.uint64)  # each run's plant stream
        X = np.empty((4, B))
        Xn = np.empty((4, B))
        Y = np.empty((2, B))
        Z = np.empty((n_noise, B))
        U = np.zeros((2, B))
        UE = np.zeros((2, B))  # the voltage the estimator is told reaches the motor (pmsm.truth.inverter.compensate)
        UA = np.zeros((2, B))  # the voltage reaching the motor
        UP = np.zeros((2, B))  # the previous command (computation delay)
        XH = np.empty((4, B))
        PH = np.empty((4, 4, B))
        NIS = np.empty(B)
        E = np.empty((4, B))
        L = np.empty((4, 4))
        wv = np.empty(4)
        CW = np.zeros((cw_size, B))
        acc = np.zeros((8, B))  # J_w, J_u, se_w, se_th, s_nees, s_nis, tail, ref_tail
        n_nees = np.zeros(B, dtype=np.int64)
        lock_run = np.zeros(B, dtype=np.int64)
        lock_steps = np.zeros(B, dtype=np.int64)
        alive = np.ones(B, dtype=np.bool_)
        steps = np.full(B, n_steps, dtype=np.int64)
        est_streams = np.empty(B, dtype=np.uint64)
        pw = plant_init(pp, B)
        for b in range(B):
            # truth x_0 ~ N(x0, P0) and the first sample y_0, from the run's own stream as in the per-run path
            st[0] = new_stream(seed, runs[b], PLANT)[0]
            normals(st, z[:6])
            for i in range(4):
                X[i, b] = x0[i] + F0[i, 0] * z[0] + F0[i, 1] * z[1] + F0[i, 2] * z[2] + F0[i, 3] * z[3]
            X[3, b] = wrap_angle(X[3, b])
            if ideal:
                Y[0, b], Y[1, b] = ideal_reading(sp, X[0, b], X[1, b], z[4], z[5])
            else:
                Y[0, b], Y[1, b] = reading(sp, X[0, b], X[1, b], z[4], z[5])
            ST[b] = st[0]
            est_streams[b] = new_stream(seed, runs[b], ESTIMATOR)[0]
        ew = est_init(ep, x0, P0, Y, XH, PH, est_streams)
        cw = ctrl_init(cp, CW)
        tail_start = n_steps - n_steps // 4
        lock_start = round(LOCK_START_S / co.dt)
        lock_min = round(LOCK_MIN_S / co.dt)
        n_alive = B
        t = 0
        while t < n_steps and n_alive > 0:
            ctrl_step(cp, CW, cw, XH, PH, X, ref, t, U)
            T_L = load[t]
            for b in range(B):
                U[0, b], U[1, b] = limit(co, U[0, b], U[1, b])
                U[0, b], U[1, b], UE[0, b], UE[1, b] = compensate(ap, U[0, b], U[1, b], Y[0, b], Y[1, b])
                acc[1, b] += U[0, b] * U[0, b] + U[1, b] * U[1, b] if alive[b] else 0.0
            for b in range(B):
                st[0] = ST[b]
                normals(st, z)
                ST[b] = st[0]
                for i in range(n_noise):
                    Z[i, b] = z[i]
            for b in range(B):
                if ap.delay > 0:
                    UA[0, b] = UP[0, b]
                    UA[1, b] = UP[1, b]
                    UP[0, b] = U[0, b]
                    UP[1, b] = U[1, b]
                else:
                    UA[0, b] = U[0, b]
                    UA[1, b] = U[1, b]
                if ap.U_dt > 0.0:
                    e0, e1 = dead_time_error(ap.U_dt, X[0, b], X[1, b])
                    UA[0, b] += e0
                    UA[1, b] += e1
            plant_step(pp, X, UA, T_L, Z, Xn, pw)
            for b in range(B):
                X[0, b] = Xn[0, b]
                X[1, b] = Xn[1, b]
                X[2, b] = Xn[2, b]
                X[3, b] = wrap_angle(Xn[3, b])
                if ideal:
                    Y[0, b], Y[1, b] = ideal_reading(sp, X[0, b], X[1, b], Z[4, b], Z[5, b])
                else:
                    Y[0, b], Y[1, b] = reading(sp, X[0, b], X[1, b], Z[4, b], Z[5, b])
            est_step(ep, XH, PH, ew, UE, Y, NIS)
            t += 1
            r = ref[t]
            count = t >= tail_start
            for b in range(B):
                chk = X[0, b] + X[1, b] + X[2, b] + X[3, b] + XH[0, b] + XH[1, b] + XH[2, b] + XH[3, b]
                for i in range(4):
                    chk += PH[i, i, b] + PH[i, 3, b]
                if alive[b] and not math.isfinite(chk + U[0, b] + U[1, b]):
                    alive[b] = False
                    steps[b] = t
                    n_alive -= 1
            for b in range(B):
                on = alive[b]
                dw = X[2, b] - r
                acc[0, b] += dw * dw if on else 0.0
                for i in range(4):
                    E[i, b] = XH[i, b] - X[i, b]
            for b in range(B):
                E[3, b] = wrap_angle(E[3, b])
            for b in range(B):
                on = alive[b]
                acc[2, b] += E[2, b] * E[2, b] if on else 0.0
                acc[3, b] += E[3, b] * E[3, b] if on else 0.0
                if has_cov:
                    q = chol_solve_quad(PH[:4, :4, b], E[:, b], nees_start, L, wv)  # views of run b, no copy
                    use = on and math.isfinite(q)
                    acc[4, b] += q if use else 0.0
                    n_nees[b] += 1 if use else 0
                acc[5, b] += NIS[b] if on else 0.0
                if count and on:
                    acc[6, b] += X[2, b]
                    acc[7, b] += r
                if on:
                    if t > lock_start and abs(E[3, b]) > LOCK_ANGLE:
                        lock_run[b] += 1
                    else:
                        if lock_run[b] >= lock_min:
                            lock_steps[b] += lock_run[b]
                        lock_run[b] = 0
        for b in range(B):
            if lock_run[b] >= lock_min:
                lock_steps[b] += lock_run[b]
            diverged = not alive[b]
            t_b = steps[b]
            n_ok = t_b - 1 if diverged else t_b
            n = max(n_ok, 1)
            tail_n = max(n_ok - tail_start + 1, 1) if n_ok >= tail_start else 1
            o = out[b]
            o[0] = acc[0, b]
            o[1] = acc[1, b]
            o[2] = math.sqrt(acc[2, b] / n)
            o[3] = math.sqrt(acc[3, b] / n)
            o[4] = acc[4, b] / n_nees[b] if n_nees[b] > 0 else math.nan
            o[5] = acc[5, b] / n
            o[6] = acc[6, b] / tail_n
            o[7] = 1.0 if (not diverged and o[6] * acc[7, b] < 0.0) else 0.0
            o[8] = 1.0 if diverged else 0.0
            o[9] = t_b
            o[10] = 1.0 if lock_steps[b] > 0 else 0.0
            o[11] = lock_steps[b] * co.dt

    @kernel(nogil=True)
    def run_blocks(pp, sp, ap, ep, cp, x0, P0, F0, ref, load, n_steps, seed, runs, cw_size, block, out):
        n = runs.shape[0]
        for lo in range(0, n, block):
            hi = min(lo + block, n)
            run_block(pp, sp, ap, ep, cp, x0, P0, F0, ref, load, n_steps, seed, runs[lo:hi], cw_size, out[lo:hi])

    return run_blocks
