"""Where the chunks of a study run: this process's threads, a local Dask cluster, or a Dask cluster anywhere.

A scheduler maps a function over tasks and yields ``(task, result)`` as results come in, in any order.
Tasks are chunks of Monte Carlo runs whose noise depends only on ``(seed, run)``, so the numbers do not
depend on the scheduler, the number of workers or the order of completion; results always come back to
this process, which alone writes the store (remote workers need no shared file system).

- ``local``: the chunks one after another, each split over ``threads`` threads (as ``run_study``).
- ``dask``: a ``dask.distributed.LocalCluster`` of ``workers`` single-threaded worker processes.
- ``tcp://HOST:PORT``: an existing Dask scheduler (``dask scheduler`` and ``dask worker`` on the
  machines); every worker needs the same pmsm version, which is checked on each result.

Dask reschedules the tasks of a worker that dies; a task that still fails with ``KilledWorker`` (its
workers died several times) is submitted again, up to ``retries`` times, so a lost worker loses no run.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

__all__ = ["SCHEDULERS", "check_scheduler", "scheduler"]

#: The names ``--scheduler`` takes besides ``tcp://HOST:PORT``.
SCHEDULERS = ("local", "dask")


def check_scheduler(name: str, workers: int | None, threads: int | None) -> None:
    """``ValueError`` (one line) for a scheduler spec that cannot work.

    Parameters
    ----------
    name : str
        ``local``, ``dask`` or ``tcp://HOST:PORT``.
    workers : int, optional
        Worker processes (``dask`` only).
    threads : int, optional
        Threads per chunk (``local`` only).
    """
    if name not in SCHEDULERS and not name.startswith("tcp://"):
        raise ValueError(f"unknown scheduler {name!r}; use local, dask or tcp://HOST:PORT")
    if name.startswith("tcp://"):
        host, _, port = name[len("tcp://") :].rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"scheduler address {name!r} must be tcp://HOST:PORT")
    if workers is not None and (workers < 1 or name != "dask"):
        raise ValueError("--workers N (N >= 1) is for --scheduler dask; a tcp:// cluster has its own workers")
    if threads is not None and (threads < 1 or name != "local"):
        raise ValueError("--threads N (N >= 1) is for --scheduler local; Dask workers run one chunk per thread")


@contextmanager
def scheduler(name: str = "local", *, workers: int | None = None, threads: int | None = None, retries: int = 3):
    """A context giving ``run(fn, tasks) -> iterator of (task, result)`` for the scheduler ``name``.

    Parameters
    ----------
    name : str
        ``local``, ``dask`` or ``tcp://HOST:PORT`` (:func:`check_scheduler`).
    workers : int, optional
        Worker processes of a local Dask cluster (default 2).
    threads : int, optional
        Threads per chunk, ``local`` only.
    retries : int
        How many times a task whose workers died (``KilledWorker``) is submitted again.

    Yields
    ------
    callable
        ``run(fn, tasks)``, calling ``fn(task, threads)`` and yielding ``(task, result)`` as results come in.
    """
    check_scheduler(name, workers, threads)
    if name == "local":

        def run_local(fn: Callable, tasks: Sequence[Any]) -> Iterator[tuple[Any, Any]]:
            for t in tasks:
                yield t, fn(t, threads)

        yield run_local
        return
    from distributed import Client, LocalCluster

    if name == "dask":
        cluster = LocalCluster(
            n_workers=workers or 2,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        client = Client(cluster)
    else:
        cluster = None
        try:
            client = Client(name, timeout=30)
        except OSError as e:
            raise ValueError(f"cannot reach the Dask scheduler at {name} ({e}); is `dask scheduler` running?") from None
    try:
        yield lambda fn, tasks: _run_dask(client, fn, tasks, retries)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _run_dask(client, fn: Callable, tasks: Sequence[Any], retries: int) -> Iterator[tuple[Any, Any]]:
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    futures = {client.submit(fn, t, 1, pure=False): t for t in tasks}
    tries = dict.fromkeys(futures, 0)
    pending = as_completed(list(futures))
    try:
        for fut in pending:
            task = futures.pop(fut)
            n = tries.pop(fut)
            if fut.status == "error":
                exc = fut.exception()
                if isinstance(exc, KilledWorker) and n < retries:
                    again = client.submit(fn, task, 1, pure=False)
                    futures[again] = task
                    tries[again] = n + 1
                    pending.add(again)
                    continue
                raise exc
            result = fut.result()
            fut.release()
            yield task, result
    finally:
        for fut in futures:
            fut.cancel()
