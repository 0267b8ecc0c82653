"""Tables and figure of the robustness study (issues 7 and 22), from its stored results.

Reads the stores of ``studies/robustness.toml`` (docs/results/robustness_study) and
``studies/robustness_rare.toml`` (docs/results/robustness_rare), writes docs/robustness.md's generated blocks
(every cell with its intervals, the paired tests, the rare-event cells), docs/figures/robustness_loss.png and
the ``robustness`` and ``robustness-controllers`` blocks of docs/results.md. With the stores of issue 22's
extension (``studies/robustness_imm.toml``, ``studies/robustness_scenarios.toml`` and the standstill studies) it
writes the ``robustness-imm-*`` blocks too: every estimator with PI on every scenario, the load IMM estimators
with each controller, the cells whose rare-event interval straddles 0.5%, and the issue's criteria, each
verdict computed from the rows. Everything is computed from the stored per-run rows, so a test can render it
again and compare.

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
# issue 22's extension: the load IMM estimators on the study's scenarios and the standstill scenario's two studies;
# their cells pair run by run with the study's (seed 0, 1,000 runs). The newer scenarios' study
# (studies/pending/robustness_scenarios.toml) joins EXTENSION when its store is complete.
IMM = "docs/results/robustness_imm"
STANDSTILL = ("docs/results/standstill_study", "docs/results/standstill_gsf_imm_study")
EXTENSION = (IMM,)
ALL_ESTIMATORS = ("ekf", "gsf", "ekf-load", "gsf-load", "ekf-imm", "gsf-imm", "reduced-ekf")
BASELINES = ("ekf", "gsf", "ekf-load", "gsf-load")  # the "lowest of": the new estimator against these
RECOMMENDED = "gsf-imm"
RARE_EDGE = 0.005  # a rate whose 95% interval straddles 0.5% needs 10,000 runs to decide (issue 22)
EXEMPT = ("standstill", "inverter")  # no estimator is asked to hold these (issue 22)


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


IMM_BLOCKS = (
    "robustness-imm-verdicts",
    "robustness-imm-pi",
    "robustness-imm-controllers",
    "robustness-imm-straddle",
    "robustness-imm-full",
)


def extension_records(root: Path) -> dict[tuple[str, str, str], dict]:
    """Every 1,000-run cell of the study and its extension, by (scenario, controller, estimator)."""
    by: dict[tuple[str, str, str], dict] = {}
    for store in (STUDY, *EXTENSION, *STANDSTILL):
        for r in store_records(root / store)[0]:
            by[(r["scenario"], r["controller"], r["estimator"])] = r
    return by


def _scenarios(by: dict) -> list[str]:
    return list(dict.fromkeys(k[0] for k in by))


def _outcome(r: dict) -> str:
    return f"{fmt(r['loss_mean'], 3)}; {r['wrong_direction']} wd, {r['lost_lock']} ll"


def best_baseline(by: dict, sc: str) -> tuple[str, float]:
    """The lowest PI mean loss of :data:`BASELINES` on ``sc``: its estimator and loss."""
    e = min(BASELINES, key=lambda e: by[(sc, "pi", e)]["loss_mean"])
    return e, by[(sc, "pi", e)]["loss_mean"]


def imm_pi_matrix(by: dict) -> str:
    """PI on every estimator, every scenario: mean loss, wrong-direction and lost-lock runs, and the
    recommended estimator's loss against the lowest of :data:`BASELINES`."""
    head = "| scenario | " + " | ".join(f"`{e}`" for e in ALL_ESTIMATORS) + f" | `{RECOMMENDED}` / lowest |"
    lines = [head, "|---|" + "---|" * (len(ALL_ESTIMATORS) + 1)]
    for sc in _scenarios(by):
        cells = [_outcome(by[(sc, "pi", e)]) if (sc, "pi", e) in by else "" for e in ALL_ESTIMATORS]
        e, low = best_baseline(by, sc)
        ratio = by[(sc, "pi", RECOMMENDED)]["loss_mean"] / low
        lines.append(f"| {sc} | " + " | ".join(cells) + f" | {ratio:.2f} (`{e}`) |")
    return "\n".join(lines)


def imm_controller_matrix(by: dict) -> str:
    """The load IMM estimators with each controller, every scenario: mean loss, wrong-direction and lost-lock runs."""
    pairs = [(e, c) for e in ("ekf-imm", "gsf-imm") for c in CONTROLLERS]
    lines = [
        "| scenario | " + " | ".join(f"{c}/`{e}`" for e, c in pairs) + " |",
        "|---|" + "---|" * len(pairs),
    ]
    for sc in _scenarios(by):
        lines.append(f"| {sc} | " + " | ".join(_outcome(by[(sc, c, e)]) for e, c in pairs) + " |")
    return "\n".join(lines)


