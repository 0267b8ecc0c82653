"""Conjecture 1: is the hyper-state [x_hat, P33, P44] enough for the dual controller, or does P34 matter?

Two measurements, both on the study seed's common random numbers:

1. closed loop: ``dual`` (full belief), ``dual-h`` (covariance diag(0, 0, P33, P44)) and ``dual-h34`` (that
   plus P34), 2 s runs, paired against ``dual``;
2. decisions: along recorded ``dual`` trajectories, the beliefs are rebuilt exactly by the offline filter
   and the controller is replayed on each reduced covariance; the relative RMS change of ``u`` says how
   much each dropped moment moves its decisions.

Writes docs/results/hyperstate.json and the ``hyperstate`` blocks of docs/hyperstate.md. The same study as a
study file: studies/hyperstate_study.toml (the decisions replay is its ``hyperstate-decisions`` analysis,
:func:`pmsm.studies.analyses.hyperstate_decisions`).

    python examples/hyperstate_study.py [--runs 2000] [--traj 20] [--estimator ekf|gsf]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pmsm.loop.metrics import mcnemar_exact, paired_difference
from pmsm.loop.simulation import run_study
from pmsm.report.tables import replace_block
from pmsm.studies.analyses import hyperstate_decisions as decisions

VARIANTS = ("dual", "dual-h", "dual-h34")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=2000)
    ap.add_argument("--traj", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--estimator", default="ekf", help="ekf writes the hyperstate-* blocks, others -<name>")
    ap.add_argument("--root", type=Path, default=Path("."))
    args = ap.parse_args()
    suffix = "" if args.estimator == "ekf" else f"-{args.estimator}"
    loop_rows, dec_rows = [], []
    for sc in ("seed-ptheta-1", "seed-ptheta-10"):
        res = {
            v: run_study(sc, controller=v, estimator=args.estimator, runs=args.runs, seed=args.seed) for v in VARIANTS
        }
        ref = res["dual"].per_run
        for v in VARIANTS:
            pr, s = res[v].per_run, res[v].summary
            row = {
                "scenario": sc,
                "controller": v,
                "runs": args.runs,
                "loss_mean": s["loss_mean"],
                "loss_sem": s["loss_sem"],
                "loss_median": s["loss_median"],
                "wrong_direction": s["wrong_direction"],
            }
            if v != "dual":
                row["dloss"] = paired_difference(pr["loss"], ref["loss"])
                row["mcnemar"] = mcnemar_exact(pr["wrong_direction"] == 1, ref["wrong_direction"] == 1)
            loop_rows.append(row)
            print(row, flush=True)
        dec = {"scenario": sc, "trajectories": args.traj, **decisions(sc, args.traj, args.seed, 2.0, args.estimator)}
        dec_rows.append(dec)
        print(dec, flush=True)
    (args.root / f"docs/results/hyperstate{suffix}.json").write_text(
        json.dumps({"closed_loop": loop_rows, "decisions": dec_rows}, indent=1)
    )
    replace_block(args.root / "docs/hyperstate.md", f"hyperstate-loop{suffix}", loop_table(loop_rows))
    replace_block(args.root / "docs/hyperstate.md", f"hyperstate-decisions{suffix}", decisions_table(dec_rows))


def loop_table(loop_rows: list[dict]) -> str:
    lines = [
        "| scenario | controller sees | runs | loss mean ± s.e. | median | wrong dir. | "
        "paired loss difference vs full [95% CI] | McNemar p |",
        "|---|---|---|---|---|---|---|---|",
    ]
    sees = {"dual": "full belief", "dual-h": "x_hat, P33, P44", "dual-h34": "x_hat, P33, P44, P34"}
    for r in loop_rows:
        diff = (
            f"{r['dloss']['mean']:.4g} [{r['dloss']['ci_low']:.4g}, {r['dloss']['ci_high']:.4g}]"
            if "dloss" in r
            else "-"
        )
        p = f"{r['mcnemar']['p_value']:.2g}" if "mcnemar" in r else "-"
        lines.append(
            f"| {r['scenario']} | {sees[r['controller']]} | {r['runs']} | {r['loss_mean']:.4g} ± "
            f"{r['loss_sem']:.2g} | {r['loss_median']:.4g} | {r['wrong_direction']} | {diff} | {p} |"
        )
    return "\n".join(lines)


def decisions_table(dec_rows: list[dict]) -> str:
    lines = [
        "| scenario | trajectories | replay with full P (check) | without P34 and current moments | with P34 |",
        "|---|---|---|---|---|",
    ]
    for d in dec_rows:
        lines.append(
            f"| {d['scenario']} | {d['trajectories']} | {d['rel_rms_du_full']:.2g} | "
            f"{d['rel_rms_du_h']:.3g} | {d['rel_rms_du_h34']:.3g} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
