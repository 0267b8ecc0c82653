"""The study store in one process: the numbers of run_study, resume, refusal of another study, status, the
xarray Dataset and its netCDF export, and `pmsm compare --out` on the same store."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pmsm.cli import main
from pmsm.loop.simulation import run_study
from pmsm.studies.results import export_netcdf, open_study, store_records
from pmsm.studies.store import Store
from pmsm.studies.study import run_study_file
from pmsm.studies.studyfile import parse_study

TEXT = """
name = "tiny"
scenarios = ["seed-ptheta-1", {scenario = "seed-ptheta-10", runs = 30}]
estimators = ["ekf"]
controllers = ["pi", "oracle"]
runs = 20
horizon_s = 0.05
seed = 5
chunk_runs = 7
[[paired]]
reference = "pi/*"
"""


def cli(capsys, *argv: str) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exc:
        main(list(argv))
        raise SystemExit(0)
    out, err = capsys.readouterr()
    return int(exc.value.code or 0), out, err


def rows(path) -> dict[str, np.ndarray]:
    t = pq.read_table(path)
    return {k: t[k].to_numpy() for k in t.column_names}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    study = parse_study(TEXT)
    out = tmp_path_factory.mktemp("tiny") / "store"
    return study, out, run_study_file(study, out, threads=2, progress=False)


def test_cells_are_what_run_study_computes_in_one_go(tiny):
    study, out, res = tiny
    for c in study.cells:
        ref = run_study(c.scenario, controller=c.controller, estimator=c.estimator, runs=c.runs, horizon_s=0.05, seed=5)
        got = rows(out / f"{c.id}.parquet")
        assert set(got) == set(ref.per_run)
        for k, v in ref.per_run.items():
            np.testing.assert_array_equal(got[k], v, err_msg=f"{c.id} {k}")
        rec = next(r for r in res.records if r["scenario"] == c.scenario and r["controller"] == c.controller)
        assert {k: rec[k] for k in ref.summary} == ref.summary
    assert not (out / "chunks").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert [r["runs"] for r in summary] == [20, 20, 30, 30]
    assert [(t["controller"], t["reference"]) for t in res.paired] == [("oracle", "pi/ekf")] * 2


def test_manifest_records_the_study_and_what_produced_it(tiny):
    study, out, _ = tiny
    m = json.loads((out / "manifest.json").read_text())
    assert m["study_sha256"] == study.sha256 and m["study"]["seed"] == 5
    assert m["study"]["config"]["motor"]["Rs"] == 0.28
    assert m["completed"] is not None and m["created"] <= m["completed"]
    inv = m["invocations"][-1]
    assert inv["outcome"] == "complete" and inv["scheduler"] == "local" and inv["versions"]["pmsm"]
    assert inv["started"] <= inv["ended"]
    assert [c["runs"] for c in m["study"]["cells"]] == [20, 20, 30, 30]


def test_resume_runs_only_missing_chunks_and_matches(tiny, tmp_path):
    study, out, _ = tiny
    cell = study.cells[2]  # seed-ptheta-10 pi: chunks 0-7, 7-14, 14-21, 21-28, 28-30
    store = Store.create(tmp_path / "s", study)
    full = rows(out / f"{cell.id}.parquet")
    for lo, hi in [(0, 7), (21, 28)]:  # as if interrupted after two chunks, out of order
        store.write_chunk(cell.id, lo, hi, {k: v[lo:hi] for k, v in full.items()}, {"wall_s": 0.0})
    (store.chunk_dir(cell.id) / ".runs-x.parquet.abc.tmp").write_bytes(b"half a file")  # a killed writer's
    store.close()
    res = run_study_file(study, tmp_path / "s", threads=1, progress=False)
    assert res.runs_computed == study.total_runs - 14
    for c in study.cells:
        a, b = rows(out / f"{c.id}.parquet"), rows(tmp_path / "s" / f"{c.id}.parquet")
        assert all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)
    again = run_study_file(study, tmp_path / "s", threads=1, progress=False)  # complete: nothing to do
    assert again.runs_computed == 0 and again.records[0]["loss_mean"] == res.records[0]["loss_mean"]


def test_another_study_is_refused_unless_forced(tiny, tmp_path, capsys):
    _, out, _ = tiny
    f = tmp_path / "other.toml"
    f.write_text(TEXT.replace("seed = 5", "seed = 6").replace("runs = 20", "runs = 3"))
    code, _, err = cli(capsys, "study", "run", str(f), "--out", str(out))
    assert code == 2 and err.count("\n") == 1 and "holds a different study ('tiny'" in err and "--force" in err
    target = tmp_path / "copy"
    code, _, _ = cli(capsys, "study", "run", str(f), "--out", str(target))
    assert code == 0
    code, _, err = cli(capsys, "study", "run", str(f), "--out", str(target))
    assert code == 0  # the same study again: resumed, nothing to do
    f2 = tmp_path / "third.toml"
    f2.write_text(TEXT.replace("runs = 20", "runs = 2"))
    code, _, _ = cli(capsys, "study", "run", str(f2), "--out", str(target), "--force")
    assert code == 0
    m = json.loads((target / "manifest.json").read_text())
    assert m["study"]["seed"] == 5 and [c["runs"] for c in m["study"]["cells"]][:2] == [2, 2]


def test_results_without_a_manifest_are_refused(tmp_path, capsys):
    legacy = tmp_path / "int15"
    (legacy / "seed-ptheta-0.01__pi__ekf.parts").mkdir(parents=True)
    f = tmp_path / "s.toml"
    f.write_text(TEXT)
    code, _, err = cli(capsys, "study", "run", str(f), "--out", str(legacy))
    assert code == 2 and "holds results without a study manifest" in err and err.count("\n") == 1


def test_status_reports_cells_runs_and_provenance(tiny, tmp_path, capsys):
    study, out, _ = tiny
    code, text, _ = cli(capsys, "study", "status", str(out))
    assert code == 0 and "complete" in text and "4 done, 0 partial, 0 pending (of 4)" in text
    assert "runs:  100 of 100 (100.0%)" in text and "scheduler local" in text
    store = Store.create(tmp_path / "p", study)
    store.write_chunk(study.cells[0].id, 0, 7, {"run": np.arange(7)}, {"wall_s": 1.0})
    store.close()
    code, text, _ = cli(capsys, "study", "status", str(tmp_path / "p"), "--json")
    info = json.loads(text)
    assert (info["done"], info["partial"], info["pending"], info["runs_done"]) == (0, 1, 3, 7)
    assert (info["wall_s"], info["wall_s_unknown"], info["compute_s"]) == (None, 0, 1.0)
    code, text, _ = cli(capsys, "study", "status", str(tmp_path / "p"))
    assert "wall time: none (no invocation recorded)" in text and "compute time of the 7 stored runs: 1 s" in text


def test_open_study_and_netcdf_export(tiny, tmp_path, capsys):
    import xarray as xr

    study, out, _ = tiny
    ds = open_study(out)
    assert ds["loss"].dims == ("scenario", "estimator", "controller", "option", "plant", "run")
    assert ds.sizes["run"] == 30 and list(ds["controller"].values) == ["pi", "oracle"]
    ref = rows(out / f"{study.cells[0].id}.parquet")["loss"]
    got = ds["loss"].sel(scenario="seed-ptheta-1", controller="pi").squeeze().values
    np.testing.assert_array_equal(got[:20], ref)
    assert np.isnan(got[20:]).all()  # seed-ptheta-1 has 20 runs, seed-ptheta-10 30
    assert bool(ds["complete"].all())
    records, _ = store_records(out)
    wrong = ds["wrong_direction"].sum("run").sel(scenario="seed-ptheta-10", controller="pi").item()
    assert wrong == records[2]["wrong_direction"]
    code, _, _ = cli(capsys, "study", "export", str(out), "--netcdf", str(tmp_path / "t.nc"))
    assert code == 0
    back = xr.open_dataset(tmp_path / "t.nc", engine="scipy")
    np.testing.assert_array_equal(back["loss"].values, ds["loss"].values)
    assert back.attrs["study_sha256"] == study.sha256
    back.close()
    export_netcdf(out, tmp_path / "u.nc")
    code, _, err = cli(capsys, "study", "export", str(out), "--netcdf", str(tmp_path / "t.txt"))
    assert code == 2 and "use a .nc, .netcdf or .cdf file name" in err


def test_compare_out_is_a_store_and_refuses_another_configuration(tmp_path, capsys):
    argv = ["compare", "--scenario", "seed-ptheta-1", "--estimator", "ekf", "--runs", "6", "--horizon", "0.05"]
    code, _, _ = cli(capsys, *argv, "--out", str(tmp_path / "c"))
    assert code == 0
    m = Store.open(tmp_path / "c").manifest
    assert m["study"]["name"] == "compare" and m["completed"]
    assert pq.read_table(tmp_path / "c" / "seed-ptheta-1__pi__ekf.parquet").num_rows == 6
    code, _, err = cli(capsys, *argv, "--seed", "1", "--out", str(tmp_path / "c"))
    assert code == 2 and "holds a different study" in err
    code, _, _ = cli(capsys, *argv, "--seed", "1", "--out", str(tmp_path / "c"), "--force")
    assert code == 0 and Store.open(tmp_path / "c").manifest["study"]["seed"] == 1


def test_diff_says_a_rerun_is_identical_and_names_what_changed(tiny, tmp_path, capsys):
    import pyarrow as pa

    study, out, _ = tiny
    rerun = tmp_path / "rerun"
    run_study_file(study, rerun, threads=1, progress=False)  # another thread count than the fixture's 2
    code, text, _ = cli(capsys, "study", "diff", str(out), str(rerun))
    assert code == 0 and text.splitlines() == ["4 of 4 cells identical run by run, 0 differ"]

    cell = study.cells[1].id
    t = pq.read_table(rerun / f"{cell}.parquet")
    loss = t["loss"].to_numpy().copy()
    loss[3] = np.nextafter(loss[3], np.inf)  # one run, one unit in the last place
    t = t.set_column(t.schema.get_field_index("loss"), "loss", pa.array(loss))
    pq.write_table(t, rerun / f"{cell}.parquet")
    (rerun / f"{study.cells[3].id}.parquet").unlink()  # as if that cell were still to run
    code, text, _ = cli(capsys, "study", "diff", str(out), str(rerun))
    assert code == 1 and text.splitlines() == [
        "2 of 4 cells identical run by run, 1 differ",
        f"  differs   {cell}: loss in 1 runs",
        f"  not compared (not complete in both) {study.cells[3].id}",
    ]
    code, text, _ = cli(capsys, "study", "diff", str(rerun), str(out), "--json")
    res = json.loads(text)
    assert code == 1 and not res["match"] and res["differ"] == {cell: ["loss in 1 runs"]}
    assert res["identical"] == [study.cells[0].id, study.cells[2].id] and res["cells"] == 4
    assert res["first"]["path"] == str(rerun) and res["second"]["study_sha256"] == study.sha256
    assert res["first"]["invocations"][-1]["threads"] == 1 and res["second"]["wall_s"] > 0

    code, _, err = cli(capsys, "study", "diff", str(out), str(tmp_path / "nothing"))
    assert code == 2 and err.count("\n") == 1 and "no such folder" in err
    (rerun / f"{cell}.parquet").write_bytes(b"PAR1 not a table PAR1")
    code, _, err = cli(capsys, "study", "diff", str(out), str(rerun))
    assert code == 2 and err.count("\n") == 1 and f"{cell}.parquet: unreadable" in err and "resume" in err


# --- refusals before the store is touched, and stores that must not be left behind or deleted -----------------------

SMALL = """
name = "small"
scenarios = ["seed-ptheta-1"]
estimators = ["ekf"]
controllers = ["pi"]
runs = 2
horizon_s = 0.01
"""


def _one_line(code: int, out: str, err: str, *needles: str) -> None:
    assert code == 2 and out == "" and "Traceback" not in err and err.count("\n") == 1, (code, err)
    assert err.startswith("error: ") and all(n in err for n in needles), err


def test_a_study_refused_for_memory_leaves_no_store(tmp_path, capsys, monkeypatch):
    """The memory check runs before the store exists (it used to leave a failed manifest that refused the
    corrected study), and its mend names the study file's keys."""
    monkeypatch.setattr("pmsm.loop.simulation.available_memory", lambda: 23 * 2**30)
    huge = tmp_path / "huge.toml"
    huge.write_text(SMALL.replace("runs = 2", "runs = 1000000000\nchunk_runs = 1000000000"))
    out = tmp_path / "d"
    code, text, err = cli(capsys, "study", "run", str(huge), "--out", str(out))
    _one_line(code, text, err, "runs=1000000000 (one cell) needs about 238 GiB", "lower runs", "chunk_runs")
    assert "first_run" not in err and not out.exists()
    out.mkdir()  # a folder that was there before stays, empty
    code, text, err = cli(capsys, "study", "run", str(huge), "--out", str(out))
    assert code == 2 and out.is_dir() and not any(out.iterdir())
    # a task too large for the workers of a LocalCluster together names chunk_runs and --workers
    tasks = tmp_path / "tasks.toml"
    tasks.write_text(SMALL.replace("runs = 2", "runs = 60000000\nchunk_runs = 60000000"))
    dask4 = ["--scheduler", "dask", "--workers", "4"]
    code, text, err = cli(capsys, "study", "run", str(tasks), "--out", str(out), *dask4)
    _one_line(code, text, err, "chunk_runs=60000000 on 4 workers needs about", "lower chunk_runs", "--workers")
    fixed = tmp_path / "fixed.toml"
    fixed.write_text(SMALL)
    monkeypatch.undo()
    code, _, err = cli(capsys, "study", "run", str(fixed), "--out", str(out))
    assert code == 0, err


