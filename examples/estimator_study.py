"""The estimator study (issue 8): every estimator with PI on every library scenario, against the bound.

For each (scenario, estimator) cell: :func:`pmsm.studies.bound.posterior_crb` runs the closed loop (PI, seed 0,
common random numbers) and gives, on the same runs, the posterior Cramér-Rao bound of model (3)/(4) along the
true trajectories, the estimator's RMSE of omega and of the wrapped theta over time, and the per-run
outcomes (NEES, wrong direction, lost lock). 2,000 runs per cell; the particle filter (17 us per step, 50
times the EKF) takes 2,000 on the seed's scenarios and 500 on the others. Where the scenario's truth is not
the filters' model (loads, parameter errors, other plants, non-idealities) the bound is the model's along the
true runs, not a bound on that drive: those efficiencies are flagged.

Every cell is stored as it finishes (docs/results/estimator_study/<scenario>__<estimator>.json and a
.parquet of its curves every 5 ms, plus the per-run outcomes), so an interrupted study resumes. Writes
docs/results/estimator_study.json, docs/estimator-study.md (the full tables), docs/figures/estimator_rmse.png
and the ``estimator-efficiency`` block of docs/results.md.

    python examples/estimator_study.py [--scale 1.0] [--scenarios all] [--estimators ...] [--no-readme]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pmsm.loop.columns import summarize
from pmsm.report.tables import count_ci, replace_block
from pmsm.truth.scenarios import scenario_names

ESTIMATORS = (
    "ekf", "srekf", "ukf", "gsf", "mpf", "flux-observer", "reduced-ekf", "reduced-srekf", "ekf-load", "gsf-load",
)  # fmt: skip
RUNS = 2000
MPF_RUNS_ELSEWHERE = 500
EVERY = 40  # samples between stored curve points (5 ms)
SEED = 0
KEEP = ("run", "loss", "speed_loss", "wrong_direction", "lost_lock", "lost_lock_s", "nees_mean", "diverged")


def runs_for(scenario: str, estimator: str, scale: float) -> int:
    n = MPF_RUNS_ELSEWHERE if estimator == "mpf" and not scenario.startswith("seed-") else RUNS
    return max(8, int(n * scale))


def _paths(root: Path, sc: str, est: str) -> tuple[Path, Path, Path]:
    base = root / "docs/results/estimator_study" / f"{sc}__{est}"
    return Path(f"{base}.json"), Path(f"{base}.curves.parquet"), Path(f"{base}.runs.parquet")


def _atomic(path: Path, write) -> None:
    """``write(tmp)`` then ``tmp`` renamed over ``path`` (:func:`pmsm.io.files.atomic_path`: flushed, and a killed
    writer's temporary removed by the next write)."""
    from pmsm.io.files import atomic_path

    with atomic_path(path) as tmp:
        write(tmp)


def run_cell(root: Path, sc: str, est: str, runs: int) -> dict:
    """One cell: computed, or read back when stored with the same runs and seed."""
    from pmsm.studies.bound import posterior_crb

    jpath, cpath, rpath = _paths(root, sc, est)
    if jpath.exists():
        rec = json.loads(jpath.read_text())
        if rec["runs"] == runs and rec["seed"] == SEED:
            return rec
    jpath.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = posterior_crb(sc, controller="pi", estimator=est, runs=runs, seed=SEED)
    wall = time.perf_counter() - t0
    cols = res.columns()
    curves = {k: v[::EVERY] for k, v in cols.items()}
    _atomic(cpath, lambda p: pq.write_table(pa.table(curves), p))
    _atomic(rpath, lambda p: pq.write_table(pa.table({k: res.per_run[k] for k in KEEP}), p))
    rec = {**res.summary(), **_outcomes(res.per_run), "wall_s": wall}
    _atomic(jpath, lambda p: p.write_text(json.dumps(rec, indent=1)))  # written last: marks the cell done
    return rec


def _outcomes(per_run: dict[str, np.ndarray]) -> dict:
    s = summarize(per_run, 1e-4)
    keys = ("loss_mean", "loss_sem", "loss_median", "loss_p95", "wrong_direction", "wrong_direction_rate",
            "wrong_direction_ci95", "lost_lock", "lost_lock_rate", "lost_lock_ci95", "lost_lock_s_mean",
            "nees_mean", "rmse_omega", "rmse_theta", "diverged")  # fmt: skip
    return {f"study_{k}": s[k] for k in keys}


def _g(x: float, d: int = 3) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{d}g}"


