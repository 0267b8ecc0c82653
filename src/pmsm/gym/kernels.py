"""The environments' compiled kernels: N runs of one closed loop stepped in blocks, from outside, one sample a call.

The runs are kept in blocks of ``B`` runs laid out as the block engine's (:class:`pmsm.loop.blocks.BlockParts`), every
signal ``[block, component, run]`` (``X`` (nb, 4, B), ``PH`` (nb, 4, 4, B), ...), so that each block is
contiguous; the last block is padded with runs nobody observes. A step of a block is the engine's block pieces
(the drive's command, the truth, the plant, the estimator and the metrics, the same arithmetic run by run as
:func:`pmsm.loop.engine.kernels`' ``run_one``) between the agent's action and the observation. Each run keeps its own
steps done and status (``I``), so runs restart independently: a restart is the run's start alone
(``BlockParts.restart``), after the block step that its own lane then ignores.
"""

from __future__ import annotations

import math
from functools import cache
from typing import NamedTuple

import numpy as np
from numba.typed import List

from pmsm.controllers.observation import write_observation
from pmsm.loop.blocks import BlockParts
from pmsm.loop.step import LOCK_MIN_S, LOCK_START_S, METRICS, finish, load_acc
from pmsm.numerics.jit import inline_kernel, kernel
from pmsm.truth.inverter import limit_dq

__all__ = ["ENDED", "RESET_NEXT", "RUNNING", "EnvState", "compile_env", "scratch"]

# int64 columns of I: steps done, run index, status, study seed, run stride
T_, RUN, STATUS, SEED, STRIDE = 0, 1, 2, 3, 4
NI = 5
RUNNING, RESET_NEXT, ENDED = 0, 1, 2  # status: stepping; resets at its next step (next-step mode); ended
# flags per run and step: terminated, truncated, episode ended (metrics written), reset happened (same step)
TERM, TRUNC, END, RESET = 0, 1, 2, 3


class EnvState(NamedTuple):
    """The runs' state, in blocks (``nb`` blocks of ``B`` runs).

    Attributes
    ----------
    X : ndarray
        (nb, 4, B) the truth ``[i_alpha, i_beta, omega, theta]``.
    Y : ndarray
        (nb, 2, B) the last reading [A].
    XH : ndarray
        (nb, 4, B) the belief's mean.
    PH : ndarray
        (nb, 4, 4, B) the belief's covariance.
    TS : ndarray
        (nb, n_state, B) the truth stages' state.
    ACC : ndarray
        (nb, len(ACC), B) the metric accumulators (:data:`pmsm.loop.step.ACC`).
    CS : ndarray
        (nb, 2, B) cosine and sine of the last observation's angle, the frame of the next d-q action.
    ST : ndarray
        (nb, B) uint64, the plant streams.
    I : ndarray
        (nb B, NI) int64 per run: steps done, run, status, seed, stride.
    """

    X: np.ndarray  # (nb, 4, B) truth
    Y: np.ndarray  # (nb, 2, B) the last reading
    XH: np.ndarray  # (nb, 4, B) belief mean
    PH: np.ndarray  # (nb, 4, 4, B) belief covariance
    TS: np.ndarray  # (nb, n_state, B) the truth stages' state
    ACC: np.ndarray  # (nb, len(ACC), B) the metric accumulators
    CS: np.ndarray  # (nb, 2, B) cosine and sine of the last observation's angle (the next action's frame)
    ST: np.ndarray  # (nb, B) uint64, the plant streams
    I: np.ndarray  # (nb B, NI) int64: steps done, run, status, seed, stride


