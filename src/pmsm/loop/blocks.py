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
per-run kernel, run by run, for every plug-in that has one (tests/test_blocks.py), and results depend neither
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

from functools import cache
from typing import NamedTuple

import numpy as np
from numba.typed import List

from pmsm.loop.step import (
    ACC,
    J_U,
    LOCK_MIN_S,
    LOCK_START_S,
    drive,
    finish,
    input_energy,
    load_acc,
    loop_parts,
    stage_key,
    store_acc,
)
from pmsm.model.transforms import wrap_angle
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.numerics.rng import ESTIMATOR, PLANT, new_stream, normals

__all__ = ["BlockParts", "block_parts", "compile_blocks", "has_block_form", "native_forms", "use_blocks"]


def native_forms(spec) -> tuple[bool, bool, bool]:
    """Whether the plant, the estimator and the controller of the loop ``spec`` provide their block forms.

    Parameters
    ----------
    spec : LoopSpec
        The loop (:class:`pmsm.loop.engine.LoopSpec`): its plant, estimator and controller.

    Returns
    -------
    plant, estimator, controller : bool
        Whether each has its own block form.
    """
    p, e, c = spec[:3]
    return (
        p.block_step is not None,
        e.block_init is not None and e.block_step is not None,
        c.block_init is not None and c.block_step is not None,
    )


def has_block_form(spec) -> bool:
    """Whether every plug-in of the loop ``spec`` provides its block form.

    Parameters
    ----------
    spec : LoopSpec
        The loop (:class:`pmsm.loop.engine.LoopSpec`): its plant, estimator and controller.

    Returns
    -------
    bool
        True where the plant, the estimator and the controller all do.
    """
    return all(native_forms(spec))


def use_blocks(spec) -> bool:
    """Whether the engine runs ``spec`` in blocks by default: where the estimator and the controller have their
    block forms. Run lane by lane, an estimator costs more in a block than alone (its work for B runs crowds the
    cache: pi + gsf 0.80 to 0.82x of the per-run path in runs of benchmarks/closed_loop.py, docs/results.md's speed)
    and a controller gains nothing (lqg 0.96 to 1.04x), so those loops stay on the per-run path (same results)
    unless a block size is asked for.

    Parameters
    ----------
    spec : LoopSpec
        The loop (:class:`pmsm.loop.engine.LoopSpec`): its plant, estimator and controller.

    Returns
    -------
    bool
        True where the estimator and the controller have their block forms.
    """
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


@cache
def _lane_plant(step):
    """The block form of a plant from its single step, lane by lane (module docstring), each run with its own
    load ``LOADS[b]``."""

    @kernel
    def block_step(pp, X, U, LOADS, Z, Xn, lane):
        x, u, z, xn = lane
        for b in range(X.shape[1]):
            for i in range(4):
                x[i] = X[i, b]
            u[0] = U[0, b]
            u[1] = U[1, b]
            for i in range(z.shape[0]):
                z[i] = Z[i, b]
            step(pp, x, u, LOADS[b], z, xn)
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


@cache
def _native_lane_init(init):
    """Restart run ``b`` of a block whose estimator has its block form (its work ``W`` is the block's scratch):
    the single ``init`` writes the run's belief, whose arithmetic the block form's is (pmsm.plugins.contracts)."""

    @kernel
    def lane_init(ep, x0, P0, Y, XH, PH, W, b, st):
        init(ep, x0, P0, Y[:, b], XH[:, b], PH[:, :, b], st)

    return lane_init


@cache
def _lane_estimator(init, step):
    """The block forms of an estimator from its single ``init`` and ``step``: one work tuple per run; and the
    restart of run ``b`` (a new work tuple)."""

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
        ws = List()  # typed: a block's work can itself be kept in a typed list (pmsm.gym's blocks)
        ws.append(init(ep, x0, P0, y, xh, Ph, st))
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

    @kernel
    def lane_init(ep, x0, P0, Y, XH, PH, W, b, st):
        ws, xh, Ph, y, _ = W
        y[0] = Y[0, b]
        y[1] = Y[1, b]
        ws[b] = init(ep, x0, P0, y, xh, Ph, st)
        _lane_out(xh, Ph, XH, PH, b)

    return block_init, block_step, lane_init


