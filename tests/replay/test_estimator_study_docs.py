"""The estimator study (issue 8): its stored cells, the tables generated from them, and docs/results.md's reading."""

from __future__ import annotations

import json
import re
import runpy
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pmsm.loop.simulation import run_study

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs/results.md"
DOC = ROOT / "docs/estimator-study.md"
STORE = ROOT / "docs/results/estimator_study"
study = runpy.run_path(str(ROOT / "examples/estimator_study.py"))


def _block(path: Path, name: str) -> str:
    m = re.search(rf"<!-- {name}:begin -->\n(.*?)\n<!-- {name}:end -->", path.read_text(), re.S)
    assert m, f"{path.name} has no block {name}"
    return m.group(1)


@pytest.fixture(scope="module")
def records() -> list[dict]:
    return json.loads((ROOT / "docs/results/estimator_study.json").read_text())["records"]


def test_every_cell_is_stored(records):
    for r in records:
        assert (STORE / f"{r['scenario']}__{r['estimator']}.json").exists()
        assert json.loads((STORE / f"{r['scenario']}__{r['estimator']}.json").read_text()) == r


def test_tables_are_rendered_from_the_stored_cells(records):
    ests = list(dict.fromkeys(r["estimator"] for r in records))
    seeds = [r for r in records if r["scenario"].startswith("seed-")]
    assert _block(DOC, "estimator-full") == study["full_table"](records)
    assert _block(DOC, "estimator-efficiency-all") == study["efficiency_table"](records, ests)
    assert _block(RESULTS, "estimator-efficiency") == study["efficiency_table"](seeds, ests)
    assert (ROOT / "docs/figures/estimator_rmse.png").stat().st_size > 10_000


@pytest.mark.parametrize(("scenario", "estimator"), [("seed-ptheta-10", "ukf"), ("load-step", "ekf-load")])
def test_stored_runs_are_the_closed_loop_runs(scenario, estimator):
    """The per-run outcomes stored with the bound are the engine's own runs (PI, seed 0), bit for bit."""
    t = pq.read_table(STORE / f"{scenario}__{estimator}.runs.parquet")
    res = run_study(scenario, controller="pi", estimator=estimator, runs=2, seed=0)
    for k in ("loss", "wrong_direction", "lost_lock"):
        np.testing.assert_array_equal(res.per_run[k], t[k].to_numpy()[:2], err_msg=k)


def _bench_us(controller: str, estimator: str) -> float:
    m = re.search(rf"controller `{controller}` \+ `{estimator}`, single trajectory \| [0-9.]+ M steps/s \(([0-9.]+) us",
                  _block(RESULTS, "bench"))  # fmt: skip
    assert m, estimator
    return float(m.group(1))


def test_reading_quotes_the_stored_figures(records):
    """docs/results.md's estimator reading is written by hand; every figure it quotes is checked against the store."""
    text = " ".join(_block(RESULTS, "estimator-reading").split())
    r = {(x["scenario"], x["estimator"]): x for x in records}
    easy, mid, hard = "seed-ptheta-0.01", "seed-ptheta-1", "seed-ptheta-10"

    def eff(sc, e, key="omega"):
        return f"{r[(sc, e)][f'efficiency_{key}']:.2f}"

    def wd(sc, e):
        return r[(sc, e)]["study_wrong_direction"]

    assert all(x["runs"] == 2000 for x in records if x["estimator"] != "mpf") and "2,000 runs per cell" in text
    assert all(r[(s, "mpf")]["runs"] == (2000 if s.startswith("seed-") else 500) for s, _ in r)
    assert "`mpf` 500 off the seed's scenarios" in text
    assert {eff(easy, e) for e in ("ekf", "srekf", "ukf", "gsf")} == {"1.00"}
    assert f"`gsf` 1.00, `mpf` {eff(easy, 'mpf')}, the reduced EKF {eff(easy, 'reduced-ekf')}" in text
    assert {eff(easy, e, "theta") for e in ("ekf", "srekf", "ukf", "gsf")} == {"1.37"} and "1.37 above it" in text
    ekf = r[(easy, "ekf")]
    assert f"angle RMSE ({ekf['rmse_theta']:.4f} rad) equals" in text
    assert f"({ekf['rmse_theta_riccati']:.4f}, within two standard errors)" in text
    assert abs(ekf["rmse_theta"] - ekf["rmse_theta_riccati"]) < 2 * ekf["rmse_theta_se"]
    assert f"`gsf` {eff(mid, 'gsf')} and {eff(hard, 'gsf')}, `mpf` {eff(mid, 'mpf')} and {eff(hard, 'mpf')}" in text
    assert all(wd(s, e) == 0 for s in (mid, hard) for e in ("gsf", "mpf"))
    assert all(3.8 < r[(s, "gsf")]["study_nees_mean"] < 4.2 for s in (mid, hard))
    assert f"rises to {eff(mid, 'ekf')} and {eff(hard, 'ekf')} with {wd(mid, 'ekf')} and {wd(hard, 'ekf')} runs" in text
    assert "of 2,000 backwards (its square root" in text
    for s in (mid, hard):  # the square root turns the same runs backwards, and its losses agree to rounding
        a, b = (pq.read_table(STORE / f"{s}__{e}.runs.parquet") for e in ("ekf", "srekf"))
        np.testing.assert_array_equal(a["wrong_direction"].to_numpy(), b["wrong_direction"].to_numpy())
        np.testing.assert_allclose(a["loss"].to_numpy(), b["loss"].to_numpy(), rtol=1e-6)
    assert f"`P_theta = 1` ({eff(mid, 'ukf')})" in text and f"`P_theta = 10` ({wd(hard, 'ukf')} of 2,000" in text
    red = r[(hard, "reduced-ekf")]
    assert f"full one there ({eff(hard, 'reduced-ekf')}, {wd(hard, 'reduced-ekf')} runs backwards" in text
    assert f"against the EKF's {wd(hard, 'ekf')}: the intervals overlap" in text
    lo, hi = red["study_wrong_direction_ci95"]
    assert lo < r[(hard, "ekf")]["study_wrong_direction_rate"] < hi
    assert f"{r[(easy, 'flux-observer')]['efficiency_omega']:.0f} times the bound" in text
    assert f"turns {wd(mid, 'flux-observer')} and {wd(hard, 'flux-observer')} of 2,000 runs" in text
    for sc in ("load-step", "load-step-2"):
        assert wd(sc, "flux-observer") == 0
        assert all(wd(sc, e) == r[(sc, e)]["runs"] for e in ("ekf", "srekf", "ukf", "gsf", "mpf", "reduced-ekf"))
    assert f"`ekf-load` is {eff(easy, 'ekf-load')} times the bound" in text
    assert (
        wd("load-constant", "gsf-load") == 0
        and f"(`ekf-load` loses {wd('load-constant', 'ekf-load')} of 2,000)" in text
    )
    assert (
        f"at {_bench_us('pi', 'gsf'):.2f} us per step against the particle filter's {_bench_us('pi', 'mpf'):.2f} us"
        in text
    )
    cost = " ".join(RESULTS.read_text().split())
    assert (
        f"(from {_bench_us('pi', 'flux-observer'):.2f} us for the flux observer to {_bench_us('pi', 'mpf'):.0f} us"
        in cost
    )
