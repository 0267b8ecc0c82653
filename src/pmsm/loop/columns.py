"""The column schema: every figure a study produces, defined once, and the tables rendered from it.

Three levels, each an ordered registry:

- :data:`RUN_COLUMNS`, the per-run row a study stores (``run``, the loop's accumulated metrics in the order
  the compiled loop writes them, :data:`METRICS`, then the columns derived from those, such as the loss);
- :data:`FIGURES`, the keys of a cell's record (``summary.json``, ``pmsm compare --json``): aggregates of
  the per-run columns over the runs that did not diverge (:func:`summarize`);
- :data:`COLUMNS`, the columns of the tables that show records: the CLI's (view ``"cli"``, with a rank that
  says which are dropped first on a narrow terminal), the generated Markdown of README and docs/
  (``"markdown"``) and the HTML report's (``"html"``).

A new metric is one :func:`register_metric` call: its per-run column (with its unit and definition, rendered
into docs/metrics.md), the record keys it adds and the table columns that show them. A metric accumulated by
the loop also needs its accumulator in the loop; one derived from other columns (as the loss is from the speed
loss and the input energy) needs nothing else. Record keys keep their historical order, so stored summaries
and the documents rendered from them do not change.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pmsm.loop.metrics import Rate, mean_sem

__all__ = [
    "COLUMNS",
    "FIGURES",
    "METRICS",
    "RUN_COLUMNS",
    "Column",
    "Figure",
    "RunColumn",
    "columns_for",
    "figures_table",
    "per_run_rows",
    "register_metric",
    "render_cells",
    "run_columns_table",
    "summarize",
]

Rows = Mapping[str, np.ndarray]


@dataclass(frozen=True)
class RunColumn:
    """One column of a study's per-run rows.

    Parameters
    ----------
    name : str
        The column's name in the Parquet rows and the arrays of :func:`per_run_rows`.
    unit : str
        Its unit, e.g. ``"(rad/s)^2"``, ``"s"``; ``"1"`` for a flag or a count, ``""`` for an index.
    definition : str
        What it is, in one sentence (rendered into docs/metrics.md).
    derive : callable or None
        ``derive(rows, q) -> array``: the column from the columns before it and the loss weight ``q``
        [(rad/s)^2/V^2]; ``None`` for a column the compiled loop accumulates (one of :data:`METRICS`).
    """

    name: str
    unit: str
    definition: str
    derive: Callable[[Rows, float], np.ndarray] | None = None


@dataclass(frozen=True)
class Figure:
    """Keys of a cell's record, computed from its per-run rows.

    Parameters
    ----------
    keys : tuple of str
        The record keys it produces, in order.
    compute : callable
        ``compute(rows, ok, q) -> tuple`` of one value per key, where ``ok`` masks the runs that did not
        diverge and ``q`` is the loss weight.
    needs : str or None
        A per-run column without which the figure is left out (rows stored before the column existed).
    definition : str
        What the keys mean (rendered into docs/metrics.md).
    """

    keys: tuple[str, ...]
    compute: Callable[[Rows, np.ndarray, float], tuple]
    needs: str | None = None
    definition: str = ""


@dataclass(frozen=True)
class Column:
    """A column of the tables that show cell records.

    Parameters
    ----------
    header : str
        The column's title.
    cell : callable
        ``cell(record, context) -> str``, the text of one record's cell; ``context`` holds what a view knows
        beside the records (``pole_pairs``: the drive's pole pairs, for the shaft's rpm).
    views : mapping of str to int
        The views that show it (``"cli"``, ``"markdown"``, ``"html"``), each with its rank: 0 always shown,
        larger dropped first when a terminal is too narrow (used by the CLI only).
    needs : str or None
        A record key without which the column is left out of a table (records without lost-lock figures).
    """

    header: str
    cell: Callable[[Mapping[str, Any], Mapping[str, Any]], str]
    views: Mapping[str, int] = field(default_factory=dict)
    needs: str | None = None


def fmt(x: float | None, digits: int = 4) -> str:
    """``x`` to ``digits`` significant figures; ``nan`` for a missing or non-finite value.

    Parameters
    ----------
    x : float or None
        The value.
    digits : int
        Significant figures.

    Returns
    -------
    str
        The text.
    """
    return "nan" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


def _pct(rate: float, ci: list[float]) -> str:
    return f"{100 * rate:.2f}% [{100 * ci[0]:.2f}, {100 * ci[1]:.2f}]"


# --- aggregations -------------------------------------------------------------------------------------------


def _mean_sem(name: str) -> Callable[[Rows, np.ndarray, float], tuple]:
    return lambda rows, ok, q: mean_sem(rows[name][ok])


def _finite_mean(name: str) -> Callable[[Rows, np.ndarray, float], tuple]:
    def compute(rows: Rows, ok: np.ndarray, q: float) -> tuple:
        v = rows[name][ok]
        v = v[np.isfinite(v)]
        return (float(np.mean(v)) if v.size else math.nan,)

    return compute


def _pooled_rmse(name: str) -> Callable[[Rows, np.ndarray, float], tuple]:
    # over the whole cell: the root of the mean of the per-run mean squared errors
    def compute(rows: Rows, ok: np.ndarray, q: float) -> tuple:
        v = rows[name][ok]
        return (float(np.sqrt(np.mean(v**2))) if v.size else math.nan,)

    return compute


def _rate(name: str) -> Callable[[Rows, np.ndarray, float], tuple]:
    def compute(rows: Rows, ok: np.ndarray, q: float) -> tuple:
        r = Rate(int(rows[name][ok].sum()), int(ok.sum()))
        return (r.count, r.rate, list(r.ci95))

    return compute


def _loss_quantiles(rows: Rows, ok: np.ndarray, q: float) -> tuple:
    loss = rows["loss"][ok]
    if not loss.size:
        return (math.nan, math.nan)
    return (float(np.median(loss)), float(np.percentile(loss, 95)))


# --- the registries -----------------------------------------------------------------------------------------

#: The per-run columns, in the order of the stored rows.
RUN_COLUMNS: list[RunColumn] = [
    RunColumn("run", "", "the run's index: its noise is drawn from the streams of (seed, run)"),
    RunColumn("speed_loss", "(rad/s)^2", "J_omega = sum_{t=1..N} (omega_t - omega_bar_t)^2, on the true speed"),
    RunColumn("input_energy", "V^2", "J_u = sum_{t=0..N-1} ‖u_t‖^2, the voltage after the limit"),
    RunColumn("rmse_omega", "rad/s", "root mean square error of the belief's speed against the truth, t = 1..N"),
    RunColumn("rmse_theta", "rad", "root mean square error of the belief's angle, wrapped, t = 1..N"),
    RunColumn(
        "nees_mean",
        "1",
        "mean over t = 1..N of e' P^-1 e over the estimated states (4 for the EKF, 2 for the reduced EKF); "
        "NaN for an estimator without a covariance",
    ),
    RunColumn("nis_mean", "1", "mean normalised innovation squared of the updates"),
    RunColumn("omega_tail_mean", "rad/s", "mean true speed over the last quarter of the horizon"),
    RunColumn(
        "wrong_direction", "1", "1 if omega_tail_mean has the opposite sign to the mean request over that quarter"
    ),
    RunColumn("diverged", "1", "1 if a state, estimate or covariance became non-finite; the run stops there"),
    RunColumn("steps", "1", "steps completed (N unless the run diverged)"),
    RunColumn(
        "lost_lock", "1", "1 if the wrapped angle error stays above pi/2 for 50 ms or more, after the first 0.25 s"
    ),
    RunColumn("lost_lock_s", "s", "time spent in such episodes after the first 0.25 s"),
    RunColumn(
        "loss",
        "(rad/s)^2",
        "L = J_omega + q J_u, q = 1e-4 unless the study says otherwise",
        derive=lambda rows, q: rows["speed_loss"] + q * rows["input_energy"],
    ),
]

#: The metrics the compiled loop writes, in its order (the per-run columns without a ``derive``).
METRICS: tuple[str, ...] = tuple(c.name for c in RUN_COLUMNS[1:] if c.derive is None)

#: A cell record's keys, in their order.
FIGURES: list[Figure] = [
    Figure(("runs",), lambda rows, ok, q: (int(ok.size),), definition="runs in the cell, diverged included"),
    Figure(("loss_mean", "loss_sem"), _mean_sem("loss"), definition="mean loss and its standard error"),
    Figure(("loss_median", "loss_p95"), _loss_quantiles, definition="median and 95th percentile of the loss"),
    Figure(("speed_loss_mean", "speed_loss_sem"), _mean_sem("speed_loss"), definition="mean J_omega, s.e."),
    Figure(("input_energy_mean",), _finite_mean("input_energy"), definition="mean J_u"),
    Figure(("q",), lambda rows, ok, q: (q,), definition="the loss weight q of the input energy"),
    Figure(
        ("wrong_direction", "wrong_direction_rate", "wrong_direction_ci95"),
        _rate("wrong_direction"),
        definition="wrong-direction count, rate and its 95% Wilson interval",
    ),
    Figure(("diverged",), lambda rows, ok, q: (int((~ok).sum()),), definition="runs that diverged"),
    Figure(("rmse_omega",), _pooled_rmse("rmse_omega"), definition="speed RMSE pooled over runs and steps"),
    Figure(("rmse_theta",), _pooled_rmse("rmse_theta"), definition="angle RMSE pooled over runs and steps"),
    Figure(("nees_mean",), _finite_mean("nees_mean"), definition="mean NEES over the runs"),
    Figure(("nis_mean",), _finite_mean("nis_mean"), definition="mean NIS over the runs"),
    Figure(
        ("lost_lock", "lost_lock_rate", "lost_lock_ci95"),
        _rate("lost_lock"),
        needs="lost_lock",
        definition="lost-lock count, rate and its 95% Wilson interval",
    ),
    Figure(("lost_lock_s_mean",), _finite_mean("lost_lock_s"), needs="lost_lock", definition="mean lost-lock time"),
]


def _shaft(r: Mapping[str, Any], ctx: Mapping[str, Any]) -> str:
    from pmsm.model.params import rpm

    return f"{fmt(r['rmse_omega'], 3)} ({fmt(float(rpm(r['rmse_omega'], ctx['pole_pairs'])), 3)})"


def _interval(r: Mapping[str, Any], ctx: Mapping[str, Any]) -> str:
    half = 1.959963984540054 * r["loss_sem"] if math.isfinite(r["loss_sem"]) else math.nan
    return f"[{fmt(r['loss_mean'] - half)}, {fmt(r['loss_mean'] + half)}]"


#: The table columns, in their order in every view.
COLUMNS: list[Column] = [
    Column("runs", lambda r, c: str(r["runs"]), {"markdown": 0, "html": 0}),
    Column(
        "loss mean ± s.e.", lambda r, c: f"{fmt(r['loss_mean'])} ± {fmt(r['loss_sem'], 2)}", {"cli": 0, "markdown": 0}
    ),
    Column("loss mean", lambda r, c: fmt(r["loss_mean"]), {"html": 0}),
    Column("95% interval", _interval, {"html": 0}),
    Column("median", lambda r, c: fmt(r["loss_median"]), {"cli": 3, "markdown": 0, "html": 0}),
    Column("p95", lambda r, c: fmt(r["loss_p95"]), {"cli": 6, "markdown": 0, "html": 0}),
    Column("speed loss", lambda r, c: fmt(r["speed_loss_mean"]), {"markdown": 0}),
    Column("wrong dir.", lambda r, c: str(r["wrong_direction"]), {"cli": 1, "html": 0}),
    Column("wrong direction", lambda r, c: str(r["wrong_direction"]), {"markdown": 0}),
    Column(
        "rate [95% CI]",
        lambda r, c: _pct(r["wrong_direction_rate"], r["wrong_direction_ci95"]),
        {"cli": 2, "markdown": 0, "html": 0},
    ),
    Column("lost lock", lambda r, c: str(r["lost_lock"]), {"cli": 4, "html": 0}, needs="lost_lock"),
    Column("lock rate [95% CI]", lambda r, c: _pct(r["lost_lock_rate"], r["lost_lock_ci95"]), {"cli": 5}, "lost_lock"),
    Column("rate [95% CI]", lambda r, c: _pct(r["lost_lock_rate"], r["lost_lock_ci95"]), {"html": 0}, "lost_lock"),
    Column("lost-lock s", lambda r, c: fmt(r["lost_lock_s_mean"], 3), {"cli": 9}, needs="lost_lock"),
    Column("diverged", lambda r, c: str(r["diverged"]), {"cli": 4, "markdown": 0, "html": 0}),
    Column(
        "speed loss ± s.e.", lambda r, c: f"{fmt(r['speed_loss_mean'])} ± {fmt(r['speed_loss_sem'], 2)}", {"cli": 7}
    ),
    Column("input energy", lambda r, c: fmt(r["input_energy_mean"]), {"cli": 9}),
    Column("RMSE ω rad/s (rpm)", _shaft, {"cli": 5, "html": 0}),
    Column("RMSE ω", lambda r, c: fmt(r["rmse_omega"], 3), {"markdown": 0}),
    Column("RMSE θ", lambda r, c: fmt(r["rmse_theta"], 3), {"cli": 5, "markdown": 0, "html": 0}),
    Column("NEES", lambda r, c: fmt(r["nees_mean"], 3), {"cli": 7, "markdown": 0, "html": 0}),
    Column("NIS", lambda r, c: fmt(r["nis_mean"], 3), {"cli": 8}),
    Column("wall s", lambda r, c: fmt(r["wall_s"], 3), {"cli": 10}, needs="wall_s"),
    Column("steps/s", lambda r, c: f"{r['steps_per_s'] / 1e6:.2f}M", {"cli": 8}, needs="steps_per_s"),
]


def register_metric(column: RunColumn, figures: tuple[Figure, ...] = (), columns: tuple[Column, ...] = ()) -> None:
    """Add a metric: its per-run column, the record keys it adds and the table columns that show them.

    A column the loop accumulates (``column.derive`` None) must be written by the loop as well; this registers
    derived columns, which need nothing more. The new entries go after the existing ones, so stored rows and
    records keep their columns and order.

    Parameters
    ----------
    column : RunColumn
        The per-run column.
    figures : tuple of Figure
        The cell-record keys computed from it.
    columns : tuple of Column
        The table columns that show those keys.
    """
    if column.derive is None:
        raise ValueError(f"metric {column.name!r}: a column the loop accumulates needs its accumulator in the loop")
    if any(c.name == column.name for c in RUN_COLUMNS):
        raise ValueError(f"metric {column.name!r} is already registered")
    RUN_COLUMNS.append(column)
    FIGURES.extend(figures)
    COLUMNS.extend(columns)


def per_run_rows(out: np.ndarray, run_ids: np.ndarray, q: float) -> dict[str, np.ndarray]:
    """The per-run rows of a study from the loop's metrics array.

    Parameters
    ----------
    out : ndarray, shape (runs, len(METRICS))
        What the compiled loop wrote, one row per run, in the order of :data:`METRICS`.
    run_ids : ndarray, shape (runs,)
        The runs' indices.
    q : float
        The loss weight of the input energy [(rad/s)^2/V^2].

    Returns
    -------
    dict of str to ndarray
        Every column of :data:`RUN_COLUMNS`, in order.
    """
    rows: dict[str, np.ndarray] = {"run": run_ids.copy()}
    for j, name in enumerate(METRICS):
        rows[name] = out[:, j].copy()
    for c in RUN_COLUMNS:
        if c.derive is not None:
            rows[c.name] = c.derive(rows, q)
    return rows


def summarize(per_run: Rows, q: float) -> dict[str, object]:
    """A cell's record from its per-run rows: every key of :data:`FIGURES`, in order.

    Loss statistics are over the runs that did not diverge; the diverged runs are counted beside them.

    Parameters
    ----------
    per_run : mapping of str to ndarray
        The per-run columns (:func:`per_run_rows`, or rows read from a store).
    q : float
        The loss weight of the input energy [(rad/s)^2/V^2].

    Returns
    -------
    dict
        The record's figures.
    """
    ok = ~per_run["diverged"].astype(bool)
    rec: dict[str, object] = {}
    for f in FIGURES:
        if f.needs is None or f.needs in per_run:
            rec.update(zip(f.keys, f.compute(per_run, ok, q), strict=True))
    return rec


def columns_for(view: str, records: list[Mapping[str, Any]]) -> list[Column]:
    """The columns of ``view`` that every one of ``records`` can fill.

    Parameters
    ----------
    view : str
        ``"cli"``, ``"markdown"`` or ``"html"``.
    records : list of dict
        The cell records to show.

    Returns
    -------
    list of Column
        In table order.
    """
    return [c for c in COLUMNS if view in c.views and (c.needs is None or all(c.needs in r for r in records))]


def render_cells(
    columns: list[Column], record: Mapping[str, Any], context: Mapping[str, Any] | None = None
) -> list[str]:
    """The text of one record's cells in ``columns``.

    Parameters
    ----------
    columns : list of Column
        From :func:`columns_for`.
    record : dict
        A cell record.
    context : dict, optional
        What the view knows beside the record (``pole_pairs``).

    Returns
    -------
    list of str
        One text per column.
    """
    ctx = context or {}
    return [c.cell(record, ctx) for c in columns]


def run_columns_table() -> str:
    """The Markdown table of the per-run columns (docs/metrics.md's ``run-columns`` block).

    Returns
    -------
    str
        The table.
    """
    lines = ["| column | unit | definition |", "|---|---|---|"]
    for c in RUN_COLUMNS:
        lines.append(f"| `{c.name}` | {c.unit or '-'} | {c.definition} |")
    return "\n".join(lines)


def figures_table() -> str:
    """The Markdown table of a cell record's keys (docs/metrics.md's ``figures`` block).

    Returns
    -------
    str
        The table.
    """
    lines = ["| keys | definition |", "|---|---|"]
    for f in FIGURES:
        keys = ", ".join(f"`{k}`" for k in f.keys)
        lines.append(f"| {keys} | {f.definition}{'' if f.needs is None else f' (where the rows hold `{f.needs}`)'} |")
    return "\n".join(lines)
