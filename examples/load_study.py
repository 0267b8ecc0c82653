"""Estimators that model the load torque (issue 7, item 4): tuning on seed 1000, the targets on seed 0.

Stages (each writes its part of docs/results/load.json; the others are kept):

- ``tune``: the load model's defaults. PI, 200 runs of the tuning seed 1000 per cell, four cells: ekf-load
  on seed-ptheta-0.01 run for 3 s (no load: what modelling the load costs), load-step and load-step-2, and
  gsf-load on load-constant (the position unknown). For each ``q_load`` of a grid (``P0_load = 1``), then
  each ``P0_load`` at the best ``q_load``: a point is admissible if no run of any cell turns backwards or
  loses lock; the default is the admissible point with the smallest geometric mean of the four cells' mean
  losses (scale-free, so load-step-2's large transient does not decide alone).
- ``study``: PI on seed 0 (common random numbers), 1,000 runs per cell (10,000 where the wrong-direction
  interval straddles the 0.5 % target): ekf, gsf, ekf-load and gsf-load on load-constant, load-step,
  load-step-2, seed-ptheta-0.01 over 3 s (the same runs without the load) and seed-ptheta-10; paired
  comparisons (McNemar on wrong direction, paired t interval on the loss): each load scenario against the
  same runs without load, and each load-aware estimator against the plain one on the same runs.
- ``load``: the load estimate itself along 200 recorded runs of seed 0 per cell: its NEES (time average
  per run after 0.25 s), its RMSE once settled, and how fast it follows a step.

Writes docs/results/load.json, docs/figures/load_step_run.png and the blocks of docs/load.md.

    python examples/load_study.py [--stage tune|study|load|all] [--runs 1000] [--tune-runs 200]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from pmsm.estimators.ekf_load import P0_LOAD, Q_LOAD
from pmsm.loop.metrics import mcnemar_exact, mean_sem, paired_difference
from pmsm.loop.simulation import StudyResult, run_study, simulate
from pmsm.report.tables import paired_table, replace_block, results_table

ROOT = Path(__file__).resolve().parents[1]
RESULTS = "docs/results/load.json"
DOC = "docs/load.md"
FIGURE = "docs/figures/load_step_run.png"

SEED, TUNING_SEED = 0, 1000
TARGET = 0.005  # wrong-direction rate the issue asks for (at or below)
Q_GRID = (1e-7, 3e-7, 1e-6, 3e-6, 1e-5, 3e-5, 1e-4, 3e-4)
P0_GRID = (0.1, 1.0, 10.0)
#: (scenario, estimator, horizon) of the tuning cells; None: the scenario's own horizon
TUNE_CELLS = (
    ("seed-ptheta-0.01", "ekf-load", 3.0),
    ("load-step", "ekf-load", None),
    ("load-step-2", "ekf-load", None),
    ("load-constant", "gsf-load", None),
)
ESTIMATORS = ("ekf", "gsf", "ekf-load", "gsf-load")
#: (scenario, horizon): the load scenarios, the same runs without load over the same 3 s, and P_theta = 10
STUDY_SCENARIOS = (
    ("load-constant", None),
    ("load-step", None),
    ("load-step-2", None),
    ("seed-ptheta-0.01", 3.0),
    ("seed-ptheta-10", None),
)
NO_LOAD = {"load-step": ("seed-ptheta-0.01", 3.0), "load-step-2": ("seed-ptheta-0.01", 3.0)}
PLAIN = {"ekf-load": "ekf", "gsf-load": "gsf"}
LOAD_CELLS = (
    ("load-constant", "gsf-load"),
    ("load-constant", "ekf-load"),
    ("load-step", "ekf-load"),
    ("load-step-2", "ekf-load"),
)
STEP_AT = 1.0  # s: the library's load steps


def _progress(msg: str) -> None:
    print(msg, flush=True)


def _read(root: Path) -> dict:
    path = root / RESULTS
    return json.loads(path.read_text()) if path.exists() else {}


def _write(root: Path, data: dict) -> None:
    path = root / RESULTS
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1) + "\n")


def _cell_record(res: StudyResult) -> dict:
    """The cell's summary, and the losses of its runs 0 and 1 (tests replay them with today's code)."""
    rec = res.record()
    rec["loss_runs_0_1"] = res.per_run["loss"][:2].tolist()
    rec["wall_s"] = round(res.wall_s, 1)
    rec.pop("steps_per_s")
    return rec


# --- tune -------------------------------------------------------------------------------------------------


def _tune_point(runs: int, q_load: float, P0_load: float) -> dict:
    cells = []
    for sc, est, h in TUNE_CELLS:
        res = run_study(
            sc, estimator=est, runs=runs, seed=TUNING_SEED, horizon_s=h,
            estimator_options={"q_load": q_load, "P0_load": P0_load},
        )  # fmt: skip
        s = res.summary
        cells.append(
            {
                "scenario": sc, "estimator": est, "horizon_s": res.horizon_s, "loss_mean": s["loss_mean"],
                "wrong_direction": s["wrong_direction"], "lost_lock": s["lost_lock"], "nees_mean": s["nees_mean"],
                "rmse_omega": s["rmse_omega"], "diverged": s["diverged"],
            }
        )  # fmt: skip
    ok = all(c["wrong_direction"] == 0 and c["lost_lock"] == 0 and c["diverged"] == 0 for c in cells)
    geo = math.exp(np.mean([math.log(c["loss_mean"]) for c in cells]))
    _progress(f"  q_load {q_load:g} P0_load {P0_load:g}: admissible {ok}, geometric mean loss {geo:.4g}")
    return {"q_load": q_load, "P0_load": P0_load, "admissible": ok, "objective": geo, "cells": cells}


def tune(runs: int, q_grid: tuple[float, ...] = Q_GRID) -> dict:
    _progress(f"tune: seed {TUNING_SEED}, {runs} runs per cell")
    points = [_tune_point(runs, q, 1.0) for q in q_grid]
    best_q = min((p for p in points if p["admissible"]), key=lambda p: p["objective"])["q_load"]
    points += [_tune_point(runs, best_q, P0) for P0 in P0_GRID if P0 != 1.0]
    best = min((p for p in points if p["admissible"]), key=lambda p: p["objective"])
    return {
        "seed": TUNING_SEED, "runs": runs, "controller": "pi", "cells": [list(c) for c in TUNE_CELLS],
        "points": points, "best": {"q_load": best["q_load"], "P0_load": best["P0_load"]},
    }  # fmt: skip


# --- study ------------------------------------------------------------------------------------------------


def _paired(a: StudyResult, b: StudyResult, reference: str) -> dict:
    """McNemar on the wrong-direction outcomes and a paired t interval on the loss, over runs neither diverged."""
    pa, pb = a.per_run, b.per_run
    assert np.array_equal(pa["run"], pb["run"])
    ok = (pa["diverged"] == 0) & (pb["diverged"] == 0)
    mc = mcnemar_exact(pa["wrong_direction"][ok] == 1, pb["wrong_direction"][ok] == 1)
    dl = paired_difference(pa["loss"][ok], pb["loss"][ok])
    return {
        "scenario": a.scenario, "controller": a.controller, "estimator": a.estimator, "reference": reference,
        "runs": int(ok.sum()), **{f"wd_{k}": v for k, v in mc.items()}, **{f"dloss_{k}": v for k, v in dl.items()},
    }  # fmt: skip


def _undecided(res: StudyResult) -> bool:
    lo, hi = res.summary["wrong_direction_ci95"]
    return lo <= TARGET < hi


def study(runs: int) -> dict:
    _progress(f"study: seed {SEED}, {runs} runs per cell (PI)")
    cells: dict[tuple[str, float | None, str], StudyResult] = {}
    for sc, h in STUDY_SCENARIOS:
        for est in ESTIMATORS:
            t0 = time.perf_counter()
            res = run_study(sc, estimator=est, runs=runs, seed=SEED, horizon_s=h)
            if _undecided(res):  # the interval straddles the target: ten times the runs decide it
                res = run_study(sc, estimator=est, runs=10 * runs, seed=SEED, horizon_s=h)
            cells[(sc, h, est)] = res
            s = res.summary
            _progress(
                f"  {sc} ({res.horizon_s:g} s) {est}: {res.runs} runs, wrong direction {s['wrong_direction']}, "
                f"lost lock {s['lost_lock']}, loss {s['loss_mean']:.4g} [{time.perf_counter() - t0:.0f} s]"
            )
    paired = []
    for (sc, h, est), res in cells.items():
        if sc in NO_LOAD:
            ref_sc, ref_h = NO_LOAD[sc]
            ref = cells[(ref_sc, ref_h, est)]
            if ref.runs == res.runs:
                paired.append(_paired(res, ref, f"{ref_sc} ({ref.horizon_s:g} s)/{est}"))
        if est in PLAIN:
            ref = cells[(sc, h, PLAIN[est])]
            if ref.runs == res.runs:
                paired.append(_paired(res, ref, f"pi/{PLAIN[est]}"))
    return {"seed": SEED, "records": [_cell_record(r) for r in cells.values()], "paired": paired}


# --- the load estimate -------------------------------------------------------------------------------------


def _load_cell(sc: str, est: str, runs: int) -> dict:
    nees, rmse, sd, t10 = [], [], [], []
    for run in range(runs):
        d = simulate(sc, estimator=est, seed=SEED, run=run).data
        t, e, v = d["t"][:-1], d["T_L_hat"][:-1] - d["T_L"][:-1], d["var_T_L"][:-1]
        later = t > 0.25
        nees.append(float(np.mean(e[later] ** 2 / v[later])))
        step = float(d["T_L"][-2] - d["T_L"][0])
        if step != 0.0:  # a step at STEP_AT: first time the error is within 10 % of the step
            after = np.flatnonzero((t >= STEP_AT) & (np.abs(e) < 0.1 * abs(step)))
            t10.append(float(t[after[0]] - STEP_AT) if after.size else math.nan)
            settled = t >= STEP_AT + 0.25
        else:
            settled = t >= 0.5
        rmse.append(float(np.sqrt(np.mean(e[settled] ** 2))))
        sd.append(float(np.sqrt(np.mean(v[settled]))))
    m, s = mean_sem(np.array(nees))
    out = {
        "scenario": sc, "estimator": est, "runs": runs, "seed": SEED,
        "nees_load_mean": m, "nees_load_sem": s, "nees_load_ci95": [m - 1.96 * s, m + 1.96 * s],
        "rmse_load_settled": float(np.sqrt(np.mean(np.square(rmse)))),
        "sd_load_settled": float(np.sqrt(np.mean(np.square(sd)))),  # the filter's own (RMS of its std)
        "settled_from_s": STEP_AT + 0.25 if t10 else 0.5,
    }  # fmt: skip
    if t10:
        out |= {"t10_median_s": float(np.median(t10)), "t10_max_s": float(np.max(t10))}
    _progress(f"  {sc} {est}: load NEES {m:.3g} +- {s:.2g}, RMSE {out['rmse_load_settled']:.3g} N m")
    return out


def load_estimate(runs: int) -> list[dict]:
    _progress(f"load estimate: {runs} recorded runs of seed {SEED} per cell")
    return [_load_cell(sc, est, runs) for sc, est in LOAD_CELLS]


def figure(path: Path) -> None:
    """Run 0 of load-step (seed 0) on ekf and on ekf-load: speed, load and angle error."""
    import matplotlib

    from pmsm.report.figures import save_figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    for est, color in (("ekf", "tab:red"), ("ekf-load", "tab:blue")):
        d = simulate("load-step", estimator=est, seed=SEED, run=0).data
        t = d["t"]
        ax[0].plot(t, d["omega"], color=color, lw=0.8, label=f"true speed ({est})")
        ax[0].plot(t, d["omega_hat"], color=color, lw=0.8, ls=":", label=f"estimate ({est})")
        err = (d["theta_hat"] - d["theta"] + np.pi) % (2 * np.pi) - np.pi
        ax[2].plot(t, err, color=color, lw=0.8, label=est)
    ax[0].plot(t, d["omega_bar"], color="k", lw=0.8, ls="--", label="request")
    ax[0].set_ylim(-3, 3)
    ax[0].set_ylabel("omega [rad/s]")
    ax[0].legend(fontsize=7, ncol=3)
    sd = np.sqrt(d["var_T_L"])
    ax[1].plot(t, d["T_L"], color="k", lw=1.0, label="true load")
    ax[1].plot(t, d["T_L_hat"], color="tab:blue", lw=0.8, label="ekf-load estimate")
    ax[1].fill_between(t, d["T_L_hat"] - 2 * sd, d["T_L_hat"] + 2 * sd, color="tab:blue", alpha=0.2, label="2 sigma")
    ax[1].set_ylabel("T_L [N m]")
    ax[1].legend(fontsize=7)
    ax[2].set_ylabel("angle error [rad]")
    ax[2].set_xlabel("t [s]")
    ax[2].legend(fontsize=7)
    fig.suptitle("load-step, PI, seed 0, run 0: the EKF without and with the load state")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=110)  # atomic: a failed write keeps the old figure


# --- docs/load.md blocks -------------------------------------------------------------------------------------


def tuning_table(tuning: dict) -> str:
    names = [f"{sc} ({est})" for sc, est, _ in tuning["cells"]]
    head = "| q_load | P0_load | " + " | ".join(f"loss {n}" for n in names) + " | admissible | geometric mean |"
    rows = [head, "|" + "---|" * (len(names) + 4)]
    for p in tuning["points"]:
        losses = " | ".join(f"{c['loss_mean']:.4g}" for c in p["cells"])
        rows.append(
            f"| {p['q_load']:g} | {p['P0_load']:g} | {losses} | {'yes' if p['admissible'] else 'no'} | "
            f"{p['objective']:.4g} |"
        )
    return "\n".join(rows)


def load_table(cells: list[dict]) -> str:
    rows = [
        "| scenario | estimator | runs | load NEES [95% CI] | load RMSE once settled [N m] | 10% of the step reached "
        "after (median, max) |",
        "|---|---|---|---|---|---|",
    ]
    for c in cells:
        lo, hi = c["nees_load_ci95"]
        t10 = f"{1e3 * c['t10_median_s']:.0f} ms, {1e3 * c['t10_max_s']:.0f} ms" if "t10_median_s" in c else "-"
        rows.append(
            f"| {c['scenario']} | {c['estimator']} | {c['runs']} | {c['nees_load_mean']:.3g} [{lo:.3g}, {hi:.3g}] | "
            f"{c['rmse_load_settled']:.3g} (from {c['settled_from_s']:g} s) | {t10} |"
        )
    return "\n".join(rows)


def render(doc: Path, data: dict) -> None:
    """Write the stored figures into docs/load.md's blocks."""
    if "tuning" in data:
        replace_block(doc, "load-tuning", tuning_table(data["tuning"]))
    if "study" in data:
        replace_block(doc, "load-study", results_table(data["study"]["records"]))
        replace_block(doc, "load-paired", paired_table(data["study"]["paired"]))
    if "load_estimate" in data:
        replace_block(doc, "load-estimate", load_table(data["load_estimate"]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stage", default="all", choices=("tune", "study", "load", "render", "all"))
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--tune-runs", type=int, default=200)
    ap.add_argument("--load-runs", type=int, default=200)
    ap.add_argument("--q-grid", default=",".join(f"{q:g}" for q in Q_GRID), help="q_load values to tune over")
    ap.add_argument("--root", type=Path, default=ROOT, help="where docs/ is (tests use a copy)")
    args = ap.parse_args()
    root = args.root
    data = _read(root)
    if args.stage in ("tune", "all"):
        data["tuning"] = tune(args.tune_runs, tuple(float(q) for q in args.q_grid.split(",")))
        _write(root, data)
        best = data["tuning"]["best"]
        if (best["q_load"], best["P0_load"]) != (Q_LOAD, P0_LOAD):
            _progress(f"note: the tuned defaults {best} differ from pmsm.estimators.ekf_load's; update them")
    data["defaults"] = {"q_load": Q_LOAD, "P0_load": P0_LOAD}
    if args.stage in ("study", "all"):
        data["study"] = study(args.runs)
        _write(root, data)
    if args.stage in ("load", "all"):
        data["load_estimate"] = load_estimate(args.load_runs)
        figure(root / FIGURE)
    _write(root, data)
    render(root / DOC, data)
    _progress(f"wrote {RESULTS} and the blocks of {DOC} under {root}")


if __name__ == "__main__":
    main()
