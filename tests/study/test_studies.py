"""The study files in studies/ and the results stored from them: README's tables follow from the data."""

from __future__ import annotations

import json
import re
import runpy
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pmsm.report.tables import paired_table, results_table
from pmsm.studies.results import store_records
from pmsm.studies.store import Store
from pmsm.studies.study import run_chunk, tasks_of
from pmsm.studies.studyfile import load_study

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
RESULTS = ROOT / "docs/results.md"


def _block(name: str, path: Path = README) -> str:
    m = re.search(rf"<!-- {name}:begin -->\n(.*?)\n<!-- {name}:end -->", path.read_text(), re.S)
    assert m, name
    return m.group(1)


@pytest.mark.parametrize("path", sorted((ROOT / "studies").glob("*.toml")), ids=lambda p: p.name)
def test_study_files_resolve(path):
    s = load_study(path)
    assert s.cells and s.seed == 0 and s.horizon_s in (2.0, None)  # None: each scenario's own horizon


def test_the_baseline_store_is_the_baseline_study_file_and_reproduces_readme():
    study = load_study(ROOT / "studies/readme_baseline.toml")
    store = Store.open(ROOT / "docs/results/baseline_study")
    assert store.manifest["study_sha256"] == study.sha256  # the store came from the file as it is now
    assert store.manifest["completed"] and [c["state"] for c in store.status()] == ["done"] * 9
    records, tests = store_records(ROOT / "docs/results/baseline_study")
    assert _block("baseline") == results_table(records)
    assert [(t["controller"], t["estimator"], t["reference"]) for t in tests] == [
        ("pi", "gsf", "pi/ekf"), ("oracle", "ekf", "pi/ekf"),
    ] * 3  # fmt: skip


def test_study_tables_doc_is_generated_from_the_stored_data():
    ns = runpy.run_path(str(ROOT / "examples/study_tables.py"))
    assert (ROOT / "docs/study-tables.md").read_text() == ns["render"](ROOT)


def test_controller_study_file_gives_readme_tables_from_the_stored_runs():
    ns = runpy.run_path(str(ROOT / "examples/study_tables.py"))
    study, records, rows = ns["stored_controller_study"](ROOT)
    stored = json.loads((ROOT / "docs/results/study.json").read_text())
    hard = "seed-ptheta-10"  # the short tables of docs/results.md: the hardest scenario, paired against PI + EKF
    assert _block("study", RESULTS) == results_table([r for r in records if r["scenario"] == hard])
    from pmsm.studies.results import paired_records

    tests = paired_records(study, rows)
    assert _block("study-tests", RESULTS) == paired_table(
        [t for t in tests if t["scenario"] == hard and t["reference"] == "pi/ekf"]
    )
    for a, b in zip(tests, stored["paired"], strict=True):
        assert {k: v for k, v in a.items() if k != "option"} == b


@pytest.mark.parametrize(("controller", "estimator"), [("pi", "ekf"), ("pi", "gsf"), ("cautious", "gsf")])
def test_the_controller_study_file_reproduces_stored_rows(controller, estimator):
    """The first chunk of a cell, as the study file defines it, is bit for bit the stored runs 0 and 1."""
    study = load_study(ROOT / "studies/controller_study.toml")
    cell = f"seed-ptheta-10__{controller}__{estimator}"
    (task,) = tasks_of(study, cell, [(0, 2)])
    got, _ = run_chunk(task, 1)
    t = pq.read_table(ROOT / "docs/results/study_runs" / f"{cell}.parquet")
    for k in t.column_names:
        np.testing.assert_array_equal(got[k], t[k].to_numpy()[:2], err_msg=k)


def test_docs_studies_figures_exist():
    text = (ROOT / "docs/studies.md").read_text()
    names = re.findall(r"\]\((figures/[^)]+)\)", text)
    assert names == ["figures/report.png"]
    assert (ROOT / "docs" / names[0]).stat().st_size > 10_000


@pytest.mark.parametrize(("estimator", "suffix"), [("ekf", ""), ("gsf", "-gsf")])
def test_hyperstate_study_dual_cells_are_runs_of_the_controller_study(estimator, suffix):
    """Both study files define the same `dual` runs (seed, horizon, run indices), so the stored controller-study
    rows give the hyper-state study's full-belief figures in docs/hyperstate.md exactly."""
    hyper = load_study(ROOT / "studies/hyperstate_study.toml")
    ctrl = load_study(ROOT / "studies/controller_study.toml")
    stored = json.loads((ROOT / f"docs/results/hyperstate{suffix}.json").read_text())["closed_loop"]
    for r in (r for r in stored if r["controller"] == "dual"):
        cell = hyper.cell(f"{r['scenario']}__dual__{estimator}")
        assert (cell.runs, hyper.seed, hyper.horizon_s) == (r["runs"], ctrl.seed, ctrl.horizon_s)
        assert ctrl.cell(cell.id).runs >= cell.runs
        t = pq.read_table(ROOT / "docs/results/study_runs" / f"{cell.id}.parquet")
        loss = t["loss"].to_numpy()[: cell.runs]
        assert (np.mean(loss), np.median(loss)) == (r["loss_mean"], r["loss_median"])
        assert int(t["wrong_direction"].to_numpy()[: cell.runs].sum()) == r["wrong_direction"]


def test_stored_check_covers_every_cell_of_the_controller_study():
    """docs/studies.md quotes the check output: every cell of the study file, runs 0-199, identical."""
    study = load_study(ROOT / "studies/controller_study.toml")
    lines = (ROOT / "docs/results/study_runs_check.txt").read_text().splitlines()[1:]
    assert lines == [f"{c.id}: runs 0-199 identical" for c in study.cells]
    assert f"all {len(study.cells)} cells identical" in (ROOT / "docs/studies.md").read_text()


def test_short_readme_tables_are_rows_of_the_full_ones():
    ns = runpy.run_path(str(ROOT / "examples/study_tables.py"))
    full = (ROOT / "docs/study-tables.md").read_text()
    blocks = ns["readme_blocks"](ROOT)
    for body in blocks.values():
        _head, _sep, *rows = body.splitlines()
        assert rows and all(r in full for r in rows) and all("| seed-ptheta-10 |" in r for r in rows)
    assert all("| pi/ekf |" in r for r in blocks["study-tests"].splitlines()[2:])
