"""The controller study of issue 3: PI, CE-LQG, cautious, dual and the oracle on the three seed scenarios,
each with the EKF and with the Gaussian-sum EKF (``gsf``).

2 s runs, 10,000 runs at P_theta = 10 and 2,000 elsewhere, seed 0, the same runs for every cell (common
random numbers). Every cell's per-run outcomes go to ``docs/results/study_runs/`` as it finishes, so an
interrupted study resumes where it stopped (a stored cell with the same runs and seed is read back, not
rerun). Writes docs/results/study.json, docs/figures/study_loss.png and the ``study`` and ``study-tests``
blocks of docs/results.md: paired comparisons (exact McNemar test on the wrong-direction outcomes, paired t
interval on the loss) of every cell against PI with the same estimator, and of PI, cautious and dual on the
Gaussian sum against PI with the EKF.

    python examples/controller_study.py [--controllers pi,lqg,cautious,dual,oracle] [--estimators ekf,gsf]
                                        [--scale 1.0] [--fresh]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pmsm.loop.metrics import paired_comparison
from pmsm.loop.simulation import StudyResult, run_study, simulate
from pmsm.report.figures import plot_belief_comparison, plot_loss_distributions
from pmsm.report.tables import paired_table, replace_block, results_table
from pmsm.truth.scenarios import scenario_names

RUNS = {"seed-ptheta-0.01": 2000, "seed-ptheta-1": 2000, "seed-ptheta-10": 10000}
KEEP = ("run", "loss", "speed_loss", "wrong_direction", "diverged")  # per-run columns stored


def _cell(root: Path, sc: str, c: str, e: str, ext: str) -> Path:
    return root / "docs/results/study_runs" / f"{sc}__{c}__{e}.{ext}"  # not with_suffix: names hold dots


def _store(root: Path, res: StudyResult) -> None:
    cell = (root, res.scenario, res.controller, res.estimator)
    tmp = _cell(*cell, "tmp")
    tmp.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table({k: res.per_run[k] for k in KEEP}), tmp)
    tmp.replace(_cell(*cell, "parquet"))
    _cell(*cell, "json").write_text(json.dumps(res.record(), indent=1))  # written last: marks it done


def _load(root: Path, sc: str, c: str, e: str, runs: int, seed: int) -> StudyResult | None:
    if not _cell(root, sc, c, e, "json").exists():
        return None
    rec = json.loads(_cell(root, sc, c, e, "json").read_text())
    if rec["runs"] != runs or rec["seed"] != seed:
        return None
    table = pq.read_table(_cell(root, sc, c, e, "parquet"))
    per_run = {k: table[k].to_numpy() for k in table.column_names}
    meta = ("scenario", "controller", "estimator", "plant", "runs", "horizon_s", "seed", "wall_s", "steps_per_s")
    summary = {k: v for k, v in rec.items() if k not in meta}
    res = StudyResult(
        scenario=sc, estimator=e, controller=c, plant=rec["plant"], runs=runs, horizon_s=rec["horizon_s"],
        seed=seed, q=rec["q"], per_run=per_run, wall_s=rec["wall_s"], steps_per_s=rec["steps_per_s"],
    )  # fmt: skip
    res.summary = summary  # the stored record's figures, not recomputed (StudyResult.summary is computed when asked)
    return res


def paired(res: StudyResult, ref: StudyResult) -> dict:
    """McNemar on the wrong-direction outcomes and a paired t interval on the loss, over runs neither diverged."""
    return {
        "scenario": res.scenario, "controller": res.controller, "estimator": res.estimator,
        "reference": f"{ref.controller}/{ref.estimator}", **paired_comparison(res.per_run, ref.per_run),
    }  # fmt: skip


def paired_tests(results: list[StudyResult]) -> list[dict]:
    """Every cell against PI with the same estimator; the PI, cautious and dual cells of another estimator
    also against PI + EKF (the baseline of the core study)."""
    cells = {(r.scenario, r.controller, r.estimator): r for r in results}
    tests = []
    for r in results:
        refs = [("pi", r.estimator)]
        if r.estimator != "ekf" and r.controller in ("pi", "cautious", "dual"):
            refs.insert(0, ("pi", "ekf"))
        for ref in refs:
            other = cells.get((r.scenario, *ref))
            if other is not None and other is not r:
                tests.append(paired(r, other))
    return tests


def _save(root: Path, results: list[StudyResult], wall: float) -> tuple[list[dict], list[dict]]:
    records = [r.record() for r in results]
    tests = paired_tests(results)
    for folder in ("docs/results", "docs/figures"):
        (root / folder).mkdir(parents=True, exist_ok=True)
    (root / "docs/results/study.json").write_text(
        json.dumps({"records": records, "paired": tests, "wall_s": wall}, indent=1)
    )
    return records, tests


def plot_mirror_run(results: list[StudyResult], path: Path, seed: int) -> None:
    """The first P_theta = 10 run that PI + EKF turns backwards, replayed with the Gaussian-sum EKF."""
    ref = next((r for r in results if (r.scenario, r.controller, r.estimator) == ("seed-ptheta-10", "pi", "ekf")), None)
    if ref is None or not ref.per_run["wrong_direction"].any():
        return
    run = int(ref.per_run["run"][np.flatnonzero(ref.per_run["wrong_direction"] == 1)[0]])
    cells = [("pi", "ekf"), ("pi", "gsf"), ("cautious", "gsf")]
    trajs = [simulate("seed-ptheta-10", controller=c, estimator=e, seed=seed, run=run, horizon_s=0.6) for c, e in cells]
    title = f"seed-ptheta-10, seed {seed}, run {run}: the EKF locks onto the mirror, the Gaussian sum does not"
    plot_belief_comparison(trajs, [f"{c} + {e}" for c, e in cells], path, title=title)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--controllers", default="pi,lqg,cautious,dual,oracle")
    ap.add_argument("--estimators", default="ekf,gsf")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scale", type=float, default=1.0, help="multiply the run counts (for a quick look)")
    ap.add_argument("--root", type=Path, default=Path("."))
    ap.add_argument("--fresh", action="store_true", help="rerun every cell even if it is stored")
    ap.add_argument("--no-readme", action="store_true", help="leave docs/results.md as it is")
    args = ap.parse_args()
    controllers = args.controllers.split(",")
    results: list[StudyResult] = []
    t0 = time.perf_counter()
    for e in args.estimators.split(","):  # estimator outermost: the EKF cells finish first
        for sc in scenario_names("seed"):
            runs = max(2, int(RUNS[sc] * args.scale))
            for c in controllers:
                res = None if args.fresh else _load(args.root, sc, c, e, runs, args.seed)
                stored = res is not None
                if res is None:
                    res = run_study(sc, controller=c, estimator=e, runs=runs, seed=args.seed)
                    _store(args.root, res)  # after every cell: nothing is lost
                print(
                    f"{sc:18s} {c:10s} {e:5s} runs {runs:6d} wrong {res.summary['wrong_direction']:4d} "
                    f"loss {res.summary['loss_mean']:10.4g} ({res.wall_s:6.1f} s{', stored' if stored else ''})",
                    flush=True,
                )
                results.append(res)
    order = {sc: i for i, sc in enumerate(scenario_names("seed"))}
    results.sort(key=lambda r: order[r.scenario])  # stable: estimator, then controller, within a scenario
    wall = sum(r.wall_s for r in results)
    records, tests = _save(args.root, results, wall)
    plot_loss_distributions(results, args.root / "docs/figures/study_loss.png")
    plot_mirror_run(results, args.root / "docs/figures/mirror_run_gsf.png", args.seed)
    table = results_table(records)
    ptable = paired_table(tests)
    print(table)
    print(ptable)
    print(f"study compute time {wall:.0f} s (this session {time.perf_counter() - t0:.0f} s)")
    if not args.no_readme:
        replace_block(args.root / "docs/results.md", "study", table)
        replace_block(args.root / "docs/results.md", "study-tests", ptable)


if __name__ == "__main__":
    main()