@cache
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


class BlockParts(NamedTuple):
    """The block analogue of :class:`pmsm.loop.step.LoopParts`: a block of B runs, every signal ``[component, run]``
    (``X`` (4, B), ``Y``, ``U``, ``UE``, ``UA`` (2, B), ``Z`` (n_noise, B), ``TS`` (n_state, B), ``XH`` (4, B),
    ``PH`` (4, 4, B), ``ACC`` (len(ACC), B), ``ST`` (B,) the plant streams), made of the per-run pieces called run
    by run and of the plug-ins' block forms (their own, or lane by lane from their single forms).

    ``work(pp, B) -> pw``: the plant's block scratch. ``start(tp, ep, x0, P0, F0, seed, runs, z, X, Y, TS, XH, PH,
    ST) -> ew``: every run from its start (``draw``, then the estimator's block ``init``). ``restart(tp, ep, x0, P0,
    F0, seed, run, b, z, X, Y, TS, XH, PH, ST, ew)``: run ``b`` alone from the start of run ``run``.
    ``command(ap, U, Y, UE, ACC, go)``: the drive's command of every run, counted in ``J_u`` where ``go``.
    ``advance(pp, tp, ap, ep, ew, pw, ST, z, Z, X, Xn, Y, U, UE, UA, TS, XH, PH, NIS, LOADS, same)``: every run one
    step on (``LOADS`` (B,) each run's load; ``same``: all equal, so the plant's block form may take it).
    ``account(ACC, X, XH, PH, U, NIS, E, L, wv, ref, T, go, tail_start, lock_start, lock_min, bad) -> n_bad``:
    where ``go``, the divergence check (``bad``) and else step ``T[b]``'s metrics.

    Attributes
    ----------
    work : callable
        The plant's block scratch (above).
    start : callable
        Every run from its start (above).
    restart : callable
        One lane from the start of another run (above).
    command : callable
        The drive's command of every run (above).
    advance : callable
        Every run one step on (above).
    account : callable
        The divergence check and the metrics of every running lane (above).
    n_noise : int
        Normals drawn per run and step (at least 6).
    n_state : int
        The truth stages' per-run state values.
    """

    work: object
    start: object
    restart: object
    command: object
    advance: object
    account: object
    n_noise: int
    n_state: int


def block_parts(plant, estimator, actuator: tuple, sensor: tuple) -> BlockParts:
    """Compile (cached per process) the block pieces of a closed loop's step for one plant, estimator and truth.

    Parameters
    ----------
    plant, estimator
        The plug-ins (:mod:`pmsm.plugins.contracts`); either may lack its block form (then run lane by lane).
    actuator, sensor
        The truth's stages of each kind, in chain order.

    Returns
    -------
    BlockParts
        The compiled pieces.
    """
    key = (plant.step, plant.n_noise, plant.block_step, plant.block_init)
    key += (estimator.init, estimator.step, estimator.nees_start, estimator.covariance)
    key += (estimator.block_init, estimator.block_step)
    key += stage_key(actuator, sensor)
    if key not in _BLOCK_PARTS:
        _BLOCK_PARTS[key] = _compile_block_parts(plant, estimator, actuator, sensor)
    return _BLOCK_PARTS[key]


_BLOCK_PARTS: dict[tuple, BlockParts] = {}


