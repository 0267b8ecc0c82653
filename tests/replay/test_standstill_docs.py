"""docs/standstill.md: its table is rendered from the stored figures, which are the stored study's."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "docs" / "results" / "standstill.json"


def _example():
    spec = importlib.util.spec_from_file_location("standstill_study", ROOT / "examples" / "standstill_study.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_standstill_table_is_rendered_from_the_stored_figures():
    data = json.loads(DATA.read_text())
    text = (ROOT / "docs" / "standstill.md").read_text()
    block = re.search(r"<!-- standstill:begin -->\n(.*?)\n<!-- standstill:end -->", text, re.S).group(1)
    assert block == _example().table(data["cells"])


def test_standstill_figures_are_the_stored_studys():
    from pmsm.studies.results import store_records

    records = [r for s in _example().STORES for r in store_records(s)[0]]
    stored = {
        (c["record"]["controller"], c["record"]["estimator"]): c["record"]
        for c in json.loads(DATA.read_text())["cells"]
    }
    assert len(records) == len(stored)
    for r in records:
        s = stored[(r["controller"], r["estimator"])]
        for k, v in s.items():
            assert r[k] == pytest.approx(v, rel=1e-12) if isinstance(v, float) else r[k] == v, k


def test_standstill_replay_reproduces_a_stored_run():
    """The replayed figures come from the study's own runs: run 0 of PI on the EKF, recorded, has the stored loss."""
    from pmsm import simulate
    from pmsm.studies.store import Store

    store = Store.open(ROOT / "docs" / "results" / "standstill_study")
    cell = next(c for c in store.cells() if c["controller"] == "pi" and c["estimator"] == "ekf")
    rows, _ = store.read_cell(cell["id"])
    tr = simulate("standstill", controller="pi", estimator="ekf", run=0, seed=store.study["seed"])
    assert tr.metrics["loss"] == rows["loss"][0]
