"""pmsm as a Gymnasium environment: learn sensorless control on the realistic truth, at Monte Carlo speed.

:class:`PMSMEnv` (``gymnasium.Env``) is one closed-loop run of a study with the controller taken out: the agent
sees what a controller sees and chooses the voltage. :class:`PMSMVectorEnv` (``gymnasium.vector.VectorEnv``) steps
``num_envs`` runs in one compiled call. Importing this module registers ``pmsm/Sensorless-v0`` (the belief) and
``pmsm/Oracle-v0`` (the true state), each with its vector entry point (``gymnasium.make_vec(...,
vectorization_mode="vector_entry_point")``). gymnasium is an optional dependency (``pip install "pmsm[gym]"``):
``import pmsm`` does not import it.

Step. At sample ``t`` the agent sees the observation of ``x(t|t)`` and the request, and acts; its action
``a`` (2,) is the d-q voltage in the estimated frame (the angle of the belief's mean; with ``observe="true"``
the true angle) in units of ``action_scale`` (default the drive's voltage limit ``u_max``), clipped to
``[-1, 1]``. The voltage is the inverse Park transform of ``a * action_scale`` within the limit, exactly the
PI cascade's last stage (:func:`pmsm.inverter.limit_dq`), then the engine's limit as for every controller;
from there the loop is the engine's own compiled pieces (:class:`pmsm.engine.LoopParts`): the inverter's delay
and dead time, the truth's plant and sensor, the estimator's update. The reward is the study's loss per step,
``-((omega_{t+1} - omega_bar_{t+1})^2 + q |u_t|^2)``, so an episode's return is ``-(J_omega + q J_u)``.
An episode is truncated at the horizon and terminated when the truth, the belief or the voltage becomes
non-finite (the engine's divergence; the step's reward is then ``-q |u_t|^2``, as the study counts it).

Observation (float32; :attr:`PMSMEnv.observation_names`). ``observe="belief"``: the belief's mean as
``i_d, i_q`` (the currents in the estimated frame), ``omega``, ``cos theta``, ``sin theta``; the covariance
entries the controllers use, ``P[omega, omega]``, ``P[theta, theta]``, ``P[omega, theta]``; the request
``omega_bar_t`` and ``preview`` samples of it ahead (``omega_bar_{t+k}``, held at the horizon).
``observe="true"``: the true state in the same form, without covariance (the oracle's view). Values are
clipped to the space's finite bounds, a non-finite one (a diverged run) reads 0.

Seeds are the study's random streams (:mod:`pmsm.rng`). ``reset(seed=s)`` starts run 0 of the study with seed
``s`` (``options={"run": r}``: run ``r``); each later ``reset()`` the next run (``r + run_stride``). The vector
env with ``reset(seed=s)`` runs runs ``0 .. N-1`` of seed ``s``, and sub-environment ``i`` continues with runs
``i + N, i + 2N, ...``: the same runs, truths and noise as ``run_study(seed=s)`` (common random numbers), so a
policy's runs pair with PI's run by run. ``reset(seed=[s_0, ..])`` follows gymnasium's per-environment seeds
instead: sub-environment ``i`` runs runs ``0, 1, ..`` of seed ``s_i``, as ``N`` single environments would. With
the same seed and run, the PI cascade's d-q voltages replayed through the environment give the trajectory
and metrics of :func:`pmsm.simulation.simulate` bit for bit (tests/test_gym.py; exact where the action scale is
a power of two, since ``x / 100 * 100`` is not always ``x``).

``info``: ``state`` (the true ``x_{t}``, float64), ``run`` and ``seed``; at an episode's end also ``metrics``
(the study's :data:`pmsm.engine.METRICS` row of the run: ``speed_loss``, ``lost_lock_s``, ...), ``loss``,
``wrong_direction``, ``lost_lock`` and ``diverged``.
"""

from __future__ import annotations

import itertools
import math
from concurrent.futures import ThreadPoolExecutor
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from numba.typed import List

from pmsm.engine import ACC, ACC_ZERO, LOCK_MIN_S, LOCK_START_S, METRICS, diverging, loop_parts
from pmsm.inverter import compensate, limit_dq, saturate
from pmsm.jit import inline_kernel, kernel
from pmsm.observation import OBSERVE, observation_bounds, observation_names, write_observation
from pmsm.params import DriveConfig
from pmsm.rng import ESTIMATOR, PLANT, new_stream, stream_key
from pmsm.scenarios import Scenario
from pmsm.simulation import Loop, check_index, loop_steps, prepare_loop

