"""Every study file under studies/ runs from the command line at a reduced size and its report renders, replays
included: the replay of each cell's worst run must give the stored loss to the bit, so a cell computed with
another cell's loop (the README baseline's ``oracle`` cells once held PI's runs) fails here.

Reduced size: the first two runs of every cell. The robustness study's grid also drops its LQ controllers
here: its 5 estimators x 3 controllers on four kinds of truth are 60 closed loops to compile, about 20 min of
one core. Its PI cells on all thirteen scenarios still took 500 s of the suite (CI's slowest test), so it runs
two scenarios, one ideal and one with inverter stages (10 cells), which exercise the same study, store and
report path. The standstill studies drop theirs for the same reason (their load-aware LQ loops are compiled nowhere
else in the suite), and the load-jump study runs two of its eight scenarios (its 48 cells would compile and
replay 30 loops, for the same path); so does the load IMM extension of the robustness study, PI only.
studies/pending/ holds study files whose results are not stored yet; they are not run here."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from pmsm.studies.store import Store

ROOT = Path(__file__).resolve().parents[2]
FIRST_RUNS = 2
#: Study files whose LQ cells are left out here (module docstring).
PI_ONLY = ("robustness", "robustness_imm", "standstill", "standstill_gsf_imm")
#: Study files run here on two of their scenarios (module docstring).
TWO_SCENARIOS = {
    "load_jump": '["seed-ptheta-10", "load-step"]',
    "robustness": '["seed-ptheta-10", "inverter"]',
    "robustness_imm": '["seed-ptheta-10", "load-step"]',
}


def _pmsm(*args: str) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "pmsm", *args], capture_output=True, text=True, timeout=3000)
    assert r.returncode == 0, f"pmsm {' '.join(args)}: {r.stderr[-2000:]}"
    return r


@pytest.mark.parametrize("path", sorted((ROOT / "studies").glob("*.toml")), ids=lambda p: p.stem)
def test_every_study_file_runs_and_its_report_replays(tmp_path, path):
    out = tmp_path / "store"
    if path.stem in PI_ONLY:  # module docstring
        text = re.sub(r"(?m)^controllers = \[.*\]$", 'controllers = ["pi"]', path.read_text())
        assert 'controllers = ["pi"]' in text
        path = tmp_path / path.name
        path.write_text(text)
    if path.stem in TWO_SCENARIOS:
        text = re.sub(r"(?ms)^scenarios = \[.*?\]$", "scenarios = " + TWO_SCENARIOS[path.stem], path.read_text())
        assert TWO_SCENARIOS[path.stem] in text
        path = tmp_path / path.name
        path.write_text(text)
    _pmsm("study", "run", str(path), "--out", str(out), "--first-runs", str(FIRST_RUNS))
    store = Store.open(out)
    assert [c["state"] for c in store.status()] == ["done"] * len(store.cells())
    report = tmp_path / "report.html"
    _pmsm("report", str(out), "--out", str(report))
    html = report.read_text()
    replays = html.split("<h2>Worst run of each cell, replayed</h2>", 1)[1]
    assert replays.count("speed and wrapped angle error") + replays.count("every run diverged") == len(store.cells())
