"""The plug-in contracts that let any estimator run with any controller and plant, unedited engine.

A plug-in is a small frozen record of compiled (numba) pure functions plus a Python factory for their
parameters. The engine (:mod:`pmsm.loop.engine`) closes over the functions and compiles one closed loop per
combination; it never looks inside a plug-in's parameters or work arrays.

Shared signals, all ``float64``:

- ``x`` (4,), the true state ``[i_alpha, i_beta, omega, theta]``; ``u`` (2,) the input.
- The *belief* every estimator publishes after each step: ``xh`` (4,) the mean and ``Ph`` (4, 4) the
  covariance, in the same state order. An estimator that treats the currents as measured inputs (the
  reduced EKF) publishes the measured currents with zero variance, so controllers always find the
  currents they need in ``xh[:2]``.
- ``ws``: an estimator's per-run work, whatever its ``init`` returns (a tuple of scratch arrays,
  square-root factors, particles); the engine passes it back to ``step`` untouched, so a step
  allocates nothing. A controller's ``ws`` is a zero-initialised ``float64`` array of ``work_size``.

Contracts::

    Plant.step(pp, x, u, T_L, z, x_next)        # u: the voltage reaching the motor; T_L: the sample's load;
                                                # z: n_noise standard normals (z[:4] process, z[4:6] sensor)
    Estimator.init(ep, x0, P0, y0, xh, Ph, st) -> ws  # x(0|0) from the prior; y0 the sample at t = 0;
                                                # st: the run's own random stream (pmsm.numerics.rng.ESTIMATOR)
    Estimator.step(ep, xh, Ph, ws, u, y) -> NIS # predict with u_t, update with y_{t+1}
    Estimator.aux(ep, ws, out)                  # out (len(AUX),): extra estimates for trajectories
    Controller.init(cp, ws)
    Controller.step(cp, ws, xh, Ph, x, ref, t, u)  # writes u_t; ref[k] = omega_bar_k for k = 0..N (read
                                                # ref[min(t + k, N)] for a preview); x is for oracles only

Block forms (optional; :mod:`pmsm.loop.blocks`). The same steps for a block of B runs at once, every signal laid
out ``[component, run]``: ``X`` (4, B), ``U`` (2, B), ``Z`` (n_noise, B), ``XH`` (4, B), ``PH`` (4, 4, B). A
block step must do, run by run, exactly the arithmetic of the single step (tests/loop/test_blocks.py checks every
registered plug-in that has one, bit for bit); a loop whose plug-ins all have one runs in blocks::

    Plant.block_init(pp, B) -> W                # optional: the block's scratch (None: W is 0)
    Plant.block_step(pp, X, U, T_L, Z, X_next, W)
    Estimator.block_init(ep, x0, P0, Y0, XH, PH, streams) -> W  # streams (B,) uint64: each run's ESTIMATOR
                                                # stream state; W: the block's work (scratch), any tuple
    Estimator.block_step(ep, XH, PH, W, U, Y, NIS)  # NIS (B,) written
    Controller.block_init(cp, CW) -> W          # CW (work_size, B): the runs' controller states (zeroed)
    Controller.block_step(cp, CW, W, XH, PH, X, ref, t, U)

Truth stages (:class:`Stage`, registered in :data:`pmsm.plugins.registry.STAGES`, composed in registry order by
:mod:`pmsm.loop.step`). A stage is one non-ideality of the truth on scalars of one run, with ``s`` its per-run state
(``float64``, ``state_size`` values, zeroed at the run's start; a view, so a stage writes into it)::

    actuator: Stage.step(p, s, u_alpha, u_beta, i_alpha, i_beta) -> (u_alpha, u_beta)
        # the voltage on its way from the drive (limited, compensated) to the motor; i: the true currents at t
    sensor:   Stage.step(p, s, y_alpha, y_beta, z0, z1) -> (y_alpha, y_beta)
        # the reading, from the true currents on; z0, z1: the sample's two sensor normals

A stage's block form is its single form lane by lane (:func:`pmsm.loop.step.block_chain`), so it is bit for bit the
per-run path by construction (tests/test_stages.py checks every registered stage).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pmsm.numerics.jit import kernel

__all__ = ["AUX", "STAGE_KINDS", "Controller", "Estimator", "Plant", "Stage", "no_aux", "one_float"]

#: What an estimator may publish beside its belief (recorded in trajectories; NaN where it has none):
#: the load torque estimate and its variance (load-aware filters), and the posterior mass near the
#: mirror hypothesis ``theta_hat + pi`` (filters that can hold two modes).
AUX = ("T_L_hat", "var_T_L", "mirror_mass")


@kernel
def no_aux(ep, ws, out) -> None:
    """The default :attr:`Estimator.aux`: nothing beyond the belief.

    Parameters
    ----------
    ep : tuple
        The estimator's parameters (unused).
    ws : tuple
        The estimator's per-run work (unused).
    out : ndarray
        (len(AUX),), filled with NaN.
    """
    for i in range(out.shape[0]):
        out[i] = math.nan


@dataclass(frozen=True)
class Plant:
    """A plant plug-in: the true motor's discrete-time step (module docstring: the contract of ``step``).

    Attributes
    ----------
    name : str
        The registry name (``--estimator`` and the like, study keys).
    description : str
        One line for listings.
    step : callable
        ``step(pp, x, u, T_L, z, x_next)``, compiled.
    make_params : callable
        ``(plant config, **options) -> params``.
    n_noise : int
        Standard normals drawn per step (``z[:4]`` process, ``z[4:6]`` sensor).
    options : tuple of str
        Keyword options of ``make_params``, set by the scenario's truth.
    block_step : callable or None
        The block form of ``step`` (None: the plant runs lane by lane from ``step``).
    block_init : callable or None
        ``(pp, B) -> W``, the block form's scratch (None: it needs none).
    """

    name: str
    description: str
    step: Any
    make_params: Callable[..., tuple]  # (plant config, **options) -> params
    n_noise: int = 6
    options: tuple[str, ...] = ()  # keyword options of make_params, set by the scenario's truth
    block_step: Any = None  # the block form of ``step`` (None: the plant runs lane by lane from ``step``)
    block_init: Any = None  # (pp, B) -> the block form's scratch; None: it needs none


@dataclass(frozen=True)
class Estimator:
    """An estimator plug-in: its belief's initialisation and its step (module docstring: the contracts).

    Attributes
    ----------
    name : str
        The registry name (``--estimator`` and the like, study keys).
    description : str
        One line for listings.
    init : callable
        ``init(ep, x0, P0, y0, xh, Ph, st) -> ws``, compiled.
    step : callable
        ``step(ep, xh, Ph, ws, u, y) -> NIS``, compiled.
    make_params : callable
        ``(config, **options) -> params``; raises ValueError on bad options.
    nees_start : int
        The belief's states from this index on are estimated (NEES is taken over them).
    options : tuple of str
        Keyword options of ``make_params`` (``--eopt``).
    aux : callable
        ``(ep, ws, out) -> None``: fills :data:`AUX`, called only when a trajectory is recorded.
    covariance : bool
        False: ``Ph`` is a stated fixed covariance, not a belief (NEES is reported as NaN).
    block_init, block_step : callable or None
        The block forms of ``init`` and ``step`` (None: the per-run path only).
    """

    name: str
    description: str
    init: Any
    step: Any
    make_params: Callable[..., tuple]  # (config, **options) -> params; raises ValueError on bad options
    nees_start: int = 0  # the belief's states from this index on are estimated (NEES is taken over them)
    options: tuple[str, ...] = ()  # keyword options of make_params
    aux: Any = no_aux  # (ep, ws, out) -> None: fills AUX (called only when a trajectory is recorded)
    covariance: bool = True  # False: Ph is a stated fixed covariance, not a belief (NEES reported as NaN)
    block_init: Any = None  # the block forms of init and step (None: per-run path only)
    block_step: Any = None


def one_float(params: tuple) -> int:
    """The default :attr:`Controller.work_size`: one float of per-run state, for controllers that keep none.

    Parameters
    ----------
    params : tuple
        The controller's parameters (unused).

    Returns
    -------
    int
        1.
    """
    return 1


@dataclass(frozen=True)
class Controller:
    """A controller plug-in: the input ``u_t`` from the belief and the speed request (module docstring).

    Attributes
    ----------
    name : str
        The registry name (``--estimator`` and the like, study keys).
    description : str
        One line for listings.
    init : callable
        ``init(cp, ws)``, compiled: the run's controller state.
    step : callable
        ``step(cp, ws, xh, Ph, x, ref, t, u)``, compiled: writes ``u_t``.
    make_params : callable
        ``(config, **options) -> params``; raises ValueError on bad options.
    work_size : callable
        ``params -> int``: values of the per-run state ``ws`` (zero-initialised ``float64``).
    options : tuple of str
        Keyword options of ``make_params`` (``--copt``).
    block_init, block_step : callable or None
        The block forms of ``init`` and ``step`` (None: the per-run path only).
    """

    name: str
    description: str
    init: Any
    step: Any
    make_params: Callable[..., tuple]  # (config, **options) -> params; raises ValueError on bad options
    work_size: Callable[[tuple], int] = one_float
    options: tuple[str, ...] = ()
    block_init: Any = None  # the block forms of init and step (None: per-run path only)
    block_step: Any = None


#: Where a truth stage acts: on the voltage from the drive to the motor, or on the currents' reading.
STAGE_KINDS = ("actuator", "sensor")


@dataclass(frozen=True)
class Stage:
    """One non-ideality of the truth (module docstring: the contract of ``step``).

    Attributes
    ----------
    name : str
        The registry name (``--estimator`` and the like, study keys).
    description : str
        One line for listings.
    kind : str
        One of :data:`STAGE_KINDS`: where the stage acts.
    step : callable
        ``step(p, s, a0, a1, b0, b1) -> (a0, a1)``, an inline kernel.
    make_params : callable
        ``(scenario, config) -> params``; None: the truth has no such stage (it is left out of the loop).
    state_size : int
        Per-run state values (a delay's memory), zeroed at the start of a run.
    options : type or None
        A pydantic model of the stage's parameters in a scenario file, ``[truth.stages.<name>]``: a stage added
        by a plug-in gets its parameters there, validated by this model, with no field added to the scenario
        format (the seed's stages have their own keys). ``make_params`` finds them, validated and dumped, in
        ``scenario.truth.stages[name]`` (:meth:`pmsm.truth.scenarios.Truth.stage_options`).
    """

    name: str
    description: str
    kind: str  # one of STAGE_KINDS
    step: Any
    make_params: Callable[..., tuple | None]  # (scenario, config) -> params; None: the truth has no such stage
    state_size: int = 0  # per-run state values (a delay's memory), zeroed at the start of a run
    options: Any = None  # a pydantic model of its [truth.stages.<name>] table; None: it takes none there