__all__ = ["ENV_IDS", "OBSERVE", "PMSMEnv", "PMSMVectorEnv", "observation_names"]

#: The registered environment ids and their ``observe``.
ENV_IDS = {"pmsm/Sensorless-v0": "belief", "pmsm/Oracle-v0": "true"}

_MAX_PREVIEW = 10_000
_MAX_ENVS = 1 << 20

# per-run state, float64 columns: truth x, reading y, belief xh, Ph, the delayed command, the metric sums, frame
_X, _Y, _XH, _PH, _UP, _ACC = 0, 4, 6, 10, 26, 28
_CS = _ACC + len(ACC)  # the cosine and sine of the last observation's angle
_NF = _CS + 2
# int64 columns: steps done, run index, status, study seed, run stride
_T, _RUN, _STATUS, _SEED, _STRIDE = 0, 1, 2, 3, 4
_NI = 5
_RUNNING, _RESET_NEXT, _ENDED = 0, 1, 2  # status: stepping; resets at its next step (next-step mode); ended
# flags per run and step: terminated, truncated, episode ended (metrics written), reset happened (same step)
_TERM, _TRUNC, _END, _RESET = 0, 1, 2, 3
_MODES = {AutoresetMode.NEXT_STEP: 0, AutoresetMode.SAME_STEP: 1, AutoresetMode.DISABLED: 2}


# --- compiled kernels ------------------------------------------------------------------------------------------


@inline_kernel
def _load_run(F, i, x, y, xh, Ph, up):
    """Run ``i``'s state from its row of ``F`` into the scratch arrays."""
    for k in range(4):
        x[k] = F[i, _X + k]
        xh[k] = F[i, _XH + k]
        for j in range(4):
            Ph[k, j] = F[i, _PH + 4 * k + j]
    y[0] = F[i, _Y]
    y[1] = F[i, _Y + 1]
    up[0] = F[i, _UP]
    up[1] = F[i, _UP + 1]


@inline_kernel
def _store_run(F, i, x, y, xh, Ph, up):
    """The scratch arrays into run ``i``'s row of ``F``."""
    for k in range(4):
        F[i, _X + k] = x[k]
        F[i, _XH + k] = xh[k]
        for j in range(4):
            F[i, _PH + 4 * k + j] = Ph[k, j]
    F[i, _Y] = y[0]
    F[i, _Y + 1] = y[1]
    F[i, _UP] = up[0]
    F[i, _UP + 1] = up[1]


@inline_kernel
def _emit(OBS, F, i, ob, x, xh, Ph, ref, t, belief, n_preview, lo, hi) -> None:
    """Run ``i``'s observation into its row of ``OBS`` (through a scratch row: no view per run and step), and the
    cosine and sine of its angle into ``F`` (the frame of the next action)."""
    F[i, _CS], F[i, _CS + 1] = write_observation(ob, x, xh, Ph, ref, t, belief, n_preview, lo, hi)
    for k in range(ob.shape[0]):
        OBS[i, k] = ob[k]


@inline_kernel
def _load_acc(F, i):
    """Run ``i``'s metric accumulators (:data:`pmsm.engine.ACC`) as the engine's tuple."""
    a = _ACC
    return (F[i, a], F[i, a + 1], F[i, a + 2], F[i, a + 3], F[i, a + 4], F[i, a + 5], F[i, a + 6], F[i, a + 7],
            F[i, a + 8], F[i, a + 9], F[i, a + 10])  # fmt: skip


@inline_kernel
def _store_acc(F, i, acc) -> None:
    for k in range(len(acc)):
        F[i, _ACC + k] = acc[k]