def test_a_study_file_horizon_too_short_is_refused_before_the_store(tmp_path, capsys):
    f = tmp_path / "h.toml"
    f.write_text(SMALL.replace("horizon_s = 0.01", "horizon_s = 1e-6"))
    code, text, err = cli(capsys, "study", "run", str(f), "--out", str(tmp_path / "d"))
    _one_line(code, text, err, f"{f}: horizon_s: horizon 1e-06 s is shorter than 4 samples")
    assert not (tmp_path / "d").exists()
    f.write_text(SMALL.replace("horizon_s = 0.01", "horizon_s = 1e12"))  # the run's profiles: 114 PiB
    code, text, err = cli(capsys, "study", "run", str(f), "--out", str(tmp_path / "d"))
    _one_line(code, text, err, f"{f}: a horizon of 8000000000000000 samples needs about")
    assert err.endswith("; shorten horizon_s\n") and not (tmp_path / "d").exists()


class _Unreachable:
    """A scheduler that fails when opened, as a Dask scheduler that accepts the connection but never answers."""

    def __init__(self, exc: BaseException) -> None:
        self.exc = exc

    def __call__(self, *args, **kwargs):
        raise self.exc


def test_a_study_failing_before_its_first_chunk_leaves_no_store(tmp_path, capsys, monkeypatch):
    f = tmp_path / "s.toml"
    f.write_text(SMALL)
    out = tmp_path / "new"
    code, text, err = cli(capsys, "study", "run", str(f), "--out", str(out), "--scheduler", "tcp://127.0.0.1:1")
    _one_line(code, text, err, "cannot reach the Dask scheduler at tcp://127.0.0.1:1")  # at once, not after 30 s
    assert not out.exists()
    monkeypatch.setattr(
        "pmsm.studies.schedulers.scheduler", _Unreachable(ValueError("cannot reach the Dask scheduler"))
    )
    code, text, err = cli(capsys, "study", "run", str(f), "--out", str(out))
    _one_line(code, text, err, "cannot reach the Dask scheduler")
    assert not out.exists()  # the folder it created, with manifest, summary and lock, is gone
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "analysis").mkdir()  # a user's own folder of that name: not the store's to remove
    (out / "analysis" / "notes.txt").write_text("mine")

    def theirs() -> list[str]:
        return sorted(p.relative_to(out).as_posix() for p in out.rglob("*"))

    code, _, _ = cli(capsys, "study", "run", str(f), "--out", str(out))
    assert code == 2 and theirs() == ["analysis", "analysis/notes.txt", "notes.txt"]  # only what was there before
    monkeypatch.setattr("pmsm.studies.schedulers.scheduler", _Unreachable(KeyboardInterrupt()))
    code, _, err = cli(capsys, "study", "run", str(f), "--out", str(out))
    assert code == 130 and err == f"interrupted; no run had finished; nothing was kept in {out}\n"
    assert theirs() == ["analysis", "analysis/notes.txt", "notes.txt"]
    monkeypatch.undo()
    other = tmp_path / "other.toml"  # another study into the same folder: no --force needed
    other.write_text(SMALL.replace("runs = 2", "runs = 3"))
    code, _, err = cli(capsys, "study", "run", str(other), "--out", str(out))
    assert code == 0, err
    pq.write_table(pa.table({"x": [1.0]}), out / "data.parquet")  # a user's file beside the cells
    code, _, err = cli(capsys, "study", "run", str(f), "--out", str(out), "--force")  # replaces the study only
    assert code == 0, err
    assert {"analysis/notes.txt", "notes.txt", "data.parquet"} <= set(theirs())


