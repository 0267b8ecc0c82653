"""Tables and figure of the robustness study (issue 7), from its stored results.

Reads the stores of ``studies/robustness.toml`` (docs/results/robustness_study) and
``studies/robustness_rare.toml`` (docs/results/robustness_rare), writes docs/robustness.md's generated blocks
(every cell with its intervals, the paired tests, the rare-event cells), docs/figures/robustness_loss.png and
the ``robustness`` and ``robustness-controllers`` blocks of docs/results.md. Everything is computed from the
stored per-run rows, so a test can render it again and compare.

    python examples/robustness_tables.py [--root .] [--no-readme]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from pmsm.loop.columns import fmt
from pmsm.report.tables import count_ci, paired_table, replace_block
from pmsm.studies.results import store_records

STUDY = "docs/results/robustness_study"
RARE = "docs/results/robustness_rare"
ESTIMATORS = ("ekf", "gsf", "ekf-load", "gsf-load", "reduced-ekf")
CONTROLLERS = ("pi", "cautious", "dual")


def _ci(r: dict, key: str) -> str:
    return count_ci(r[key], r[f"{key}_ci95"])


def full_table(records: list[dict]) -> str:
    """Every cell: loss mean ± s.e., median, p95, wrong direction and lost lock with 95% Wilson intervals."""
    head = (
        "| scenario | controller | estimator | runs | loss mean ± s.e. | median | p95 | wrong direction [95% CI] | "
        "lost lock [95% CI] | lost-lock time | diverged | RMSE ω | RMSE θ | NEES |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in records:
        lines.append(
            f"| {r['scenario']} | {r['controller']} | {r['estimator']} | {r['runs']} | {fmt(r['loss_mean'])} ± "
            f"{fmt(r['loss_sem'], 2)} | {fmt(r['loss_median'])} | {fmt(r['loss_p95'])} | {_ci(r, 'wrong_direction')} | "
            f"{_ci(r, 'lost_lock')} | {fmt(r['lost_lock_s_mean'], 3)} s | {r['diverged']} | "
            f"{fmt(r['rmse_omega'], 3)} | {fmt(r['rmse_theta'], 3)} | {fmt(r['nees_mean'], 3)} |"
        )
    return "\n".join(lines)


def pi_matrix(records: list[dict], scenarios: list[str]) -> str:
    """PI on each estimator, scenario by scenario: mean loss (median), wrong-direction and lost-lock runs."""
    by = {(r["scenario"], r["controller"], r["estimator"]): r for r in records}
    lines = [
        "| scenario | " + " | ".join(f"`{e}`" for e in ESTIMATORS) + " |",
        "|---|" + "---|" * len(ESTIMATORS),
    ]
    for sc in scenarios:
        cells = []
        for e in ESTIMATORS:
            r = by[(sc, "pi", e)]
            cells.append(
                f"{fmt(r['loss_mean'], 3)} ({fmt(r['loss_median'], 3)}); {r['wrong_direction']} wd, {r['lost_lock']} ll"
            )
        lines.append(f"| {sc} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def controller_matrix(tests: list[dict], scenarios: list[str]) -> str:
    """Cautious and dual against PI on the same estimator: the paired mean loss difference and its 95% CI,
    bold where the interval excludes 0 (lower is better)."""
    by = {
        (t["scenario"], t["controller"], t["estimator"]): t for t in tests if t["reference"] == f"pi/{t['estimator']}"
    }
    lines = [
        "| scenario | controller | " + " | ".join(f"`{e}`" for e in ESTIMATORS) + " |",
        "|---|---|" + "---|" * len(ESTIMATORS),
    ]
    for sc in scenarios:
        for c in ("cautious", "dual"):
            cells = []
            for e in ESTIMATORS:
                t = by.get((sc, c, e))
                if t is None:
                    cells.append("")
                    continue
                text = f"{fmt(t['dloss_mean'], 3)} [{fmt(t['dloss_ci_low'], 3)}, {fmt(t['dloss_ci_high'], 3)}]"
                significant = t["dloss_ci_low"] > 0 or t["dloss_ci_high"] < 0
                wd = f"; wd {t['wd_only_a']}/{t['wd_only_b']}" if t["wd_only_a"] or t["wd_only_b"] else ""
                cells.append(f"**{text}**{wd}" if significant else f"{text}{wd}")
            lines.append(f"| {sc} | {c} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def rare_table(records: list[dict]) -> str:
    head = "| scenario | estimator | runs | wrong direction [95% CI] | lost lock [95% CI] | loss mean ± s.e. | median |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in records:
        lines.append(
            f"| {r['scenario']} | {r['estimator']} | {r['runs']} | {_ci(r, 'wrong_direction')} | "
            f"{_ci(r, 'lost_lock')} | {fmt(r['loss_mean'])} ± {fmt(r['loss_sem'], 2)} | {fmt(r['loss_median'])} |"
        )
    return "\n".join(lines)


def plot_loss(root: Path, scenarios: list[str], path: Path) -> None:
    """Per scenario and estimator (PI): median loss and the 5-95% range of the runs, log scale."""
    import matplotlib

    from pmsm.report.figures import save_figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pyarrow.parquet as pq

    fig, ax = plt.subplots(figsize=(8.5, 0.45 * len(scenarios) + 1.2), constrained_layout=True)
    for k, e in enumerate(ESTIMATORS):
        for i, sc in enumerate(scenarios):
            t = pq.read_table(root / STUDY / f"{sc}__pi__{e}.parquet", columns=["loss", "diverged"])
            loss = t["loss"].to_numpy()[t["diverged"].to_numpy() == 0]
            y = i + (k - 2) * 0.15
            lo, med, hi = np.percentile(loss, [5, 50, 95])
            ax.plot([lo, hi], [y, y], color=f"C{k}", lw=1.2)
            ax.plot(med, y, "o", color=f"C{k}", ms=4, label=e if i == 0 else None)
    ax.set_xscale("log")
    ax.set_yticks(range(len(scenarios)), scenarios, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("loss per run (PI): median and 5-95% of the runs")
    ax.grid(True, which="both", axis="x", alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    save_figure(fig, path, dpi=110)  # atomic: a failed write keeps the old figure


def render(root: Path) -> dict[str, str]:
    records, tests = store_records(root / STUDY)
    scenarios = list(dict.fromkeys(r["scenario"] for r in records))
    blocks = {
        "robustness-full": full_table(records),
        "robustness-paired": paired_table(tests),
        "robustness": pi_matrix(records, scenarios),
        "robustness-controllers": controller_matrix(tests, scenarios),
    }
    if (root / RARE / "manifest.json").exists():
        rare, rare_tests = store_records(root / RARE)
        blocks["robustness-rare"] = rare_table(rare)
        blocks["robustness-rare-paired"] = paired_table(rare_tests)
    return blocks


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", type=Path, default=Path("."))
    ap.add_argument("--no-readme", action="store_true", help="leave docs/results.md as it is")
    args = ap.parse_args()
    blocks = render(args.root)
    doc = args.root / "docs/robustness.md"
    for name in ("robustness-full", "robustness-paired", "robustness-rare", "robustness-rare-paired"):
        if name in blocks:
            replace_block(doc, name, blocks[name])
    records, _ = store_records(args.root / STUDY)
    plot_loss(
        args.root, list(dict.fromkeys(r["scenario"] for r in records)), args.root / "docs/figures/robustness_loss.png"
    )
    if not args.no_readme:
        for name in ("robustness", "robustness-controllers"):
            replace_block(args.root / "docs/results.md", name, blocks[name])
    print(blocks["robustness"])
    print(blocks["robustness-controllers"])


if __name__ == "__main__":
    main()
