"""The example scripts that regenerate README's and docs' results run end to end (at a tiny size)."""

from __future__ import annotations

import json
import runpy
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def run_example(name: str, *argv: str, monkeypatch) -> None:
    monkeypatch.setattr(sys, "argv", [name, *argv])
    runpy.run_path(str(ROOT / "examples" / name), run_name="__main__")


@pytest.fixture
def root(tmp_path):
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    (tmp_path / "docs").mkdir()
    shutil.copy(ROOT / "docs" / "results.md", tmp_path / "docs" / "results.md")
    shutil.copy(ROOT / "docs" / "hyperstate.md", tmp_path / "docs" / "hyperstate.md")
    (tmp_path / "docs" / "results").mkdir()
    return tmp_path


def test_readme_results(root, monkeypatch, capsys):
    run_example("readme_results.py", "--runs", "3", "--root", str(root), monkeypatch=monkeypatch)
    records = json.loads((root / "docs/results/baseline.json").read_text())
    assert len(records) == 9 and all(r["runs"] == 3 for r in records)
    assert {(r["controller"], r["estimator"]) for r in records} == {("pi", "ekf"), ("pi", "gsf"), ("oracle", "ekf")}
    assert "| seed-ptheta-10 | pi | ekf | 3 |" in (root / "README.md").read_text()
    assert (root / "docs/figures/wrong_direction_run.png").stat().st_size > 10_000


def test_controller_study(root, monkeypatch, capsys):
    argv = ("--controllers", "pi,dual", "--scale", "0.001", "--root", str(root))
    run_example("controller_study.py", *argv, monkeypatch=monkeypatch)
    study = json.loads((root / "docs/results/study.json").read_text())
    assert {(r["controller"], r["estimator"]) for r in study["records"]} == {
        ("pi", "ekf"), ("dual", "ekf"), ("pi", "gsf"), ("dual", "gsf"),
    }  # fmt: skip
    pairs = [(t["controller"], t["estimator"], t["reference"]) for t in study["paired"]]
    assert pairs == [("dual", "ekf", "pi/ekf"), ("pi", "gsf", "pi/ekf"), ("dual", "gsf", "pi/ekf"),
                     ("dual", "gsf", "pi/gsf")] * 3  # fmt: skip
    results = (root / "docs/results.md").read_text()
    assert "| seed-ptheta-10 | dual | gsf | 10 |" in results
    assert "| seed-ptheta-10 | dual | gsf | pi/gsf | 10 |" in results
    first = capsys.readouterr().out
    # a second run reads every stored cell back instead of rerunning it, with the same tables
    run_example("controller_study.py", *argv, monkeypatch=monkeypatch)
    second = capsys.readouterr().out
    assert second.count(", stored)") == 12 and ", stored)" not in first

    def tables(out):
        return out[out.index("\n| scenario") : out.index("study compute time")]

    assert tables(second) == tables(first)
    assert json.loads((root / "docs/results/study.json").read_text())["records"] == study["records"]


@pytest.mark.parametrize("estimator", ["ekf", "gsf"])
def test_hyperstate_study(root, monkeypatch, capsys, estimator):
    argv = ("--runs", "3", "--traj", "1", "--estimator", estimator, "--root", str(root))
    run_example("hyperstate_study.py", *argv, monkeypatch=monkeypatch)
    suffix = "" if estimator == "ekf" else "-gsf"
    data = json.loads((root / f"docs/results/hyperstate{suffix}.json").read_text())
    assert [d["rel_rms_du_full"] for d in data["decisions"]] == [0.0, 0.0]  # the replay reproduces the loop
    text = (root / "docs/hyperstate.md").read_text()
    block = text[
        text.index(f"<!-- hyperstate-loop{suffix}:begin -->") : text.index(f"<!-- hyperstate-loop{suffix}:end -->")
    ]
    assert "| seed-ptheta-10 | x_hat, P33, P44 | 3 |" in block


def test_bound_study(root, monkeypatch, capsys):
    shutil.copy(ROOT / "docs" / "bound.md", root / "docs" / "bound.md")
    argv = ("--runs", "3", "--horizon", "0.01", "--estimators", "ekf", "--root", str(root))
    run_example("bound_study.py", *argv, monkeypatch=monkeypatch)
    data = json.loads((root / "docs/results/bound.json").read_text())
    assert [(r["scenario"], r["estimator"], r["runs"]) for r in data["records"]] == [
        ("seed-ptheta-0.01", "ekf", 3), ("seed-ptheta-1", "ekf", 3), ("seed-ptheta-10", "ekf", 3),
    ]  # fmt: skip
    assert [r["Q44"] for r in data["singular_q"]] == [1e-4, 1e-6, 1e-8, 1e-10, 0.0]
    assert set(data["spread"]) == {"none", "only_A23", "all_but_A23", "all", "i_d_spread_A"}
    text = (root / "docs/bound.md").read_text()
    assert "| seed-ptheta-10 | ekf | 3 |" in text and "| 1e-10 |" in text
    assert (root / "docs/figures/bound_rmse.png").stat().st_size > 10_000


def test_controllers_figures(root, monkeypatch, capsys):
    shutil.copy(ROOT / "docs" / "controllers.md", root / "docs" / "controllers.md")
    argv = ("--parts", "table,d_current,lock,probing", "--scale", "0.001", "--root", str(root))
    run_example("controllers_figures.py", *argv, monkeypatch=monkeypatch)
    data = json.loads((root / "docs/results/controllers.json").read_text())
    assert set(data) >= {"table", "d_current", "lock", "probing"} and data["seed"] == 1000
    assert data["table"]["seed-ptheta-10/dual"]["runs"] == 2
    assert data["d_current"]["lqg"]["u_d_hat_max"] < 1e-12  # CE-LQG never applies a d voltage
    text = (root / "docs/controllers.md").read_text()
    assert "| seed-ptheta-10 | 2 | dual |" in text
    run_example("controllers_figures.py", *argv, monkeypatch=monkeypatch)
    assert capsys.readouterr().out.count(": stored") == 4  # a second run reads every part back


def test_gym_policy(root, monkeypatch, capsys):
    pytest.importorskip("gymnasium")
    shutil.copy(ROOT / "docs" / "gym.md", root / "docs" / "gym.md")
    argv = ("--iterations", "2", "--population", "4", "--runs", "2", "--horizon", "0.01", "--eval-runs", "3",
            "--eval-horizon", "0.05", "--root", str(root))  # fmt: skip
    run_example("gym_policy.py", *argv, monkeypatch=monkeypatch)
    data = json.loads((root / "docs/results/gym_policy.json").read_text())
    assert [h["iteration"] for h in data["history"]] == [0, 1]
    assert data["controllers"]["pi"]["runs"] == data["controllers"]["linear"]["runs"] == 3
    assert data["paired"]["runs"] == 3 and "| linear | 3 |" in capsys.readouterr().out
    assert "| linear | 3 |" in (root / "docs/gym.md").read_text()
    from pmsm.controllers.linear import load_policy

    pol = load_policy(root / "src/pmsm/controllers/linear_policy.json")
    assert pol["W"].shape == (2, 9) and pol["trained"]["population"] == 4
