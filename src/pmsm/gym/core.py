"""The arrays and compiled kernels behind both environments (:mod:`pmsm.gym`): ``n`` runs of one closed loop,
kept in blocks (:mod:`pmsm.gym.kernels`), and the checks of the environments' arguments."""

from __future__ import annotations

import itertools
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from pmsm.controllers.observation import OBSERVE, observation_bounds, observation_names
from pmsm.gym.kernels import ENDED, NI, RUN, RUNNING, SEED, STATUS, STRIDE, EnvState, compile_env, scratch
from pmsm.io.checks import check_count, check_number
from pmsm.loop.blocks import block_parts
from pmsm.loop.engine import BLOCK
from pmsm.loop.simulation import loop_steps, prepare_loop
from pmsm.loop.step import ACC, METRICS
from pmsm.model.params import DriveConfig
from pmsm.truth.scenarios import Scenario

__all__ = ["Core", "entry_point", "study_seed"]

_MAX_PREVIEW = 10_000


def entry_point(dispatcher, args: tuple):
    """``dispatcher``'s compiled code for ``args``' types, called without numba's type dispatch (which costs more
    than a step of the loop: about 10 us for the loop's parameters); the dispatcher itself where numba keeps no
    entry point. Only for arguments of exactly these types (the environments' own arrays).

    Parameters
    ----------
    dispatcher : numba dispatcher
        A compiled kernel, already called once with ``args`` (so that the overload exists).
    args : tuple
        The arguments whose types select the overload.

    Returns
    -------
    callable
        The overload's entry point, or ``dispatcher``.
    """
    from numba import typeof

    try:
        return dispatcher.overloads[tuple(typeof(a) for a in args)].entry_point
    except (AttributeError, KeyError):  # pragma: no cover - another numba version
        return dispatcher


def check_choice(value: object, name: str, choices: tuple) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}")


