"""The single environment: one closed-loop run of a study with the agent as its controller (:mod:`pmsm.gym`)."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces

from pmsm.gym.core import Core, study_seed
from pmsm.io.checks import check_count, check_index
from pmsm.model.params import DriveConfig
from pmsm.truth.scenarios import Scenario

__all__ = ["PMSMEnv"]


class PMSMEnv(gymnasium.Env):
    """One sensorless closed-loop run with the agent as the controller (module docstring).

    Parameters
    ----------
    scenario
        A library scenario's name or a scenario file (``.toml``), or a :class:`pmsm.truth.scenarios.Scenario`.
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
        self.run_stride = check_count(run_stride, "run_stride", 1, 2**62)
        self._core = Core(1, scenario, estimator, plant, config, estimator_options, horizon_s, q, observe, preview,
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
        self._obs, self._state, self._flags = c.OBS[0], c.X[0, :, 0], c.FL[0]  # views, copied out each step

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode: run 0 of the study with ``seed`` (``options={"run": r}``: run ``r``), else the next run.

        Parameters
        ----------
        seed : int or None
            The study's seed, in [0, 2^63); None: the current study's (the first time, one drawn from
            ``np_random``).
        options : dict or None
            ``{"run": r}`` to start run ``r``; no other key.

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
            self.seed_ = study_seed(self.np_random)
        if run is not None:
            self.run = check_index(run, "options['run']")
        else:
            self.run = 0 if self.run is None else self.run + self.run_stride
        c = self._core
        one = np.ones(1, dtype=np.int64)
        c.start(one * self.seed_, one * self.run, one * self.run_stride, None)
        return c.OBS[0].copy(), {"state": c.X[0, :, 0].copy(), "run": self.run, "seed": self.seed_}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply ``action`` (u_d, u_q in units of ``action_scale``, clipped to [-1, 1]) for one sample.

        Parameters
        ----------
        action : array_like
            (2,) ``u_d, u_q`` in the frame of the last observation's angle, in units of ``action_scale``.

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
