"""The bad-input corpus: every command, every kind of mistake, answered in one line.

Each case runs ``pmsm.cli.app.main`` in a fresh folder holding the same small workspace (recordings, configurations,
a file and a folder to misuse) and asserts: exit code 2, exactly one line on stderr, starting ``error:`` and
naming the problem, no traceback, nothing on stdout, and the workspace unchanged (no file created, removed or
modified). A few cases run as real processes (the console script's path to the same answer, and Ctrl-C).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio

from pmsm.cli import main
from pmsm.io.files import write_table

DT = 125e-6
ROOT = Path(__file__).resolve().parents[2]
# as root every folder is writable, but sysfs still refuses new files: a real "permission denied"
UNWRITABLE = "/sys/pmsm-test.csv" if os.geteuid() == 0 else "ro/x.csv"


def _recording(n: int = 200, seed: int = 0, dt: float = DT) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "t": np.arange(n) * dt,
        "i_alpha": 0.02 * rng.standard_normal(n),
        "i_beta": 0.02 * rng.standard_normal(n),
        "u_alpha": rng.standard_normal(n),
        "u_beta": rng.standard_normal(n),
    }


def build_workspace(root: Path) -> None:
    """The files the cases misuse; every case starts from an identical copy."""
    rec = _recording()
    write_table(root / "good.csv", rec)
    write_table(root / "good.parquet", rec)
    sio.savemat(root / "good.mat", rec)
    write_table(root / "ms.csv", {**rec, "t": rec["t"] * 1e3})
    gap = rec["t"].copy()
    gap[120:] += 10 * DT
    write_table(root / "gap.csv", {**rec, "t": gap})
    div = {k: v.copy() for k, v in rec.items()}
    div["u_alpha"][50] = 1e300
    write_table(root / "diverge.csv", div)
    write_table(root / "half_y.csv", {**rec, "y_alpha": rec["i_alpha"]})
    write_table(root / "missing.csv", {k: v for k, v in rec.items() if k != "i_beta"})
    write_table(root / "one_row.csv", {k: v[:1] for k, v in rec.items()})
    back = rec["t"].copy()
    back[7] = back[5]
    write_table(root / "backwards.csv", {**rec, "t": back})
    nan = rec["i_beta"].copy()
    nan[9] = np.nan
    write_table(root / "nan.csv", {**rec, "i_beta": nan})
    (root / "text.csv").write_text("t,i_alpha,i_beta,u_alpha,u_beta\n0,0,0,0,0\n1,zz,0,0,0\n")
    (root / "semicolon.csv").write_text("t;i_alpha;i_beta;u_alpha;u_beta\n0;0;0;0;0\n")
    (root / "numbers.csv").write_text("0,0,0,0,0\n1,0,0,0,0\n")
    (root / "empty.csv").write_text("")
    (root / "latin1.csv").write_bytes(b"t,i_alpha\xe9\n")
    (root / "corrupt.parquet").write_bytes(b"PAR1\x00\x00garbagePAR1")
    (root / "corrupt.mat").write_bytes(b"this is not a MATLAB file\n" * 20)
    sio.savemat(root / "text.mat", {**rec, "i_beta": "text"})
    (root / "notes.txt").write_text("not a recording\n")
    (root / "adir.csv").mkdir()
    (root / "afolder").mkdir()
    (root / "afile").write_text("x")
    configs = {
        "string.json": '{"motor": {"Rs": "0.28"}}',
        "negative.json": '{"motor": {"Rs": -1}}',
        "typo.json": '{"motor": {"Rss": 0.28}}',
        "section.json": '{"motr": {"Rs": 0.28}}',
        "broken.json": '{"motor": {"Rs": 0.28',
        "list.json": "[1, 2]",
        "empty.json": "",
        "bool.json": '{"T_L": true}',
        "r_not_pd.json": '{"noise": {"R": [[1, 0], [0, -1]]}}',
        "q_text.json": '{"noise": {"Q": ["1", 0, 0, 0]}}',
        "q_shape.json": '{"noise": {"Q": [1, 2, 3]}}',
        "unstable.json": '{"motor": {"dt": 0.05}}',  # within the range of dt, too long for this Rs/Ls
        "limit.json": '{"limit": {"kind": "square"}}',
        "umax.json": '{"limit": {"u_max": 0}}',
        "nan.json": '{"motor": {"J": NaN}}',
    }
    for name, text in configs.items():
        (root / name).write_text(text)
    (root / "latin1.json").write_bytes(b'{"T_L": "\xe9"}')
    (root / "cfgdir.json").mkdir()
    study = 'scenarios = ["seed-ptheta-1"]\nestimators = ["ekf"]\ncontrollers = ["pi"]\nruns = 2\n'
    (root / "short.toml").write_text(study + "horizon_s = 1e-6\n")
    huge = '[{scenario = "seed-ptheta-1", runs = 10000000000000}]'  # 10^13 runs: about 2 PiB
    (root / "huge.toml").write_text(study.replace('["seed-ptheta-1"]', huge))
    (root / "tasks.toml").write_text(study.replace("runs = 2", "runs = 2000000\nchunk_runs = 1"))
    (root / "my study.toml").write_text(study)
    scenario = 'name = "mine"\n[prior]\nx0 = [0, 0, 1, 1.5707963267948966]\nP0 = [0.01, 0.01, 0.01, 0.01]\n'
    (root / "mine.toml").write_text(scenario)
    (root / "latin1.toml").write_bytes(
        scenario.replace('"mine"\n', '"mine"\ndescription = "caf\xe9"\n').encode("latin-1")
    )
    (root / "typo.toml").write_text("horizon = 1.0\n" + scenario)
    parts = root / "res" / "seed-ptheta-1__pi__ekf.parts"
    parts.mkdir(parents=True)
    write_table(parts / "part-000000.parquet", {"run": np.arange(3)})
    if not UNWRITABLE.startswith("/"):
        (root / "ro").mkdir()
        (root / "ro").chmod(0o500)


def snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) if p.is_file() else (-1, 0)
        for p in sorted(root.rglob("*"))
    }


S1 = ["--scenario", "seed-ptheta-1"]
TINY = ["--runs", "2", "--horizon", "0.01"]
RUN_BASELINE = ["study", "run", str(ROOT / "studies/readme_baseline.toml")]

# (command line, text the one line must contain)
CASES: list[tuple[list[str], str]] = [
    # --- the command itself
    (["nocommand"], "unknown command 'nocommand'"),
    (["simulte"], "did you mean simulate?"),
    (["compar"], "did you mean compare?"),
    (["--bogus"], "unknown option --bogus"),
    (["--versio"], "did you mean --version?"),
    (["scenarios", "extra"], "unexpected extra argument"),
    (["scenarios", "--json"], "unknown option --json for `pmsm scenarios`"),
    (["estimate"], "Missing argument"),
    (["compare", "extra"], "unexpected extra argument"),
    # --- compare: names
    (["compare", "--scenario", "nope"], "unknown scenario 'nope'"),
    (["compare", "--scenario", "seed-ptheta-100"], "did you mean 'seed-ptheta-10'"),
    (["compare", "--scenario", ""], "--scenario takes scenario names"),
    (["compare", "--scenario", "seed-ptheta-1,"], "--scenario takes scenario names"),
    (["compare", "--scenario", "seed-ptheta-1,seed-ptheta-1"], "is given twice"),
    (["compare", "--scenario", "ALL"], "unknown scenario 'ALL'"),
    (["compare", "--controller", "pid"], "unknown controller 'pid'"),
    (["compare", "--controller", "duall"], "did you mean 'dual'"),
    (["compare", "--controller", "pi,,oracle"], "--controller takes controller names"),
    (["compare", "--estimator", "ukf9"], "unknown estimator 'ukf9'"),
    (["compare", "--estimator", "ekff"], "did you mean 'ekf'"),
    (["compare", "--estimator", ","], "--estimator takes estimator names"),
    (["compare", "--plant", "ideal"], "unknown plant 'ideal'"),
    (["compare", "--plant", "euler-ab,salient-dq"], "--plant takes one plant"),
    (["compare", "--bogus"], "unknown option --bogus for `pmsm compare`"),
    (["compare", "--run", "3"], "did you mean --runs?"),
    (["compare", "--seeds", "3"], "did you mean --seed?"),
    # --- compare: numbers and sizes
    (["compare", "--runs", "0"], "--runs must be a positive integer, got 0"),
    (["compare", "--runs", "-5"], "--runs must be a positive integer"),
    (["compare", "--runs", "abc"], "--runs takes a whole number, got 'abc'"),
    (["compare", "--runs", "1e3"], "--runs takes a whole number, got '1e3'"),
    (["compare", "--runs", "99999999999"], "needs about"),
    (["compare", "--runs", "99999999999"], "lower --runs"),
    (["compare", "--horizon", "-1"], "horizon must be a positive number"),
    (["compare", "--horizon", "0"], "horizon must be a positive number"),
    (["compare", "--horizon", "nan"], "horizon must be a positive number"),
    (["compare", "--horizon", "inf"], "horizon must be a positive number"),
    (["compare", "--horizon", "1e-5"], "shorter than 4 samples"),
    (["compare", "--runs", "1", "--horizon", "1e30"], "more than a run can hold"),
    (["compare", "--horizon", "two"], "--horizon takes a number, got 'two'"),
    (["compare", "--seed", "-3"], "seed must be an integer in [0, 2^63)"),
    (["compare", "--seed", str(2**63)], "seed must be an integer in [0, 2^63)"),
    (["compare", "--seed", "1.5"], "--seed takes a whole number, got '1.5'"),
    (["compare", "--q", "-1"], "--q must be a finite number >= 0"),
    (["compare", "--q", "nan"], "--q must be a finite number >= 0"),
    (["compare", "--q", "inf"], "--q must be a finite number >= 0"),
    (["compare", "--threads", "0"], "--threads must be an integer in [1, 256]"),
    (["compare", "--threads", "100000"], "--threads must be an integer in [1, 256]"),
    (["compare", "--threads", "two"], "--threads takes a whole number, got 'two'"),
    # --- compare: the LQ options (one parser everywhere)
    (["compare", "--v", "1"], "--v is not used by controller(s) pi"),
    (["compare", "--h", "10"], "--h is not used by controller(s) pi"),
    (["compare", "--controller", "lqg", "--lambda", "1"], "--lambda is not used by controller(s) lqg"),
    (["compare", "--controller", "lqg", "--v", "-1"], "v (input weight"),
    (["compare", "--controller", "lqg", "--v", "0"], "must be a finite number > 0"),
    (["compare", "--controller", "lqg", "--v", "abc"], "--v takes one number"),
    (["compare", "--controller", "lqg", "--v", "1e-4,1e-3"], "grids of values are for `pmsm tune`"),
    (["compare", "--controller", "lqg", "--v", "nan"], "v (input weight"),
    (["compare", "--controller", "lqg", "--h", "0"], "h (horizon in samples) must be an integer from 1 to 1000"),
    (["compare", "--controller", "lqg", "--h", "2.5"], "--h takes whole numbers, got '2.5'"),
    (["compare", "--controller", "lqg", "--h", "100000"], "from 1 to 1000, got 100000"),
    (["compare", "--controller", "cautious", "--h", "ten"], "--h takes whole numbers"),
    (["compare", "--controller", "dual", "--lambda", "-1"], "lam (dual weight)"),
    (["compare", "--controller", "dual", "--lambda", ""], "--lambda takes one number"),
    # --- compare: configuration
    (["compare", "--config", "/nonexistent.json"], "cannot read configuration"),
    (["compare", "--config", "cfgdir.json"], "is a directory"),
    (["compare", "--config", "string.json"], "got the string '0.28' (write numbers without quotes)"),
    (["compare", "--config", "negative.json"], "motor.Rs"),
    (["compare", "--config", "typo.json"], "did you mean 'Rs'?"),
    (["compare", "--config", "section.json"], "did you mean 'motor'?"),
    (["compare", "--config", "broken.json"], "not valid JSON"),
    (["compare", "--config", "list.json"], "Input should be an object"),
    (["compare", "--config", "empty.json"], "is empty"),
    (["compare", "--config", "bool.json"], "T_L"),
    (["compare", "--config", "r_not_pd.json"], "positive definite"),
    (["compare", "--config", "q_text.json"], "noise.Q"),
    (["compare", "--config", "q_shape.json"], "4x4 matrix"),
    (["compare", "--config", "unstable.json"], "Euler discretisation is unstable"),
    (["compare", "--config", "limit.json"], "limit.kind"),
    (["compare", "--config", "umax.json"], "limit.u_max"),
    (["compare", "--config", "nan.json"], "motor.J"),
    (["compare", "--config", "latin1.json"], "not UTF-8"),
    # --- compare: the output folder
    (["compare", *S1, *TINY, "--out", "afile"], "--out afile is a file"),
    (["compare", *S1, *TINY, "--out", "good.csv"], "this option takes a folder"),
    (["compare", *S1, *TINY, "--out", "/proc/x/res"], "folder /proc/x does not exist"),
    (["compare", *S1, *TINY, "--out", "nofolder/res"], "folder nofolder does not exist"),
    (["compare", *S1, *TINY, "--out", os.path.dirname(UNWRITABLE) + "/res"], "cannot write in folder"),
    (["compare", *S1, *TINY, "--estimator", "ekf", "--out", "res"], "holds results without a study manifest"),
    # --- simulate
    (["simulate", "--scenario", "nope"], "unknown scenario 'nope'"),
    (["simulate", "--scenario", "seed-ptheta-1,seed-ptheta-10"], "--scenario takes one scenario"),
    (["simulate", "--scenario", "all"], "--scenario takes one scenario here, not the group 'all'"),
    (["simulate", "--controller", "pid"], "unknown controller 'pid'"),
    (["simulate", "--controller", "pi,oracle"], "--controller takes one controller"),
    (["simulate", "--estimator", "kf9"], "unknown estimator 'kf9'"),
    (["simulate", "--plant", "real"], "unknown plant 'real'"),
    (["simulate", "--seed", "-1"], "--seed must be an integer in [0, 2^63)"),
    (["simulate", "--run", "-1"], "--run must be an integer in [0, 2^63)"),
    (["simulate", "--run", str(2**63)], "--run must be an integer in [0, 2^63)"),
    (["simulate", "--run", "99999999999999999999"], "--run must be an integer in [0, 2^63)"),
    (["simulate", "--horizon", "-1"], "horizon must be a positive number"),
    (["simulate", "--horizon", "1e30"], "more than a run can hold"),
    (["simulate", "--horizon", "100000"], "needs about"),
    (["simulate", "--horizon", "100000"], "choose a shorter --horizon"),
    (["simulate", "--horizon", "1e-6"], "shorter than 4 samples"),
    (["simulate", "--q", "-0.5"], "--q must be a finite number >= 0"),
    (["simulate", "--v", "1e-4"], "--v is not used by controller(s) pi"),
    (["simulate", "--controller", "lqg", "--h", "0"], "from 1 to 1000, got 0"),
    (["simulate", "--controller", "lqg", "--h", "1.5"], "--h takes whole numbers"),
    (["simulate", "--controller", "dual", "--lambda", "-2"], "lam (dual weight)"),
    (["simulate", "--out", "x.txt"], "use a .csv, .parquet or .mat file name"),
    (["simulate", "--out", "noextension"], "use a .csv, .parquet or .mat file name"),
    (["simulate", "--out", "adir.csv"], "--out adir.csv is a directory"),
    (["simulate", "--out", "/proc/x/y.csv"], "folder /proc/x does not exist"),
    (["simulate", "--out", "nofolder/run.csv"], "folder nofolder does not exist"),
    (["simulate", "--out", "afile/run.csv"], "afile is a file, not a folder"),
    (["simulate", "--out", UNWRITABLE], "cannot write in folder"),
    (["simulate", "--plot", "fig.gif"], "use a .png, .pdf or .svg file name"),
    (["simulate", "--plot", "/proc/x/fig.png"], "--plot /proc/x/fig.png: folder /proc/x does not exist"),
    (["simulate", "--plot", "nofolder/fig.png"], "--plot nofolder/fig.png"),
    (["simulate", "--config", "negative.json"], "motor.Rs"),
    (["simulate", "--config", "string.json"], "write numbers without quotes"),
    (["simulate", "--bogus"], "unknown option --bogus for `pmsm simulate`"),
    (["simulate", "--horizn", "1"], "did you mean --horizon?"),
    # --- estimate: the recording
    (["estimate", "/nonexistent/file.csv"], "file not found"),
    (["estimate", "afolder"], "unsupported file type"),
    (["estimate", "adir.csv"], "is a directory"),
    (["estimate", "notes.txt"], "unsupported file type"),
    (["estimate", "empty.csv"], "the file is empty"),
    (["estimate", "numbers.csv"], "no header row"),
    (["estimate", "semicolon.csv"], "separate the columns with commas"),
    (["estimate", "missing.csv"], "missing column 'i_beta'"),
    (["estimate", "half_y.csv"], "missing column 'y_beta'"),
    (["estimate", "text.csv"], "non-numeric value 'zz' at data row 2"),
    (["estimate", "nan.csv"], "non-finite value"),
    (["estimate", "backwards.csv"], "not strictly increasing at data row 8"),
    (["estimate", "one_row.csv"], "at least 2 are needed"),
    (["estimate", "latin1.csv"], "is not UTF-8 text"),
    (["estimate", "corrupt.parquet"], "not a readable Parquet file"),
    (["estimate", "corrupt.mat"], "not a readable MATLAB .mat file"),
    (["estimate", "text.mat"], "holds text"),
    (["estimate", "ms.csv"], "t looks like milliseconds"),
    (["estimate", "ms.csv"], "convert it to seconds (divide t by 1000: the drive's dt)"),
    (["estimate", "ms.csv", "--resample"], "would make 199,001 rows from 200 (995.0 per row, more than 100)"),
    (["estimate", "gap.csv"], "not evenly spaced"),
    (["estimate", "diverge.csv"], "diverged at data row 53"),
    (["estimate", "diverge.csv"], "--keep-going"),
    (["estimate", "good.csv", "--config", '{"bad": 1}'], "cannot read configuration"),
    (["estimate", "good.csv", "--config", "typo.json"], "unknown field"),
    # --- estimate: names and the output
    (["estimate", "good.csv", "--estimator", "kf9"], "unknown estimator 'kf9'"),
    (["estimate", "good.csv", "--estimator", "ekf,gsf"], "--estimator takes one estimator"),
    (["estimate", "good.csv", "--scenario", "nope"], "unknown scenario 'nope'"),
    (["estimate", "good.csv", "--out", "good.csv"], "is the input good.csv"),
    (["estimate", "good.csv", "--out", "./good.csv"], "writing it would replace the data"),
    (["estimate", "good.parquet", "--out", "good.parquet"], "is the input"),
    (["estimate", "good.csv", "--out", "est.txt"], "use a .csv, .parquet or .mat file name"),
    (["estimate", "good.csv", "--out", "adir.csv"], "--out adir.csv is a directory"),
    (["estimate", "good.csv", "--out", "/proc/x/y.csv"], "folder /proc/x does not exist"),
    (["estimate", "good.csv", "--out", UNWRITABLE], "cannot write in folder"),
    (["estimate", "good.csv", "--bogus"], "unknown option --bogus for `pmsm estimate`"),
    (["estimate", "good.csv", "--keepgoing"], "did you mean --keep-going?"),
    # --- tune
    (["tune", "--controller", "dual", "--seed", "0", "--v", "1e-4"], "--seed 0 is the study seed"),
    (["tune", "--controller", "dual", "--seed", "-1", "--v", "1e-4"], "seed must be an integer"),
    (["tune", "--controller", "dual"], "give at least one of --v, --h, --lambda"),
    (["tune", "--controller", "dual", "--v", "abc"], "--v takes comma-separated numbers, got 'abc'"),
    (["tune", "--controller", "dual", "--v", ""], "--v takes comma-separated numbers"),
    (["tune", "--controller", "dual", "--v", "1e-4,,1e-3"], "--v takes comma-separated numbers"),
    (["tune", "--controller", "dual", "--v", "1e-4,1e-4"], "repeats a value"),
    (["tune", "--controller", "dual", "--v", "-1e-4"], "v (input weight"),
    (["tune", "--controller", "dual", "--h", "2.5"], "--h takes whole numbers, got '2.5'"),
    (["tune", "--controller", "dual", "--h", "0.5"], "--h takes whole numbers, got '0.5'"),
    (["tune", "--controller", "dual", "--h", "10,0"], "from 1 to 1000, got 0"),
    (["tune", "--controller", "dual", "--h", "100000"], "from 1 to 1000, got 100000"),
    (["tune", "--controller", "dual", "--lambda", "-1"], "lam (dual weight)"),
    (["tune", "--controller", "lqg", "--lambda", "1,2"], "--lambda is not an option of controller 'lqg'"),
    (["tune", "--controller", "pi", "--v", "1e-4"], "--v is not an option of controller 'pi'"),
    (["tune", "--controller", "pid", "--v", "1e-4"], "unknown controller 'pid'"),
    (["tune", "--controller", "dual", "--estimator", "kf9", "--v", "1e-4"], "unknown estimator 'kf9'"),
    (["tune", "--controller", "dual", "--scenario", "nope", "--v", "1e-4"], "unknown scenario 'nope'"),
    (["tune", "--controller", "dual", "--objective", "loss", "--v", "1e-4"], "unknown objective 'loss'"),
    (["tune", "--controller", "dual", "--objective", "loss_mea", "--v", "1e-4"], "did you mean 'loss_mean'"),
    (["tune", "--controller", "dual", "--runs", "0", "--v", "1e-4"], "--runs must be a positive integer"),
    (["tune", "--controller", "dual", "--runs", "99999999999", "--v", "1e-4"], "needs about"),
    (["tune", "--controller", "dual", "--horizon", "-2", "--v", "1e-4"], "horizon must be a positive number"),
    (["tune", "--controller", "dual", "--grid", "1"], "unknown option --grid for `pmsm tune`"),
    # --- bench
    (["bench", "--batch-runs", "0"], "--batch-runs must be a positive integer"),
    (["bench", "--batch-runs", "99999999999"], "needs about"),
    (["bench", "--steps", "3"], "--steps must be an integer in [4, "),
    (["bench", "--steps", str(2**60)], "--steps must be an integer in [4, "),
    (["bench", "--controllers", "nope"], "unknown controller 'nope'"),
    (["bench", "--controllers", "pi,pi"], "is given twice"),
    (["bench", "--estimators", "kf9"], "unknown estimator 'kf9'"),
    # --- bound, study, report
    (["bound", "--scenario", "nope"], "unknown scenario 'nope'"),
    (["bound", "--out", "/proc/x/b.csv"], "folder /proc/x does not exist"),
    (["bound", "--out", "b.txt"], "--out b.txt"),
    (["bound", "--runs", "99999999999999"], "needs about"),
    (["bound", "--runs", "0"], "--runs must be a positive integer"),
    (["study", "run"], "Missing argument 'file'"),
    (["study", "run", "nofile.toml", "--out", "res"], "study file not found"),
    (["study", "run", str(ROOT / "studies/readme_baseline.toml"), "--out", "/proc/x"], "cannot write in folder"),
    (["study", "run", str(ROOT / "studies/readme_baseline.toml"), "--out", "afile"], "--out afile is a file"),
    (["study", "run", str(ROOT / "studies/readme_baseline.toml"), "--out", "res", "--scheduler", "x"], "scheduler"),
    ([*RUN_BASELINE, "--out", "new", "--threads", "0"], "--threads must be an integer in [1, 256], got 0"),
    ([*RUN_BASELINE, "--out", "new", "--threads", "100000"], "--threads must be an integer in [1, 256], got 100000"),
    ([*RUN_BASELINE, "--out", "new", "--scheduler", "dask", "--workers", "0"], "--workers must be an integer in"),
    ([*RUN_BASELINE, "--out", "new", "--scheduler", "dask", "--workers", "100000"], "--workers must be an integer in"),
    ([*RUN_BASELINE, "--out", "new", "--scheduler", "tcp://h:1", "--threads", "2"], "is for --scheduler local"),
    ([*RUN_BASELINE, "--out", "new", "--scheduler", "tcp://127.0.0.1:1"], "cannot reach the Dask scheduler at"),
    ([*RUN_BASELINE, "--out", ""], "--out is empty"),
    ([*RUN_BASELINE, "--out", " "], "--out is empty"),
    (["study", "run", "short.toml", "--out", "new"], "short.toml: horizon_s: horizon 1e-06 s is shorter than 4"),
    (["study", "run", "huge.toml", "--out", "new"], "runs=10000000000000 (one cell) needs about"),
    (["study", "run", "huge.toml", "--out", "new"], "lower runs"),
    (["study", "run", "tasks.toml", "--out", "new"], "makes 2000000 tasks (its cells' runs / chunk_runs)"),
    # --- files of the wrong kind or encoding, named with the mend
    (["compare", "--scenario", "latin1.toml"], "latin1.toml: the scenario file is not UTF-8 text (byte 0xe9 on line"),
    (["compare", "--scenario", "latin1.toml"], "save it as UTF-8"),
    (["simulate", "--scenario", "my study.toml"], "my study.toml is a study file (it has controllers, estimators,"),
    (["simulate", "--scenario", "my study.toml"], "run it with `pmsm study run 'my study.toml' --out DIR`"),
    (
        ["compare", "--scenario", "typo.toml"],
        "horizon: unknown key (check its spelling against the format that `pmsm scenarios --format` prints)",
    ),
    (["study", "run", "mine.toml", "--out", "new"], "mine.toml is a scenario file, not a study;"),
    (["study", "run", "latin1.toml", "--out", "new"], "latin1.toml: the study file is not UTF-8 text"),
    (["study", "status", "nodir"], "no such folder"),
    (["study", "export", "nodir", "--netcdf", "x.nc"], "no such folder"),
    (["study", "diff", "nodir", "nodir"], "no such folder"),
    (["study", "diff", "afile", "afile"], "afile is a file; give the --out folder of a study"),
    (["study", "diff", "nodir"], "Missing argument 'second'"),
    (["study", "frobnicate"], "unknown command 'frobnicate'"),
    (["report", "nodir", "--out", "r.html"], "no such folder"),
    (["report", "nodir", "--out", "r.txt"], "--out r.txt"),
    # --- estimator options
    (["compare", "--estimator", "ekf", "--eopt", "particles=64"], "not an option of estimator(s) ekf"),
    (["compare", "--estimator", "mpf", "--eopt", "particls=64"], "did you mean particles?"),
    (["compare", "--estimator", "mpf", "--eopt", "particles"], "--eopt takes NAME=VALUE"),
    (["compare", "--estimator", "mpf", "--eopt", "particles=-3"], "particles must be an integer"),
    (["compare", "--estimator", "mpf", "--eopt", "particles=1.5"], "particles"),
    (["compare", "--estimator", "mpf", "--eopt", "particles=8", "--eopt", "particles=9"], "given twice"),
    (["simulate", "--estimator", "ukf", "--eopt", "alpha=x"], "--eopt alpha takes one number"),
    (["estimate", "good.csv", "--estimator", "gsf", "--eopt", "M=0"], "M in [1, 10000]"),
    (["bench", "--estimators", ""], "--estimators takes estimator names"),
    (["bench", "--json", "--bogus"], "unknown option --bogus for `pmsm bench`"),
]


def _id(case: tuple[list[str], str]) -> str:
    return " ".join(case[0])[:60] + " :: " + case[1][:30]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("workspace")
    build_workspace(root)
    return root


def _copy(src: Path, dst: Path) -> None:
    import shutil

    shutil.copytree(src, dst, symlinks=True)
    if (src / "ro").exists():
        (dst / "ro").chmod(0o500)


def test_the_corpus_is_large_and_names_every_command():
    assert len(CASES) >= 150
    commands = {argv[0] for argv, _ in CASES}
    assert {"scenarios", "compare", "simulate", "estimate", "tune", "bench"} <= commands


@pytest.mark.parametrize(("argv", "needle"), CASES, ids=[_id(c) for c in CASES])
def test_bad_input_is_one_line_exit_2_and_leaves_nothing(argv, needle, workspace, tmp_path, monkeypatch, capsys):
    here = tmp_path / "w"
    _copy(workspace, here)
    monkeypatch.chdir(here)
    before = snapshot(here)
    with pytest.raises(SystemExit) as exc:
        main(list(argv))
    out, err = capsys.readouterr()
    assert exc.value.code == 2, (exc.value.code, err)
    assert out == ""
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1 and err.endswith("\n"), repr(err)
    assert lines[0].startswith("error: ") and lines[0].strip() != "error:", lines[0]
    assert needle in lines[0], lines[0]
    assert snapshot(here) == before


# --- real processes -------------------------------------------------------------------------------------------------


def _sigint_default() -> None:
    """The child answers SIGINT as from a terminal, even when the tests themselves run in the background (a
    shell starts background jobs with SIGINT ignored, and children inherit that)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _pmsm(args: list[str], cwd: Path, **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    return subprocess.Popen(
        [sys.executable, "-m", "pmsm", *args], cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, preexec_fn=_sigint_default, **kw,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["compare", "--runs", "99999999999"], "needs about"),
        (["simulate", "--horizon", "1e30"], "more than a run can hold"),
        (["simulate", "--run", "99999999999999999999"], "--run must be"),
        (["estimate", "good.csv", "--out", "/proc/x/y.csv"], "folder /proc/x does not exist"),
        (["tune", "--controller", "dual", "--h", "2.5"], "--h takes whole numbers"),
        (["compare", "--bogus"], "unknown option --bogus"),
    ],
)
def test_console_script_gives_the_same_one_line(argv, needle, workspace, tmp_path):
    here = tmp_path / "w"
    _copy(workspace, here)
    before = snapshot(here)
    proc = _pmsm(argv, here)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("error: ") and needle in err and "Traceback" not in err
    assert snapshot(here) == before


