"""A study's results as data: records per cell, paired tests, and the whole store as an xarray Dataset.

Example::

    from pmsm.studies.results import open_study
    ds = open_study("results/small")                  # dims: scenario, estimator, controller, option, plant, run
    ds["wrong_direction"].sum("run").to_dataframe()
    ds.to_netcdf("small.nc")                          # or: pmsm study export results/small --netcdf small.nc

Every per-run column the engine reports becomes a variable (whatever the set: the code takes it from the
stored rows). A cell missing from the grid, or a run beyond a scenario's run count, is NaN; the variable
``complete`` says which cells are complete.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from pmsm.loop.columns import summarize
from pmsm.loop.metrics import paired_comparison
from pmsm.studies.studyfile import Cell, Study

__all__ = ["cell_record", "export_netcdf", "open_study", "paired_records", "store_records"]

DIMS = ("scenario", "estimator", "controller", "option", "plant", "run")
#: The most float64 values scipy's netCDF3 writer puts in one variable: it records a variable's size in bytes as
#: a signed 32-bit number.
NETCDF_MAX_VALUES = (2**31 - 1) // 8


def _coord(c: dict, d: str) -> str:
    return "default" if c[d] is None else str(c[d])  # plant None: run_study's default plant


def _desc(cell: Cell | dict) -> dict:
    return cell.describe() if isinstance(cell, Cell) else cell


def cell_record(cell: Cell | dict, rows: dict[str, np.ndarray], meta: dict, study: Study | dict) -> dict[str, Any]:
    """The flat record of a complete cell (the keys of :meth:`pmsm.loop.simulation.StudyResult.record`, + option).

    Parameters
    ----------
    cell : Cell or dict
        The cell.
    rows : dict of str to ndarray
        Its per-run columns, run by run.
    meta : dict
        The cell's stored metadata.
    study : Study or dict
        The study it belongs to.

    Returns
    -------
    dict
        The record: the cell's names, the summary figures and their intervals.
    """
    c = _desc(cell)
    q = study.q if isinstance(study, Study) else study["q"]
    seed = study.seed if isinstance(study, Study) else study["seed"]
    rec: dict[str, Any] = {
        "scenario": c["scenario"],
        "controller": c["controller"],
        "estimator": c["estimator"],
        "option": c["option"],
        "plant": meta.get("plant", c["plant"]),
        "runs": int(rows["run"].size),
        "horizon_s": meta.get("horizon_s"),
        "seed": seed,
    }
    rec.update(summarize(rows, q))
    wall = float(meta.get("wall_s", math.nan))
    rec["wall_s"] = wall
    steps = float(np.sum(rows["steps"])) if "steps" in rows else math.nan
    rec["steps_per_s"] = steps / wall if wall > 0 else math.nan
    return rec


def paired_records(study: Study | dict, rows: dict[str, dict[str, np.ndarray]]) -> list[dict]:
    """The study's paired comparisons (cell against reference on the same runs) whose two cells are in ``rows``.

    Parameters
    ----------
    study : Study or dict
        The study, with its ``paired`` requests.
    rows : dict of str to dict
        Cell id -> its per-run columns.

    Returns
    -------
    list of dict
        One record per comparison: the exact McNemar test and a paired t interval on the loss.
    """
    cells = (
        {c.id: c.describe() for c in study.cells} if isinstance(study, Study) else {c["id"]: c for c in study["cells"]}
    )
    pairs = study.paired if isinstance(study, Study) else study["paired"]
    out = []
    for a, b in pairs:
        if a not in rows or b not in rows:
            continue
        ca, cb = cells[a], cells[b]
        ref = f"{cb['controller']}/{cb['estimator']}" + ("" if cb["option"] == "default" else f" [{cb['option']}]")
        out.append(
            {
                "scenario": ca["scenario"],
                "controller": ca["controller"],
                "estimator": ca["estimator"],
                "option": ca["option"],
                "reference": ref,
                **paired_comparison(rows[a], rows[b]),
            }
        )
    return out


def store_records(root: str | Path) -> tuple[list[dict], list[dict]]:
    """Records of the complete cells of the store at ``root`` (in table order) and its paired tests.

    Parameters
    ----------
    root : str or Path
        The store.

    Returns
    -------
    records : list of dict
        One per complete cell (:func:`cell_record`).
    paired : list of dict
        The paired tests (:func:`paired_records`).
    """
    from pmsm.studies.store import Store

    store = Store.open(root)
    records, rows = [], {}
    for c in store.cells():
        got = store.read_cell(c["id"])
        if got is not None:
            rows[c["id"]] = got[0]
            records.append(cell_record(c, got[0], got[1], store.study))
    return records, paired_records(store.study, rows)


def open_study(root: str | Path, *, partial: bool = False):
    """The store at ``root`` as an ``xarray.Dataset`` over (scenario, estimator, controller, option, plant, run).

    With ``partial`` the finished chunks of incomplete cells are included too. Attributes: the study's
    name, seed, q and the manifest (JSON).

    Parameters
    ----------
    root : str or Path
        The store.
    partial : bool
        Include the finished chunks of incomplete cells.

    Returns
    -------
    xarray.Dataset
        One variable per per-run column, NaN where a cell has no such run.
    """
    import xarray as xr

    from pmsm.studies.store import Store

    store = Store.open(root)
    cells = store.cells()
    axes, shape = _layout(cells)
    n_runs = shape[-1]
    _check_dataset_memory(store, shape)
    data: dict[str, np.ndarray] = {}
    complete = np.zeros(shape[:-1], dtype=bool)
    for c in cells:
        idx = tuple(axes[d].index(_coord(c, d)) for d in DIMS[:-1])
        complete[idx] = store.is_complete(c["id"])
        got = store.read_cell(c["id"], partial=partial)
        if got is None:
            continue
        rows = got[0]
        run = rows["run"].astype(np.int64)
        for k, v in rows.items():
            if k == "run":
                continue
            if k not in data:
                data[k] = np.full(shape, np.nan)
            data[k][(*idx, run)] = v
    coords = {d: axes[d] for d in DIMS[:-1]}
    coords["run"] = np.arange(n_runs, dtype=np.int32)
    ds = xr.Dataset(
        {k: (DIMS, v) for k, v in data.items()} | {"complete": (DIMS[:-1], complete)},
        coords=coords,
        attrs={
            "study": store.study["name"],
            "seed": store.study["seed"],
            "q": store.study["q"],
            "study_sha256": store.manifest["study_sha256"],
            "manifest": json.dumps(store.manifest),
        },
    )
    return ds


def _layout(cells: list[dict]) -> tuple[dict[str, list[str]], tuple[int, ...]]:
    """The coordinates of the dataset's first five dimensions and its shape (the last: the most runs of a cell)."""
    axes = {d: list(dict.fromkeys(_coord(c, d) for c in cells)) for d in DIMS[:-1]}
    return axes, (*(len(axes[d]) for d in DIMS[:-1]), max(c["runs"] for c in cells))