def _compile_env(parts):
    start, advance, count_input, accumulate, finish, n_z = parts

    @kernel
    def begin(P, F, I, ST, i, scr):
        """Run ``I[i, _RUN]`` of seed ``I[i, _SEED]`` from its start: returns the estimator's work."""
        sp, ep, x0, P0, F0 = P[1], P[3], P[4], P[5], P[6]
        z, x, y, xh, Ph, up = scr[0], scr[1], scr[3], scr[4], scr[5], scr[6]
        seed = I[i, _SEED]
        run = I[i, _RUN]
        st = scr[12]
        st[0] = stream_key(seed, run, PLANT)
        ws = start(sp, ep, x0, P0, F0, st, new_stream(seed, run, ESTIMATOR), z, x, y, xh, Ph)
        ST[i] = st[0]
        up[:] = 0.0
        _store_run(F, i, x, y, xh, Ph, up)
        _store_acc(F, i, ACC_ZERO)
        I[i, _T] = 0
        I[i, _STATUS] = _RUNNING
        return ws

    @kernel
    def reset_all(P, F, I, ST, scr):
        """A new work list for every run, each from its start."""
        ws = List()
        for i in range(F.shape[0]):
            ws.append(begin(P, F, I, ST, i, scr))
        return ws

    @kernel
    def reset_some(P, F, I, ST, W, mask, scr, OBS):
        """Runs where ``mask`` from their start (their next run where one had begun); their observations."""
        ref, belief, n_preview, lo, hi = P[7], P[10], P[11], P[14], P[15]
        x, y, xh, Ph, up, ob = scr[1], scr[3], scr[4], scr[5], scr[6], scr[13]
        for i in range(F.shape[0]):
            if mask[i]:
                W[i] = begin(P, F, I, ST, i, scr)
                _load_run(F, i, x, y, xh, Ph, up)
                _emit(OBS, F, i, ob, x, xh, Ph, ref, 0, belief, n_preview, lo, hi)

    @kernel(nogil=True)
    def step(P, F, I, ST, W, A, mode, lo_i, hi_i, scr, OBS, R, FL, FIN, MET):
        """Step runs ``lo_i .. hi_i - 1`` with actions ``A`` (N, 2); returns -1, or the first run whose action is
        not finite (nothing stepped), or ``N + i`` for the first run stepped after its episode ended (auto-reset
        disabled; nothing stepped)."""
        pp, sp, ap, ep, ref, load, n_steps = P[0], P[1], P[2], P[3], P[7], P[8], P[9]
        belief, n_preview, q, scale, lo, hi = P[10], P[11], P[12], P[13], P[14], P[15]
        z, x, x_next, y, xh, Ph, up, ua, u, err, L, wv, st, ob, ue = scr
        co = ap.co
        N = F.shape[0]
        for i in range(lo_i, hi_i):
            if I[i, _STATUS] == _RUNNING and not (math.isfinite(A[i, 0]) and math.isfinite(A[i, 1])):
                return i
            if I[i, _STATUS] == _ENDED:
                return N + i
        tail_start = n_steps - n_steps // 4
        lock_start = round(LOCK_START_S / co.dt)
        lock_min = round(LOCK_MIN_S / co.dt)
        for i in range(lo_i, hi_i):
            for k in range(4):
                FL[i, k] = False
            if I[i, _STATUS] == _RESET_NEXT:  # next-step auto-reset: the action is ignored
                I[i, _RUN] += I[i, _STRIDE]
                W[i] = begin(P, F, I, ST, i, scr)
                _load_run(F, i, x, y, xh, Ph, up)
                _emit(OBS, F, i, ob, x, xh, Ph, ref, 0, belief, n_preview, lo, hi)
                R[i] = 0.0
                FL[i, _RESET] = True
                continue
            _load_run(F, i, x, y, xh, Ph, up)
            t = I[i, _T]
            c = F[i, _CS]  # the frame of the observation the action answers
            s = F[i, _CS + 1]
            a0 = min(max(A[i, 0], -1.0), 1.0)
            a1 = min(max(A[i, 1], -1.0), 1.0)
            u[0], u[1] = limit_dq(co, c, s, a0 * scale, a1 * scale)
            saturate(co, u)
            u[0], u[1], ue[0], ue[1] = compensate(ap, u[0], u[1], y[0], y[1])  # the drive's, as in the engine
            acc = count_input(_load_acc(F, i), u)
            st[0] = ST[i]
            nis = advance(pp, sp, ap, ep, W[i], st, z, x, x_next, y, u, ue, ua, up, xh, Ph, load[t])
            ST[i] = st[0]
            t += 1
            bad = diverging(x, xh, Ph, u)
            qu = q * (u[0] * u[0] + u[1] * u[1])
            if bad:
                R[i] = -qu if math.isfinite(qu) else 0.0
            else:
                acc = accumulate(acc, x, xh, Ph, err, L, wv, nis, ref[t], t, tail_start, lock_start, lock_min)
                dw = x[2] - ref[t]
                R[i] = -(dw * dw + qu)
            _store_run(F, i, x, y, xh, Ph, up)
            _store_acc(F, i, acc)
            I[i, _T] = t
            FL[i, _TERM] = bad
            FL[i, _TRUNC] = t >= n_steps and not bad
            _emit(OBS, F, i, ob, x, xh, Ph, ref, t, belief, n_preview, lo, hi)
            if bad or t >= n_steps:
                FL[i, _END] = True
                finish(acc, MET[i], t, bad, tail_start, lock_min, co.dt)
                if mode == 0:
                    I[i, _STATUS] = _RESET_NEXT
                elif mode == 1:  # same-step auto-reset: the final observation aside, the next run's first
                    for k in range(OBS.shape[1]):
                        FIN[i, k] = OBS[i, k]
                    for k in range(4):
                        MET[i, len(METRICS) + k] = x[k]  # the final true state
                    I[i, _RUN] += I[i, _STRIDE]
                    W[i] = begin(P, F, I, ST, i, scr)
                    _load_run(F, i, x, y, xh, Ph, up)
                    _emit(OBS, F, i, ob, x, xh, Ph, ref, 0, belief, n_preview, lo, hi)
                    FL[i, _RESET] = True
                else:
                    I[i, _STATUS] = _ENDED
        return -1

    return reset_all, reset_some, step, n_z