@cache
def compile_env(bp: BlockParts):
    """The kernels of the environments over one loop's block pieces ``bp``.

    Parameters
    ----------
    bp
        The loop's block pieces (:func:`pmsm.loop.blocks.block_parts`).

    Returns
    -------
    reset_all, reset_some, step
        ``reset_all(P, S, scr) -> W`` starts every run (``W``: each block's estimator work, a typed list);
        ``reset_some(P, S, W, mask, scr, OBS)`` restarts the runs where ``mask`` and writes their observations;
        ``step(P, S, W, A, mode, k_lo, k_hi, scr, OBS, R, FL, FIN, MET) -> code`` steps blocks ``k_lo .. k_hi - 1``
        (``code``: -1, or the first run whose action is not finite, or ``N + i`` for the first run stepped after
        its episode ended with auto-reset disabled; nothing stepped then).
    """
    start, restart, command, advance, account = bp.start, bp.restart, bp.command, bp.advance, bp.account

    @inline_kernel
    def begin(P, S, W, k, b, scr):
        """Run ``I[r, RUN]`` of seed ``I[r, SEED]`` (``r = k B + b``) from its start in lane ``b`` of block ``k``."""
        tp, ep, x0, P0, F0 = P[1], P[3], P[4], P[5], P[6]
        X, Y, XH, PH, TS, ACC, ST, I = S.X, S.Y, S.XH, S.PH, S.TS, S.ACC, S.ST, S.I
        r = k * X.shape[2] + b
        restart(tp, ep, x0, P0, F0, I[r, SEED], I[r, RUN], b, scr[0], X[k], Y[k], TS[k], XH[k], PH[k], ST[k], W[k])
        for j in range(ACC.shape[1]):
            ACC[k, j, b] = 0.0
        I[r, T_] = 0
        I[r, STATUS] = RUNNING

    @inline_kernel
    def emit(P, S, k, b, t, ob, OBS):
        """Lane ``b`` of block ``k``'s observation of sample ``t`` into its row of ``OBS`` (a real run's), and the
        cosine and sine of its angle into ``CS`` (the frame of the next action)."""
        ref, belief, n_preview, lo, hi = P[7], P[10], P[11], P[14], P[15]
        X, XH, PH, CS = S.X, S.XH, S.PH, S.CS
        c, s = write_observation(ob, X[k, :, b], XH[k, :, b], PH[k, :, :, b], ref, t, belief, n_preview, lo, hi)
        CS[k, 0, b] = c
        CS[k, 1, b] = s
        r = k * X.shape[2] + b
        if r < OBS.shape[0]:
            for j in range(ob.shape[0]):
                OBS[r, j] = ob[j]

    @kernel
    def reset_all(P, S, scr):
        tp, ep, x0, P0, F0 = P[1], P[3], P[4], P[5], P[6]
        X, Y, XH, PH, TS, ST, I = S.X, S.Y, S.XH, S.PH, S.TS, S.ST, S.I
        B = X.shape[2]
        W = List()
        for k in range(X.shape[0]):
            runs = I[k * B : (k + 1) * B, RUN].copy()
            W.append(start(tp, ep, x0, P0, F0, I[k * B, SEED], runs, scr[0], X[k], Y[k], TS[k], XH[k], PH[k], ST[k]))
        return W

    @kernel
    def reset_some(P, S, W, mask, scr, OBS):
        X = S.X
        B = X.shape[2]
        for k in range(X.shape[0]):
            for b in range(B):
                if mask[k * B + b]:
                    begin(P, S, W, k, b, scr)
                    emit(P, S, k, b, 0, scr[14], OBS)

    @kernel(nogil=True)
    def step(P, S, W, A, mode, k_lo, k_hi, scr, OBS, R, FL, FIN, MET):
        pp, tp, ap, ep, ref, load, n_steps = P[0], P[1], P[2], P[3], P[7], P[8], P[9]
        q, scale = P[12], P[13]
        X, Y, XH, PH, TS, ACC, CS, ST, I = S.X, S.Y, S.XH, S.PH, S.TS, S.ACC, S.CS, S.ST, S.I
        z, Z, Xn, U, UE, UA, NIS, E, L, wv, LOADS, T, go, bad, ob, was, pw = scr
        co = ap.co
        N = OBS.shape[0]
        B = X.shape[2]
        for r in range(k_lo * B, min(k_hi * B, N)):
            if I[r, STATUS] == RUNNING and not (math.isfinite(A[r, 0]) and math.isfinite(A[r, 1])):
                return r
            if I[r, STATUS] == ENDED:
                return N + r
        tail_start = n_steps - n_steps // 4
        lock_start = round(LOCK_START_S / co.dt)
        lock_min = round(LOCK_MIN_S / co.dt)
        for k in range(k_lo, k_hi):
            for b in range(B):  # the actions, in each run's frame
                r = k * B + b
                was[b] = I[r, STATUS]
                go[b] = was[b] == RUNNING
                T[b] = min(I[r, T_], n_steps - 1)
                LOADS[b] = load[T[b]]
                U[0, b] = 0.0
                U[1, b] = 0.0
                if go[b] and r < N:
                    a0 = min(max(A[r, 0], -1.0), 1.0)
                    a1 = min(max(A[r, 1], -1.0), 1.0)
                    U[0, b], U[1, b] = limit_dq(co, CS[k, 0, b], CS[k, 1, b], a0 * scale, a1 * scale)
            same = True
            for b in range(1, B):
                same = same and T[b] == T[0]
            command(ap, U, Y[k], UE, ACC[k], go)
            advance(pp, tp, ap, ep, W[k], pw, ST[k], z, Z, X[k], Xn, Y[k], U, UE, UA, TS[k], XH[k], PH[k], NIS,
                    LOADS, same)  # fmt: skip
            for b in range(B):
                T[b] = I[k * B + b, T_] + 1
            account(ACC[k], X[k], XH[k], PH[k], U, NIS, E, L, wv, ref, T, go, tail_start, lock_start, lock_min, bad)
            for b in range(B):
                r = k * B + b
                if r < N:
                    for j in range(4):
                        FL[r, j] = False
                if was[b] == RESET_NEXT:  # next-step auto-reset: the action was ignored
                    I[r, RUN] += I[r, STRIDE]
                    begin(P, S, W, k, b, scr)
                    emit(P, S, k, b, 0, ob, OBS)
                    if r < N:
                        R[r] = 0.0
                        FL[r, RESET] = True
                    continue
                if not go[b]:
                    continue
                t = T[b]
                I[r, T_] = t
                qu = q * (U[0, b] * U[0, b] + U[1, b] * U[1, b])
                if bad[b]:
                    rew = -qu if math.isfinite(qu) else 0.0
                else:
                    dw = X[k, 2, b] - ref[t]
                    rew = -(dw * dw + qu)
                emit(P, S, k, b, t, ob, OBS)
                ended = bad[b] or t >= n_steps
                if r < N:
                    R[r] = rew
                    FL[r, TERM] = bad[b]
                    FL[r, TRUNC] = t >= n_steps and not bad[b]
                    FL[r, END] = ended
                    if ended:
                        finish(load_acc(ACC[k], b), MET[r], t, bad[b], tail_start, lock_min, co.dt)
                if not ended:
                    continue
                if mode == 0:
                    I[r, STATUS] = RESET_NEXT
                elif mode == 1:  # same-step auto-reset: the final observation aside, the next run's first
                    if r < N:
                        for j in range(OBS.shape[1]):
                            FIN[r, j] = OBS[r, j]
                        for j in range(4):
                            MET[r, len(METRICS) + j] = X[k, j, b]  # the final true state
                        FL[r, RESET] = True
                    I[r, RUN] += I[r, STRIDE]
                    begin(P, S, W, k, b, scr)
                    emit(P, S, k, b, 0, ob, OBS)
                else:
                    I[r, STATUS] = ENDED
        return -1

    return reset_all, reset_some, step


def scratch(bp: BlockParts, pp: tuple, B: int, dim: int) -> tuple:
    """One thread's scratch for blocks of ``B`` runs and observations of ``dim`` values (``step``'s ``scr``; the
    last entry is the plant's block scratch for the plant parameters ``pp``).

    Parameters
    ----------
    bp : BlockParts
        The loop's block pieces.
    pp : tuple
        The plant's parameters.
    B : int
        Runs per block.
    dim : int
        Values per observation.

    Returns
    -------
    tuple
        The scratch arrays, in the order ``step`` takes them (one tuple per thread: threads share none).
    """
    return (np.empty(bp.n_noise), np.empty((bp.n_noise, B)), np.empty((4, B)), np.zeros((2, B)), np.zeros((2, B)),
            np.zeros((2, B)), np.empty(B), np.empty((4, B)), np.empty((4, 4)), np.empty(4), np.empty(B),
            np.zeros(B, dtype=np.int64), np.zeros(B, dtype=np.bool_), np.zeros(B, dtype=np.bool_),
            np.empty(dim, dtype=np.float32), np.zeros(B, dtype=np.int64), bp.work(pp, B))  # fmt: skip
