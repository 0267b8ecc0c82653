"""``pmsm study diff``: two stores compared cell by cell, run by run (the check that a rerun reproduced a study)."""

from __future__ import annotations

from typing import Any

import numpy as np

from pmsm.studies.store import Store

__all__ = ["compare_stores"]


def compare_stores(a: Store, b: Store) -> dict[str, Any]:
    """Compare two stores cell by cell, run by run: the check that a rerun (another machine, thread count,
    scheduler or version of pmsm) reproduced a stored study. Complete cells present in both are compared on every
    per-run column, bit for bit (a float's bits: a NaN equals the same NaN, -0.0 differs from 0.0); the compute
    time, kept in the files' metadata, is not compared.

    Returns ``identical`` (cell ids), ``differ`` (cell id -> what differs: columns and how many runs), ``only_a``,
    ``only_b`` (cells of one study only) and ``incomplete`` (cells of both, not yet complete in both).

    Parameters
    ----------
    a, b : Store
        The two stores.

    Returns
    -------
    dict
        The comparison, as above.
    """
    ids_a = {c["id"] for c in a.cells()}
    ids_b = {c["id"] for c in b.cells()}
    only_b = [c["id"] for c in b.cells() if c["id"] not in ids_a]
    out: dict[str, Any] = {"identical": [], "differ": {}, "only_a": [], "only_b": only_b, "incomplete": []}
    for cell_id in (c["id"] for c in a.cells()):
        if cell_id not in ids_b:
            out["only_a"].append(cell_id)
            continue
        if not (a.is_complete(cell_id) and b.is_complete(cell_id)):
            out["incomplete"].append(cell_id)
            continue
        rows_a, rows_b = _read_rows(a, cell_id), _read_rows(b, cell_id)
        what = [f"column {k} only in the first" for k in rows_a if k not in rows_b]
        what += [f"column {k} only in the second" for k in rows_b if k not in rows_a]
        for k in (k for k in rows_a if k in rows_b):
            x, y = rows_a[k], rows_b[k]
            if x.shape != y.shape or x.dtype != y.dtype:
                what.append(f"{k}: {x.shape[0]} runs of {x.dtype} against {y.shape[0]} of {y.dtype}")
                continue
            bits = f"u{x.itemsize}"
            same = x.view(bits) == y.view(bits) if x.dtype.kind == "f" else x == y
            if not same.all():
                what.append(f"{k} in {int((~same).sum())} runs")
        if what:
            out["differ"][cell_id] = what
        else:
            out["identical"].append(cell_id)
    return out


def _read_rows(store: Store, cell_id: str) -> dict[str, np.ndarray]:
    return store.read_cell(cell_id)[0]  # type: ignore[index]  # complete: never None