def full_table(records: list[dict]) -> str:
    head = (
        "| scenario | estimator | runs | bound ω | RMSE ω | eff. ω | bound θ | RMSE θ | eff. θ | NEES | "
        "wrong direction [95% CI] | lost lock [95% CI] | loss mean | median |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in records:
        truth = "" if r["model_is_truth"] else "*"
        lines.append(
            f"| {r['scenario']}{truth} | {r['estimator']} | {r['runs']} | {_g(r['rmse_omega_bound'])} | "
            f"{_g(r['rmse_omega'])} | {_g(r['efficiency_omega'])} | {_g(r['rmse_theta_bound'])} | "
            f"{_g(r['rmse_theta'])} | {_g(r['efficiency_theta'])} | {_g(r['study_nees_mean'])} | "
            f"{count_ci(r['study_wrong_direction'], r['study_wrong_direction_ci95'])} | "
            f"{count_ci(r['study_lost_lock'], r['study_lost_lock_ci95'])} | {_g(r['study_loss_mean'], 4)} | "
            f"{_g(r['study_loss_median'], 4)} |"
        )
    return "\n".join(lines)


def efficiency_table(records: list[dict], estimators: list[str]) -> str:
    """Scenario x estimator: RMSE / sqrt(bound) of omega and theta (time averages), and wrong-direction runs."""
    by = {(r["scenario"], r["estimator"]): r for r in records}
    scenarios = list(dict.fromkeys(r["scenario"] for r in records))
    lines = ["| scenario | " + " | ".join(f"`{e}`" for e in estimators) + " |", "|---|" + "---|" * len(estimators)]
    for sc in scenarios:
        cells = []
        for e in estimators:
            r = by.get((sc, e))
            if r is None:
                cells.append("")
                continue
            wd = f", {r['study_wrong_direction']} wd" if r["study_wrong_direction"] else ""
            cells.append(f"{_g(r['efficiency_omega'], 2)} / {_g(r['efficiency_theta'], 2)}{wd}")
        star = "" if by[(sc, estimators[0])]["model_is_truth"] else "*"
        lines.append(f"| {sc}{star} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_curves(root: Path, records: list[dict], estimators: list[str], path: Path) -> None:
    import matplotlib

    from pmsm.report.figures import save_figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios = [s for s in dict.fromkeys(r["scenario"] for r in records)]
    fig, axes = plt.subplots(2, len(scenarios), figsize=(3.2 * len(scenarios), 5.6), squeeze=False, sharex="col")
    for j, sc in enumerate(scenarios):
        for i, (state, label) in enumerate((("omega", "RMSE ω [rad/s]"), ("theta", "RMSE θ [rad]"))):
            ax = axes[i][j]
            bound_drawn = False
            for k, e in enumerate(estimators):
                _, cpath, _ = _paths(root, sc, e)
                if not cpath.exists():
                    continue
                t = pq.read_table(cpath)
                tt = t["t"].to_numpy()
                ax.semilogy(tt, t[f"rmse_{state}_estimator"].to_numpy(), lw=0.9, color=f"C{k % 10}", label=e)
                if not bound_drawn and e == "ekf":
                    ax.semilogy(tt, t[f"rmse_{state}_bound"].to_numpy(), color="k", lw=1.6, ls="--", label="bound")
                    bound_drawn = True
            if i == 0:
                ax.set_title(sc, fontsize=8)
            if j == 0:
                ax.set_ylabel(label)
            if i == 1:
                ax.set_xlabel("t [s]")
            ax.grid(True, which="both", alpha=0.3)
    axes[0][-1].legend(fontsize=6, loc="upper right")
    fig.tight_layout()
    save_figure(fig, path, dpi=100)  # atomic: a failed write keeps the old figure


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scale", type=float, default=1.0, help="multiply the run counts (a quick look)")
    ap.add_argument("--scenarios", default="all", help="'all', 'seed' or comma-separated library names")
    ap.add_argument("--estimators", default=",".join(ESTIMATORS))
    ap.add_argument("--root", type=Path, default=Path("."))
    ap.add_argument("--no-readme", action="store_true", help="leave docs/results.md as it is")
    args = ap.parse_args()
    scs = scenario_names(args.scenarios) if args.scenarios in ("all", "seed") else args.scenarios.split(",")
    ests = args.estimators.split(",")
    records = []
    for sc in scs:
        for e in ests:
            rec = run_cell(args.root, sc, e, runs_for(sc, e, args.scale))
            records.append(rec)
            print(
                f"{sc:17s} {e:14s} runs {rec['runs']:5d} eff. omega {_g(rec['efficiency_omega'])} theta "
                f"{_g(rec['efficiency_theta'])} wd {rec['study_wrong_direction']} lost {rec['study_lost_lock']} "
                f"({rec['wall_s']:.0f} s)",
                flush=True,
            )
    root = args.root
    (root / "docs/results").mkdir(parents=True, exist_ok=True)
    (root / "docs/figures").mkdir(parents=True, exist_ok=True)
    (root / "docs/results/estimator_study.json").write_text(json.dumps({"records": records}, indent=1) + "\n")
    seeds = [r for r in records if r["scenario"].startswith("seed-")]
    plot_curves(root, seeds, ests, root / "docs/figures/estimator_rmse.png")
    doc = root / "docs/estimator-study.md"
    if doc.exists():
        replace_block(doc, "estimator-full", full_table(records))
        replace_block(doc, "estimator-efficiency-all", efficiency_table(records, ests))
    if not args.no_readme:
        replace_block(root / "docs/results.md", "estimator-efficiency", efficiency_table(seeds, ests))
    print(efficiency_table(records, ests))


if __name__ == "__main__":
    main()