def _interrupt(argv: list[str], cwd: Path, after_s: float, when: Path | None = None) -> tuple[int, str, str]:
    """SIGINT ``after_s`` seconds after the start, or once ``when`` exists (the study is under way)."""
    proc = _pmsm(argv, cwd)
    t0 = time.monotonic()
    while time.monotonic() - t0 < (120 if when is not None else after_s):
        if when is not None and when.exists() and any(not p.name.startswith(".") for p in when.iterdir()):
            break
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    return proc.returncode, out, err


def test_ctrl_c_says_interrupted_and_what_was_kept(tmp_path):
    """SIGINT in the middle of a study: one line, exit code 130, and the finished chunks are kept."""
    long = ["compare", "--scenario", "seed-ptheta-1", "--estimator", "ekf", "--runs", "200000", "--threads", "1"]
    rc, _, err = _interrupt([*long, "--out", "res"], tmp_path, 0, when=tmp_path / "res/chunks/seed-ptheta-1__pi__ekf")
    last = _one_message(rc, err)
    assert last.startswith("interrupted; ") and last.endswith(" of 200000 runs are kept in res; rerun the same "
                                                                "command to finish the study"), err  # fmt: skip
    import pyarrow.parquet as pq

    chunks = sorted((tmp_path / "res/chunks/seed-ptheta-1__pi__ekf").glob("runs-*.parquet"))
    kept = sum(pq.read_metadata(c).num_rows for c in chunks)
    assert 0 < kept < 200000 and last == f"interrupted; {kept} of 200000 runs are kept in res; rerun the same " \
        "command to finish the study"  # fmt: skip
    assert not (tmp_path / "res/seed-ptheta-1__pi__ekf.parquet").exists()  # no final file for an unfinished cell
    rc, _, err = _interrupt(long, tmp_path, after_s=5.0)
    assert _one_message(rc, err) == "interrupted; no file was written (--out DIR keeps every finished chunk)"