def test_a_failing_resume_keeps_the_study_it_resumes(tiny, tmp_path, capsys, monkeypatch):
    import shutil

    study, out, _ = tiny
    kept = tmp_path / "kept"
    shutil.copytree(out, kept)
    (kept / f"{study.cells[0].id}.parquet").unlink()  # a cell to compute again
    before = sorted(p.name for p in kept.iterdir())
    monkeypatch.setattr(
        "pmsm.studies.schedulers.scheduler", _Unreachable(ValueError("cannot reach the Dask scheduler"))
    )
    with pytest.raises(ValueError, match="cannot reach"):
        run_study_file(study, kept, progress=False)
    assert sorted(p.name for p in kept.iterdir()) == before
    m = json.loads((kept / "manifest.json").read_text())
    assert m["invocations"][-1]["outcome"] == "failed"


def test_out_inside_a_store_or_empty_is_refused(tiny, tmp_path, capsys, monkeypatch):
    import shutil

    from pmsm.studies.studyfile import load_study

    _, src, _ = tiny
    outer = tmp_path / "outer"
    shutil.copytree(src, outer)
    (outer / "chunks").mkdir()
    f = tmp_path / "s.toml"
    f.write_text(SMALL)
    for inner in (outer / "chunks", outer / "chunks" / "a" / "b", outer / "sub"):
        code, text, err = cli(capsys, "study", "run", str(f), "--out", str(inner))
        _one_line(code, text, err, f"--out {inner} lies inside the study store {outer.resolve()}")
    argv = ["compare", "--scenario", "seed-ptheta-1", "--estimator", "ekf", "--runs", "2", "--horizon", "0.01"]
    for inner in (outer / "chunks", outer / "sub"):  # compare checks the folder's parent first, then this
        code, text, err = cli(capsys, *argv, "--out", str(inner))
        _one_line(code, text, err, f"--out {inner} lies inside the study store")
    assert sorted(p.name for p in (outer / "chunks").iterdir()) == [] and not (outer / "sub").exists()
    around = tmp_path / "around"  # a store made around another: the inner one could not be resumed
    shutil.copytree(src, around / "x" / "inner")
    for args in (["study", "run", str(f)], argv):
        code, text, err = cli(capsys, *args, "--out", str(around))
        _one_line(code, text, err, f"--out {around} holds the study store {around / 'x' / 'inner'}")
    assert sorted(p.name for p in around.iterdir()) == ["x"]
    monkeypatch.chdir(tmp_path)
    code, text, err = cli(capsys, "study", "run", str(f), "--out", "")
    _one_line(code, text, err, "--out is empty")
    assert not (tmp_path / "manifest.json").exists()
    # a study nested in a store by an earlier version is not deleted by the outer study's --force
    nested = outer / "chunks" / "n"
    run_study_file(load_study(f), tmp_path / "n", threads=1, progress=False)
    shutil.move(tmp_path / "n", nested)
    code, text, err = cli(capsys, "study", "run", str(f), "--out", str(outer), "--force")
    _one_line(code, text, err, f"{nested} holds another study inside {outer}; move it elsewhere first")
    assert (nested / "manifest.json").is_file() and (outer / "manifest.json").is_file()