_ENV_KERNELS: dict[tuple, tuple] = {}


def _env_kernels(loop: Loop):
    parts = loop_parts(loop.spec.plant, loop.spec.estimator, loop.spec.ideal_sensor)
    key = tuple(parts)
    if key not in _ENV_KERNELS:
        _ENV_KERNELS[key] = _compile_env(parts)
    return _ENV_KERNELS[key]


def _entry_point(dispatcher, args: tuple):
    """``dispatcher``'s compiled code for ``args``' types, called without numba's type dispatch (which costs more
    than a step of the loop: about 10 us for the loop's parameters); the dispatcher itself where numba keeps no
    entry point. Only for arguments of exactly these types (the environments' own arrays)."""
    from numba import typeof

    try:
        return dispatcher.overloads[tuple(typeof(a) for a in args)].entry_point
    except (AttributeError, KeyError):  # pragma: no cover - another numba version
        return dispatcher


# --- the shared core --------------------------------------------------------------------------------------------


def _check_choice(value: object, name: str, choices: tuple) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}")


def _check_int(value: object, name: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


def _check_number(value: object, name: str, positive: bool) -> float:
    ok = isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)
    if not (ok and math.isfinite(value) and (value > 0 if positive else value >= 0)):
        raise ValueError(f"{name} must be a finite number {'> 0' if positive else '>= 0'}, got {value!r}")
    return float(value)


