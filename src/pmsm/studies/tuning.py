"""Grid search of a controller's options on tuning seeds (``pmsm tune``).

The tuning seed (default 1000) keys different random streams from the study seed (0), so the runs a
controller is tuned on are disjoint from the runs it is judged on. Every grid point uses the same runs
(common random numbers), so differences between points are not noise between draws.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence

from pmsm.controllers import CONTROLLERS
from pmsm.estimators import ESTIMATORS
from pmsm.loop.simulation import run_study
from pmsm.model.params import DriveConfig

__all__ = ["OBJECTIVES", "tune"]

OBJECTIVES = ("loss_mean", "loss_median", "wrong_direction_rate", "speed_loss_mean")


def tune(
    controller: str,
    scenarios: Sequence[str],
    grid: dict[str, Sequence[float]],
    *,
    estimator: str = "ekf",
    runs: int = 500,
    horizon_s: float = 2.0,
    seed: int = 1000,
    objective: str = "loss_mean",
    progress: Callable[[int, int], None] | None = None,
    chunk_size: int = 512,
) -> list[dict]:
    """Evaluate every point of ``grid`` (option name -> values) and return records, best first.

    A point's score is the sum of ``objective`` over ``scenarios``. Every point is validated before the
    first run (a bad value is refused before any time is spent); ``progress(done, total)`` counts runs over
    the whole grid, so a long grid point shows progress too.

    Parameters
    ----------
    controller : str
        The controller whose options are tuned.
    scenarios : sequence of str
        Scenario names.
    grid : dict of str to sequence of float
        Controller option -> the values to try.
    estimator : str
        The estimator the controller runs on.
    runs : int
        Monte Carlo runs per point and scenario.
    horizon_s : float
        Horizon of each run [s].
    seed : int
        The study seed (common random numbers across points).
    objective : str
        The summary figure minimised (:data:`OBJECTIVES`).
    progress : callable, optional
        ``progress(done, total)``, in runs.
    chunk_size : int
        Runs per compiled call.

    Returns
    -------
    list of dict
        One record per point (its options, the per-scenario figures and the ``score``), lowest score first.
    """
    ctrl = CONTROLLERS.pick(controller)
    if objective not in OBJECTIVES:
        raise ValueError(f"unknown objective {objective!r}; choose from {', '.join(OBJECTIVES)}")
    accepted = ctrl.options
    for name in grid:
        if name not in accepted:
            raise ValueError(
                f"controller {controller!r} has no option {name!r}; its options are {', '.join(accepted) or 'none'}"
            )
    names = list(grid)
    points = list(itertools.product(*(grid[n] for n in names))) if names else [()]
    ESTIMATORS.pick(estimator)
    for values in points:
        ctrl.make_params(DriveConfig(), **dict(zip(names, values, strict=True)))
    total = len(points) * len(scenarios) * runs
    done = 0
    records = []
    for values in points:
        options = dict(zip(names, values, strict=True))
        rec: dict = {
            "controller": controller,
            "estimator": estimator,
            "seed": seed,
            "runs": runs,
            **options,
            "score": 0.0,
        }
        for sc in scenarios:
            res = run_study(
                sc,
                controller=controller,
                estimator=estimator,
                runs=runs,
                horizon_s=horizon_s,
                seed=seed,
                controller_options=options,
                chunk_size=chunk_size,
                progress=None if progress is None else lambda d, _n, base=done: progress(base + d, total),
            )
            done += runs
            s = res.summary
            rec[f"{sc}:{objective}"] = s[objective]
            rec[f"{sc}:wrong_direction"] = s["wrong_direction"]
            rec["score"] += s[objective] if math.isfinite(s[objective]) else math.inf
        records.append(rec)
    return sorted(records, key=lambda r: r["score"])