def straddling(by: dict) -> list[tuple[tuple[str, str, str], str]]:
    """The cells whose wrong-direction or lost-lock 95% interval holds 0.5% strictly inside, with which rate."""
    out = []
    for key, r in by.items():
        for what in ("wrong_direction", "lost_lock"):
            lo, hi = r[f"{what}_ci95"]
            if lo < RARE_EDGE < hi:
                out.append((key, what))
    return out


def straddle_table(by: dict) -> str:
    head = "| scenario | controller | estimator | rate | count [95% CI] |"
    lines = [head, "|---|---|---|---|---|"]
    for (sc, c, e), what in straddling(by):
        r = by[(sc, c, e)]
        lines.append(f"| {sc} | {c} | {e} | {what.replace('_', ' ')} | {_ci(r, what)} of {r['runs']} |")
    return "\n".join(lines)


def verdicts(by: dict) -> str:
    """Issue 22's criteria, each with its verdict and the figures behind it."""
    held = [k for k in by if k[2] == RECOMMENDED and k[0] not in EXEMPT]
    failed = [k for k in held if by[k]["wrong_direction"] or by[k]["lost_lock"]]
    fails = ", ".join(f"{c} on {sc} ({by[(sc, c, e)]['wrong_direction']} wd, {by[(sc, c, e)]['lost_lock']} ll)"
                      for sc, c, e in failed)  # fmt: skip
    ratios = {sc: by[(sc, "pi", RECOMMENDED)]["loss_mean"] / best_baseline(by, sc)[1] for sc in _scenarios(by)}
    over = {sc: x for sc, x in ratios.items() if x > 1.5}
    step = by[("load-step", "pi", RECOMMENDED)]["loss_mean"] / by[("load-step", "pi", "ekf-load")]["loss_mean"]
    lines = [
        f"- **`{RECOMMENDED}` keeps every run with PI, cautious and dual on every scenario but "
        f"{' and '.join(EXEMPT)}:** {'met' if not failed else 'not met'} ({len(held) - len(failed)} of {len(held)} "
        f"cells without a wrong-direction or lost-lock run{'; not: ' + fails if failed else ''}).",
        f"- **Its PI loss at most 1.5 times the lowest of {', '.join(f'`{e}`' for e in BASELINES)}:** "
        f"{'met' if not over else 'not met'}: within it on {len(ratios) - len(over)} of {len(ratios)} scenarios"
        + (f"; above on {', '.join(f'{sc} ({x:.2f}x)' for sc, x in over.items())}." if over else "."),
        f"- **`load-step` at most 0.6 times `ekf-load`'s loss:** {'met' if step <= 0.6 else 'not met'} ({step:.2f}x).",
    ]
    ic = "inverter-compensated"
    duals = [e for e in ALL_ESTIMATORS if (ic, "dual", e) in by]  # the load IMM estimators (the study file)
    if duals:
        parts = []
        for e in duals:
            d, p = by[(ic, "dual", e)], by[(ic, "pi", e)]
            parts.append(f"`{e}` {d['wrong_direction']} wd, {d['loss_mean'] / p['loss_mean']:.2f}x")
        ok = [e for e in duals if by[(ic, "dual", e)]["wrong_direction_ci95"][1] <= RARE_EDGE
              and by[(ic, "dual", e)]["loss_mean"] <= 1.25 * by[(ic, "pi", e)]["loss_mean"]]  # fmt: skip
        lines.append(
            f"- **Dual on `{ic}`: wrong direction at most 0.5% (the 95% interval's upper end) and loss within 1.25 "
            f"times PI's:** {'met by ' + ', '.join(f'`{e}`' for e in ok) if ok else 'not met'} (dual's "
            f"wrong-direction runs and loss against PI's: {'; '.join(parts)})."
        )
    else:
        lines.append(f"- **Dual on `{ic}`:** not measured yet (studies/pending/robustness_scenarios.toml).")
    n_straddle = len(straddling(by))
    lines.append(
        f"- **Cells whose wrong-direction or lost-lock interval straddles 0.5%:** {n_straddle} (below; each needs "
        "10,000 runs to decide)."
    )
    return "\n".join(lines)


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
    if all((root / s / "manifest.json").exists() for s in (*EXTENSION, *STANDSTILL)):
        by = extension_records(root)
        new = [r for store in EXTENSION for r in store_records(root / store)[0]]
        blocks["robustness-imm-verdicts"] = verdicts(by)
        blocks["robustness-imm-pi"] = imm_pi_matrix(by)
        blocks["robustness-imm-controllers"] = imm_controller_matrix(by)
        blocks["robustness-imm-straddle"] = straddle_table(by)
        blocks["robustness-imm-full"] = full_table(new)
    return blocks


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", type=Path, default=Path("."))
    ap.add_argument("--no-readme", action="store_true", help="leave docs/results.md as it is")
    args = ap.parse_args()
    blocks = render(args.root)
    doc = args.root / "docs/robustness.md"
    for name in ("robustness-full", "robustness-paired", "robustness-rare", "robustness-rare-paired", *IMM_BLOCKS):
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
