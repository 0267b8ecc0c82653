"""Analyses a study file can ask for beyond its grid of Monte Carlo cells (``[[analysis]]`` entries).

A cell yields one row of metrics per run; some questions need more, e.g. replaying a controller on
beliefs rebuilt along recorded trajectories. Such a computation is registered here under a name with a
pydantic model of its parameters, so a study file names it and every key is checked like the rest::

    [[analysis]]
    kind = "hyperstate-decisions"
    trajectories = 20

Its result (JSON) is stored beside the cells (:mod:`pmsm.studies.store`) and shown in the report.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pmsm.controllers import CONTROLLERS
from pmsm.model.params import DriveConfig

__all__ = ["ANALYSES", "Analysis", "check_analyses", "hyperstate_decisions", "reduce_cov", "run_analysis"]


@dataclass(frozen=True)
class Analysis:
    """A study's ``[[analysis]]`` kind: what runs once every cell of the grid is done.

    Attributes
    ----------
    name : str
        The ``kind`` a study file names.
    description : str
        One line for the docs and the report.
    params : type of pydantic.BaseModel
        The entry's keys and their checks.
    run : callable
        ``run(params, *, seed, config)`` -> a JSON-able result with a ``rows`` list.
    columns : tuple of (str, str)
        ``(key in each row, column title)`` for the tables.
    """

    name: str
    description: str
    params: type[BaseModel]
    run: Callable[..., dict]  # (params, *, seed, config) -> JSON-able result with a "rows" list
    columns: tuple[tuple[str, str], ...]  # (key in each row, column title) for tables


def reduce_cov(P: np.ndarray, keep_p34: bool) -> np.ndarray:
    """The hyper-state's covariance ``diag(0, 0, P33, P44)`` (plus ``P34`` if kept) of each ``P[k]``.

    Parameters
    ----------
    P : ndarray
        Covariances, shape (..., 4, 4).
    keep_p34 : bool
        Keep the omega-theta covariance.

    Returns
    -------
    ndarray
        The reduced covariances, same shape.
    """
    H = np.zeros_like(P)
    H[:, 2, 2] = P[:, 2, 2]
    H[:, 3, 3] = P[:, 3, 3]
    if keep_p34:
        H[:, 2, 3] = H[:, 3, 2] = P[:, 2, 3]
    return H


def hyperstate_decisions(
    scenario: str, runs: int, seed: int, horizon_s: float, estimator: str, config: DriveConfig | None = None
) -> dict[str, float]:
    """Relative RMS change of the ``dual`` controller's inputs when replayed on reduced beliefs.

    Along ``runs`` recorded ``dual`` trajectories the beliefs are rebuilt exactly by the offline filter
    and the controller is replayed on the full covariance (a check: 0), on ``diag(0, 0, P33, P44)``
    (``h``, Conjecture 1) and on that plus ``P34`` (``h34``).

    Parameters
    ----------
    scenario : str
        The scenario.
    runs : int
        Recorded runs.
    seed : int
        The study seed.
    horizon_s : float
        Horizon of each run [s].
    estimator : str
        The estimator whose beliefs the controller is fed.
    config : DriveConfig, optional
        The drive (default the test system).

    Returns
    -------
    dict of str to float
        ``||u_H - u|| / ||u||`` [-] for each reduced belief.
    """
    from pmsm.loop.engine import replay_kernel
    from pmsm.loop.simulation import estimate_offline, simulate

    config = config or DriveConfig()
    dual = CONTROLLERS["dual"]
    cp = dual.make_params(config)
    replay = replay_kernel(dual)
    num = {"full": 0.0, "h": 0.0, "h34": 0.0}
    den = 0.0
    for run in range(runs):
        tr = simulate(
            scenario, controller="dual", estimator=estimator, seed=seed, run=run, horizon_s=horizon_s, config=config
        )
        d = tr.data
        y = np.column_stack([d["y_alpha"], d["y_beta"]])
        u = np.column_stack([d["u_alpha"], d["u_beta"]])
        xh, Ph, _ = estimate_offline(y, u, estimator=estimator, scenario=scenario, config=config)
        u_rec = u[:-1]
        den += float(np.sum(u_rec**2))
        for key, P in (("full", Ph), ("h", reduce_cov(Ph, False)), ("h34", reduce_cov(Ph, True))):
            out = np.empty((xh.shape[0], 2))
            replay(cp, np.zeros(dual.work_size(cp)), xh, np.ascontiguousarray(P), tr.omega_bar, out)
            num[key] += float(np.sum((out[:-1] - u_rec) ** 2))
    return {f"rel_rms_du_{k}": float(np.sqrt(v / den)) for k, v in num.items()}


class _HyperstateParams(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    kind: str
    scenarios: list[str] | None = Field(None, min_length=1)  # default: the study's
    estimators: list[str] | None = Field(None, min_length=1)  # default: the study's
    trajectories: int = Field(20, gt=0, le=100_000)  # each a closed-loop run, replayed one after another
    horizon_s: float = Field(2.0, gt=0, allow_inf_nan=False)


def _run_hyperstate(p: _HyperstateParams, *, seed: int, config: DriveConfig) -> dict:
    rows = []
    for est in p.estimators or []:
        for sc in p.scenarios or []:
            rows.append(
                {
                    "scenario": sc,
                    "estimator": est,
                    "trajectories": p.trajectories,
                    **hyperstate_decisions(sc, p.trajectories, seed, p.horizon_s, est, config),
                }
            )
    return {"rows": rows}


ANALYSES: dict[str, Analysis] = {
    a.name: a
    for a in (
        Analysis(
            "hyperstate-decisions",
            "Conjecture 1: the dual controller replayed on beliefs reduced to [x_hat, P33, P44] (and + P34)",
            _HyperstateParams,
            _run_hyperstate,
            (
                ("scenario", "scenario"),
                ("estimator", "estimator"),
                ("trajectories", "trajectories"),
                ("rel_rms_du_full", "replay with full P (check)"),
                ("rel_rms_du_h", "without P34 and current moments"),
                ("rel_rms_du_h34", "with P34"),
            ),
        ),
    )
}


def check_analyses(entries: list[Any], scenarios: list[str], estimators: list[str], dt: float = 125e-6) -> list[dict]:
    """Validate ``[[analysis]]`` entries; returns them with defaults filled in (``ValueError`` naming the key).

    With the file, not after the grid: an analysis runs once every cell is done, and a correction makes it
    another study. ``horizon_s`` is checked in samples of ``dt`` and for the memory of one recorded run.

    Parameters
    ----------
    entries : list
        The study file's ``[[analysis]]`` tables.
    scenarios : list of str
        The study's scenarios (an analysis may only name those).
    estimators : list of str
        The study's estimators.
    dt : float
        Sampling period [s].

    Returns
    -------
    list of dict
        The checked entries.
    """
    from pmsm.loop.simulation import check_memory, horizon_steps, trajectory_memory

    out = []
    for i, entry in enumerate(entries):
        key = f"analysis[{i}]"
        kind = entry.get("kind") if isinstance(entry, dict) else None
        if kind not in ANALYSES:
            raise ValueError(f"{key}.kind: unknown analysis {kind!r}; choose one of {', '.join(ANALYSES)}")
        a = ANALYSES[kind]
        try:
            p = a.params.model_validate(entry)
        except ValidationError as e:
            err = e.errors()[0]
            loc = ".".join(str(x) for x in err["loc"])
            if err["type"] == "extra_forbidden":
                raise ValueError(
                    f"unknown key {f'{key}.{loc}'!r}; {kind} takes {', '.join(a.params.model_fields)}"
                ) from None
            raise ValueError(f"{key}.{loc}: {err['msg'].lower()}") from None
        if getattr(p, "scenarios", "") is None:
            p.scenarios = list(scenarios)
        if getattr(p, "estimators", "") is None:
            p.estimators = list(estimators)
        for s in getattr(p, "scenarios", None) or []:
            if s not in scenarios:
                raise ValueError(f"{key}.scenarios: {s!r} is not a scenario of the study")
        for e in getattr(p, "estimators", None) or []:
            if e not in estimators:
                raise ValueError(f"{key}.estimators: {e!r} is not an estimator of the study")
        if hasattr(p, "horizon_s"):
            try:
                steps = horizon_steps(p.horizon_s, dt)
            except ValueError as e:
                raise ValueError(f"{key}.horizon_s:{str(e).removeprefix('horizon')}") from None
            check_memory(trajectory_memory(steps, 2), f"{key}.horizon_s = {p.horizon_s:g}", f"shorten {key}.horizon_s")
        out.append(p.model_dump())
    return out


def run_analysis(entry: dict, *, seed: int, config: DriveConfig) -> dict:
    """Run one checked ``[[analysis]]`` entry.

    Parameters
    ----------
    entry : dict
        An entry as :func:`check_analyses` returned it.
    seed : int
        The study seed.
    config : DriveConfig
        The drive.

    Returns
    -------
    dict
        The analysis' JSON-able result, with a ``rows`` list.
    """
    a = ANALYSES[entry["kind"]]
    return a.run(a.params.model_validate(entry), seed=seed, config=config)