def test_export_refuses_what_netcdf3_cannot_hold_and_an_empty_store(tmp_path, capsys):
    """A study too large for scipy's netCDF3 writer is refused before anything is read (no OverflowError after
    filling memory); a store with no complete cell has nothing to export."""
    big = parse_study(SMALL.replace('["seed-ptheta-1"]', '[{scenario = "seed-ptheta-1", runs = 300000000}]'))
    Store.create(tmp_path / "big", big).close()
    code, text, err = cli(capsys, "study", "export", str(tmp_path / "big"), "--netcdf", str(tmp_path / "b.nc"))
    _one_line(code, text, err, "300000000 values (1 grid cells x 300000000 runs)", "netCDF3", "Parquet files")
    Store.create(tmp_path / "empty", parse_study(SMALL)).close()
    code, text, err = cli(capsys, "study", "export", str(tmp_path / "empty"), "--netcdf", str(tmp_path / "e.nc"))
    _one_line(code, text, err, "no cell is complete yet, so there is nothing to export")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big", "empty"]


def test_export_of_a_partial_store_says_how_much_is_there(tiny, tmp_path, capsys):
    import shutil

    study, out, _ = tiny
    part = tmp_path / "part"
    shutil.copytree(out, part)
    (part / f"{study.cells[3].id}.parquet").unlink()
    code, text, err = cli(capsys, "study", "export", str(part), "--netcdf", str(tmp_path / "p.nc"))
    assert code == 0 and text == f"wrote {tmp_path / 'p.nc'}\n"
    assert err == "note: 3 of 4 cells are complete; the others are NaN ('complete' says which)\n"


