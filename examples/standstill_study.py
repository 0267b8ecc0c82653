"""The standstill scenario (issue 22): does any estimator and controller hold the rotor where there is no back-EMF?

Reads the study stores of ``studies/standstill.toml`` and ``studies/standstill_gsf_imm.toml`` (every
estimator with PI, cautious and dual, 1,000 runs, seed 0, the same runs in both) and replays the first
``REPLAY`` runs of each cell sample by sample (:func:`pmsm.simulate`, the same
runs bit for bit) for what the per-run rows do not hold: the wrapped angle error at the end (3 s), the true
speed there, how far the rotor turned after the request went to zero, and the probing current (the RMS of the
d current in the true rotor frame after 0.5 s, which carries no torque). Writes docs/results/standstill.json
and the table of docs/standstill.md.

    pmsm study run studies/standstill.toml --out docs/results/standstill_study
    pmsm study run studies/standstill_gsf_imm.toml --out docs/results/standstill_gsf_imm_study
    python examples/standstill_study.py
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from pmsm import simulate
from pmsm.loop.columns import fmt
from pmsm.report.tables import replace_block
from pmsm.studies.results import store_records

ROOT = Path(__file__).resolve().parents[1]
STORES = [ROOT / "docs" / "results" / "standstill_study", ROOT / "docs" / "results" / "standstill_gsf_imm_study"]
OUT = ROOT / "docs" / "results" / "standstill.json"
DOC = ROOT / "docs" / "standstill.md"
REPLAY = 200
ZERO_AT_S = 0.5  # the request is zero from here on


def replay(controller: str, estimator: str, runs: int, seed: int) -> dict:
    """Figures of the end of each of the first ``runs`` runs, from their trajectories."""
    err, omega, turned, i_d = [], [], [], []
    for run in range(runs):
        d = simulate("standstill", controller=controller, estimator=estimator, run=run, seed=seed).data
        k0 = int(np.searchsorted(d["t"], ZERO_AT_S))
        e = np.angle(np.exp(1j * (d["theta_hat"] - d["theta"])))
        err.append(abs(e[-1]))
        omega.append(d["omega"][-1])
        turned.append(float(np.sum(d["omega"][k0:-1]) * (d["t"][1] - d["t"][0])))  # electrical rad
        th = d["theta"][k0:]
        dq = np.cos(th) * d["i_alpha"][k0:] + np.sin(th) * d["i_beta"][k0:]
        i_d.append(float(np.sqrt(np.mean(dq[np.isfinite(dq)] ** 2))))
    return {
        "runs": runs,
        "angle_error_end_median": float(np.median(err)),
        "angle_error_end_p90": float(np.percentile(err, 90)),
        "angle_error_end_above_pi_2": int(np.sum(np.array(err) > np.pi / 2)),
        "omega_end_median_abs": float(np.median(np.abs(omega))),
        "turned_median_abs": float(np.median(np.abs(turned))),
        "i_d_rms_median": float(np.median(i_d)),
    }


def table(cells: list[dict]) -> str:
    """The Markdown table of docs/standstill.md."""
    lines = [
        "| controller | estimator | loss mean | lost lock [95% CI] | lost-lock time | wrong direction | RMSE θ | "
        f"angle error at 3 s, median / p90 ({REPLAY} runs) | rotor turned after 0.5 s, median | "
        "i_d RMS, median |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        r, p = c["record"], c["replay"]
        lo, hi = r["lost_lock_ci95"]
        lines.append(
            f"| {r['controller']} | {r['estimator']} | {fmt(r['loss_mean'])} | {r['lost_lock']} "
            f"[{100 * lo:.1f}, {100 * hi:.1f}]% | {fmt(r['lost_lock_s_mean'], 3)} s | {r['wrong_direction']} | "
            f"{fmt(r['rmse_theta'], 3)} | {p['angle_error_end_median']:.3f} / {p['angle_error_end_p90']:.3f} rad | "
            f"{p['turned_median_abs']:.3f} rad | {1000 * p['i_d_rms_median']:.1f} mA |"
        )
    return "\n".join(lines)


KEEP = ("scenario", "controller", "estimator", "runs", "seed", "loss_mean", "loss_median", "wrong_direction",
        "lost_lock", "lost_lock_ci95", "lost_lock_s_mean", "rmse_theta", "diverged")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--replay", type=int, default=REPLAY, help="runs replayed per cell")
    args = ap.parse_args()
    cells = []
    records = [r for store in STORES for r in store_records(store)[0]]
    for r in records:
        rec = {k: r[k] for k in KEEP}
        cells.append({"record": rec, "replay": replay(r["controller"], r["estimator"], args.replay, r["seed"])})
        print(rec["controller"], rec["estimator"], cells[-1]["replay"], flush=True)
    OUT.write_text(json.dumps({"scenario": "standstill", "replayed_runs": args.replay, "cells": cells}, indent=1))
    replace_block(DOC, "standstill", table(cells))


if __name__ == "__main__":
    main()
