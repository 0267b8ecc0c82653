"""docs/estimators.md (mpf, flux-observer) cannot drift: its tables are re-rendered from the stored results, the
claims they support are checked on the stored per-run outcomes, today's code reproduces stored runs, and the
scripts that write them run end to end at a tiny size."""

from __future__ import annotations

import importlib.util
import json
import re
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

from pmsm.loop.metrics import mcnemar_exact, wilson_interval
from pmsm.report.tables import results_table

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs/estimators.md"


def _block(name: str) -> str:
    m = re.search(rf"<!-- {name}:begin -->\n(.*?)\n<!-- {name}:end -->", DOC.read_text(), re.S)
    assert m, f"docs/estimators.md has no {name} block"
    return m.group(1)


def _example(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def checks():
    return json.loads((ROOT / "docs/results/mpf-flux.json").read_text())


@pytest.fixture(scope="module")
def tuning():
    return json.loads((ROOT / "docs/results/mpf-flux-tuning.json").read_text())


def _runs(estimator: str) -> dict[str, np.ndarray]:
    import pyarrow.parquet as pq

    t = pq.read_table(ROOT / "docs/results/mpf_flux_runs" / f"seed-ptheta-10__pi__{estimator}.parquet")
    return {k: t[k].to_numpy() for k in t.column_names}


def test_tables_are_rendered_from_the_stored_results(checks, tuning):
    assert _block("mpf-checks") == results_table(checks["mpf"])
    assert _block("flux-speeds") == results_table(checks["flux"])
    assert _block("mpf-reading") == _example("mpf_flux_checks").reading(checks, _runs("mpf"))
    mod = _example("mpf_flux_tuning")
    assert _block("flux-tuning") == mod._flux_table(tuning["flux"])
    assert _block("mpf-tuning") == mod._mpf_table(tuning["mpf"])
    assert (ROOT / "docs/figures/mpf_impoverishment.png").stat().st_size > 10_000


def test_mpf_has_no_more_wrong_direction_runs_than_gsf_at_p_theta_10(checks):
    """The issue's criterion on 2,000 runs (seed 0, the same runs): mpf's wrong-direction rate is not above the
    Gaussian sum's, in the sense of the 95 % Wilson intervals overlapping, and the exact McNemar test on the
    stored per-run outcomes is what the JSON says."""
    rec = {r["estimator"]: r for r in checks["mpf"] if r["scenario"] == "seed-ptheta-10"}
    assert set(rec) == {"ekf", "gsf", "mpf"} and all(r["runs"] >= 2000 and r["seed"] == 0 for r in rec.values())
    lo_mpf, _ = wilson_interval(rec["mpf"]["wrong_direction"], rec["mpf"]["runs"])
    _, hi_gsf = wilson_interval(rec["gsf"]["wrong_direction"], rec["gsf"]["runs"])
    assert lo_mpf <= hi_gsf
    assert rec["ekf"]["wrong_direction"] > rec["mpf"]["wrong_direction"]  # the runs the EKF loses are kept
    runs = {e: _runs(e) for e in rec}
    for e, r in rec.items():
        np.testing.assert_array_equal(runs[e]["run"], np.arange(r["runs"]))
        assert int(runs[e]["wrong_direction"].sum()) == r["wrong_direction"]
    mc = mcnemar_exact(runs["mpf"]["wrong_direction"] == 1, runs["gsf"]["wrong_direction"] == 1)
    stored = checks["mpf_vs_gsf_p_theta_10"]
    assert (mc["only_a"], mc["only_b"]) == (stored["wd_only_mpf"], stored["wd_only_gsf"])
    assert mc["p_value"] == pytest.approx(stored["wd_p_value"], rel=1e-12)


def test_mpf_rmse_is_within_5_percent_of_the_ekf_in_the_easy_scenario(checks):
    rec = {r["estimator"]: r for r in checks["mpf"] if r["scenario"] == "seed-ptheta-0.01"}
    assert rec["mpf"]["runs"] == rec["ekf"]["runs"] >= 1000
    for k in ("rmse_omega", "rmse_theta"):
        ratio = rec["mpf"][k] / rec["ekf"][k]
        assert ratio == pytest.approx(checks["mpf_over_ekf_rmse_easy"][k], rel=1e-12)
        assert ratio < 1.05


def test_stored_mpf_runs_are_reproduced_by_the_current_code():
    from pmsm.loop.simulation import run_study

    stored = _runs("mpf")
    res = run_study("seed-ptheta-10", estimator="mpf", runs=2, seed=0, threads=1)
    for k in ("loss", "wrong_direction", "rmse_theta"):
        np.testing.assert_array_equal(res.per_run[k], stored[k][:2], err_msg=k)


def test_flux_observer_figures_say_what_the_docs_say(checks, tuning):
    """The reading under the flux-observer tables: the EKF wins on the loss at every speed, the observer's angle
    improves with speed, it loses runs from an unknown position; the default gain is the best at 30 rad/s,
    k >= 100 loses runs at 10 rad/s and k >= 300 at 30 rad/s; the PLL bandwidth's effects."""
    flux = {(r["scenario"], r["estimator"]): r for r in checks["flux"]}
    speeds = ("1.0015", "10", "30")
    for w in speeds:
        f, e = flux[(f"ptheta-0.01-at-{w}", "flux-observer")], flux[(f"ptheta-0.01-at-{w}", "ekf")]
        assert f["loss_mean"] > 10 * e["loss_mean"] and f["rmse_omega"] > 5 * e["rmse_omega"]
        assert np.isnan(f["nees_mean"]) and np.isfinite(e["nees_mean"])
    th = [flux[(f"ptheta-0.01-at-{w}", "flux-observer")]["rmse_theta"] for w in speeds]
    assert th[0] > th[1] > th[2]
    assert flux[("seed-ptheta-10", "flux-observer")]["wrong_direction"] > 0
    rows = tuning["flux"]
    at30 = [r for r in rows if r["omega_bar"] == 30.0 and r["pll_bandwidth"] == 1000.0]
    assert min(at30, key=lambda r: r["rmse_theta"])["k"] == 30.0
    for w, k_min in ((10.0, 100.0), (30.0, 300.0)):
        assert all(
            r["wrong_direction"] > 0
            for r in rows
            if r["k"] >= k_min and r["omega_bar"] == w and r["pll_bandwidth"] > 300
        )
        assert all(r["wrong_direction"] == 0 for r in rows if r["k"] < k_min and r["omega_bar"] == w)
    pll = {r["pll_bandwidth"]: r for r in rows if r["omega_bar"] == 1.0015 and r["k"] == 30.0}
    assert pll[300.0]["loss_mean"] > 2 * pll[1000.0]["loss_mean"]
    assert pll[2000.0]["rmse_omega"] > pll[1000.0]["rmse_omega"]


def test_mpf_tuning_figures_say_what_the_docs_say(tuning):
    """The reasons given for the default ``theta_jitter = 3e-7`` and the impoverishment run in the figure."""
    from pmsm.estimators.mpf import THETA_JITTER

    assert THETA_JITTER == 3e-7
    rows = {(r["scenario"], r["estimator"], r.get("theta_jitter")): r for r in tuning["mpf"]}
    hard, easy = "seed-ptheta-10", "seed-ptheta-0.01"
    exact, default = rows[(hard, "mpf", 0.0)], rows[(hard, "mpf", 3e-7)]
    assert exact["runs"] == default["runs"] >= 1000
    assert default["nees_p99"] < 0.5 * exact["nees_p99"]  # "halves the 99th percentile"
    assert abs(default["nees_mean"] - 4.0) < 0.75 < exact["nees_mean"] - 4.0
    assert default["rmse_theta"] <= 1.01 * exact["rmse_theta"] and default["rmse_omega"] <= 1.01 * exact["rmse_omega"]
    e0, e3, e6 = (rows[(easy, "mpf", j)] for j in (0.0, 3e-7, 1e-6))
    ekf = rows[(easy, "ekf", None)]
    assert e3["rmse_theta"] <= 1.01 * e0["rmse_theta"] and abs(e3["nees_mean"] - 4.0) < 0.2
    assert e6["rmse_theta"] > 1.04 * ekf["rmse_theta"] and e6["rmse_theta"] > e3["rmse_theta"]
    assert rows[(easy, "mpf", 1e-7)]["nees_p99"] > e3["nees_p99"]
    imp = tuning["impoverishment"]
    assert imp["run"] == 1188 and imp["seed"] == 0
    k = 1  # t = 0.25 s
    small, big, gsf = imp["mpf, exact, 256 particles"], imp["mpf, exact, 16,384 particles"], imp["gsf"]
    assert abs(small["theta_error"][k]) > 1.0 and small["theta_sd"][k] < 0.05  # collapsed about 1.3 rad off
    for ref in (big, gsf):
        assert all(abs(e) < 2.5 * s for e, s in zip(ref["theta_error"], ref["theta_sd"], strict=True))
        assert abs(ref["theta_error"][-1]) < 0.15


@pytest.fixture
def root(tmp_path):
    (tmp_path / "docs" / "results").mkdir(parents=True)
    (tmp_path / "docs" / "estimators.md").write_text(DOC.read_text())
    return tmp_path


def _run(name: str, *argv: str, monkeypatch) -> None:
    monkeypatch.setattr(sys, "argv", [name, *argv])
    runpy.run_path(str(ROOT / "examples" / name), run_name="__main__")


def test_the_scripts_run_end_to_end(root, monkeypatch, capsys):
    _run("mpf_flux_checks.py", "--scale", "0.001", "--root", str(root), monkeypatch=monkeypatch)
    data = json.loads((root / "docs/results/mpf-flux.json").read_text())
    assert {(r["scenario"], r["estimator"], r["runs"]) for r in data["mpf"]} == {
        ("seed-ptheta-10", "ekf", 2), ("seed-ptheta-10", "gsf", 2), ("seed-ptheta-10", "mpf", 2),
        ("seed-ptheta-0.01", "ekf", 2), ("seed-ptheta-0.01", "mpf", 2),
    }  # fmt: skip
    assert len(data["flux"]) == 8
    text = (root / "docs/estimators.md").read_text()
    assert "| seed-ptheta-10 | pi | mpf | 2 |" in text and "| ptheta-0.01-at-30 | pi | flux-observer | 2 |" in text
    _run("mpf_flux_tuning.py", "--scale", "0.001", "--big", "512", "--root", str(root), monkeypatch=monkeypatch)
    tun = json.loads((root / "docs/results/mpf-flux-tuning.json").read_text())
    assert len(tun["flux"]) == 3 * 6 * 3 and len(tun["mpf"]) == 10
    assert "mpf, exact, 512 particles" in tun["impoverishment"]
    assert (root / "docs/figures/mpf_impoverishment.png").stat().st_size > 10_000
    assert "| 30 | 30 | 1000 | 2 |" in (root / "docs/estimators.md").read_text()