def test_open_study_refuses_a_dataset_larger_than_memory(tiny, monkeypatch):
    _, out, _ = tiny
    monkeypatch.setattr("pmsm.loop.simulation.available_memory", lambda: 1000)
    with pytest.raises(ValueError, match=r"the dataset of .* \(4 grid cells x 30 runs x 14 columns\) needs about"):
        open_study(out)


def test_a_cell_file_of_another_cell_with_the_same_runs_is_refused(tiny, tmp_path, capsys):
    """The two PI and oracle cells of seed-ptheta-1 hold runs 0..19 each: a copy of one under the other's name
    passed the run check and was reported complete; the file's metadata names the cell that wrote it."""
    import shutil

    _, src, _ = tiny
    store = tmp_path / "s"
    shutil.copytree(src, store)
    victim = store / "seed-ptheta-1__oracle__ekf.parquet"
    shutil.copyfile(store / "seed-ptheta-1__pi__ekf.parquet", victim)
    code, text, err = cli(capsys, "study", "status", str(store))
    _one_line(code, text, err, f"{victim}: holds the runs of another cell or study (seed-ptheta-1__pi__ekf)")
    assert err.endswith("delete it and resume the study\n")


def test_a_study_moved_with_its_scenario_file_resumes_and_a_changed_one_is_named(tmp_path, capsys):
    """A scenario file counts by its content, not its absolute path: the folder moved (another checkout, another
    machine) is the same study; an edited file makes another study, and the refusal says what differs."""
    import shutil

    a = tmp_path / "a"
    a.mkdir()
    (a / "mine.toml").write_text('name = "mine"\n[prior]\nx0 = [0, 0, 1, 1.5707963267948966]\n'
                                 "P0 = [0.01, 0.01, 0.01, 0.01]\n")  # fmt: skip
    (a / "s.toml").write_text(SMALL.replace('scenarios = ["seed-ptheta-1"]', 'scenarios = ["mine.toml"]'))
    code, _, err = cli(capsys, "study", "run", str(a / "s.toml"), "--out", str(a / "out"))
    assert code == 0, err
    b = tmp_path / "b"
    shutil.copytree(a, b)
    code, out, err = cli(capsys, "study", "run", str(b / "s.toml"), "--out", str(b / "out"))
    assert code == 0 and "(0 runs computed now" in out, err
    with (b / "mine.toml").open("a") as fh:
        fh.write("# edited\n")
    code, text, err = cli(capsys, "study", "run", str(b / "s.toml"), "--out", str(b / "out"))
    _one_line(code, text, err, "holds a different study ('small'", "; its scenarios differ);")


