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
PI cascade's last stage (:func:`pmsm.truth.inverter.limit_dq`), then the engine's limit as for every controller;
from there the loop is the engine's own compiled block pieces (:class:`pmsm.loop.blocks.BlockParts`, made of the
per-run pieces of :mod:`pmsm.loop.step`): the truth's actuator stages, plant and sensor stages, the estimator's update;
the runs are stepped in blocks of up to :data:`pmsm.loop.engine.BLOCK` (:mod:`pmsm.gym.kernels`). The reward is the
study's loss per step, ``-((omega_{t+1} - omega_bar_{t+1})^2 + q |u_t|^2)``, so an episode's return is
``-(J_omega + q J_u)``.
An episode is truncated at the horizon and terminated when the truth, the belief or the voltage becomes
non-finite (the engine's divergence; the step's reward is then ``-q |u_t|^2``, as the study counts it).

Observation (float32; :attr:`PMSMEnv.observation_names`). ``observe="belief"``: the belief's mean as
``i_d, i_q`` (the currents in the estimated frame), ``omega``, ``cos theta``, ``sin theta``; the covariance
entries the controllers use, ``P[omega, omega]``, ``P[theta, theta]``, ``P[omega, theta]``; the request
``omega_bar_t`` and ``preview`` samples of it ahead (``omega_bar_{t+k}``, held at the horizon).
``observe="true"``: the true state in the same form, without covariance (the oracle's view). Values are
clipped to the space's finite bounds, a non-finite one (a diverged run) reads 0.

Seeds are the study's random streams (:mod:`pmsm.numerics.rng`). ``reset(seed=s)`` starts run 0 of the study with seed
``s`` (``options={"run": r}``: run ``r``); each later ``reset()`` the next run (``r + run_stride``). The vector
env with ``reset(seed=s)`` runs runs ``0 .. N-1`` of seed ``s``, and sub-environment ``i`` continues with runs
``i + N, i + 2N, ...``: the same runs, truths and noise as ``run_study(seed=s)`` (common random numbers), so a
policy's runs pair with PI's run by run. ``reset(seed=[s_0, ..])`` follows gymnasium's per-environment seeds
instead: sub-environment ``i`` runs runs ``0, 1, ..`` of seed ``s_i``, as ``N`` single environments would. With
the same seed and run, the PI cascade's d-q voltages replayed through the environment give the trajectory
and metrics of :func:`pmsm.loop.simulation.simulate` bit for bit (tests/test_gym.py; exact where the action scale is
a power of two, since ``x / 100 * 100`` is not always ``x``).

``info``: ``state`` (the true ``x_{t}``, float64), ``run`` and ``seed``; at an episode's end also ``metrics``
(the study's :data:`pmsm.loop.engine.METRICS` row of the run: ``speed_loss``, ``lost_lock_s``, ...), ``loss``,
``wrong_direction``, ``lost_lock`` and ``diverged``.
"""

from __future__ import annotations

import gymnasium

from pmsm.controllers.observation import OBSERVE, observation_names
from pmsm.gym.env import PMSMEnv
from pmsm.gym.vector import PMSMVectorEnv

__all__ = ["ENV_IDS", "OBSERVE", "PMSMEnv", "PMSMVectorEnv", "observation_names"]

#: The registered environment ids and their ``observe``.
ENV_IDS = {"pmsm/Sensorless-v0": "belief", "pmsm/Oracle-v0": "true"}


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
