"""--copt NAME=VALUE: a controller's options (the PI gains) on the command line, checked as --eopt is."""

from __future__ import annotations

import csv
import json

import pytest

from pmsm.cli import main
from pmsm.studies.studyfile import parse_study

TINY = ["--scenario", "seed-ptheta-1", "--estimator", "ekf", "--runs", "4", "--horizon", "0.05", "--seed", "3"]
DEFAULT_GAINS = ["--copt", "Pi=3", "--copt", "Ii=0.00375", "--copt", "Pu=20", "--copt", "Iu=0.5"]
VARYING = {"option", "wall_s", "steps_per_s"}  # the label and the timings


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        main(list(argv))
        code = 0
    except SystemExit as e:
        code = int(e.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def _records(capsys, *extra: str) -> dict:
    code, out, err = _run(capsys, "compare", *TINY, "--json", *extra)
    assert code == 0, err
    (rec,) = json.loads(out)
    return rec


def test_the_default_gains_reproduce_the_default_runs_and_another_gain_changes_them(capsys):
    base = _records(capsys)
    same = _records(capsys, *DEFAULT_GAINS)
    assert same["option"] == "Pi=3,Ii=0.00375,Pu=20,Iu=0.5" and base["option"] == "default"
    assert {k: v for k, v in same.items() if k not in VARYING} == {k: v for k, v in base.items() if k not in VARYING}
    other = _records(capsys, "--copt", "Pi=2")
    assert other["option"] == "Pi=2"
    assert other["loss_mean"] != base["loss_mean"] and other["rmse_omega"] != base["rmse_omega"]


def _inputs(path) -> list[tuple[str, str]]:
    with open(path, newline="") as f:
        return [(r["u_alpha"], r["u_beta"]) for r in csv.DictReader(f)]


def test_simulate_takes_the_gains(capsys, tmp_path):
    runs = {}
    for name, extra in (("default", []), ("same", DEFAULT_GAINS), ("other", ["--copt", "Iu=0.25"])):
        out = tmp_path / f"{name}.csv"
        code, _, err = _run(capsys, "simulate", "--scenario", "seed-ptheta-1", "--horizon", "0.02", "--out", str(out),
                            *extra)  # fmt: skip
        assert code == 0, err
        runs[name] = _inputs(out)
    assert runs["same"] == runs["default"]  # the written text of every input, bit for bit
    assert runs["other"] != runs["default"]


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--copt", "Pi"], "--copt takes NAME=VALUE (e.g. --copt Pi=3), got 'Pi'"),
        (["--copt", "=3"], "--copt takes NAME=VALUE"),
        (["--copt", "Pii=3"], "--copt Pii: not an option of controller(s) pi; did you mean Pi? their options are"),
        (["--copt", "Pi=x"], "--copt Pi takes one number, got 'x'"),
        (["--copt", "Pi=1,2"], "--copt Pi takes one number here"),
        (["--copt", "Pi=-1"], "PI gain Pi must be a finite number >= 0, got -1"),
        (["--copt", "Iu=nan"], "PI gain Iu must be a finite number >= 0, got nan"),
        (["--copt", "Pi=1", "--copt", "Pi=2"], "--copt Pi is given twice"),
        (["--controller", "lqg", "--copt", "Pi=3"], "--copt Pi: not an option of controller(s) lqg"),
        (["--controller", "lqg", "--copt", "v=1e-4", "--v", "1e-3"], "--copt v and --v both set v; give it once"),
        (["--controller", "lqg", "--copt", "h=2.5"], "h (horizon in samples) must be an integer"),
    ],
)
def test_bad_controller_options_are_one_line_exit_2(capsys, tmp_path, monkeypatch, argv, needle):
    monkeypatch.chdir(tmp_path)
    for command in ("compare", "simulate"):
        code, out, err = _run(capsys, command, *argv)
        assert code == 2 and out == "" and err.count("\n") == 1 and "Traceback" not in err, err
        assert err.startswith("error: ") and needle in err, err
    assert list(tmp_path.iterdir()) == []


def test_the_lq_options_reach_the_controllers_through_copt_too(capsys):
    """--copt h=5 is --h 5: the same cell, the same numbers."""
    argv = ["--controller", "lqg", "--runs", "2", "--horizon", "0.01"]
    a = _records(capsys, *argv, "--h", "5")
    b = _records(capsys, *argv, "--copt", "h=5")
    assert a == {**b, "wall_s": a["wall_s"], "steps_per_s": a["steps_per_s"]}


def test_a_study_file_sweeps_the_gains():
    text = (
        'scenarios = ["seed-ptheta-1"]\nestimators = ["ekf"]\nruns = 2\n'
        'controllers = ["pi", {controller = "pi", Pi = [2.0, 4], Iu = 0.25}]\n'
    )
    study = parse_study(text)
    assert [(c.controller, c.option, c.controller_options) for c in study.cells] == [
        ("pi", "default", {}),
        ("pi", "Pi=2.0,Iu=0.25", {"Pi": 2.0, "Iu": 0.25}),
        ("pi", "Pi=4,Iu=0.25", {"Pi": 4, "Iu": 0.25}),
    ]
    with pytest.raises(ValueError, match=r"controllers\[0\]: controller 'pi' with Pi=-1.0: PI gain Pi must be"):
        parse_study(text.replace('"pi", {controller = "pi", Pi = [2.0, 4], Iu = 0.25}', '{controller="pi", Pi=-1.0}'))
