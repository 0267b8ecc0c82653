"""The vector environment: ``num_envs`` closed-loop runs stepped in blocks in one compiled call (:mod:`pmsm.gym`)."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv

from pmsm.gym.core import Core, study_seed
from pmsm.gym.kernels import END, RUN, SEED, STRIDE, TERM, TRUNC
from pmsm.io.checks import check_count, check_index
from pmsm.loop.step import METRICS
from pmsm.model.params import DriveConfig
from pmsm.truth.scenarios import Scenario

__all__ = ["PMSMVectorEnv"]

_MAX_ENVS = 1 << 20
_MODES = {AutoresetMode.NEXT_STEP: 0, AutoresetMode.SAME_STEP: 1, AutoresetMode.DISABLED: 2}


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
        n = check_count(num_envs, "num_envs", 1, _MAX_ENVS)
        modes = {m.value: m for m in AutoresetMode}
        mode = modes.get(autoreset_mode, autoreset_mode) if isinstance(autoreset_mode, str) else autoreset_mode
        if mode not in _MODES:
            raise ValueError(f"autoreset_mode must be one of {', '.join(map(repr, modes))}, got {autoreset_mode!r}")
        self._core = Core(n, scenario, estimator, plant, config, estimator_options, horizon_s, q, observe, preview,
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

        Parameters
        ----------
        seed : int, list of int or None
            One study's seed, one seed per sub-environment, or None (above).
        options : dict or None
            ``"reset_mask"`` (N,) bool and ``"run"`` (N,) int, both optional.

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
        I = c.I[:n]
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
            s = study_seed(self.np_random)
            seeds = np.full(n, s, dtype=np.int64)
            runs, strides = np.arange(n, dtype=np.int64), np.full(n, n, dtype=np.int64)
        else:
            seeds, strides = I[:, SEED].copy(), I[:, STRIDE].copy()
            runs = I[:, RUN] + strides
        if run is not None:
            runs = np.asarray(run)
            if runs.shape != (n,) or runs.dtype.kind not in "iu" or (runs < 0).any():
                raise ValueError(f"options['run'] must be {n} run indices (integers >= 0), one per sub-environment")
            runs = runs.astype(np.int64)
        c.start(seeds, runs, strides, mask)
        self._started = True
        sel = np.ones(n, dtype=np.bool_) if mask is None else mask
        infos = {"state": c.states(), "run": I[:, RUN].copy(), "seed": I[:, SEED].copy()}
        for k in list(infos):
            infos["_" + k] = sel.copy()
        return c.OBS.copy(), infos

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step every sub-environment with ``actions`` (N, 2).

        Parameters
        ----------
        actions : array_like
            (N, 2) ``u_d, u_q`` per sub-environment, in units of ``action_scale``.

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
        infos: dict[str, Any] = {"state": c.states(), "_state": np.ones(n, dtype=np.bool_)}
        ended = FL[:, END]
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
        return c.OBS.copy(), c.R.copy(), FL[:, TERM].copy(), FL[:, TRUNC].copy(), infos

    def close_extras(self, **kwargs: Any) -> None:
        """Stop the stepping threads (where ``threads > 1``).

        Parameters
        ----------
        **kwargs
            What gymnasium's ``close`` passes on (unused).
        """
        self._core.close()
