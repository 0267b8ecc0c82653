"""Regenerate README's baseline results: PI with the EKF and with the Gaussian-sum EKF (what ``pmsm compare``
runs by default), and the oracle, on the three seed scenarios, 1000 runs of 2 s, seed 0.

Writes docs/results/baseline.json, docs/figures/baseline_loss.png and docs/figures/wrong_direction_run.png,
and rewrites the ``baseline`` table block in README.md. Run from the repository root:

    python examples/readme_results.py [--runs 1000]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from pmsm.loop.simulation import run_study, simulate
from pmsm.report.figures import plot_loss_distributions, plot_trajectory
from pmsm.report.tables import replace_block, results_table
from pmsm.truth.scenarios import scenario_names


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--root", type=Path, default=Path("."))
    args = ap.parse_args()
    cells = (("pi", "ekf"), ("pi", "gsf"), ("oracle", "ekf"))
    results = [
        run_study(sc, controller=c, estimator=e, runs=args.runs, seed=args.seed)
        for sc in scenario_names("seed")
        for c, e in cells
    ]
    records = [r.record() for r in results]
    (args.root / "docs/results").mkdir(parents=True, exist_ok=True)
    (args.root / "docs/figures").mkdir(parents=True, exist_ok=True)
    (args.root / "docs/results/baseline.json").write_text(json.dumps(records, indent=1))
    plot_loss_distributions(results, args.root / "docs/figures/baseline_loss.png")
    worst = next(r for r in results if (r.scenario, r.controller, r.estimator) == ("seed-ptheta-10", "pi", "ekf"))
    wrong = np.flatnonzero(worst.per_run["wrong_direction"] == 1)
    run = int(wrong[0]) if wrong.size else int(np.argmax(worst.per_run["loss"]))
    tr = simulate("seed-ptheta-10", controller="pi", estimator="ekf", seed=args.seed, run=run)
    plot_trajectory(
        tr,
        args.root / "docs/figures/wrong_direction_run.png",
        title=f"seed-ptheta-10, PI + EKF, seed {args.seed}, run {run}: the mirror lock",
    )
    replace_block(args.root / "README.md", "baseline", results_table(records))
    print(results_table(records))


if __name__ == "__main__":
    main()
