"""The measurements behind docs/estimators.md for ``mpf`` and ``flux-observer`` (issue 8, items 3 and 4).

- ``mpf`` against the EKF and the Gaussian sum with PI, seed 0, 2 s runs: 2,000 runs at ``P_theta = 10``
  (wrong-direction counts with Wilson intervals, the exact McNemar test on the same runs) and 1,000 runs in
  the easy scenario (RMSE ratios). The per-run outcomes at ``P_theta = 10`` go to
  ``docs/results/mpf_flux_runs/``.
- ``flux-observer`` against the EKF with PI at requested speeds of 1.0015, 10 and 30 rad/s (the easy
  scenario's prior with its speed set to the request), 1,000 runs each, and on the seed scenarios.

Writes docs/results/mpf-flux.json and the ``mpf-reading``, ``mpf-checks`` and ``flux-speeds`` blocks of
docs/estimators.md; ``--render-only`` rewrites the blocks from the stored results without running anything.

    python examples/mpf_flux_checks.py [--scale 1.0] [--root .] [--render-only]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pmsm.loop.metrics import mcnemar_exact, paired_difference
from pmsm.loop.simulation import StudyResult, run_study
from pmsm.report.tables import replace_block, results_table
from pmsm.truth.scenarios import Scenario, get_scenario

SEED = 0
KEEP = ("run", "loss", "wrong_direction", "diverged", "rmse_omega", "rmse_theta", "nees_mean")
SPEEDS = (1.0015, 10.0, 30.0)


def at_speed(omega_bar: float) -> Scenario:
    """The easy scenario with the request and the prior's speed set to ``omega_bar``."""
    base = get_scenario("seed-ptheta-0.01")
    x0 = base.x0.copy()
    x0[2] = omega_bar
    return Scenario.simple(
        f"ptheta-0.01-at-{omega_bar:g}",
        f"{base.description}; request and prior speed {omega_bar:g} rad/s",
        x0,
        base.P0,
        omega_bar=omega_bar,
        horizon_s=base.horizon_s,
    )


def study(scenario: str | Scenario, estimator: str, runs: int) -> StudyResult:
    t = time.perf_counter()
    res = run_study(scenario, estimator=estimator, controller="pi", runs=runs, seed=SEED)
    s = res.summary
    print(
        f"{res.scenario:24s} {estimator:14s} runs {runs:5d} wrong {s['wrong_direction']:4d} "
        f"loss {s['loss_mean']:10.4g} "
        f"RMSE {s['rmse_omega']:.4g} {s['rmse_theta']:.4g} NEES {s['nees_mean']:.4g} ({time.perf_counter() - t:.0f} s)",
        flush=True,
    )
    return res


def reading(data: dict, mpf_runs: dict[str, np.ndarray]) -> str:
    """The sentences under the mpf table, every figure taken from the stored results."""
    rec = {(r["scenario"], r["estimator"]): r for r in data["mpf"]}
    hard, easy = "seed-ptheta-10", "seed-ptheta-0.01"
    m, g, e = rec[(hard, "mpf")], rec[(hard, "gsf")], rec[(hard, "ekf")]
    d = data["mpf_vs_gsf_p_theta_10"]
    nees = mpf_runs["nees_mean"][mpf_runs["diverged"] == 0]
    worst = int(mpf_runs["run"][np.argmax(mpf_runs["nees_mean"])])
    ratio = data["mpf_over_ekf_rmse_easy"]
    return (
        f"At `P_theta = 10` ({m['runs']:,} runs) PI on `mpf` turned {m['wrong_direction']} runs the wrong way, "
        f"PI on the Gaussian sum {g['wrong_direction']} and PI on the EKF {e['wrong_direction']}. On the same runs "
        f"`mpf`'s loss is {d['dloss_mean']:.1f} above the Gaussian sum's (paired 95 % interval "
        f"[{d['dloss_ci_low']:.1f}, {d['dloss_ci_high']:.1f}]) and its angle RMSE {m['rmse_theta']:.3f} against "
        f"{g['rmse_theta']:.3f}. Its mean NEES, {m['nees_mean']:.1f}, is lifted by a tail: the median run's is "
        f"{np.median(nees):.1f}, the 99th percentile {np.percentile(nees, 99):.0f} and the worst (run {worst}) "
        f"{nees.max():,.0f}; in such runs the cloud lost the true angle early, while the posterior still gave it "
        "a few per cent of its mass, and became too narrow to find it again (sample impoverishment, above). "
        f"In the easy scenario ({rec[(easy, 'mpf')]['runs']:,} runs) its RMSE is "
        f"{100 * (ratio['rmse_omega'] - 1):.1f} % (omega) and {100 * (ratio['rmse_theta'] - 1):.1f} % (theta) above "
        "the EKF's."
    )