def _one_message(rc: int, err: str) -> str:
    """Exit code 130 and one message line; any line before it is a progress line (a log gets one per 10 s: on a
    busy machine the first chunk can take that long)."""
    import re

    lines = err.splitlines()
    assert rc == 130 and err.endswith("\n") and "Traceback" not in err, (rc, err)
    progress = r"^(study compare|seed-ptheta-1 pi/ekf): \d+/200000[ ,]"
    assert all(re.match(progress, line) for line in lines[:-1]), err
    return lines[-1]


def test_diverging_recording_is_written_only_with_keep_going(workspace, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(workspace)
    out = tmp_path / "est.csv"
    with pytest.raises(SystemExit) as exc:
        main(["estimate", "diverge.csv", "--out", str(out), "--keep-going"])
        raise SystemExit(0)
    _, err = capsys.readouterr()
    assert exc.value.code == 0
    assert err.startswith("warning: the filter diverged at data row 53") and err.count("\n") == 1
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert np.isfinite(data[:52]).all() and not np.isfinite(data[52:, 1:]).all(axis=1).any()


def test_cases_do_not_share_state(workspace):
    """The corpus' workspace is what build_workspace makes: no case ran in it."""
    assert json.loads((workspace / "list.json").read_text()) == [1, 2]
    assert not (workspace / "run.csv").exists() and not (workspace / "estimates.csv").exists()
