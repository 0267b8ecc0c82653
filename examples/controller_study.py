"""The controller study of issue 3: PI, CE-LQG, cautious, dual and the oracle on the three seed scenarios.

2 s runs, 10,000 runs at P_theta = 10 and 2,000 elsewhere, seed 0, the same runs for every controller
(common random numbers). Writes docs/results/study.json, docs/figures/study_loss.png and the ``study``
and ``study-tests`` blocks of README.md (paired comparisons against PI: exact McNemar test on the
wrong-direction outcomes, paired t interval on the loss).

    python examples/controller_study.py [--controllers pi,lqg,cautious,dual,oracle] [--scale 1.0]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from pmsm.metrics import mcnemar_exact, paired_difference
from pmsm.plotting import plot_loss_distributions
from pmsm.report import paired_table, replace_block, results_table
from pmsm.scenarios import SCENARIOS
from pmsm.simulation import run_study

RUNS = {"seed-ptheta-0.01": 2000, "seed-ptheta-1": 2000, "seed-ptheta-10": 10000}


def _save(root: Path, results: list, tests: list[dict], wall: float) -> list[dict]:
    records = [r.record() for r in results]
    for folder in ("docs/results", "docs/figures"):
        (root / folder).mkdir(parents=True, exist_ok=True)
    (root / "docs/results/study.json").write_text(
        json.dumps({"records": records, "paired_vs_pi": tests, "wall_s": wall}, indent=1)
    )
    return records


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--controllers", default="pi,lqg,cautious,dual,oracle")
    ap.add_argument("--estimator", default="ekf")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scale", type=float, default=1.0, help="multiply the run counts (for a quick look)")
    ap.add_argument("--root", type=Path, default=Path("."))
    ap.add_argument("--no-readme", action="store_true")
    args = ap.parse_args()
    controllers = args.controllers.split(",")
    results, tests = [], []
    t0 = time.perf_counter()
    for sc in SCENARIOS:
        runs = max(2, int(RUNS[sc] * args.scale))
        by_ctrl = {}
        for c in controllers:
            res = run_study(sc, controller=c, estimator=args.estimator, runs=runs, seed=args.seed)
            print(
                f"{sc:18s} {c:10s} runs {runs:6d} wrong {res.summary['wrong_direction']:4d} "
                f"loss {res.summary['loss_mean']:10.4g} ({res.wall_s:6.1f} s)",
                flush=True,
            )
            results.append(res)
            by_ctrl[c] = res
            _save(args.root, results, tests, time.perf_counter() - t0)  # after every cell: nothing is lost
        if "pi" in by_ctrl:
            ref = by_ctrl["pi"].per_run
            for c, res in by_ctrl.items():
                if c == "pi":
                    continue
                pr = res.per_run
                ok = (pr["diverged"] == 0) & (ref["diverged"] == 0)
                mc = mcnemar_exact(pr["wrong_direction"][ok] == 1, ref["wrong_direction"][ok] == 1)
                dl = paired_difference(pr["loss"][ok], ref["loss"][ok])
                tests.append(
                    {
                        "scenario": sc,
                        "controller": c,
                        "runs": int(ok.sum()),
                        **{f"wd_{k}": v for k, v in mc.items()},
                        **{f"dloss_{k}": v for k, v in dl.items()},
                    }
                )
    wall = time.perf_counter() - t0
    records = _save(args.root, results, tests, wall)
    plot_loss_distributions(results, args.root / "docs/figures/study_loss.png")
    table = results_table(records)
    paired = paired_table(tests)
    print(table)
    print(paired)
    print(f"study wall time {wall:.0f} s")
    if not args.no_readme:
        replace_block(args.root / "README.md", "study", table)
        replace_block(args.root / "README.md", "study-tests", paired)


if __name__ == "__main__":
    main()
