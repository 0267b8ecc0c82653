"""Studies with real processes: SIGKILL and SIGINT part-way, a 2-worker Dask LocalCluster, a killed worker.

Each study is small (a few hundred runs of pi/ekf) but long enough per chunk that the signal lands
part-way; the tests check that they did. The reference is run_study over all runs in one go.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pmsm.loop.simulation import run_study
from pmsm.studies.study import run_study_file
from pmsm.studies.studyfile import parse_study

ROOT = Path(__file__).resolve().parents[2]
RUNS, HORIZON, CHUNK, SEED = 240, 1.0, 12, 11
TEXT = f"""
name = "kill-me"
scenarios = ["seed-ptheta-1"]
estimators = ["ekf"]
controllers = ["pi", "oracle"]
runs = {RUNS}
horizon_s = {HORIZON}
seed = {SEED}
chunk_runs = {CHUNK}
"""
CELLS = ("seed-ptheta-1__pi__ekf", "seed-ptheta-1__oracle__ekf")


@pytest.fixture(scope="module")
def reference() -> dict[str, dict[str, np.ndarray]]:
    return {
        cid: run_study("seed-ptheta-1", controller=c, runs=RUNS, horizon_s=HORIZON, seed=SEED, threads=2).per_run
        for cid, c in zip(CELLS, ("pi", "oracle"), strict=True)
    }


def _rows(path: Path) -> dict[str, np.ndarray]:
    t = pq.read_table(path)
    return {k: t[k].to_numpy() for k in t.column_names}


def _assert_equal_rows(out: Path, reference) -> None:
    for cid, ref in reference.items():
        got = _rows(out / f"{cid}.parquet")
        assert set(got) == set(ref)
        for k, v in ref.items():
            np.testing.assert_array_equal(got[k], v, err_msg=f"{cid} {k}")


def _start(study_file: Path, out: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen(
        [sys.executable, "-m", "pmsm", "study", "run", str(study_file), "--out", str(out), "--threads", "1"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # as from a terminal, even in the background
    )  # fmt: skip


def _wait_part_way(proc: subprocess.Popen, out: Path, timeout: float = 180) -> None:
    """Until the first cell is complete and the second has at least one chunk (then signal the process)."""
    t0 = time.monotonic()
    second = out / "chunks" / CELLS[1]
    while time.monotonic() - t0 < timeout:
        if (out / f"{CELLS[0]}.parquet").exists() and second.is_dir() and any(second.glob("runs-*.parquet")):
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.002)
    raise AssertionError("the study did not get part-way in time")


def _study_file(tmp_path: Path) -> Path:
    p = tmp_path / "kill.toml"
    p.write_text(TEXT)
    return p


def test_sigkill_part_way_then_rerun_equals_an_uninterrupted_study(tmp_path, reference):
    f, out = _study_file(tmp_path), tmp_path / "out"
    proc = _start(f, out)
    _wait_part_way(proc, out)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert not (out / f"{CELLS[1]}.parquet").exists()  # killed part-way: the second cell was not complete
    done = sorted((out / "chunks" / CELLS[1]).glob("runs-*.parquet"))
    assert 1 <= len(done) < RUNS // CHUNK
    for p in done:  # every file under a final name is whole
        assert pq.read_table(p).num_rows == CHUNK
    proc = _start(f, out)  # the same command again
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err.decode()
    assert b"100%" in err  # the one progress bar ends at 100%
    _assert_equal_rows(out, reference)
    assert not (out / "chunks").exists()


def test_sigint_leaves_no_incomplete_file_under_a_final_name(tmp_path, reference):
    f, out = _study_file(tmp_path), tmp_path / "out"
    proc = _start(f, out)
    _wait_part_way(proc, out)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    assert "interrupted" in err.decode() and "Traceback" not in err.decode()
    assert not (out / f"{CELLS[1]}.parquet").exists()
    assert pq.read_table(out / f"{CELLS[0]}.parquet").num_rows == RUNS
    for p in (out / "chunks" / CELLS[1]).iterdir():
        assert p.name.startswith("runs-") and pq.read_table(p).num_rows == CHUNK, p.name
    import json

    m = json.loads((out / "manifest.json").read_text())
    assert m["invocations"][-1]["outcome"] == "interrupted" and m["completed"] is None
    run_study_file(parse_study(TEXT), out, threads=2, progress=False)  # resume in this process
    _assert_equal_rows(out, reference)


@pytest.fixture(scope="module")
def cluster():
    import logging

    from distributed import LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=logging.ERROR
    ) as c:
        yield c


def test_local_and_a_two_worker_local_cluster_give_identical_tables(tmp_path, reference):
    study = parse_study(TEXT)
    local = run_study_file(study, tmp_path / "local", threads=2, progress=False)
    dask = run_study_file(study, tmp_path / "dask", scheduler="dask", workers=2, progress=False)

    def table(records):
        return [{k: v for k, v in r.items() if k not in ("wall_s", "steps_per_s")} for r in records]

    assert table(dask.records) == table(local.records)
    _assert_equal_rows(tmp_path / "dask", reference)
    m = __import__("json").loads((tmp_path / "dask" / "manifest.json").read_text())
    assert (m["invocations"][-1]["scheduler"], m["invocations"][-1]["workers"]) == ("dask", 2)


def test_a_worker_killed_mid_study_loses_no_run(tmp_path, cluster, reference):
    from distributed import Client

    with Client(cluster.scheduler_address) as client:
        pids = client.run(os.getpid)
    killed = []

    def kill_one(task) -> None:
        if not killed:  # after the first chunk is stored, while the others are running
            pid = next(iter(pids.values()))
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    res = run_study_file(
        parse_study(TEXT), tmp_path / "tcp", scheduler=cluster.scheduler_address, progress=False, on_chunk=kill_one
    )
    assert killed and res.runs_computed == 2 * RUNS
    _assert_equal_rows(tmp_path / "tcp", reference)
    with Client(cluster.scheduler_address) as client:
        assert killed[0] not in client.run(os.getpid).values()  # the nanny started a new worker process