def _compile_block_parts(pl, es, actuator, sensor) -> BlockParts:
    parts = loop_parts(pl, es, actuator, sensor)
    draw, act, sen = parts.draw, parts.act, parts.sen
    diverging, accumulate = parts.diverging, parts.accumulate
    n_noise = parts.n_noise
    native_p = pl.block_step is not None
    lane_plant = _lane_plant(pl.step)
    lane_work = _lane_plant_work(n_noise)
    plant_block = pl.block_step
    plant_init = _no_work if (not native_p or pl.block_init is None) else pl.block_init
    native_e = es.block_init is not None and es.block_step is not None
    if native_e:
        est_init, est_step, est_lane_init = es.block_init, es.block_step, _native_lane_init(es.init)
    else:
        est_init, est_step, est_lane_init = _lane_estimator(es.init, es.step)

    @kernel
    def work(pp, B):
        return plant_init(pp, B), lane_work(pp, B)

    @kernel
    def start(tp, ep, x0, P0, F0, seed, runs, z, X, Y, TS, XH, PH, ST):
        B = X.shape[1]
        st = np.empty(1, dtype=np.uint64)
        streams = np.empty(B, dtype=np.uint64)
        for b in range(B):
            st[0] = new_stream(seed, runs[b], PLANT)[0]
            draw(tp, TS, b, x0, F0, st, z, X[:, b], Y[:, b])
            ST[b] = st[0]
            streams[b] = new_stream(seed, runs[b], ESTIMATOR)[0]
        return est_init(ep, x0, P0, Y, XH, PH, streams)

    @kernel
    def restart(tp, ep, x0, P0, F0, seed, run, b, z, X, Y, TS, XH, PH, ST, ew):
        st = new_stream(seed, run, PLANT)
        draw(tp, TS, b, x0, F0, st, z, X[:, b], Y[:, b])
        ST[b] = st[0]
        est_lane_init(ep, x0, P0, Y, XH, PH, ew, b, new_stream(seed, run, ESTIMATOR))

    @inline_kernel
    def block_command(ap, U, Y, UE, ACC, go):
        # the pieces on the runs' scalars, not on views of their columns (a view costs its reference count)
        for b in range(U.shape[1]):
            U[0, b], U[1, b], UE[0, b], UE[1, b] = drive(ap, U[0, b], U[1, b], Y[0, b], Y[1, b])
            if go[b]:
                ACC[J_U, b] += input_energy(U[0, b], U[1, b])

    @inline_kernel
    def advance(pp, tp, ap, ep, ew, pw, ST, z, Z, X, Xn, Y, U, UE, UA, TS, XH, PH, NIS, LOADS, same):
        B = X.shape[1]
        st = np.empty(1, dtype=np.uint64)
        for b in range(B):
            st[0] = ST[b]
            normals(st, z)
            ST[b] = st[0]
            for i in range(n_noise):
                Z[i, b] = z[i]
        for b in range(B):
            UA[0, b], UA[1, b] = act(tp.actuator, TS, b, U[0, b], U[1, b], X[0, b], X[1, b])
        if native_p:  # a compile-time constant: the other branch is pruned
            if same:
                plant_block(pp, X, UA, LOADS[0], Z, Xn, pw[0])
            else:
                lane_plant(pp, X, UA, LOADS, Z, Xn, pw[1])
        else:
            lane_plant(pp, X, UA, LOADS, Z, Xn, pw[1])
        for b in range(B):
            X[0, b] = Xn[0, b]
            X[1, b] = Xn[1, b]
            X[2, b] = Xn[2, b]
            X[3, b] = wrap_angle(Xn[3, b])
            Y[0, b], Y[1, b] = sen(tp.sensor, TS, b, X[0, b], X[1, b], Z[4, b], Z[5, b])
        est_step(ep, XH, PH, ew, UE, Y, NIS)

    @inline_kernel
    def account(ACC, X, XH, PH, U, NIS, E, L, wv, ref, T, go, tail_start, lock_start, lock_min, bad):
        n_bad = 0
        for b in range(X.shape[1]):
            if not go[b]:
                continue
            if diverging(X, XH, PH, U, b):
                bad[b] = True
                n_bad += 1
                continue
            bad[b] = False
            t = T[b]
            acc = load_acc(ACC, b)
            acc = accumulate(acc, X, XH, PH, E, L, wv, NIS[b], ref[t], t, tail_start, lock_start, lock_min, b)
            store_acc(ACC, b, acc)
        return n_bad

    return BlockParts(work, start, restart, block_command, advance, account, n_noise, parts.n_state)