class _Core:
    """The arrays and compiled kernels behind both environments: ``n`` runs of one closed loop."""

    def __init__(
        self,
        n: int,
        scenario: str | Scenario,
        estimator: str,
        plant: str | None,
        config: DriveConfig | None,
        estimator_options: dict | None,
        horizon_s: float | None,
        q: float,
        observe: str,
        preview: int,
        action_scale: float | None,
        mode: int,
        threads: int,
    ) -> None:
        _check_choice(observe, "observe", OBSERVE)
        preview = _check_int(preview, "preview", 0, _MAX_PREVIEW)
        q = _check_number(q, "q", positive=False)
        # the controller slot of the loop is unused: the agent is the controller
        loop = prepare_loop(scenario, estimator, "pi", plant, config, None, estimator_options)
        self.loop = loop
        self.n_steps = loop_steps(loop, horizon_s)
        co = loop.ap.co
        self.scale = co.u_max if action_scale is None else _check_number(action_scale, "action_scale", True)
        self.observe, self.preview, self.mode = observe, preview, mode
        self.threads = _check_int(threads, "threads", 1, 256)
        self.q = q
        self.names = observation_names(observe, preview)
        self.low, self.high = observation_bounds(observe, preview)
        ref, load = loop.profiles(self.n_steps)
        sc = loop.scenario
        self.P = (
            loop.pp, loop.sp, loop.ap, loop.ep, sc.x0, sc.P0, loop.F0, ref, load, self.n_steps,
            observe == "belief", preview, q, self.scale, self.low, self.high,
        )  # fmt: skip
        self.F = np.zeros((n, _NF))
        self.I = np.zeros((n, _NI), dtype=np.int64)
        self.ST = np.zeros(n, dtype=np.uint64)  # each run's plant stream
        dim = len(self.names)
        self.OBS = np.zeros((n, dim), dtype=np.float32)
        self.R = np.zeros(n)
        self.FL = np.zeros((n, 4), dtype=np.bool_)
        self.FIN = np.zeros((n, dim), dtype=np.float32)
        self.MET = np.zeros((n, len(METRICS) + 4))
        self.A = np.zeros((n, 2))
        self._reset_all, self._reset_some, self._step, n_z = _env_kernels(loop)
        self._scr = [self._scratch(n_z, dim) for _ in range(self.threads)]
        self.W = None  # the runs' estimator work (a typed list), made by the first start
        self._fast_step = None
        self._action_shape = (2,) if n == 1 else (n, 2)
        self._A_in = self.A[0] if n == 1 else self.A  # where a step's action is copied to (a view of A)
        self._pool: ThreadPoolExecutor | None = None

    @staticmethod
    def _scratch(n_z: int, dim: int) -> tuple:
        # z, x, x_next, y, xh, Ph, up, ua, u, err, L, wv, the plant stream, an observation, ue
        return (np.empty(n_z), np.empty(4), np.empty(4), np.empty(2), np.empty(4), np.empty((4, 4)), np.empty(2),
                np.empty(2), np.empty(2), np.empty(4), np.empty((4, 4)), np.empty(4), np.empty(1, dtype=np.uint64),
                np.empty(dim, dtype=np.float32), np.empty(2))  # fmt: skip

    def start(self, seeds: np.ndarray, runs: np.ndarray, strides: np.ndarray, mask: np.ndarray | None) -> None:
        """(Re)start the runs where ``mask`` (all: None) at ``runs`` of ``seeds``; their observations in ``OBS``."""
        sel = slice(None) if mask is None else mask
        self.I[sel, _SEED] = seeds[sel]
        self.I[sel, _RUN] = runs[sel]
        self.I[sel, _STRIDE] = strides[sel]
        if self.W is None:
            self.W = self._reset_all(self.P, self.F, self.I, self.ST, self._scr[0])
            mask = np.ones(self.F.shape[0], dtype=np.bool_)
            self._reset_some(self.P, self.F, self.I, self.ST, self.W, mask, self._scr[0], self.OBS)
            return
        m = np.ones(self.F.shape[0], dtype=np.bool_) if mask is None else mask
        self._reset_some(self.P, self.F, self.I, self.ST, self.W, m, self._scr[0], self.OBS)

    def step(self, action: Any) -> None:
        n = self.F.shape[0]
        if type(action) is not np.ndarray or action.shape != self._action_shape:
            action = np.asarray(action, dtype=np.float64)
            if action.shape != self._action_shape:
                want = "(2,)" if n == 1 else f"({n}, 2)"
                raise ValueError(f"action must have shape {want} (u_d, u_q per run), got {action.shape}")
        self._A_in[...] = action
        if self.threads == 1 or n < 2 * self.threads:
            if self._fast_step is None:
                self._args = (self.P, self.F, self.I, self.ST, self.W, self.A, self.mode, 0, n, self._scr[0],
                              self.OBS, self.R, self.FL, self.FIN, self.MET)  # fmt: skip
                code = self._step(*self._args)
                self._fast_step = _entry_point(self._step, self._args)
            else:
                code = self._fast_step(*self._args)
            if code != -1:
                self._check(code)
            return
        bad = ~np.isfinite(self.A).all(axis=1) & (self.I[:, _STATUS] == _RUNNING)
        if bad.any():
            self._check(int(np.argmax(bad)))
        if (self.I[:, _STATUS] == _ENDED).any():
            self._check(n + int(np.argmax(self.I[:, _STATUS] == _ENDED)))
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=self.threads)
        bounds = np.linspace(0, n, self.threads + 1).astype(int)
        before, after = (self.P, self.F, self.I, self.ST, self.W, self.A, self.mode), (self.OBS, self.R, self.FL)
        futures = [
            self._pool.submit(self._step, *before, int(lo), int(hi), self._scr[k], *after, self.FIN, self.MET)
            for k, (lo, hi) in enumerate(itertools.pairwise(bounds))
        ]
        for f in futures:
            f.result()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def _check(self, code: int) -> None:
        n = self.F.shape[0]
        if code == -1:
            return
        if code < n:
            what = "action" if n == 1 else f"action[{code}]"
            raise ValueError(f"{what} must be finite, got {self.A[code].tolist()}; pass voltages in [-1, 1]")
        which = "the episode" if n == 1 else f"sub-environment {code - n}'s episode"
        raise ValueError(f"{which} has ended (autoreset is disabled); call reset() before stepping it")

    def metrics(self, i: int) -> dict[str, float]:
        m = {name: float(self.MET[i, j]) for j, name in enumerate(METRICS)}
        m["loss"] = m["speed_loss"] + self.q * m["input_energy"]
        return m


