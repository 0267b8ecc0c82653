"""A damaged or edited study store: every command that reads it answers with one line naming what is wrong and
the mend (exit code 2), never a traceback, and `study run --force` replaces a manifest it cannot read."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from test_study_store import cli  # the CLI in-process: (exit code, stdout, stderr)

from pmsm.studies.study import run_study_file
from pmsm.studies.studyfile import load_study, study_hash

TEXT = """
name = "m"
scenarios = ["seed-ptheta-1"]
estimators = ["ekf"]
controllers = ["pi"]
runs = 2
horizon_s = 0.01
"""
CELL = "seed-ptheta-1__pi__ekf"


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> tuple[Path, Path]:
    """A complete store of a two-run study, and its study file."""
    root = tmp_path_factory.mktemp("good")
    (root / "m.toml").write_text(TEXT)
    run_study_file(load_study(root / "m.toml"), root / "store", threads=1, progress=False)
    return root / "store", root / "m.toml"


def _readers(store: Path, other: Path, study_file: Path, out: Path) -> list[list[str]]:
    """Every command that opens a store, each given the broken ``store``."""
    return [
        ["study", "status", str(store)],
        ["study", "status", str(store), "--json"],
        ["report", str(store), "--no-replay", "--out", str(out / "r.html")],
        ["study", "export", str(store), "--netcdf", str(out / "e.nc")],
        ["study", "diff", str(store), str(other)],
        ["study", "diff", str(other), str(store)],
        ["study", "run", str(study_file), "--out", str(store)],
    ]


def _assert_one_line(code: int, out: str, err: str, *needles: str) -> None:
    assert code == 2 and out == "" and "Traceback" not in err, (code, err)
    assert err.count("\n") == 1 and err.startswith("error: "), err
    for needle in needles:
        assert needle in err, err


MUTATIONS: dict[str, tuple[Callable[[dict], object], str]] = {
    "no study_sha256": (lambda m: m.pop("study_sha256"), "missing key 'study_sha256'"),
    "study null": (lambda m: m.__setitem__("study", None), "study: should be an object (got None)"),
    "no cells": (lambda m: m["study"].pop("cells"), "missing key 'study.cells'"),
    "invocations text": (lambda m: m.__setitem__("invocations", "x"), "invocations: input should be a valid list"),
    "runs text": (
        lambda m: m["study"]["cells"][0].__setitem__("runs", "two"),
        "study.cells[0].runs: input should be a valid integer (got 'two')",
    ),
    "no cell": (lambda m: m["study"].__setitem__("cells", []), "study.cells: list should have at least 1 item"),
    "runs edited": (  # valid shape, but the study no longer matches its hash: its cell file has 2 rows, not 5
        lambda m: m["study"]["cells"][0].__setitem__("runs", 5),
        "does not match its study_sha256",
    ),
    "started not a time": (lambda m: m["invocations"][0].__setitem__("started", 3), "invocations[0].started"),
    "cell id a path": (lambda m: m["study"]["cells"][0].__setitem__("id", "../x"), "study.cells[0].id"),
    "started without its offset": (  # durations subtract it from aware times: a TypeError once
        lambda m: m["invocations"][0].__setitem__("started", "2026-12-15T16:58:59"),
        "invocations[0].started: a time with its UTC offset, as pmsm writes it",
    ),
    "scenario path a number (hash recomputed)": (
        lambda m: (
            m["study"]["scenarios"]["seed-ptheta-1"].__setitem__("path", 5),
            m.__setitem__("study_sha256", study_hash(m["study"])),
        ),
        "study.scenarios.seed-ptheta-1.path",
    ),
}


@pytest.mark.parametrize("case", list(MUTATIONS))
def test_a_manifest_of_the_wrong_shape_is_one_line_everywhere(case, good, tmp_path, capsys):
    src, study_file = good
    store = tmp_path / "s"
    shutil.copytree(src, store)
    m = json.loads((store / "manifest.json").read_text())
    mutate, needle = MUTATIONS[case]
    mutate(m)
    (store / "manifest.json").write_text(json.dumps(m))
    for argv in _readers(store, src, study_file, tmp_path):
        code, out, err = cli(capsys, *argv)
        _assert_one_line(code, out, err, f"{store / 'manifest.json'}: unreadable manifest (", needle, "--force")
    assert not (tmp_path / "r.html").exists() and not (tmp_path / "e.nc").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.parametrize("case", ["no study_sha256", "study null", "invocations text"])
def test_force_replaces_a_manifest_it_cannot_read(case, good, tmp_path, capsys):
    src, study_file = good
    store = tmp_path / "s"
    shutil.copytree(src, store)
    m = json.loads((store / "manifest.json").read_text())
    MUTATIONS[case][0](m)
    (store / "manifest.json").write_text(json.dumps(m))
    code, _, err = cli(capsys, "study", "run", str(study_file), "--out", str(store), "--force")
    assert code == 0, err
    code, text, _ = cli(capsys, "study", "status", str(store))
    assert code == 0 and "complete" in text and "runs:  2 of 2 (100.0%)" in text


def _write_rows(path: Path, table: pa.Table) -> None:
    pq.write_table(table, path)


def test_a_cell_file_with_other_runs_than_its_cell_is_named_not_complete(good, tmp_path, capsys):
    """A cell file of 3 rows where the manifest's cell has 2 (a file copied from another study): status does not
    call the study complete, no reader uses the rows, and the mend works."""
    src, study_file = good
    store = tmp_path / "s"
    shutil.copytree(src, store)
    t = pq.read_table(store / f"{CELL}.parquet")
    _write_rows(store / f"{CELL}.parquet", pa.concat_tables([t, t.slice(0, 1)]))
    for argv in _readers(store, src, study_file, tmp_path):
        code, out, err = cli(capsys, *argv)
        held = f"{store / CELL}.parquet: holds 3 runs, but its cell in the manifest has 2"
        _assert_one_line(code, out, err, held, "delete it and resume the study")
    _write_rows(store / f"{CELL}.parquet", t.set_column(0, "run", pa.array([0, 5])))  # 2 rows, not runs 0 and 1
    code, out, err = cli(capsys, "report", str(store), "--no-replay", "--out", str(tmp_path / "r.html"))
    _assert_one_line(code, out, err, "does not hold the runs 0..1 of its cell", "delete it and resume the study")
    (store / f"{CELL}.parquet").unlink()  # the mend
    code, _, err = cli(capsys, "study", "run", str(study_file), "--out", str(store))
    assert code == 0, err
    code, text, _ = cli(capsys, "study", "diff", str(store), str(src))
    assert code == 0 and text.startswith("1 of 1 cells identical")


def test_a_truncated_cell_file_is_named_with_the_mend(good, tmp_path, capsys):
    src, study_file = good
    store = tmp_path / "s"
    shutil.copytree(src, store)
    path = store / f"{CELL}.parquet"
    path.write_bytes(path.read_bytes()[:500])
    for argv in _readers(store, src, study_file, tmp_path):
        code, out, err = cli(capsys, *argv)
        _assert_one_line(code, out, err, f"error: {path}: unreadable (", "); delete it and resume the study")
        assert err.count(str(path)) == 1, err  # pyarrow's own copy of the path is left out
    assert not (tmp_path / "r.html").exists() and not (tmp_path / "e.nc").exists()


def test_a_chunk_with_other_runs_is_named_when_the_cell_is_merged(tmp_path, capsys):
    """A chunk file whose rows are not the runs its name says: one line naming it, not a RuntimeError."""
    from pmsm.studies.store import Store

    f = tmp_path / "c.toml"
    f.write_text(TEXT + "chunk_runs = 1\n")
    study = load_study(f)
    store = Store.create(tmp_path / "s", study)
    store.write_chunk(CELL, 0, 1, {"run": [7]}, {"wall_s": 0.0})
    store.close()
    code, out, err = cli(capsys, "study", "run", str(f), "--out", str(tmp_path / "s"))
    chunk = tmp_path / "s" / "chunks" / CELL / "runs-000000000-000000001.parquet"
    _assert_one_line(code, out, err, f"{chunk}: does not hold runs 0..0 (its name)", "delete it and resume")
    chunk.unlink()
    code, _, err = cli(capsys, "study", "run", str(f), "--out", str(tmp_path / "s"))
    assert code == 0, err


@pytest.mark.parametrize(("content", "needle"), [('{"rows": [{"a', "unreadable ("), ("[]", "not an analysis result")])
def test_a_damaged_analysis_file_is_one_line_naming_it(content, needle, good, tmp_path):
    from pmsm.studies.store import Store

    src, _ = good
    store = tmp_path / "s"
    shutil.copytree(src, store)
    p = store / "analysis" / "0-hyperstate-decisions.json"
    p.parent.mkdir()
    p.write_text(content)
    with pytest.raises(ValueError) as e:
        Store.open(store).read_analysis(0, "hyperstate-decisions")
    assert str(e.value).startswith(f"{p}: {needle}")
    assert str(e.value).endswith("delete it and resume the study (the analysis runs again)")