def test_status_after_kill_9_says_the_wall_time_is_unknown_and_gives_the_stored_compute_time(tiny, tmp_path, capsys):
    """kill -9 records no end: `wall time: 0.0 s` beside cells done was a wrong number. The killed invocation's
    time is unknown, and the compute time of the stored runs is in their files."""
    study, _, _ = tiny
    store = Store.create(tmp_path / "k", study)
    store.begin(scheduler="local", workers=None, threads=1)
    store.write_chunk(study.cells[0].id, 0, 7, {"run": np.arange(7)}, {"wall_s": 1.25})
    store.write_chunk(study.cells[0].id, 7, 14, {"run": np.arange(7, 14)}, {"wall_s": 2.5})
    store.close()  # the process died here: no end() written
    code, text, _ = cli(capsys, "study", "status", str(tmp_path / "k"))
    assert code == 0, text
    assert "wall time: unknown (1 invocation(s) killed before recording their time)" in text
    assert "compute time of the 14 stored runs: 3.75 s" in text and "0.0 s" not in text
    assert "killed (no end time)" in text
    info = json.loads(cli(capsys, "study", "status", str(tmp_path / "k"), "--json")[1])
    assert (info["wall_s"], info["wall_s_unknown"], info["compute_s"]) == (None, 1, 3.75)
    # a later invocation that ends records its time; the killed one stays unknown
    store = Store.create(tmp_path / "k", study)
    store.begin(scheduler="local", workers=None, threads=1)
    store.end("interrupted", 4.0)
    store.close()
    code, text, _ = cli(capsys, "study", "status", str(tmp_path / "k"))
    assert "wall time: 4.0 s over 1 invocation(s), and unknown for 1 invocation(s) killed" in text


