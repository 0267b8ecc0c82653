"""The example scripts that regenerate README's and docs' results run end to end (at a tiny size)."""

from __future__ import annotations

import json
import runpy
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_example(name: str, *argv: str, monkeypatch) -> None:
    monkeypatch.setattr(sys, "argv", [name, *argv])
    runpy.run_path(str(ROOT / "examples" / name), run_name="__main__")


@pytest.fixture
def root(tmp_path):
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    (tmp_path / "docs").mkdir()
    shutil.copy(ROOT / "docs" / "hyperstate.md", tmp_path / "docs" / "hyperstate.md")
    (tmp_path / "docs" / "results").mkdir()
    return tmp_path


def test_readme_results(root, monkeypatch, capsys):
    run_example("readme_results.py", "--runs", "3", "--root", str(root), monkeypatch=monkeypatch)
    records = json.loads((root / "docs/results/baseline.json").read_text())
    assert len(records) == 6 and all(r["runs"] == 3 for r in records)
    assert "| seed-ptheta-10 | pi | ekf | 3 |" in (root / "README.md").read_text()
    assert (root / "docs/figures/wrong_direction_run.png").stat().st_size > 10_000


def test_controller_study(root, monkeypatch, capsys):
    run_example(
        "controller_study.py",
        "--controllers",
        "pi,dual",
        "--scale",
        "0.001",
        "--root",
        str(root),
        monkeypatch=monkeypatch,
    )
    study = json.loads((root / "docs/results/study.json").read_text())
    assert {r["controller"] for r in study["records"]} == {"pi", "dual"}
    assert [t["controller"] for t in study["paired_vs_pi"]] == ["dual"] * 3
    assert "| seed-ptheta-10 | dual | ekf | 10 |" in (root / "README.md").read_text()


def test_hyperstate_study(root, monkeypatch, capsys):
    run_example("hyperstate_study.py", "--runs", "3", "--traj", "1", "--root", str(root), monkeypatch=monkeypatch)
    data = json.loads((root / "docs/results/hyperstate.json").read_text())
    assert [d["rel_rms_du_full"] for d in data["decisions"]] == [0.0, 0.0]  # the replay reproduces the loop
    assert "| seed-ptheta-10 | x_hat, P33, P44 | 3 |" in (root / "docs/hyperstate.md").read_text()
