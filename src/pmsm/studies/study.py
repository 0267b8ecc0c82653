"""Running a study: its cells cut into chunks of runs, the chunks run by a scheduler, results into a store.

:func:`run_study_file` is ``pmsm study run``: it opens (or resumes) the store (:mod:`pmsm.studies.store`), runs
every chunk that has no file yet on the scheduler (:mod:`pmsm.studies.schedulers`), writes each chunk as it comes
back, completes a cell once all its chunks are there, then runs the study's analyses. Because a run's
noise depends only on ``(seed, run)`` and chunks are fixed by the study, an interrupted study rerun with
the same command ends with exactly the rows of an uninterrupted one.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pmsm.io.checks import check_count
from pmsm.model.params import DriveConfig
from pmsm.studies.studyfile import Study
from pmsm.truth.scenarios import Scenario

__all__ = [
    "ChunkTask",
    "StudyInterruptedError",
    "StudyRun",
    "check_run",
    "limit_runs",
    "run_chunk",
    "run_study_file",
    "study_progress",
]


#: The most tasks (chunks) a study may make: each is an object while it runs and a file in its store.
MAX_TASKS = 1_000_000
MAX_THREADS = 256  # as pmsm compare --threads
MAX_WORKERS = 256  # LocalCluster processes of --scheduler dask


class StudyInterruptedError(KeyboardInterrupt):
    """Ctrl-C during a study; ``kept`` says what the store holds (the CLI prints it in its one line).

    Parameters
    ----------
    kept : str
        What the store holds, e.g. the chunks finished so far and how to resume.
    """

    def __init__(self, kept: str) -> None:
        super().__init__(kept)
        self.kept = kept


@dataclass(frozen=True)
class ChunkTask:
    """Runs ``lo .. hi-1`` of one cell: everything a worker needs, nothing it must look up but plug-in names.

    Attributes
    ----------
    cell_id : str
        The cell's id in the store.
    lo, hi : int
        The runs, ``lo`` included, ``hi`` not.
    scenario : Scenario
        The scenario itself (a worker may not have its file).
    estimator, controller : str
        The plug-ins' names.
    plant : str or None
        The truth's plant, overriding the scenario's.
    estimator_options, controller_options : dict
        The plug-ins' options.
    horizon_s : float or None
        Horizon of each run [s]; None: the scenario's.
    seed : int
        The study seed.
    q : float
        Input weight of the loss ``L = J_omega + q J_u`` [(rad/s)^2/V^2].
    config : DriveConfig
        The drive.
    """

    cell_id: str
    lo: int
    hi: int
    scenario: Scenario
    estimator: str
    controller: str
    plant: str | None
    estimator_options: dict
    controller_options: dict
    horizon_s: float | None
    seed: int
    q: float
    config: DriveConfig


def run_chunk(task: ChunkTask, threads: int | None = None) -> tuple[dict[str, np.ndarray], dict]:
    """Run one chunk (on any machine): its per-run rows and metadata (compute time, horizon, plant, version).

    Parameters
    ----------
    task : ChunkTask
        The chunk.
    threads : int, optional
        Threads for its runs (default: numba's thread count, ``NUMBA_NUM_THREADS``).

    Returns
    -------
    rows : dict of str to ndarray
        The per-run columns.
    meta : dict
        Compute time [s], horizon, plant and the pmsm version, checked when the result is stored.
    """
    import pmsm
    from pmsm.loop.simulation import run_study

    extra = {} if task.plant is None else {"plant": task.plant}
    res = run_study(
        task.scenario,
        estimator=task.estimator,
        controller=task.controller,
        runs=task.hi - task.lo,
        first_run=task.lo,
        horizon_s=task.horizon_s,
        seed=task.seed,
        q=task.q,
        config=task.config,
        controller_options=task.controller_options,
        estimator_options=task.estimator_options,
        chunk_size=task.hi - task.lo,
        threads=threads,
        **extra,
    )
    meta = {"wall_s": res.wall_s, "horizon_s": res.horizon_s, "plant": res.plant, "pmsm": pmsm.__version__}
    return res.per_run, meta


def tasks_of(study: Study, cell_id: str, chunks: list[tuple[int, int]]) -> list[ChunkTask]:
    c = study.cell(cell_id)
    return [
        ChunkTask(
            c.id,
            lo,
            hi,
            study.scenarios[c.scenario],
            c.estimator,
            c.controller,
            c.plant,
            c.estimator_options,
            c.controller_options,
            study.horizon_s,
            study.seed,
            study.q,
            study.config,
        )
        for lo, hi in chunks
    ]


def limit_runs(study: Study, first_runs: int) -> Study:
    """The same study on the first ``first_runs`` runs of every cell (a quick look, or a check of stored rows).

    Parameters
    ----------
    study : Study
        The study.
    first_runs : int
        Runs kept per cell.

    Returns
    -------
    Study
        A copy with every cell's run count at most ``first_runs``.
    """
    check_count(first_runs, "--first-runs")
    cells = tuple(replace(c, runs=min(c.runs, first_runs)) for c in study.cells)
    return replace(study, cells=cells)


def check_run(study: Study, scheduler: str, workers: int | None, threads: int | None) -> None:
    """Everything about running ``study`` that can be refused before its store is created (one-line ``ValueError``).

    The scheduler and its counts, the memory of a complete cell and of the tasks running at once, the number
    of tasks (:data:`MAX_TASKS`), and a ``tcp://`` scheduler that refuses connections.

    Parameters
    ----------
    study : Study
        The study.
    scheduler : str
        ``local``, ``dask`` or ``tcp://HOST:PORT``.
    workers : int, optional
        Worker processes (``dask``).
    threads : int, optional
        Threads per chunk (``local``).
    """
    from pmsm.loop.simulation import check_memory, horizon_steps, profile_memory, study_memory
    from pmsm.studies.schedulers import check_scheduler

    # the count's own bounds first: "--threads is for --scheduler local" would puzzle on local
    if threads is not None and scheduler == "local":
        check_count(threads, "--threads", 1, MAX_THREADS)
    if workers is not None and scheduler == "dask":
        check_count(workers, "--workers", 1, MAX_WORKERS)
    check_scheduler(scheduler, workers, threads)
    where = f"{study.file_path}: " if study.file_path else ""
    runs = max(c.runs for c in study.cells)
    # a complete cell's rows are merged and summarised in one piece: smaller tasks would not help
    why = " (a cell's runs are merged in memory when it completes, so a smaller chunk_runs would not help)"
    check_memory(study_memory(runs), f"{where}runs={runs} (one cell)", "lower runs" + why if where else "lower --runs")
    tasks = sum(-(-c.runs // study.chunk_runs) for c in study.cells)
    if tasks > MAX_TASKS:  # each is an object in memory and a file in the store
        raise ValueError(
            f"{where}the study makes {tasks} tasks (its cells' runs / chunk_runs), more than {MAX_TASKS}; "
            + ("raise chunk_runs" if study.file_path else f"lower --runs (a task is {study.chunk_runs} runs)")
        )
    at_once = (workers or 2) if scheduler == "dask" else 1  # a LocalCluster's tasks share this machine's memory
    check_memory(
        at_once * study_memory(min(study.chunk_runs, runs)),
        f"{where}chunk_runs={study.chunk_runs}" + (f" on {at_once} workers" if at_once > 1 else ""),
        "lower chunk_runs (runs per task; 256 by default)" + (" or --workers" if at_once > 1 else ""),
    )
    steps = max(
        horizon_steps(sc.horizon_s if study.horizon_s is None else study.horizon_s, study.config.motor.dt)
        for sc in study.scenarios.values()
    )
    check_memory(  # a run's request and load profiles, held by every task at once
        at_once * profile_memory(steps),
        f"{where}a horizon of {steps} samples",
        "shorten horizon_s" if where else "lower --horizon",
    )
    if scheduler.startswith("tcp://"):
        _reach(scheduler)


def _reach(address: str) -> None:
    """Refuse a scheduler address that nothing listens on, at once (Dask's client retries for 30 s)."""
    import socket

    host, _, port = address[len("tcp://") :].rpartition(":")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=10).close()
    except OSError as e:
        reason = e.strerror or str(e) or type(e).__name__
        raise ValueError(
            f"cannot reach the Dask scheduler at {address} ({reason}); is `dask scheduler` running?"
        ) from None


@dataclass
class StudyRun:
    """What :func:`run_study_file` returns.

    Attributes
    ----------
    root : Path
        The store.
    records : list of dict
        One record per cell (:func:`pmsm.studies.results.cell_record`).
    paired : list of dict
        The paired tests.
    runs_computed : int
        Runs computed by this call (a resumed study computes only the missing ones).
    wall_s : float
        Wall-clock time of the call [s].
    """

    root: Path
    records: list[dict]
    paired: list[dict]
    runs_computed: int
    wall_s: float


def study_progress(stream=None):
    """The one progress line of a study (stderr, :class:`pmsm.io.console.Progress`).

    Runs done of all, elapsed time and the time left; it ends at 100% (a finished line, not a stale one).

    Parameters
    ----------
    stream : text stream, optional
        Where the line goes (default stderr).

    Returns
    -------
    Progress
        The line, to ``start`` and ``update`` in runs.
    """
    from pmsm.io.console import Progress

    return Progress(stream)


def run_study_file(
    study: Study,
    out: str | Path,
    *,
    scheduler: str = "local",
    workers: int | None = None,
    threads: int | None = None,
    force: bool = False,
    progress: bool = True,
    on_chunk: Callable[[ChunkTask], None] | None = None,
) -> StudyRun:
    """Run (or resume) ``study`` into the store at ``out``; returns the records of its cells and paired tests.

    Parameters
    ----------
    study : Study
        The study (:func:`pmsm.studies.studyfile.load_study`).
    out : str or Path
        The store's folder; an existing store of the same study is resumed, its finished chunks kept.
    scheduler : str
        Where the chunks run (:func:`pmsm.studies.schedulers.scheduler`).
    workers : int, optional
        Worker processes (``dask``).
    threads : int, optional
        Threads per chunk (``local``).
    force : bool
        Replace a folder holding another study or foreign results.
    progress : bool
        Show the progress line on stderr.
    on_chunk : callable, optional
        ``on_chunk(task)`` after each chunk is stored (tests use it to interrupt a study part-way).

    Returns
    -------
    StudyRun
        The store, its records and paired tests, and what this call computed.
    """
    import pmsm
    from pmsm.studies.analyses import run_analysis
    from pmsm.studies.results import cell_record, paired_records
    from pmsm.studies.schedulers import scheduler as open_scheduler
    from pmsm.studies.store import Store

    check_run(study, scheduler, workers, threads)
    store = Store.create(out, study, force=force)
    t0 = time.perf_counter()
    computed = 0
    try:
        store.begin(scheduler=scheduler, workers=workers, threads=threads)
        pending: list[ChunkTask] = []
        left: dict[str, int] = {}
        for c in study.cells:
            if store.is_complete(c.id):
                continue
            chunks = study.chunks(c)
            done_chunks = store.done_chunks(c.id)  # once: it lists the cell's folder
            todo = [ch for ch in chunks if ch not in done_chunks]
            if not todo:
                store.finish_cell(c.id, chunks)
                continue
            left[c.id] = len(todo)
            pending += tasks_of(study, c.id, todo)
        total = study.total_runs
        done_before = total - sum(t.hi - t.lo for t in pending)
        records: dict[str, dict] = {}

        def summary() -> None:
            for c in study.cells:
                if c.id not in records and store.is_complete(c.id):
                    rows, meta = store.read_cell(c.id)  # type: ignore[misc]
                    records[c.id] = cell_record(c, rows, meta, study)
            store.write_summary([records[c.id] for c in study.cells if c.id in records])

        summary()
        bar = study_progress() if progress else None
        if bar is not None:
            bar.start(f"study {study.name}", total)
            bar.update(done_before)
        done = done_before
        try:
            if pending:
                with open_scheduler(scheduler, workers=workers, threads=threads) as run:
                    for task, (rows, meta) in run(run_chunk, pending):
                        if meta.get("pmsm") != pmsm.__version__:
                            raise ValueError(
                                f"a worker runs pmsm {meta.get('pmsm')}, this process {pmsm.__version__}; "
                                "install the same version on every machine"
                            )
                        store.write_chunk(task.cell_id, task.lo, task.hi, rows, meta)
                        computed += task.hi - task.lo
                        left[task.cell_id] -= 1
                        if left[task.cell_id] == 0:
                            store.finish_cell(task.cell_id, study.chunks(study.cell(task.cell_id)))
                            summary()
                        done += task.hi - task.lo
                        if bar is not None:
                            bar.update(done)
                        if on_chunk is not None:
                            on_chunk(task)
            if bar is not None:
                bar.finish()
        finally:
            if bar is not None:
                bar.clear()
        summary()
        for k, entry in enumerate(study.analyses):
            if store.read_analysis(k, entry["kind"]) is None:
                store.write_analysis(k, entry["kind"], run_analysis(entry, seed=study.seed, config=study.config))
        cells = {c.id: store.read_cell(c.id) for c in study.cells}
        tests = paired_records(study, {k: v[0] for k, v in cells.items() if v is not None})
        wall = time.perf_counter() - t0
        store.end("complete", wall)
    except KeyboardInterrupt:
        if store.discard():  # a new store with no run in it: nothing to keep, no study left to refuse another
            raise StudyInterruptedError(f"no run had finished; nothing was kept in {out}") from None
        store.end("interrupted", time.perf_counter() - t0)
        done = sum(c["runs_done"] for c in store.status(check=False))
        raise StudyInterruptedError(
            f"{done} of {study.total_runs} runs are kept in {out}; rerun the same command to finish the study"
        ) from None
    except BaseException:
        # a new store that failed before its first result goes, so the corrected command needs no --force
        if not store.discard():
            store.end("failed", time.perf_counter() - t0)
        raise
    finally:
        store.close()
    return StudyRun(Path(out), [records[c.id] for c in study.cells], tests, computed, wall)