def test_status_refuses_a_truncated_chunk_as_study_run_does(tiny, tmp_path, capsys):
    """A chunk that `study run` refuses when it merges the cell is not "kept": status applies the same check."""
    study, _, _ = tiny
    root = tmp_path / "t"
    store = Store.create(root, study)
    cell = study.cells[0].id
    store.write_chunk(cell, 0, 7, {"run": np.arange(7)}, {"wall_s": 1.0})
    store.close()
    chunk = store.chunk_path(cell, 0, 7)
    chunk.write_bytes(chunk.read_bytes()[:100])  # truncated (another program, a disk fault)
    code, text, err = cli(capsys, "study", "status", str(root))
    assert code == 2 and text == "" and err.count("\n") == 1, err
    assert err.startswith(f"error: {chunk}: unreadable (") and err.endswith("delete it and resume the study\n")
    f = tmp_path / "s.toml"
    f.write_text(TEXT)
    code, _, run_err = cli(capsys, "study", "run", str(f), "--out", str(root))
    assert code == 2 and run_err == err  # the same line: the same check


def test_status_while_a_study_merges_a_cell_is_not_an_error(tiny, tmp_path, monkeypatch):
    """`study status` reads the stored files while a study may be running into the store: chunks merged into the
    cell's file between the listing and the reading are gone, which is no damage; status reads the new file."""
    study, out, _ = tiny
    cell = study.cells[0]
    store = Store.create(tmp_path / "m", study)
    full = rows(out / f"{cell.id}.parquet")
    for lo, hi in study.chunks(cell):
        store.write_chunk(cell.id, lo, hi, {k: v[lo:hi] for k, v in full.items()}, {"wall_s": 1.0})
    read = Store._read
    merged = []

    def merge_first(self, cell_id, files):
        if not merged and files[0][3]:  # the chunks were listed: the running study merges them now
            merged.append(True)
            store.finish_cell(cell.id, study.chunks(cell))
        return read(self, cell_id, files)

    monkeypatch.setattr(Store, "_read", merge_first)
    first = store.status()[0]
    store.close()
    assert merged and (first["state"], first["runs_done"], first["compute_s"]) == ("done", 20, 3.0)
