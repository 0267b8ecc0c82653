"""The user-facing layer over the engine: Monte Carlo studies, single trajectories, offline filtering.

Everything here validates its inputs (``ValueError`` with one line saying what is wrong), resolves
plug-in names, builds the numba-friendly parameters, and calls the compiled kernels of
:mod:`pmsm.loop.engine`. Example::

    from pmsm.loop.simulation import run_study
    res = run_study("seed-ptheta-1", estimator="ekf", controller="pi", runs=200, seed=0)
    res.summary["wrong_direction"], res.per_run["loss"][:5]
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from pmsm.controllers import CONTROLLERS
from pmsm.estimators import ESTIMATORS
from pmsm.io.checks import check_count, check_index, check_number, check_seed
from pmsm.loop.columns import per_run_rows, summarize
from pmsm.loop.engine import METRICS, TRAJECTORY, LoopArgs, LoopSpec, kernels, offline_kernel, run_parallel
from pmsm.loop.step import TruthParams
from pmsm.model.params import DriveConfig, coeffs, psd_factor
from pmsm.plugins.contracts import AUX, STAGE_KINDS, Controller, Estimator, Plant
from pmsm.plugins.registry import PLANTS, STAGES, Registry
from pmsm.truth.inverter import ActuatorParams
from pmsm.truth.scenarios import Scenario, get_scenario

__all__ = [
    "MAX_STEPS",
    "Loop",
    "StudyResult",
    "Trajectory",
    "available_memory",
    "check_memory",
    "diverged_at",
    "estimate_offline",
    "format_bytes",
    "horizon_steps",
    "loop_steps",
    "offline_memory",
    "prepare_loop",
    "profile_memory",
    "run_study",
    "simulate",
    "study_memory",
    "trajectory_memory",
]

#: The longest run, in samples (2^53: every sample index and ``t dt`` stay exact in float64).
MAX_STEPS = 2**53


def _pick(table: Registry, name: str | object):
    return table.pick(name) if isinstance(name, str) else name


def _options(plugin: Controller | Estimator, what: str, options: dict | None) -> dict:
    opts = dict(options or {})
    unknown = sorted(set(opts) - set(plugin.options))
    if unknown:
        raise ValueError(
            f"{what} {plugin.name!r} has no option {unknown[0]!r}; "
            f"its options are {', '.join(plugin.options) or 'none'}"
        )
    return opts


@dataclass(frozen=True)
class Loop:
    """A closed loop ready to run: the resolved plug-ins, their parameters and the scenario (:func:`prepare_loop`).

    Attributes
    ----------
    spec : LoopSpec
        The plug-ins and the truth's stages.
    scenario : Scenario
        The resolved scenario.
    pp : tuple
        The plant's parameters (the truth).
    tp : TruthParams
        The truth stages' parameters, one entry per stage of ``spec``'s chains.
    ap : ActuatorParams
        The drive's voltage limit and dead-time compensation.
    ep : tuple
        The estimator's parameters (nominal).
    cp : tuple
        The controller's parameters (nominal).
    F0 : ndarray
        (4, 4) with ``F0 F0' = P0``, the scenario's prior covariance.
    cw_size : int
        Values of a run's controller state.
    T_L : float
        Constant load torque of the drive configuration, added to the scenario's profile [N m].
    """

    spec: LoopSpec
    scenario: Scenario
    pp: tuple  # plant (truth)
    tp: TruthParams  # the truth's stages (actuator and sensor), one entry per stage of spec's chains
    ap: ActuatorParams  # the drive's voltage limit and dead-time compensation
    ep: tuple  # estimator (nominal)
    cp: tuple  # controller (nominal)
    F0: np.ndarray
    cw_size: int
    T_L: float  # constant load of the drive configuration, added to the scenario's profile

    @property
    def dt(self) -> float:
        """The sample time [s]."""
        return self.ap.co.dt

    def profiles(self, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """The request ``omega_bar_t`` (t = 0..N) and the plant's load ``T_L,t`` (t = 0..N-1).

        Parameters
        ----------
        n_steps : int
            Steps ``N`` of a run.

        Returns
        -------
        ref : ndarray
            (N + 1,) the speed request [rad/s].
        load : ndarray
            (N,) the load torque [N m], the drive's constant load included.
        """
        ref = np.ascontiguousarray(self.scenario.reference.sample(n_steps + 1, self.dt))
        load = self.scenario.load.sample(n_steps, self.dt)
        if self.T_L != 0.0:
            load = load + self.T_L
        return ref, np.ascontiguousarray(load)

    def args(self, n_steps: int, seed: int) -> LoopArgs:
        """The compiled loops' leading arguments for ``n_steps`` samples of the study with ``seed``.

        Parameters
        ----------
        n_steps : int
            Steps ``N`` of a run.
        seed : int
            The study's seed.

        Returns
        -------
        LoopArgs
            The arguments, in the kernels' order.
        """
        ref, load = self.profiles(n_steps)
        sc = self.scenario
        return LoopArgs(self.pp, self.tp, self.ap, self.ep, self.cp, sc.x0, sc.P0, self.F0, ref, load, n_steps, seed)


def prepare_loop(
    scenario: str | Scenario,
    estimator: str | Estimator,
    controller: str | Controller,
    plant: str | Plant | None,
    config: DriveConfig | None,
    controller_options: dict | None,
    estimator_options: dict | None = None,
) -> Loop:
    """Resolve the plug-ins and build their parameters: the plant, sensor and inverter from the scenario's
    truth (its motor parameters over the nominal drive), the estimator and controller from the nominal.

    Parameters
    ----------
    scenario : str or Scenario
        The scenario, by name or as a record (:mod:`pmsm.truth.scenarios`).
    estimator : str or Estimator
        The estimator, by registry name or as a plug-in.
    controller : str or Controller
        The controller, by registry name or as a plug-in.
    plant : str, Plant or None
        The truth's motor model (None: the scenario's).
    config : DriveConfig or None
        The nominal drive (None: the defaults).
    controller_options : dict or None
        Keyword options of the controller's ``make_params`` (``--copt``).
    estimator_options : dict or None
        Keyword options of the estimator's ``make_params`` (``--eopt``).

    Returns
    -------
    Loop
        The loop, ready for :func:`pmsm.loop.engine.kernels` and :meth:`Loop.args`.
    """
    sc = get_scenario(scenario)
    est = _pick(ESTIMATORS, estimator)
    ctrl = _pick(CONTROLLERS, controller)
    truth = sc.truth
    pl = _pick(PLANTS, truth.plant if plant is None else plant)
    config = config or DriveConfig()
    cp = ctrl.make_params(config, **_options(ctrl, "controller", controller_options))
    ep = est.make_params(config, **_options(est, "estimator", estimator_options))
    try:
        plant_config = truth.plant_config(config)
    except ValueError as e:
        raise ValueError(f"scenario {sc.name!r}: {e}") from None
    plant_opts = {"n_sub": truth.n_sub} if "n_sub" in pl.options else {}
    stages = {kind: [] for kind in STAGE_KINDS}
    params = {kind: [] for kind in STAGE_KINDS}
    for name in STAGES:  # the truth's stages, in the registry's order
        stage = STAGES[name]
        p = stage.make_params(sc, config)
        if p is not None:
            stages[stage.kind].append(stage)
            params[stage.kind].append(p)
    return Loop(
        spec=LoopSpec(pl, est, ctrl, tuple(stages["actuator"]), tuple(stages["sensor"])),
        scenario=sc,
        pp=pl.make_params(plant_config, **plant_opts),
        tp=TruthParams(tuple(params["actuator"]), tuple(params["sensor"])),
        ap=ActuatorParams(
            coeffs(config),
            float(truth.inverter.dead_time_voltage),
            int(truth.delay_samples),
            float(sc.compensation.dead_time_voltage),
            float(sc.compensation.current_band),
            bool(sc.compensation.precompensate),
        ),
        ep=ep,
        cp=cp,
        F0=psd_factor(sc.P0),
        cw_size=int(ctrl.work_size(cp)),
        T_L=float(config.T_L),
    )


def horizon_steps(horizon_s: float, dt: float) -> int:
    """Samples in a horizon of ``horizon_s`` seconds (4 to :data:`MAX_STEPS`); ``ValueError`` saying why not.

    Parameters
    ----------
    horizon_s : float
        The horizon [s], finite and positive.
    dt : float
        The sample time [s].

    Returns
    -------
    int
        ``round(horizon_s / dt)``.
    """
    h = horizon_s
    number = isinstance(h, int | float | np.integer | np.floating) and not isinstance(h, bool)
    if not (number and math.isfinite(h) and h > 0):
        raise ValueError(f"horizon must be a positive number of seconds, got {h}")
    n = h / dt
    if n >= MAX_STEPS:
        raise ValueError(
            f"horizon {h:g} s is {n:.3g} samples of {dt:g} s, more than a run can hold (2^53 = {MAX_STEPS:.3g}); "
            "choose a shorter horizon"
        )
    n = round(n)
    if n < 4:
        raise ValueError(f"horizon {h} s is shorter than 4 samples of {dt} s")
    return n


def loop_steps(loop: Loop, horizon_s: float | None) -> int:
    """Samples of ``horizon_s`` seconds (the scenario's horizon when None) at the loop's sample time.

    Parameters
    ----------
    loop : Loop
        The loop, for its scenario and sample time.
    horizon_s : float or None
        Simulated time per run [s] (None: the scenario's horizon).

    Returns
    -------
    int
        Steps per run (:func:`horizon_steps`).
    """
    return horizon_steps(loop.scenario.horizon_s if horizon_s is None else horizon_s, loop.dt)


# --- memory ----------------------------------------------------------------------------------------------------


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (Linux ``MemAvailable``; physical memory elsewhere).

    Returns
    -------
    int or None
        The bytes, or None where neither can be read.
    """
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def format_bytes(n: float) -> str:
    """``n`` bytes as ``'7.28 TiB'``.

    Parameters
    ----------
    n : float
        A size [B].

    Returns
    -------
    str
        Three significant digits and a binary unit (whole bytes below 1 KiB).
    """
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    raise AssertionError  # pragma: no cover


def study_memory(runs: int) -> int:
    """Peak bytes of :func:`run_study` for ``runs`` runs: the metrics array, the per-run rows and the summary's
    sorted copies (about 28 float64 per run).

    Parameters
    ----------
    runs : int
        Runs of the study.

    Returns
    -------
    int
        The bytes.
    """
    return int(runs) * 8 * (2 * len(METRICS) + 8)


def profile_memory(n_steps: int) -> int:
    """Bytes of a run's request and load torque sampled over ``n_steps`` steps (held once per batch).

    Parameters
    ----------
    n_steps : int
        Steps of a run.

    Returns
    -------
    int
        The bytes.
    """
    return (2 * int(n_steps) + 1) * 8


def trajectory_memory(n_steps: int, copies: int = 1) -> int:
    """Bytes of a recorded trajectory of ``n_steps`` steps (``copies`` of it, e.g. 2 when a writer copies it).

    Parameters
    ----------
    n_steps : int
        Steps of the run.
    copies : int
        Copies of the trajectory held at once.

    Returns
    -------
    int
        The bytes.
    """
    return (int(n_steps) + 1) * len(TRAJECTORY) * 8 * int(copies)


def offline_memory(n_rows: int) -> int:
    """Bytes of :func:`estimate_offline` over ``n_rows`` samples: inputs, means, covariances, NIS.

    Parameters
    ----------
    n_rows : int
        Samples of the recording.

    Returns
    -------
    int
        The bytes.
    """
    return int(n_rows) * 8 * (2 + 2 + 4 + 16 + 1)


def check_memory(need: int, what: str, fix: str) -> None:
    """Refuse work that would need more memory than is available: ``ValueError`` with the figures and ``fix``.

    ``what`` says what needs it (``"--runs 99999999999"``), ``fix`` the option to change.

    Parameters
    ----------
    need : int
        The bytes the work needs.
    what : str
        What needs them, as the user asked for it.
    fix : str
        What to change, appended to the message.
    """
    have = available_memory()
    if have is not None and need > have:
        raise ValueError(
            f"{what} needs about {format_bytes(need)} of memory, but {format_bytes(have)} is available; {fix}"
        )


def diverged_at(xh: np.ndarray, Ph: np.ndarray) -> int | None:
    """The first row whose belief (mean or covariance) is not finite, or None: where a filter diverged.

    Parameters
    ----------
    xh : ndarray
        (N, 4) the means.
    Ph : ndarray
        (N, 4, 4) the covariances.

    Returns
    -------
    int or None
        The row's index, or None where every row is finite.
    """
    bad = ~(np.isfinite(xh).all(axis=1) & np.isfinite(Ph.reshape(Ph.shape[0], -1)).all(axis=1))
    return int(np.argmax(bad)) if bad.any() else None


@dataclass
class StudyResult:
    """A Monte Carlo study: a row per run (``per_run``) and the aggregates (``summary``).

    Attributes
    ----------
    scenario, estimator, controller, plant : str
        The names of what ran.
    runs : int
        Runs in the study.
    horizon_s : float
        Simulated time per run [s], a whole number of samples.
    seed : int
        The study's seed.
    q : float
        The loss weight of the input energy [(rad/s)^2/V^2].
    per_run : dict of str to ndarray
        Each per-run column (:mod:`pmsm.loop.columns`), (runs,).
    wall_s : float
        Wall time of the runs, compilation excluded [s].
    steps_per_s : float
        Simulated steps per second of wall time [1/s] (NaN where no time was measured).
    """

    scenario: str
    estimator: str
    controller: str
    plant: str
    runs: int
    horizon_s: float
    seed: int
    q: float
    per_run: dict[str, np.ndarray]
    wall_s: float
    steps_per_s: float

    @cached_property
    def summary(self) -> dict[str, object]:
        """The aggregates over the runs (:func:`pmsm.loop.columns.summarize`), computed when first asked for: a
        study's chunk is stored as rows, and the study summarises each cell's rows once (:mod:`pmsm.studies`).

        Returns
        -------
        dict of str to object
            The cell's record keys (:data:`pmsm.loop.columns.FIGURES`).
        """
        return summarize(self.per_run, self.q)

    def record(self) -> dict[str, object]:
        """The flat record ``pmsm compare --json`` prints.

        Returns
        -------
        dict of str to object
            The names, the size of the study, the summary and the timings.
        """
        rec: dict[str, object] = {
            "scenario": self.scenario, "controller": self.controller, "estimator": self.estimator,
            "plant": self.plant, "runs": self.runs, "horizon_s": self.horizon_s, "seed": self.seed,
        }  # fmt: skip
        rec.update(self.summary)
        rec["wall_s"] = self.wall_s
        rec["steps_per_s"] = self.steps_per_s
        return rec


def run_study(
    scenario: str | Scenario,
    *,
    estimator: str | Estimator = "ekf",
    controller: str | Controller = "pi",
    plant: str | Plant | None = None,
    runs: int = 1000,
    horizon_s: float | None = None,
    seed: int = 0,
    q: float = 1e-4,
    config: DriveConfig | None = None,
    controller_options: dict | None = None,
    estimator_options: dict | None = None,
    first_run: int = 0,
    chunk_size: int = 512,
    threads: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    sink: Callable[[dict[str, np.ndarray]], None] | None = None,
    block_size: int | None = None,
) -> StudyResult:
    """Run ``runs`` closed-loop Monte Carlo runs (indices ``first_run ..``) and aggregate their metrics.

    Runs are processed in chunks of ``chunk_size``; after each, ``progress(done, runs)`` is called and
    ``sink(rows)`` gets that chunk's per-run rows, so a long study can write results as it goes.
    Each chunk is split over ``threads`` threads (default: numba's thread count, ``NUMBA_NUM_THREADS``).
    Each thread advances ``block_size`` runs together (:mod:`pmsm.loop.blocks`; 1: one run after another; None:
    blocks of :data:`pmsm.loop.engine.BLOCK` where the loop's estimator or controller has a block form). Results
    do not depend on ``chunk_size``, ``threads`` or ``block_size``.

    Parameters
    ----------
    scenario : str or Scenario
        The scenario, by name or as a record (:mod:`pmsm.truth.scenarios`).
    estimator : str or Estimator
        The estimator, by registry name or as a plug-in.
    controller : str or Controller
        The controller, by registry name or as a plug-in.
    plant : str, Plant or None
        The truth's motor model (None: the scenario's).
    runs : int
        Runs of the study, >= 1.
    horizon_s : float or None
        Simulated time per run [s] (None: the scenario's horizon).
    seed : int
        The study's seed; run ``r``'s noise depends only on ``(seed, r)``.
    q : float
        The loss weight of the input energy, ``L = J_omega + q J_u`` [(rad/s)^2/V^2].
    config : DriveConfig or None
        The nominal drive (None: the defaults).
    controller_options : dict or None
        Keyword options of the controller's ``make_params`` (``--copt``).
    estimator_options : dict or None
        Keyword options of the estimator's ``make_params`` (``--eopt``).
    first_run : int
        Index of the first run, so that a study can be continued.
    chunk_size : int
        Runs between two calls of ``progress`` and ``sink``.
    threads : int or None
        Threads per chunk (None: numba's thread count).
    progress : callable or None
        ``progress(done, runs)``, after each chunk.
    sink : callable or None
        ``sink(rows)``, each chunk's per-run rows.
    block_size : int or None
        Runs advanced together, 1 to 4096 (None: the loop's preference).

    Returns
    -------
    StudyResult
        The per-run rows and the summary.
    """
    runs = check_count(runs, "runs")
    q = check_number(q, "q")
    chunk_size = check_count(chunk_size, "chunk_size")
    if block_size is not None:
        block_size = check_count(block_size, "block_size", 1, 4096)
    seed = check_seed(seed)
    if check_index(first_run, "first_run") + runs > 2**63:
        raise ValueError(f"run indices must stay below 2^63, got first_run {first_run} + runs {runs}")
    check_memory(study_memory(runs), f"runs={runs}", "use fewer runs per call (first_run continues a study)")
    loop = prepare_loop(scenario, estimator, controller, plant, config, controller_options, estimator_options)
    n_steps = loop_steps(loop, horizon_s)
    k = kernels(loop.spec)
    sc = loop.scenario
    out = np.empty((runs, len(METRICS)))
    run_ids = np.arange(first_run, first_run + runs, dtype=np.int64)
    args = loop.args(n_steps, seed)
    run_parallel(k, args, run_ids[:0], (loop.cw_size,), out[:0], 1, block_size)  # compile outside the timing
    t0 = time.perf_counter()
    for lo in range(0, runs, chunk_size):
        hi = min(lo + chunk_size, runs)
        run_parallel(k, args, run_ids[lo:hi], (loop.cw_size,), out[lo:hi], threads, block_size)
        if sink is not None:
            sink(per_run_rows(out[lo:hi], run_ids[lo:hi], q))
        if progress is not None:
            progress(hi, runs)
    wall = time.perf_counter() - t0
    per_run = per_run_rows(out, run_ids, q)
    return StudyResult(
        scenario=sc.name,
        estimator=loop.spec.estimator.name,
        controller=loop.spec.controller.name,
        plant=loop.spec.plant.name,
        runs=runs,
        horizon_s=n_steps * loop.dt,
        seed=seed,
        q=q,
        per_run=per_run,
        wall_s=wall,
        steps_per_s=float(out[:, METRICS.index("steps")].sum() / wall) if wall > 0 else math.nan,
    )


@dataclass
class Trajectory:
    """One closed-loop run: ``data[name]`` for each column of :data:`pmsm.loop.engine.TRAJECTORY`.

    Attributes
    ----------
    data : dict of str to ndarray
        Each column, (N + 1,) samples (the last row's input and load NaN: no step follows it).
    metrics : dict of str to float
        The run's per-run metrics (:mod:`pmsm.loop.columns`).
    columns : tuple of str
        The columns' order, for :meth:`array`.
    """

    data: dict[str, np.ndarray]
    metrics: dict[str, float]
    columns: tuple[str, ...] = field(default=TRAJECTORY)

    @property
    def omega_bar(self) -> np.ndarray:
        """The request ``omega_bar_t`` at every recorded sample."""
        return self.data["omega_bar"]

    def array(self) -> np.ndarray:
        """The trajectory as one array.

        Returns
        -------
        ndarray
            (N + 1, len(columns)), the columns in ``columns``' order.
        """
        return np.column_stack([self.data[c] for c in self.columns])


def simulate(
    scenario: str | Scenario,
    *,
    estimator: str | Estimator = "ekf",
    controller: str | Controller = "pi",
    plant: str | Plant | None = None,
    horizon_s: float | None = None,
    seed: int = 0,
    run: int = 0,
    q: float = 1e-4,
    config: DriveConfig | None = None,
    controller_options: dict | None = None,
    estimator_options: dict | None = None,
) -> Trajectory:
    """Run and record run ``run`` of the study with ``seed`` (the same noise as in :func:`run_study`).

    Parameters
    ----------
    scenario : str or Scenario
        The scenario, by name or as a record (:mod:`pmsm.truth.scenarios`).
    estimator : str or Estimator
        The estimator, by registry name or as a plug-in.
    controller : str or Controller
        The controller, by registry name or as a plug-in.
    plant : str, Plant or None
        The truth's motor model (None: the scenario's).
    horizon_s : float or None
        Simulated time per run [s] (None: the scenario's horizon).
    seed : int
        The study's seed.
    run : int
        The run's index in that study.
    q : float
        The loss weight of the input energy, ``L = J_omega + q J_u`` [(rad/s)^2/V^2].
    config : DriveConfig or None
        The nominal drive (None: the defaults).
    controller_options : dict or None
        Keyword options of the controller's ``make_params`` (``--copt``).
    estimator_options : dict or None
        Keyword options of the estimator's ``make_params`` (``--eopt``).

    Returns
    -------
    Trajectory
        Every sample of the run, and its metrics.
    """
    seed = check_seed(seed)
    run = check_index(run, "run")
    loop = prepare_loop(scenario, estimator, controller, plant, config, controller_options, estimator_options)
    n_steps = loop_steps(loop, horizon_s)
    check_memory(trajectory_memory(n_steps), f"horizon_s={horizon_s}", "choose a shorter horizon")
    k = kernels(loop.spec)
    traj = np.full((n_steps + 1, len(TRAJECTORY)), np.nan)
    out = np.empty(len(METRICS))
    k.run_one(loop.args(n_steps, seed), run, np.zeros(loop.cw_size), out, traj, True)
    row = per_run_rows(out[None, :], np.array([run]), q)
    metrics = {name: float(v[0]) for name, v in row.items() if name != "run"}
    return Trajectory({c: traj[:, j] for j, c in enumerate(TRAJECTORY)}, metrics)


def estimate_offline(
    y: np.ndarray,
    u: np.ndarray,
    *,
    estimator: str | Estimator = "ekf",
    scenario: str | Scenario = "seed-ptheta-0.01",
    config: DriveConfig | None = None,
    estimator_options: dict | None = None,
    seed: int = 0,
    return_aux: bool = False,
) -> tuple[np.ndarray, ...]:
    """Run an estimator over recorded currents ``y`` (N, 2) and voltages ``u`` (N, 2).

    Row ``k`` holds ``y_k`` and the ``u_k`` applied from ``k`` to ``k + 1``; the filter starts at the
    scenario's prior ``x(0|0)`` and processes ``(u_{k-1}, y_k)`` for ``k >= 1``. Returns the means
    (N, 4), covariances (N, 4, 4) and NIS (N,; NaN at k = 0), and with ``return_aux`` the estimator's
    AUX outputs (N, len(AUX); :data:`pmsm.plugins.contracts.AUX`). A particle filter draws from the stream of run 0
    of ``seed``.

    Parameters
    ----------
    y : ndarray
        (N, 2) the measured currents [A], N >= 2.
    u : ndarray
        (N, 2) the voltages [V].
    estimator : str or Estimator
        The estimator, by registry name or as a plug-in.
    scenario : str or Scenario
        Whose prior ``x0, P0`` the filter starts from.
    config : DriveConfig or None
        The nominal drive (None: the defaults).
    estimator_options : dict or None
        Keyword options of the estimator's ``make_params`` (``--eopt``).
    seed : int
        The seed whose run 0 stream a particle filter draws from.
    return_aux : bool
        Whether to return the AUX outputs too.

    Returns
    -------
    xh : ndarray
        (N, 4) the means.
    Ph : ndarray
        (N, 4, 4) the covariances.
    nis : ndarray
        (N,) the NIS, NaN at k = 0.
    aux : ndarray
        (N, len(AUX)), only with ``return_aux``.
    """
    est = _pick(ESTIMATORS, estimator)
    sc = get_scenario(scenario)
    y = np.ascontiguousarray(y, dtype=float)
    u = np.ascontiguousarray(u, dtype=float)
    if y.ndim != 2 or y.shape[1] != 2 or u.shape != y.shape:
        raise ValueError(f"y and u must both be (N, 2) arrays, got {y.shape} and {u.shape}")
    if y.shape[0] < 2:
        raise ValueError("at least 2 samples are needed")
    check_memory(offline_memory(y.shape[0]), f"{y.shape[0]} samples", "filter the recording in pieces")
    ep = est.make_params(config or DriveConfig(), **_options(est, "estimator", estimator_options))
    n = y.shape[0]
    xh = np.empty((n, 4))
    Ph = np.empty((n, 4, 4))
    nis = np.empty(n)
    aux = np.empty((n, len(AUX)))
    offline_kernel(est)(ep, sc.x0, sc.P0, y, u, check_seed(seed), xh, Ph, nis, aux)
    if return_aux:
        return xh, Ph, nis, aux
    return xh, Ph, nis