def _check_dataset_memory(store: Any, shape: tuple[int, ...]) -> None:
    """Refuse a dataset that cannot fit in memory (a float64 array of ``shape`` per stored column)."""
    from pmsm.loop.simulation import check_memory

    done = [c["id"] for c in store.cells() if store.is_complete(c["id"])]
    columns = len(store.columns(done[0])) if done else 1
    grid = math.prod(shape[:-1])
    check_memory(
        8 * math.prod(shape) * columns,
        f"the dataset of {store.root} ({grid} grid cells x {shape[-1]} runs x {columns} columns)",
        f"read the cells' Parquet files ({store.root}/<cell>.parquet) one at a time instead",
    )


def export_netcdf(root: str | Path, path: str | Path) -> Path:
    """Write :func:`open_study` to a netCDF file (netCDF3 through scipy: no HDF5 library needed).

    ``ValueError`` (one line, nothing written) for a store with no complete cell, and for one whose variables
    would exceed what netCDF3 can hold (:data:`NETCDF_MAX_VALUES` values each).

    Parameters
    ----------
    root : str or Path
        The store.
    path : str or Path
        The netCDF file, written atomically.

    Returns
    -------
    Path
        ``path``.
    """
    from pmsm.io.files import atomic_path
    from pmsm.studies.store import Store

    store = Store.open(root)
    cells = store.cells()
    _, shape = _layout(cells)
    values = math.prod(shape)
    if values > NETCDF_MAX_VALUES:  # checked before open_study allocates the arrays
        raise ValueError(
            f"{root}: its per-run variables would hold {values} values ({math.prod(shape[:-1])} grid cells x "
            f"{shape[-1]} runs), more than netCDF3 takes in one variable ({NETCDF_MAX_VALUES}, 2 GiB); "
            f"read the cells' Parquet files ({root}/<cell>.parquet) instead"
        )
    if not any(store.is_complete(c["id"]) for c in cells):
        raise ValueError(
            f"{root}: no cell is complete yet, so there is nothing to export; "
            "finish the study first (the same `pmsm study run` command resumes it)"
        )
    ds = open_study(root)
    ds["complete"] = ds["complete"].astype(np.int8)  # netCDF3 has no boolean type
    p = Path(path)
    with atomic_path(p) as tmp:
        ds.to_netcdf(tmp, engine="scipy", format="NETCDF3_64BIT")
    return p
