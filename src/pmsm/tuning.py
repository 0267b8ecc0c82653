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
from pmsm.simulation import run_study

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
) -> list[dict]:
    """Evaluate every point of ``grid`` (option name -> values) and return records, best first.

    A point's score is the sum of ``objective`` over ``scenarios``.
    """
    if controller not in CONTROLLERS:
        raise ValueError(f"unknown controller {controller!r}; choose from {', '.join(CONTROLLERS)}")
    if objective not in OBJECTIVES:
        raise ValueError(f"unknown objective {objective!r}; choose from {', '.join(OBJECTIVES)}")
    accepted = CONTROLLERS[controller].options
    for name in grid:
        if name not in accepted:
            raise ValueError(
                f"controller {controller!r} has no option {name!r}; its options are {', '.join(accepted) or 'none'}"
            )
    names = list(grid)
    points = list(itertools.product(*(grid[n] for n in names))) if names else [()]
    records = []
    for k, values in enumerate(points):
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
            )
            s = res.summary
            rec[f"{sc}:{objective}"] = s[objective]
            rec[f"{sc}:wrong_direction"] = s["wrong_direction"]
            rec["score"] += s[objective] if math.isfinite(s[objective]) else math.inf
        records.append(rec)
        if progress is not None:
            progress(k + 1, len(points))
    return sorted(records, key=lambda r: r["score"])
