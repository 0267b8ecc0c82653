"""Cells computed together in one process equal the same cells computed alone, with the disk cache in between.

numba caches every closed loop on disk. A process that loads several loops from that cache must run each one's
own machine code: two loops of one factory with equal argument types once got the same symbol when separate
processes compiled them, and a later process that needed both ran the first for the second (``pi,oracle``
gave PI's numbers twice; :func:`pmsm.numerics.jit._qualify`). These tests start from an empty cache, fill it from
separate processes, one cell each (as a user's earlier commands would), then run every registered controller,
estimator and plant together in one process and compare each cell's per-run rows with its own run, bit for bit.
"""

from __future__ import annotations

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from pmsm.controllers import CONTROLLERS
from pmsm.estimators import ESTIMATORS
from pmsm.studies.store import Store
from pmsm.truth.plants import PLANTS

SCENARIO = "seed-ptheta-1"  # the angle roughly known: every controller and estimator turns it within 0.05 s
RUNS = 3
HORIZON_S = 0.05


def _pmsm(env: dict, *args: str) -> None:
    cmd = [sys.executable, "-m", "pmsm", *args]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, f"{' '.join(args)}: {r.stderr[-2000:]}"


def _compare(env: dict, out: Path, controllers: str, estimators: str) -> None:
    _pmsm(env, "compare", "--scenario", SCENARIO, "--controller", controllers, "--estimator", estimators,
          "--runs", str(RUNS), "--horizon", str(HORIZON_S), "--seed", "0", "--threads", "1", "--json",
          "--out", str(out))  # fmt: skip


def _plants_study(path: Path, plants: list[str]) -> Path:
    names = ", ".join(f'"{p}"' for p in plants)
    path.write_text(
        f'name = "plants"\nscenarios = ["{SCENARIO}"]\nestimators = ["ekf"]\ncontrollers = ["pi"]\n'
        f"plants = [{names}]\nruns = {RUNS}\nhorizon_s = {HORIZON_S}\nseed = 0\n"
    )
    return path


def _rows(folder: Path) -> dict[tuple, dict[str, np.ndarray]]:
    store = Store.open(folder)
    out = {}
    for c in store.cells():
        rows = store.read_cell(c["id"])[0]
        assert rows is not None, f"{folder}: {c['id']} is not complete"
        out[(c["controller"], c["estimator"], c["plant"])] = rows
    return out


def _assert_same(alone: dict[tuple, dict], together: dict[tuple, dict]) -> None:
    for key, rows in alone.items():
        got = together[key]
        assert rows.keys() == got.keys(), key
        for column, values in rows.items():
            a, b = np.asarray(values), np.asarray(got[column])
            same = a.view(f"u{a.itemsize}") == b.view(f"u{b.itemsize}") if a.dtype.kind == "f" else a == b
            assert same.all(), f"{key}: {column} differs when computed with the others in one process"


def _env(tmp_path: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba-cache")  # empty: the test fills it itself
    env["NUMBA_NUM_THREADS"] = "1"
    return env


GROUPS = {
    "controllers": [(c, "ekf") for c in CONTROLLERS],
    "estimators": [("pi", e) for e in ESTIMATORS],
}


@pytest.mark.parametrize("group", GROUPS)
def test_every_registered_plug_in_run_together_equals_its_cell_alone(tmp_path, group):
    env = _env(tmp_path)
    cells = GROUPS[group]

    def alone(cell):
        out = tmp_path / f"alone-{cell[0]}-{cell[1]}"
        _compare(env, out, *cell)
        return _rows(out)

    with ThreadPoolExecutor(max_workers=2) as pool:  # separate processes, one cell each
        singles = list(pool.map(alone, cells))
    both = tmp_path / "together"
    _compare(env, both, ",".join(sorted({c for c, _ in cells})), ",".join(sorted({e for _, e in cells})))
    _assert_same({k: v for s in singles for k, v in s.items()}, _rows(both))


def test_every_plant_run_together_equals_its_cell_alone(tmp_path):
    env = _env(tmp_path)

    def alone(plant):
        out = tmp_path / f"alone-{plant}"
        _pmsm(env, "study", "run", str(_plants_study(tmp_path / f"{plant}.toml", [plant])), "--out", str(out),
              "--threads", "1")  # fmt: skip
        return _rows(out)

    with ThreadPoolExecutor(max_workers=2) as pool:
        singles = list(pool.map(alone, PLANTS))
    both = tmp_path / "together"
    _pmsm(env, "study", "run", str(_plants_study(tmp_path / "all.toml", list(PLANTS))), "--out", str(both),
          "--threads", "1")  # fmt: skip
    _assert_same({k: v for s in singles for k, v in s.items()}, _rows(both))


def _flat(text: str) -> str:
    return " ".join(text.split())


def test_the_stored_studies_rerun_from_an_empty_cache_as_docs_say():
    """docs/architecture.md's account of the reruns is what `pmsm study diff --json` recorded."""
    import json

    root = Path(__file__).resolve().parents[2]
    record = json.loads((root / "docs/results/cache_reruns.json").read_text())
    baseline, salient = (r["diff"] for r in record["reruns"][:2])
    checks = record["reruns"][2]["check_runs"]
    assert len(checks) == 30 and all(line.endswith("runs 0-199 identical") for line in checks)
    extra = {"column lost_lock only in the first", "column lost_lock_s only in the first"}
    assert baseline["cells"] == 9 and all(set(v) == extra for v in baseline["differ"].values())
    assert len(baseline["differ"]) == 9  # every cell: only the columns the stored store predates
    assert len(salient["identical"]) == 15 and not salient["differ"]
    assert all(c.startswith("salient__") for c in salient["identical"])
    hyper = json.loads((root / "docs/results/hyperstate.json").read_text())["closed_loop"]
    by = {(r["scenario"], r["controller"]): r["loss_mean"] for r in hyper}
    assert all(by[(s, "dual-h")] != by[(s, "dual-h34")] for s in ("seed-ptheta-1", "seed-ptheta-10"))
    text = (root / "docs/architecture.md").read_text()
    assert "all 9 cells identical in every column both stores hold" in text and "15 `salient` cells" in text
    assert "30 cells identical to the stored rows" in _flat(text)