class Core:
    """The arrays and compiled kernels behind both environments: ``n`` runs of one closed loop.

    The arguments are checked here, once for both environments; their meaning is that of
    :class:`pmsm.gym.env.PMSMEnv`'s.

    Parameters
    ----------
    n : int
        Runs held (1 for :class:`pmsm.gym.env.PMSMEnv`); the last block is padded with runs nobody observes.
    scenario : str or Scenario
        The scenario, by name or file, or as a record.
    estimator : str
        The estimator whose belief is observed.
    plant : str or None
        The truth's plant (None: the scenario's).
    config : DriveConfig or None
        The nominal drive (None: the default drive).
    estimator_options : dict or None
        The estimator's options (as ``--eopt``).
    horizon_s : float or None
        Episode length [s] (None: the scenario's horizon).
    q : float
        Weight of the input energy in the reward [(rad/s)^2/V^2], >= 0.
    observe : str
        ``"belief"`` or ``"true"`` (:data:`pmsm.controllers.observation.OBSERVE`).
    preview : int
        Samples of the request ahead in the observation, 0 to 10 000.
    action_scale : float or None
        The voltage of an action of 1 [V] (None: the drive's ``u_max``).
    mode : int
        At an episode's end: 0 reset at the next step, 1 reset in the same step, 2 no reset.
    threads : int
        Threads that step the blocks, 1 to 256.
    """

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
        check_choice(observe, "observe", OBSERVE)
        preview = check_count(preview, "preview", 0, _MAX_PREVIEW)
        q = check_number(q, "q")
        # the controller slot of the loop is unused: the agent is the controller
        loop = prepare_loop(scenario, estimator, "pi", plant, config, None, estimator_options)
        self.loop = loop
        self.n_steps = loop_steps(loop, horizon_s)
        co = loop.ap.co
        self.scale = co.u_max if action_scale is None else check_number(action_scale, "action_scale", strict=True)
        self.observe, self.preview, self.mode = observe, preview, mode
        self.threads = check_count(threads, "threads", 1, 256)
        self.q = q
        self.names = observation_names(observe, preview)
        self.low, self.high = observation_bounds(observe, preview)
        ref, load = loop.profiles(self.n_steps)
        sc = loop.scenario
        self.P = (
            loop.pp, loop.tp, loop.ap, loop.ep, sc.x0, sc.P0, loop.F0, ref, load, self.n_steps,
            observe == "belief", preview, q, self.scale, self.low, self.high,
        )  # fmt: skip
        spec = loop.spec
        bp = block_parts(spec.plant, spec.estimator, spec.actuator, spec.sensor)
        B = min(BLOCK, n)
        nb = -(-n // B)  # the last block padded with runs nobody observes
        self.B = B
        self.S = EnvState(
            np.zeros((nb, 4, B)), np.zeros((nb, 2, B)), np.zeros((nb, 4, B)), np.zeros((nb, 4, 4, B)),
            np.zeros((nb, max(bp.n_state, 1), B)), np.zeros((nb, len(ACC), B)), np.zeros((nb, 2, B)),
            np.zeros((nb, B), dtype=np.uint64), np.zeros((nb * B, NI), dtype=np.int64),
        )  # fmt: skip
        self.X, self.I = self.S[0], self.S[8]
        self.I[:, STRIDE] = 1
        dim = len(self.names)
        self.OBS = np.zeros((n, dim), dtype=np.float32)
        self.R = np.zeros(n)
        self.FL = np.zeros((n, 4), dtype=np.bool_)
        self.FIN = np.zeros((n, dim), dtype=np.float32)
        self.MET = np.zeros((n, len(METRICS) + 4))
        self.A = np.zeros((n, 2))
        self._reset_all, self._reset_some, self._step = compile_env(bp)
        self._scr = [scratch(bp, loop.pp, B, dim) for _ in range(self.threads)]
        self.W = None  # each block's estimator work (a typed list), made by the first start
        self._fast_step = None
        self._action_shape = (2,) if n == 1 else (n, 2)
        self._A_in = self.A[0] if n == 1 else self.A  # where a step's action is copied to (a view of A)
        self._pool: ThreadPoolExecutor | None = None

    def states(self) -> np.ndarray:
        """The runs' true states (n, 4), a copy.

        Returns
        -------
        ndarray
            (n, 4) ``[i_alpha, i_beta, omega, theta]`` per run.
        """
        return self.X.transpose(0, 2, 1).reshape(-1, 4)[: self.OBS.shape[0]].copy()

    def start(self, seeds: np.ndarray, runs: np.ndarray, strides: np.ndarray, mask: np.ndarray | None) -> None:
        """(Re)start the runs where ``mask`` (all: None) at ``runs`` of ``seeds``; their observations in ``OBS``.

        Parameters
        ----------
        seeds : ndarray
            (n,) int64, each environment's study seed.
        runs : ndarray
            (n,) int64, the run of that study each starts.
        strides : ndarray
            (n,) int64, how far the run index moves at an auto-reset.
        mask : ndarray or None
            (n,) bool, the environments to restart (None: all).
        """
        n = self.OBS.shape[0]
        sel = np.ones(n, dtype=np.bool_) if mask is None else mask
        I = self.I[:n]
        I[sel, SEED] = seeds[sel]
        I[sel, RUN] = runs[sel]
        I[sel, STRIDE] = strides[sel]
        m = np.zeros(self.I.shape[0], dtype=np.bool_)  # the padding's runs start with the first reset
        m[:n] = sel
        if self.W is None:
            self.W = self._reset_all(self.P, self.S, self._scr[0])
            m[n:] = True
        self._reset_some(self.P, self.S, self.W, m, self._scr[0], self.OBS)

    def step(self, action: Any) -> None:
        """Every run one sample on with ``action``; observations, rewards and flags in ``OBS``, ``R``, ``FL``.

        One thread calls the kernel's entry point directly (numba's dispatch costs more than a step); more threads
        split the blocks, after the checks the single kernel would make.

        Parameters
        ----------
        action : array_like
            (2,) for one run, else (n, 2): ``u_d, u_q`` in units of ``action_scale``; must be finite.
        """
        n = self.OBS.shape[0]
        if type(action) is not np.ndarray or action.shape != self._action_shape:
            action = np.asarray(action, dtype=np.float64)
            if action.shape != self._action_shape:
                want = "(2,)" if n == 1 else f"({n}, 2)"
                raise ValueError(f"action must have shape {want} (u_d, u_q per run), got {action.shape}")
        self._A_in[...] = action
        nb = self.X.shape[0]
        if self.threads == 1 or nb < 2 * self.threads:
            if self._fast_step is None:
                self._args = (self.P, self.S, self.W, self.A, self.mode, 0, nb, self._scr[0],
                              self.OBS, self.R, self.FL, self.FIN, self.MET)  # fmt: skip
                code = self._step(*self._args)
                self._fast_step = entry_point(self._step, self._args)
            else:
                code = self._fast_step(*self._args)
            if code != -1:
                self._check(code)
            return
        status = self.I[:n, STATUS]
        bad = ~np.isfinite(self.A).all(axis=1) & (status == RUNNING)
        if bad.any():
            self._check(int(np.argmax(bad)))
        if (status == ENDED).any():
            self._check(n + int(np.argmax(status == ENDED)))
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=self.threads)
        bounds = np.linspace(0, nb, self.threads + 1).astype(int)  # blocks per thread
        before, after = (self.P, self.S, self.W, self.A, self.mode), (self.OBS, self.R, self.FL)
        futures = [
            self._pool.submit(self._step, *before, int(lo), int(hi), self._scr[k], *after, self.FIN, self.MET)
            for k, (lo, hi) in enumerate(itertools.pairwise(bounds))
        ]
        for f in futures:
            f.result()

    def close(self) -> None:
        """Shut the thread pool down (a later step starts another)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def _check(self, code: int) -> None:
        n = self.OBS.shape[0]
        if code == -1:
            return
        if code < n:
            what = "action" if n == 1 else f"action[{code}]"
            raise ValueError(f"{what} must be finite, got {self.A[code].tolist()}; pass voltages in [-1, 1]")
        which = "the episode" if n == 1 else f"sub-environment {code - n}'s episode"
        raise ValueError(f"{which} has ended (autoreset is disabled); call reset() before stepping it")

    def metrics(self, i: int) -> dict[str, float]:
        """The metrics of run ``i``'s last finished episode, with its loss.

        Parameters
        ----------
        i : int
            The environment's index.

        Returns
        -------
        dict of str to float
            Each of :data:`pmsm.loop.step.METRICS`, and ``loss = speed_loss + q input_energy``.
        """
        m = {name: float(self.MET[i, j]) for j, name in enumerate(METRICS)}
        m["loss"] = m["speed_loss"] + self.q * m["input_energy"]
        return m


def study_seed(env_rng: np.random.Generator) -> int:
    """A study seed drawn from the environment's generator, for a reset given no seed.

    Parameters
    ----------
    env_rng : numpy.random.Generator
        The environment's ``np_random``.

    Returns
    -------
    int
        A seed in ``[0, 2^63 - 1)``.
    """
    return int(env_rng.integers(0, 2**63 - 1))
