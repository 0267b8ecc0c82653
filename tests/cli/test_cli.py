"""The command line: outputs, JSON contracts and one-line errors with exit code 2."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys

import numpy as np
import pytest

from pmsm.cli import main
from pmsm.io.files import write_table
from pmsm.io.recorded import read_recorded

JSON_KEYS = {
    "scenario", "controller", "estimator", "runs", "horizon_s", "seed", "loss_mean", "loss_sem", "loss_median",
    "loss_p95", "speed_loss_mean", "speed_loss_sem", "input_energy_mean", "wrong_direction",
    "wrong_direction_rate", "wrong_direction_ci95", "diverged", "rmse_omega", "rmse_theta", "nees_mean", "wall_s",
    "steps_per_s",
}  # fmt: skip


def run(capsys, *argv: str) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exc:
        main(list(argv))
        raise SystemExit(0)
    out, err = capsys.readouterr()
    return int(exc.value.code or 0), out, err


def test_scenarios_lists_everything(capsys):
    """Every registered name, each with its description, under its heading, and nothing else."""
    from pmsm.controllers import CONTROLLERS
    from pmsm.estimators import ESTIMATORS
    from pmsm.plugins.registry import PLANTS
    from pmsm.truth.scenarios import SCENARIOS

    code, out, _ = run(capsys, "scenarios")
    assert code == 0
    expected = []
    for title, described in (
        ("scenarios", {n: s.description for n, s in SCENARIOS.items()}),
        ("estimators", {n: ESTIMATORS[n].description for n in ESTIMATORS}),
        ("controllers", {n: CONTROLLERS[n].description for n in CONTROLLERS}),
        ("plants", {n: PLANTS[n].description for n in PLANTS}),
    ):
        expected.append(f"{title}:")
        expected += [f"  {name:<18} {desc}" for name, desc in described.items()]
    assert out.splitlines() == expected
    assert len(expected) == 4 + len(SCENARIOS) + len(ESTIMATORS) + len(CONTROLLERS) + len(PLANTS)
    assert len(SCENARIOS) == 18 and len(ESTIMATORS) >= 8 and len(CONTROLLERS) == 8 and len(PLANTS) == 3


def test_version(capsys):
    import pmsm

    code, out, err = run(capsys, "--version")
    assert (code, out, err) == (0, f"pmsm {pmsm.__version__}\n", "")


def test_compare_json_is_only_json_with_the_contract_keys(capsys):
    code, out, _ = run(
        capsys,
        "compare",
        "--scenario",
        "seed-ptheta-1",
        "--runs",
        "8",
        "--horizon",
        "0.05",
        "--controller",
        "pi,oracle",
        "--json",
    )
    assert code == 0
    records = json.loads(out)
    # the default estimators are the EKF and the Gaussian sum, each with every controller
    assert [(r["estimator"], r["controller"]) for r in records] == [
        ("ekf", "pi"), ("ekf", "oracle"), ("gsf", "pi"), ("gsf", "oracle"),
    ]  # fmt: skip
    for r in records:
        assert JSON_KEYS <= set(r)
        assert r["runs"] == 8 and r["horizon_s"] == pytest.approx(0.05) and r["seed"] == 0
        assert len(r["wrong_direction_ci95"]) == 2


def test_json_is_strict_json(capsys):
    """No ``NaN`` in ``--json`` (strict readers such as JavaScript's ``JSON.parse`` refuse it): the flux
    observer has no covariance, so its NEES is not a number, written ``null``."""

    def refuse(name: str) -> None:
        raise AssertionError(f"{name} in --json output")

    args = ["compare", "--scenario", "seed-ptheta-1", "--estimator", "flux-observer,ekf", "--runs", "2"]
    code, out, _ = run(capsys, *args, "--horizon", "0.01", "--json")
    assert code == 0
    records = json.loads(out, parse_constant=refuse)
    assert [r["nees_mean"] is None for r in records] == [True, False]


def test_compare_table_and_out_folder(capsys, tmp_path):
    code, out, _ = run(
        capsys,
        "compare",
        "--scenario",
        "seed-ptheta-0.01",
        "--runs",
        "6",
        "--horizon",
        "0.05",
        "--out",
        str(tmp_path / "res"),
    )
    assert code == 0
    assert "seed-ptheta-0.01" in out and "wrong dir." in out
    import pyarrow.parquet as pq

    for est in ("ekf", "gsf"):
        table = pq.read_table(tmp_path / "res" / f"seed-ptheta-0.01__pi__{est}.parquet")
        assert table.num_rows == 6 and "loss" in table.column_names
    assert [r["runs"] for r in json.loads((tmp_path / "res" / "summary.json").read_text())] == [6, 6]


def test_compare_table_of_a_scenario_file(capsys, tmp_path):
    """A scenario given as a file is tabled under its own name (the table once looked it up by the path and
    failed with an IndexError after the whole computation)."""
    from importlib import resources

    f = tmp_path / "mine.toml"
    f.write_text((resources.files("pmsm.truth") / "scenario_library" / "seed-ptheta-1.toml").read_text())
    args = ["compare", "--scenario", f"{f},seed-ptheta-10", "--estimator", "ekf", "--runs", "2", "--horizon", "0.01"]
    code, out, err = run(capsys, *args)
    assert code == 0, err
    tables = [line.split(":")[0] for line in out.splitlines() if " runs x " in line]
    assert tables == ["seed-ptheta-1", "seed-ptheta-10"]
    assert out.count("\npi ") == 2


def test_compare_json_matches_the_api(capsys):
    from pmsm.loop.simulation import run_study

    _, out, _ = run(
        capsys, "compare", "--scenario", "seed-ptheta-10", "--runs", "5", "--horizon", "0.05", "--seed", "7", "--json"
    )
    rec = json.loads(out)[0]
    res = run_study("seed-ptheta-10", runs=5, horizon_s=0.05, seed=7)
    assert rec["loss_mean"] == pytest.approx(res.summary["loss_mean"], rel=1e-12)


def test_bad_config_names_the_field(capsys, tmp_path):
    cfg = tmp_path / "drive.json"
    cfg.write_text(json.dumps({"motor": {"Rs": -1.0}}))
    code, _, err = run(capsys, "compare", "--config", str(cfg), "--runs", "2", "--horizon", "0.01")
    assert code == 2 and "motor.Rs" in err and len(err.strip().splitlines()) == 1
    cfg.write_text(json.dumps({"noise": {"R": [[1.0, 0.0], [0.0, -1.0]]}}))
    code, _, err = run(capsys, "compare", "--config", str(cfg), "--runs", "2", "--horizon", "0.01")
    assert code == 2 and "positive definite" in err


def test_config_box_limit_is_used(capsys, tmp_path):
    cfg = tmp_path / "drive.json"
    cfg.write_text(json.dumps({"limit": {"kind": "box", "u_max": 0.5}}))
    code, _, _ = run(capsys, "simulate", "--config", str(cfg), "--horizon", "0.02", "--out", str(tmp_path / "r.csv"))
    assert code == 0
    rec = read_recorded(tmp_path / "r.csv")
    u = rec.u[np.isfinite(rec.u[:, 0])]
    assert np.abs(u).max() <= 0.5 + 1e-12


ESTIMATE_COLUMNS = ["t", "i_alpha", "i_beta", "omega", "theta", "var_i_alpha", "var_i_beta", "var_omega", "var_theta"]


def _table(path):
    """A written table as name -> array (CSV, Parquet or MAT), read independently of pmsm.io.files."""
    import pyarrow.parquet as pq
    import scipy.io as sio

    if path.suffix == ".csv":
        import csv

        rows = list(csv.reader(path.open()))
        return {h: np.array([float(r[j]) for r in rows[1:]]) for j, h in enumerate(rows[0])}
    if path.suffix == ".parquet":
        t = pq.read_table(path)
        return {k: t[k].to_numpy() for k in t.column_names}
    m = sio.loadmat(path)
    return {k: v.reshape(-1) for k, v in m.items() if not k.startswith("__")}


@pytest.mark.parametrize("estimator", ["ekf", "reduced-ekf", "gsf"])
@pytest.mark.parametrize("ext", [".csv", ".parquet", ".mat"])
def test_estimate_on_simulates_own_file_reproduces_the_in_loop_beliefs(capsys, tmp_path, estimator, ext):
    """`pmsm estimate` reads a file of `pmsm simulate` by its schema: the measured y_alpha, y_beta (not the true
    i_alpha, i_beta) are the measurement, so the offline beliefs are the closed loop's, bit for bit."""
    traj = tmp_path / f"run{ext}"
    code, _, _ = run(capsys, "simulate", "--scenario", "seed-ptheta-10", "--estimator", estimator, "--run", "3",
                     "--horizon", "0.05", "--out", str(traj))  # fmt: skip
    assert code == 0
    est = tmp_path / f"est{ext}"
    code, out, _ = run(capsys, "estimate", str(traj), "--estimator", estimator, "--scenario", "seed-ptheta-10",
                       "--out", str(est))  # fmt: skip
    assert code == 0 and "measured currents from y_alpha, y_beta" in out
    d, e = _table(traj), _table(est)
    extra = ["mirror_mass"] if estimator == "gsf" else []  # what the Gaussian sum publishes beside its belief
    assert sorted(e) == sorted(ESTIMATE_COLUMNS + extra) and len(e["t"]) == len(d["t"]) == 401
    np.testing.assert_array_equal(e["t"], d["t"])
    for name in ("i_alpha", "i_beta", "omega", "theta"):
        np.testing.assert_array_equal(e[name], d[f"{name}_hat"], err_msg=name)
        np.testing.assert_array_equal(e[f"var_{name}"], d[f"var_{name}"], err_msg=name)
    assert not np.array_equal(d["y_alpha"], d["i_alpha"])  # the measurement differs from the truth


def test_plain_recordings_keep_working(capsys, tmp_path):
    """A recording with t, i_alpha, i_beta, u_alpha, u_beta (the measured currents as i_*) gives the same
    estimates as the simulated file it was made from; the reduced EKF writes its measured currents."""
    traj = tmp_path / "run.csv"
    png = tmp_path / "run.png"
    code, _, _ = run(capsys, "simulate", "--horizon", "0.05", "--out", str(traj), "--plot", str(png))
    assert code == 0 and png.stat().st_size > 10_000
    d = _table(traj)
    plain = tmp_path / "recorded.parquet"
    write_table(plain, {"t": d["t"], "i_alpha": d["y_alpha"], "i_beta": d["y_beta"], "u_alpha": d["u_alpha"],
                        "u_beta": d["u_beta"]})  # fmt: skip
    assert read_recorded(plain).measured == ("i_alpha", "i_beta")
    for estimator in ("ekf", "reduced-ekf"):
        a, b = tmp_path / f"a-{estimator}.csv", tmp_path / f"b-{estimator}.csv"
        assert run(capsys, "estimate", str(plain), "--estimator", estimator, "--out", str(a))[0] == 0
        assert run(capsys, "estimate", str(traj), "--estimator", estimator, "--out", str(b))[0] == 0
        assert a.read_text() == b.read_text()
        if estimator == "reduced-ekf":
            np.testing.assert_array_equal(_table(a)["i_alpha"], d["y_alpha"])
            assert np.all(_table(a)["var_i_beta"] == 0.0)


def test_estimate_refuses_another_time_step_and_resamples_when_asked(capsys, tmp_path):
    traj = tmp_path / "run.csv"
    assert run(capsys, "simulate", "--horizon", "0.05", "--out", str(traj))[0] == 0
    d = _table(traj)
    plain = {"i_alpha": d["y_alpha"], "i_beta": d["y_beta"], "u_alpha": d["u_alpha"], "u_beta": d["u_beta"]}
    ms = tmp_path / "ms.csv"
    write_table(ms, {"t": d["t"] * 1e3, **plain})
    code, _, err = run(capsys, "estimate", str(ms), "--out", str(tmp_path / "x.csv"))
    assert code == 2 and "t advances by 0.125 per row (median), which in seconds is 1000 times the drive's dt" in err
    assert "t looks like milliseconds; convert it to seconds (divide t by 1000: the drive's dt)" in err
    assert "--resample" not in err  # it would make 1000 rows of each
    half = tmp_path / "half.csv"  # every other sample: 250 us apart
    write_table(half, {"t": d["t"][::2], **{k: v[::2] for k, v in plain.items()}})
    code, _, err = run(capsys, "estimate", str(half), "--out", str(tmp_path / "x.csv"))
    assert code == 2 and "t advances by 250 us per row" in err and "--resample" in err
    assert not (tmp_path / "x.csv").exists()
    code, out, _ = run(capsys, "estimate", str(half), "--resample", "--out", str(tmp_path / "r.csv"))
    assert code == 0 and "(401 rows;" in out
    np.testing.assert_allclose(np.diff(_table(tmp_path / "r.csv")["t"]), 125e-6, rtol=1e-9)


def test_bench_json(capsys):
    code, out, _ = run(capsys, "bench", "--batch-runs", "4", "--steps", "200", "--controllers", "lqg", "--json")
    assert code == 0
    rec = json.loads(out)
    assert set(rec["controllers"]) == {"lqg"} and set(rec["controllers"]["lqg"]) == {"ekf", "gsf"}
    assert all(sps > 0 for sps in rec["controllers"]["lqg"].values())
    assert {"single_steps_per_s", "batch_steps_per_s", "batch_runs", "batch_steps_per_run"} <= set(rec)
    assert rec["batch_per_run_path_steps_per_s"] > 0
    assert rec["batch_runs"] == 4 and rec["batch_steps_per_run"] == 200 and rec["single_steps_per_s"] > 0


def test_console_script_entry_point_exit_code():
    proc = subprocess.run(
        [sys.executable, "-m", "pmsm", "compare", "--scenario", "bad"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("error: --scenario: unknown scenario") and "Traceback" not in proc.stderr


def test_tune_ranks_every_grid_point_on_common_runs(capsys):
    code, out, _ = run(
        capsys,
        "tune",
        "--controller",
        "dual",
        "--scenario",
        "seed-ptheta-1",
        "--v",
        "1e-4,1e-3",
        "--lambda",
        "0,100",
        "--runs",
        "4",
        "--horizon",
        "0.05",
        "--json",
    )
    assert code == 0
    recs = json.loads(out)
    assert len(recs) == 4 and {(r["v"], r["lam"]) for r in recs} == {(1e-4, 0), (1e-4, 100), (1e-3, 0), (1e-3, 100)}
    scores = [r["score"] for r in recs]
    assert scores == sorted(scores)
    from pmsm.loop.simulation import run_study

    best = recs[0]
    res = run_study(
        "seed-ptheta-1",
        controller="dual",
        runs=4,
        horizon_s=0.05,
        seed=1000,
        controller_options={"v": best["v"], "lam": best["lam"]},
    )
    assert best["score"] == pytest.approx(res.summary["loss_mean"], rel=1e-12)


def test_estimator_options_reach_the_estimators(capsys, tmp_path, monkeypatch):
    """--eopt NAME=VALUE goes to every listed estimator that takes it (a study cell of its own)."""
    monkeypatch.chdir(tmp_path)
    code, out, _ = run(capsys, "compare", "--scenario", "seed-ptheta-10", "--estimator", "gsf,mpf", "--eopt",
                       "particles=16", "--runs", "3", "--horizon", "0.01", "--json")  # fmt: skip
    assert code == 0
    assert [(r["estimator"], r["option"]) for r in json.loads(out)] == [("gsf", "default"), ("mpf", "particles=16")]
    from pmsm.loop.simulation import run_study

    ref = run_study("seed-ptheta-10", estimator="mpf", runs=3, horizon_s=0.01, estimator_options={"particles": 16})
    assert json.loads(out)[1]["loss_mean"] == ref.summary["loss_mean"]


def test_work_the_checks_refuse_before_it_starts(capsys, tmp_path, monkeypatch):
    """Memory that a command would need is refused before the work, naming what to change; memory that runs
    out regardless is one line naming the command's own options."""
    span = tmp_path / "span.csv"  # 200 rows 10 ms apart: resampled, 16,000 rows (80 per row, within bounds)
    rows = "".join(f"{k * 0.01:.2f},0.1,0.1,1,1\n" for k in range(200))
    span.write_text("t,i_alpha,i_beta,u_alpha,u_beta\n" + rows)
    monkeypatch.setattr("pmsm.loop.simulation.available_memory", lambda: 10**6)
    code, _, err = run(capsys, "estimate", str(span), "--resample", "--out", str(tmp_path / "e.csv"))
    assert code == 2 and "resampling" in err and "15921 samples needs about" in err and err.count("\n") == 1
    assert not (tmp_path / "e.csv").exists()
    monkeypatch.undo()
    code, _, err = run(capsys, "bench", "--batch-runs", "2", "--steps", "99999999999999", "--controllers", "")
    assert code == 2 and "--steps must be an integer in [4, 10000000]" in err

    def exhausted(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr("pmsm.loop.simulation.simulate", exhausted)
    code, _, err = run(capsys, "simulate", "--horizon", "0.01", "--out", str(tmp_path / "r.csv"))
    assert (code, err) == (2, "error: out of memory; lower --horizon\n")


def test_a_swallowed_ctrl_c_is_still_an_interruption(capsys, monkeypatch):
    """numba's compiler catches a KeyboardInterrupt in a ctypes callback and then fails with a RuntimeError (a
    traceback, exit 1, once): an error after a Ctrl-C is the interruption's one line, exit 130; and a Ctrl-C that
    vanished entirely is raised again at the next progress update."""
    import signal

    from pmsm.io.console import INTERRUPT, Progress

    def compile_interrupted(*args, **kwargs):
        with contextlib.suppress(KeyboardInterrupt):  # as the ctypes callback does
            signal.getsignal(signal.SIGINT)(signal.SIGINT, None)
        raise RuntimeError("no compiled object yet for <Library 'run_blocks'>")

    monkeypatch.setattr("pmsm.studies.study.run_study_file", compile_interrupted)
    code, _, err = run(capsys, "compare", "--scenario", "seed-ptheta-1", "--runs", "2", "--horizon", "0.01")
    assert code == 130 and err.startswith("interrupted; ") and err.count("\n") == 1
    INTERRUPT.pending = True
    with pytest.raises(KeyboardInterrupt):
        Progress(enabled=False).update(1)
    assert not INTERRUPT.pending


def test_compare_names_its_options_not_study_file_keys(capsys, tmp_path):
    """compare runs its command line as a study grid: an error there names --scenario, not scenarios[1]."""
    from importlib import resources

    f = tmp_path / "same.toml"
    f.write_text((resources.files("pmsm.truth") / "scenario_library" / "seed-ptheta-1.toml").read_text())
    code, _, err = run(capsys, "compare", "--scenario", f"seed-ptheta-1,{f}", "--runs", "2", "--horizon", "0.01")
    assert (code, err) == (2, "error: --scenario: scenario 'seed-ptheta-1' appears twice\n")


def test_a_full_disk_is_one_line_naming_the_file_and_the_mend(capsys, tmp_path, monkeypatch):
    """`No space left on device` alone names no file; the line names the output and what to do, and the earlier
    file of that name is kept whole."""
    import errno

    import pmsm.io.files as pio

    n = 50
    rng = np.random.default_rng(0)
    rec = tmp_path / "rec.csv"
    write_table(rec, {"t": np.arange(n) * 125e-6, **{c: rng.standard_normal(n) * 0.01 for c in
                                                     ("i_alpha", "i_beta", "u_alpha", "u_beta")}})  # fmt: skip
    out = tmp_path / "est.csv"
    out.write_text("an earlier result\n")

    def full(path, cols):
        path.write_text("t,i_al")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(pio, "_write_csv", full)
    code, stdout, err = run(capsys, "estimate", str(rec), "--out", str(out))
    assert code == 2 and stdout == ""
    mend = "free space on that disk (or raise the quota), or write to another place"
    assert err == f"error: cannot write {out} (No space left on device); {mend}\n"
    assert out.read_text() == "an earlier result\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["est.csv", "rec.csv"]


def test_scenarios_format_is_a_valid_scenario_and_the_text_readme_shows(capsys):
    """An unknown key in a scenario file points at `pmsm scenarios --format`: it must print the format
    (docs/scenarios.md shows the same text), and `pmsm scenarios --help` must say where the format is."""
    from pathlib import Path

    from pmsm.truth.scenarios import FORMAT, parse_scenario

    code, out, _ = run(capsys, "scenarios", "--format")
    assert code == 0 and out == FORMAT
    sc = parse_scenario(out)
    assert sc.name == "load-step" and sc.truth.plant == "euler-ab"
    for key in ("[prior]", "[reference]", "[load]", "[truth]", "[truth.inverter]", "[truth.sensor]", "horizon_s"):
        assert key in out, key
    doc = (Path(__file__).resolve().parents[2] / "docs" / "scenarios.md").read_text()
    assert f"```toml\n{FORMAT}```" in doc
    code, out, _ = run(capsys, "scenarios", "--help")
    assert code == 0 and "pmsm scenarios --format" in out and "docs/scenarios.md" in out


def test_the_closing_hint_quotes_a_path_with_spaces(capsys, tmp_path):
    """The command it prints can be pasted: a folder with a space in its name is quoted."""
    import shlex

    study = tmp_path / "s.toml"
    study.write_text('scenarios = ["seed-ptheta-1"]\nestimators = ["ekf"]\ncontrollers = ["pi"]\nruns = 2\n'
                     "horizon_s = 0.01\n")  # fmt: skip
    out_dir = str(tmp_path / "my results")
    code, out, err = run(capsys, "study", "run", str(study), "--out", out_dir)
    assert code == 0, err
    hint = out.split("`")[1]
    assert hint == f"pmsm report {shlex.quote(out_dir)} --out report.html" and shlex.split(hint)[2] == out_dir


def test_resample_of_a_time_column_in_microseconds_is_refused_naming_the_unit(capsys, tmp_path):
    """8 rows with t in microseconds: the advice was --resample, which then wrote 7,000,001 rows (437 MB) with
    exit 0. The advice names the unit; --resample refuses a blow-up of the row count, naming the numbers."""
    rec = tmp_path / "us.csv"
    rec.write_text("t,i_alpha,i_beta,u_alpha,u_beta\n" + "".join(f"{125 * k},0.1,0.1,1,1\n" for k in range(8)))
    out = tmp_path / "e.csv"
    code, _, err = run(capsys, "estimate", str(rec), "--out", str(out))
    assert code == 2 and err.count("\n") == 1
    assert "t looks like microseconds; convert it to seconds (divide t by 1e+06: the drive's dt)" in err
    assert "--resample" not in err
    code, _, err = run(capsys, "estimate", str(rec), "--resample", "--out", str(out))
    assert code == 2 and err.count("\n") == 1
    assert (
        f"{rec}: --resample onto dt = 125 us would make 7,000,001 rows from 8 (875,000 per row, more than 100)" in err
    )
    assert "t looks like microseconds: convert it to seconds" in err
    assert not out.exists()


def test_simulate_gives_the_speed_error_in_rpm_too(capsys, tmp_path):
    import re

    code, out, _ = run(capsys, "simulate", "--horizon", "0.05", "--out", str(tmp_path / "r.csv"))
    m = re.search(r"RMSE omega (\S+) rad/s \((\S+) rpm\)", out)
    assert code == 0 and m, out
    assert float(m.group(2)) == pytest.approx(float(m.group(1)) / 4 * 60 / (2 * np.pi), rel=5e-3)  # p = 4, 3 digits