def render(root: Path) -> None:
    """Write the docs blocks from the stored results."""
    data = json.loads((root / "docs/results/mpf-flux.json").read_text())
    t = pq.read_table(root / "docs/results/mpf_flux_runs/seed-ptheta-10__pi__mpf.parquet")
    doc = root / "docs/estimators.md"
    replace_block(doc, "mpf-reading", reading(data, {k: t[k].to_numpy() for k in t.column_names}))
    replace_block(doc, "mpf-checks", results_table(data["mpf"]))
    replace_block(doc, "flux-speeds", results_table(data["flux"]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scale", type=float, default=1.0, help="multiply the run counts (for a quick look)")
    ap.add_argument("--root", type=Path, default=Path("."))
    ap.add_argument("--render-only", action="store_true", help="only rewrite the docs blocks from stored results")
    args = ap.parse_args()
    if args.render_only:
        render(args.root)
        return
    n_hard, n_easy, n_flux = (max(2, int(n * args.scale)) for n in (2000, 1000, 1000))
    runs_dir = args.root / "docs/results/mpf_flux_runs"
    runs_dir.mkdir(parents=True, exist_ok=True)

    hard = {e: study("seed-ptheta-10", e, n_hard) for e in ("ekf", "gsf", "mpf")}
    for e, res in hard.items():
        pq.write_table(pa.table({k: res.per_run[k] for k in KEEP}), runs_dir / f"seed-ptheta-10__pi__{e}.parquet")
    mc = mcnemar_exact(hard["mpf"].per_run["wrong_direction"] == 1, hard["gsf"].per_run["wrong_direction"] == 1)
    dloss = paired_difference(hard["mpf"].per_run["loss"], hard["gsf"].per_run["loss"])
    easy = {e: study("seed-ptheta-0.01", e, n_easy) for e in ("ekf", "mpf")}
    ratio = {k: easy["mpf"].summary[k] / easy["ekf"].summary[k] for k in ("rmse_omega", "rmse_theta")}
    flux = [study(at_speed(w), e, n_flux) for w in SPEEDS for e in ("ekf", "flux-observer")]
    flux += [study(sc, "flux-observer", n_flux) for sc in ("seed-ptheta-1", "seed-ptheta-10")]

    mpf_records = [r.record() for r in (*hard.values(), *easy.values())]
    flux_records = [r.record() for r in flux]
    out = {
        "seed": SEED,
        "mpf": mpf_records,
        "mpf_vs_gsf_p_theta_10": {
            "wd_only_mpf": mc["only_a"],
            "wd_only_gsf": mc["only_b"],
            "wd_p_value": mc["p_value"],
            "dloss_mean": dloss["mean"],
            "dloss_ci_low": dloss["ci_low"],
            "dloss_ci_high": dloss["ci_high"],
        },
        "mpf_over_ekf_rmse_easy": ratio,
        "flux": flux_records,
    }
    (args.root / "docs/results/mpf-flux.json").write_text(json.dumps(out, indent=1))
    render(args.root)
    print(results_table(mpf_records))
    print(json.dumps(out["mpf_vs_gsf_p_theta_10"]), ratio)
    print(results_table(flux_records))
    print(f"wrong direction at P_theta = 10: {[int(np.sum(r.per_run['wrong_direction'])) for r in hard.values()]}")


if __name__ == "__main__":
    main()