def _study_seed(env_rng: np.random.Generator) -> int:
    return int(env_rng.integers(0, 2**63 - 1))


# --- the single environment -------------------------------------------------------------------------------------


class PMSMEnv(gymnasium.Env):
    """One sensorless closed-loop run with the agent as the controller (module docstring).

    Parameters
    ----------
    scenario
        A library scenario's name or a scenario file (``.toml``), or a :class:`pmsm.scenarios.Scenario`.
    estimator
        The estimator whose belief the agent sees (``pmsm estimators``).
    plant
        The truth's plant, overriding the scenario's (None: the scenario's).
    config
        The nominal drive (None: the default drive).
    estimator_options
        The estimator's options (as ``--eopt``), e.g. ``{"particles": 256}``.
    horizon_s
        Episode length [s] (None: the scenario's horizon); the episode is truncated there.
    q
        Weight of the input energy in the reward [(rad/s)^2 / V^2].
    observe
        ``"belief"`` (the estimator's) or ``"true"`` (the oracle's view; the action frame is then the true one).
    preview
        Samples of the request ahead in the observation.
    action_scale
        The voltage [V] of an action of 1 (None: the drive's limit ``u_max``).
    run_stride
        How far the run index moves between episodes (1: runs 0, 1, 2, ...).
    render_mode
        None (nothing is rendered).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(
        self,
        scenario: str | Scenario = "seed-ptheta-1",
        estimator: str = "ekf",
        *,
        plant: str | None = None,
        config: DriveConfig | None = None,
        estimator_options: dict | None = None,
        horizon_s: float | None = None,
        q: float = 1e-4,
        observe: str = "belief",
        preview: int = 0,
        action_scale: float | None = None,
        run_stride: int = 1,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (PMSMEnv renders nothing), got {render_mode!r}")
        self.run_stride = _check_int(run_stride, "run_stride", 1, 2**62)
        self._core = _Core(1, scenario, estimator, plant, config, estimator_options, horizon_s, q, observe, preview,
                           action_scale, mode=2, threads=1)  # fmt: skip
        c = self._core
        self.observation_names = c.names
        self.observation_space = spaces.Box(c.low, c.high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.n_steps = c.n_steps
        self.dt = c.loop.dt
        self.action_scale = c.scale
        self.seed_: int | None = None
        self.run: int | None = None
        self._obs, self._state, self._flags = c.OBS[0], c.F[0, _X : _X + 4], c.FL[0]  # views, copied out each step

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode: run 0 of the study with ``seed`` (``options={"run": r}``: run ``r``), else the next run.

        Returns
        -------
        observation, info
            The first observation (float32) and ``{"state", "run", "seed"}``.
        """
        super().reset(seed=seed)
        opts = dict(options or {})
        run = opts.pop("run", None)
        if opts:
            raise ValueError(f"reset options may hold only 'run', got {', '.join(map(repr, opts))}")
        if seed is not None:
            self.seed_ = check_index(seed, "seed")
            self.run = None
        elif self.seed_ is None:
            self.seed_ = _study_seed(self.np_random)
        if run is not None:
            self.run = check_index(run, "options['run']")
        else:
            self.run = 0 if self.run is None else self.run + self.run_stride
        c = self._core
        one = np.ones(1, dtype=np.int64)
        c.start(one * self.seed_, one * self.run, one * self.run_stride, None)
        return c.OBS[0].copy(), {"state": c.F[0, _X : _X + 4].copy(), "run": self.run, "seed": self.seed_}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply ``action`` (u_d, u_q in units of ``action_scale``, clipped to [-1, 1]) for one sample.

        Returns
        -------
        observation, reward, terminated, truncated, info
            As gymnasium's; ``info`` holds ``state`` (the true state after the step) and, at the episode's end,
            ``metrics``, ``loss``, ``wrong_direction``, ``lost_lock`` and ``diverged``.
        """
        if self.run is None:
            raise ValueError("call reset() before step()")
        c = self._core
        c.step(action)
        term, trunc, end, _ = self._flags.tolist()
        info: dict[str, Any] = {"state": self._state.copy()}
        if end:
            m = c.metrics(0)
            info.update(metrics=m, loss=m["loss"], wrong_direction=m["wrong_direction"] == 1.0,
                        lost_lock=m["lost_lock"] == 1.0, diverged=m["diverged"] == 1.0)  # fmt: skip
        return self._obs.copy(), c.R.item(), term, trunc, info


# --- the vector environment -------------------------------------------------------------------------------------


class PMSMVectorEnv(VectorEnv):
    """``num_envs`` sensorless closed-loop runs stepped in one compiled call (module docstring).

    Parameters
    ----------
    num_envs
        Runs stepped together.
    scenario, estimator, plant, config, estimator_options, horizon_s, q, observe, preview, action_scale
        As for :class:`PMSMEnv`.
    autoreset_mode
        gymnasium's :class:`~gymnasium.vector.AutoresetMode` (or its value): ``NEXT_STEP`` (default: the step after
        an episode's end starts the next run and ignores its action), ``SAME_STEP`` (the next run starts at once;
        the ended run's observation and info are in ``info["final_obs"]``, ``info["final_info"]``) or ``DISABLED``
        (``reset(options={"reset_mask": mask})`` restarts the ended ones).
    threads
        Threads that step slices of the runs (the kernel releases the GIL).
    render_mode
        None (nothing is rendered).
    """

    def __init__(
        self,
        num_envs: int = 1024,
        scenario: str | Scenario = "seed-ptheta-1",
        estimator: str = "ekf",
        *,
        plant: str | None = None,
        config: DriveConfig | None = None,
        estimator_options: dict | None = None,
        horizon_s: float | None = None,
        q: float = 1e-4,
        observe: str = "belief",
        preview: int = 0,
        action_scale: float | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        threads: int = 1,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (PMSMVectorEnv renders nothing), got {render_mode!r}")
        n = _check_int(num_envs, "num_envs", 1, _MAX_ENVS)
        modes = {m.value: m for m in AutoresetMode}
        mode = modes.get(autoreset_mode, autoreset_mode) if isinstance(autoreset_mode, str) else autoreset_mode
        if mode not in _MODES:
            raise ValueError(f"autoreset_mode must be one of {', '.join(map(repr, modes))}, got {autoreset_mode!r}")
        self._core = _Core(n, scenario, estimator, plant, config, estimator_options, horizon_s, q, observe, preview,
                           action_scale, mode=_MODES[mode], threads=threads)  # fmt: skip
        c = self._core
        self.num_envs = n
        self.metadata = {"autoreset_mode": mode, "render_modes": []}
        self.render_mode = None
        self.observation_names = c.names
        self.single_observation_space = spaces.Box(c.low, c.high, dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Box(np.tile(c.low, (n, 1)), np.tile(c.high, (n, 1)), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(n, 2), dtype=np.float32)
        self.n_steps = c.n_steps
        self.dt = c.loop.dt
        self.action_scale = c.scale
        self._started = False

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        """Start every sub-environment (``options={"reset_mask": mask}``: those where ``mask``).

        ``seed=s``: runs ``0 .. N-1`` of the study with seed ``s``; ``seed=[s_0, ..]``: run 0 of seed ``s_i`` in
        sub-environment ``i``; None: each sub-environment's next run (the first time, of a random seed).
        ``options={"run": runs}`` (N,): these runs instead (e.g. the same runs for every candidate of a search).

        Returns
        -------
        observations, infos
            (N, dim) float32, and ``{"state", "run", "seed"}`` arrays with their masks.
        """
        n = self.num_envs
        opts = dict(options or {})
        mask = opts.pop("reset_mask", None)
        run = opts.pop("run", None)
        if opts:
            raise ValueError(f"reset options may hold only 'reset_mask' and 'run', got {', '.join(map(repr, opts))}")
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != (n,) or mask.dtype != np.bool_:
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},), got {mask.shape}")
            if not self._started:
                raise ValueError("reset() with no reset_mask first: the sub-environments have not started")
        c = self._core
        I = c.I
        if isinstance(seed, list | tuple | np.ndarray):
            if len(seed) != n:
                raise ValueError(f"seed must be an integer or a list of {n}, one per sub-environment; got {len(seed)}")
            seeds = np.array([check_index(s, f"seed[{i}]") for i, s in enumerate(seed)], dtype=np.int64)
            self._np_random, self._np_random_seed = seeding.np_random(int(seeds[0]))
            runs, strides = np.zeros(n, dtype=np.int64), np.ones(n, dtype=np.int64)
        elif seed is not None:
            s = check_index(seed, "seed")
            self._np_random, self._np_random_seed = seeding.np_random(s)
            seeds = np.full(n, s, dtype=np.int64)
            runs, strides = np.arange(n, dtype=np.int64), np.full(n, n, dtype=np.int64)
        elif not self._started:
            s = _study_seed(self.np_random)
            seeds = np.full(n, s, dtype=np.int64)
            runs, strides = np.arange(n, dtype=np.int64), np.full(n, n, dtype=np.int64)
        else:
            seeds, strides = I[:, _SEED].copy(), I[:, _STRIDE].copy()
            runs = I[:, _RUN] + strides
        if run is not None:
            runs = np.asarray(run)
            if runs.shape != (n,) or runs.dtype.kind not in "iu" or (runs < 0).any():
                raise ValueError(f"options['run'] must be {n} run indices (integers >= 0), one per sub-environment")
            runs = runs.astype(np.int64)
        c.start(seeds, runs, strides, mask)
        self._started = True
        sel = np.ones(n, dtype=np.bool_) if mask is None else mask
        infos = {"state": c.F[:, _X : _X + 4].copy(), "run": I[:, _RUN].copy(), "seed": I[:, _SEED].copy()}
        for k in list(infos):
            infos["_" + k] = sel.copy()
        return c.OBS.copy(), infos

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step every sub-environment with ``actions`` (N, 2).

        Returns
        -------
        observations, rewards, terminations, truncations, infos
            As gymnasium's vector environments; ``infos["state"]`` (N, 4) every step, and where an episode ended
            ``metrics`` (N, len(METRICS)), ``loss``, ``wrong_direction``, ``lost_lock``, ``diverged`` with their masks
            (``SAME_STEP``: inside ``final_info``, with ``final_obs``).
        """
        if not self._started:
            raise ValueError("call reset() before step()")
        c = self._core
        c.step(actions)
        FL = c.FL
        n = self.num_envs
        infos: dict[str, Any] = {"state": c.F[:, _X : _X + 4].copy(), "_state": np.ones(n, dtype=np.bool_)}
        ended = FL[:, _END]
        if ended.any():
            k = len(METRICS)
            met = c.MET[:, :k].copy()
            end = {
                "metrics": met,
                "loss": met[:, METRICS.index("speed_loss")] + c.q * met[:, METRICS.index("input_energy")],
                "wrong_direction": met[:, METRICS.index("wrong_direction")] == 1.0,
                "lost_lock": met[:, METRICS.index("lost_lock")] == 1.0,
                "diverged": met[:, METRICS.index("diverged")] == 1.0,
            }
            if self._core.mode == 1:
                end["state"] = c.MET[:, k : k + 4].copy()
                for key in list(end):
                    end["_" + key] = ended.copy()
                infos["final_obs"] = c.FIN.copy()
                infos["_final_obs"] = ended.copy()
                infos["final_info"] = end
                infos["_final_info"] = ended.copy()
            else:
                for key in list(end):
                    infos[key] = end[key]
                    infos["_" + key] = ended.copy()
        return c.OBS.copy(), c.R.copy(), FL[:, _TERM].copy(), FL[:, _TRUNC].copy(), infos

    def close_extras(self, **kwargs: Any) -> None:
        """Stop the stepping threads (where ``threads > 1``)."""
        self._core.close()


def _register() -> None:
    for env_id, observe in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                env_id,
                entry_point="pmsm.gym:PMSMEnv",
                vector_entry_point="pmsm.gym:PMSMVectorEnv",
                kwargs={"observe": observe},
                disable_env_checker=False,
            )


_register()