def compile_blocks(spec):
    """Compile the block kernel of one plug-in combination (plug-ins without a block form run lane by lane).

    Parameters
    ----------
    spec
        The loop (:class:`pmsm.loop.engine.LoopSpec`).

    Returns
    -------
    run_blocks
        ``run_blocks(la, runs, cw_size, block, out)`` (``la``: :class:`pmsm.loop.engine.LoopArgs`) runs ``runs`` in
        consecutive blocks of ``block`` runs and writes each run's metrics row into ``out``, as the per-run
        ``run_batch`` does. Releases the GIL.
    """
    pl, es, ct, actuator, sensor = spec
    bp = block_parts(pl, es, actuator, sensor)
    work, start, command, advance, account = bp.work, bp.start, bp.command, bp.advance, bp.account
    n_noise, n_ts, n_acc = bp.n_noise, max(bp.n_state, 1), len(ACC)
    native_c = ct.block_init is not None and ct.block_step is not None
    ctrl_init, ctrl_step = (ct.block_init, ct.block_step) if native_c else _lane_controller(ct.init, ct.step)

    @kernel(nogil=True)
    def run_block(la, runs, cw_size, out):
        pp, tp, ap, ep, cp, x0, P0, F0, ref, load, n_steps, seed = la
        B = runs.shape[0]
        co = ap.co
        z = np.empty(n_noise)
        ST = np.empty(B, dtype=np.uint64)  # each run's plant stream
        X = np.empty((4, B))
        Xn = np.empty((4, B))
        Y = np.empty((2, B))
        Z = np.empty((n_noise, B))
        U = np.zeros((2, B))
        UE = np.zeros((2, B))  # the voltage the estimator is told reaches the motor (pmsm.truth.inverter.compensate)
        UA = np.zeros((2, B))  # the voltage reaching the motor
        TS = np.empty((n_ts, B))  # the truth stages' state
        XH = np.empty((4, B))
        PH = np.empty((4, 4, B))
        NIS = np.empty(B)
        E = np.empty((4, B))
        L = np.empty((4, 4))
        wv = np.empty(4)
        CW = np.zeros((cw_size, B))
        ACC = np.zeros((n_acc, B))  # the runs' accumulators (pmsm.loop.step.ACC), run b's in column b
        LOADS = np.empty(B)
        T = np.zeros(B, dtype=np.int64)
        alive = np.ones(B, dtype=np.bool_)
        bad = np.zeros(B, dtype=np.bool_)
        steps = np.full(B, n_steps, dtype=np.int64)
        pw = work(pp, B)
        ew = start(tp, ep, x0, P0, F0, seed, runs, z, X, Y, TS, XH, PH, ST)
        cw = ctrl_init(cp, CW)
        tail_start = n_steps - n_steps // 4
        lock_start = round(LOCK_START_S / co.dt)
        lock_min = round(LOCK_MIN_S / co.dt)
        n_alive = B
        t = 0
        while t < n_steps and n_alive > 0:
            ctrl_step(cp, CW, cw, XH, PH, X, ref, t, U)
            command(ap, U, Y, UE, ACC, alive)
            LOADS[:] = load[t]
            advance(pp, tp, ap, ep, ew, pw, ST, z, Z, X, Xn, Y, U, UE, UA, TS, XH, PH, NIS, LOADS, True)
            t += 1
            T[:] = t
            if account(ACC, X, XH, PH, U, NIS, E, L, wv, ref, T, alive, tail_start, lock_start, lock_min, bad) > 0:
                for b in range(B):
                    if alive[b] and bad[b]:
                        alive[b] = False
                        steps[b] = t
                        n_alive -= 1
        for b in range(B):
            finish(load_acc(ACC, b), out[b], steps[b], not alive[b], tail_start, lock_min, co.dt)

    @kernel(nogil=True)
    def run_blocks(la, runs, cw_size, block, out):
        n = runs.shape[0]
        for lo in range(0, n, block):
            hi = min(lo + block, n)
            run_block(la, runs[lo:hi], cw_size, out[lo:hi])

    return run_blocks
