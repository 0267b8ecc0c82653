"""Every measured figure of docs/controllers.md, from one script: stored data, rendered tables, tested prose.

All runs use the tuning seed 1000 (the controller study of docs/results.md uses seed 0) and common random numbers.
Parts:

- ``table``: PI, CE-LQG, cautious and dual on the EKF, the three seed scenarios (1000, 1000, 2000 runs of 2 s);
  per-run outcomes in docs/results/controllers_runs/ (wrong-direction costs are recomputed from them);
- ``sweeps``: option sweeps in the easy scenario (500 runs): CE-LQG over v and h, cautious over v and h, dual over
  lambda (``lambda = 0`` is CE-LQG exactly);
- ``d_current``: CE-LQG's unregulated d current against PI's (20 trajectories, easy scenario);
- ``lock``: when the EKF settles on the mirror (PI, ``P_theta = 10``, 1000 trajectories of 2 s);
- ``gsf``: the Gaussian-sum EKF against the EKF under PI at ``P_theta = 10``, 10,000 runs;
- ``cost``: microseconds per closed-loop step on one thread (20 runs of 0.5 s, best of 5), as the thread's CPU
  time, which a busy machine does not inflate (the wall time is stored beside it);

Writes docs/results/controllers.json (each part as it finishes: an interrupted run resumes) and the
``controllers-*`` blocks of docs/controllers.md; tests/replay/test_docs.py checks the prose against the JSON.

    python examples/controllers_figures.py [--parts table,sweeps,d_current,lock,gsf,cost] [--scale 1] [--fresh]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pmsm.loop.simulation import run_study, simulate
from pmsm.report.tables import replace_block
from pmsm.truth.scenarios import scenario_names

SEED = 1000
TABLE_RUNS = {"seed-ptheta-0.01": 1000, "seed-ptheta-1": 1000, "seed-ptheta-10": 2000}
TABLE_CONTROLLERS = ("pi", "lqg", "cautious", "dual")
EASY, HARD = "seed-ptheta-0.01", "seed-ptheta-10"
SWEEPS = {
    "lqg": [
        {"v": 1e-5, "h": 10},
        {"v": 1e-4, "h": 10},
        {"v": 1e-3, "h": 10},
        {"v": 1e-4, "h": 20},
        {"v": 1e-4, "h": 40},
    ],
    "cautious": [{"v": 1e-5, "h": 10}, {"v": 1e-4, "h": 10}, {"v": 1e-5, "h": 20}, {"v": 1e-4, "h": 40}],
    "dual": [{"lam": 0.0}, {"lam": 1.0}, {"lam": 10.0}, {"lam": 100.0}, {"lam": 1e4}],
}
KEEP = ("run", "loss", "speed_loss", "input_energy", "wrong_direction", "diverged", "rmse_omega", "nees_mean")
SUMMARY = ("runs", "loss_mean", "loss_sem", "loss_median", "speed_loss_mean", "input_energy_mean",
           "wrong_direction", "diverged", "rmse_omega", "nees_mean")  # fmt: skip


def _summary(res) -> dict:
    return {k: res.summary[k] for k in SUMMARY}


def part_table(root: Path, scale: float) -> dict:
    out = {}
    folder = root / "docs/results/controllers_runs"
    folder.mkdir(parents=True, exist_ok=True)
    for sc in scenario_names("seed"):
        for c in TABLE_CONTROLLERS:
            res = run_study(sc, controller=c, runs=max(2, int(TABLE_RUNS[sc] * scale)), seed=SEED)
            pq.write_table(pa.table({k: res.per_run[k] for k in KEEP}), folder / f"{sc}__{c}.parquet")
            out[f"{sc}/{c}"] = _summary(res)
            print(sc, c, out[f"{sc}/{c}"], flush=True)
    return out


def part_sweeps(root: Path, scale: float) -> dict:
    out = {}
    for c, points in SWEEPS.items():
        for opts in points:
            res = run_study(EASY, controller=c, runs=max(2, int(500 * scale)), seed=SEED, controller_options=opts)
            key = f"{c} " + " ".join(f"{k}={v:g}" for k, v in opts.items())
            out[key] = {**opts, **_summary(res)}
            print(key, out[key], flush=True)
    return out


def _dq(d: dict, angle: str) -> tuple[np.ndarray, np.ndarray]:
    th = d[angle]
    return (d["i_alpha"] * np.cos(th) + d["i_beta"] * np.sin(th), d["u_alpha"] * np.cos(th) + d["u_beta"] * np.sin(th))


def part_d_current(root: Path, scale: float) -> dict:
    out = {}
    for c in ("pi", "lqg"):
        i_d, u_d_hat = [], []
        for run in range(max(2, int(20 * scale))):
            d = simulate(EASY, controller=c, seed=SEED, run=run).data
            i_d.append(_dq(d, "theta")[0][1:])
            u_d_hat.append(np.abs(_dq(d, "theta_hat")[1][:-1]))
        out[c] = {
            "trajectories": len(i_d),
            "i_d_std": float(np.std(np.concatenate(i_d))),
            "u_d_hat_max": float(np.max(np.concatenate(u_d_hat))),
        }
        print(c, out[c], flush=True)
    return out


def part_lock(root: Path, scale: float) -> dict:
    samples = (50, 100, 400, 800)
    runs = max(2, int(1000 * scale))
    err = np.empty((runs, len(samples)))
    p_theta = np.empty((runs, len(samples)))
    wrong = np.empty(runs, dtype=bool)
    for run in range(runs):
        tr = simulate(HARD, controller="pi", seed=SEED, run=run)
        d = tr.data
        e = np.angle(np.exp(1j * (d["theta_hat"] - d["theta"])))
        err[run] = np.abs(e[list(samples)])
        p_theta[run] = d["var_theta"][list(samples)]
        wrong[run] = tr.metrics["wrong_direction"] == 1.0
    far = err > 2.0
    out = {
        "runs": runs,
        "samples": list(samples),
        "angle_error_above_2": [int(x) for x in far.sum(axis=0)],
        "median_var_theta": [float(x) for x in np.median(p_theta, axis=0)],
        "wrong_direction": int(wrong.sum()),
        "wrong_among_far_at_800": int((wrong & far[:, -1]).sum()),
        "wrong_not_far_at_50": int((wrong & ~far[:, 0]).sum()),
    }
    print(out, flush=True)
    return out


def part_gsf(root: Path, scale: float) -> dict:
    out = {}
    for e in ("ekf", "gsf"):
        res = run_study(HARD, controller="pi", estimator=e, runs=max(2, int(10000 * scale)), seed=SEED)
        out[e] = _summary(res)
        print(e, out[e], flush=True)
    return out


def part_cost(root: Path, scale: float) -> dict:
    out = {}
    for c, h in (
        ("pi", None),
        ("lqg", 10),
        ("cautious", 10),
        ("dual", 10),
        ("lqg", 20),
        ("cautious", 20),
        ("dual", 20),
    ):
        opts = {} if h is None else {"h": h}
        run_study(EASY, controller=c, runs=1, horizon_s=0.001, threads=1, controller_options=opts)  # compile
        best = best_wall = math.inf
        for r in range(5):
            # threads=1 runs the loop in this thread, so its CPU time is the loop's, however busy the machine
            t0, w0 = time.thread_time(), time.perf_counter()
            res = run_study(
                EASY, controller=c, runs=max(1, int(20 * scale)), horizon_s=0.5, threads=1, seed=r,
                controller_options=opts,
            )  # fmt: skip
            steps = res.per_run["steps"].sum()
            best = min(best, (time.thread_time() - t0) / steps)
            best_wall = min(best_wall, (time.perf_counter() - w0) / steps)
        key = c if h is None else f"{c} h={h}"
        out[key] = {"us_per_step": best * 1e6, "wall_us_per_step": best_wall * 1e6, "load_average": os.getloadavg()[0]}
        print(key, out[key], flush=True)
    return out


def part_probing(root: Path, scale: float) -> dict:
    """How much one input moves the filter's covariance (the dual controller's design argument).

    From the belief ``[0, 0, 1, pi/2]``, ``diag(0.01, 0.01, 0.01, P_theta)``: the EKF predicts and updates (its
    covariance does not depend on the measurement) with ``u_t`` along the estimate's d axis and zero inputs
    after, against ``u_t = 0``. Reported: the change of ``log det P_{t+2}[omega, theta]`` for 20 V, and of
    ``log P_theta`` after three steps (``t+3``) per volt.
    """
    from pmsm.estimators.ekf import ekf_init, ekf_predict, ekf_update
    from pmsm.estimators.ekf import make_params as ekf_params
    from pmsm.model.params import DriveConfig

    p = ekf_params(DriveConfig())
    out = {}
    for p_theta in (0.01, 0.1, 1.0):
        x0 = np.array([0.0, 0.0, 1.0, math.pi / 2])
        P0 = np.diag([0.01, 0.01, 0.01, p_theta])

        def covariances(volts: float, x0=x0, P0=P0) -> list[np.ndarray]:
            xh, Ph = np.empty(4), np.empty((4, 4))
            ws = ekf_init(p, x0, P0, np.zeros(2), xh, Ph, np.zeros(1, dtype=np.uint64))
            u = np.array([math.cos(xh[3]), math.sin(xh[3])]) * volts
            out = []
            for k in range(3):
                ekf_predict(p, xh, Ph, ws, u if k == 0 else np.zeros(2))
                out.append(Ph.copy())  # P_{t+k+1 | t+k}
                ekf_update(p, xh, Ph, ws, xh[:2].copy())
            out.append(Ph.copy())  # P_{t+3 | t+3}
            return out

        ref, d20, d1 = covariances(0.0), covariances(20.0), covariances(1.0)
        out[f"{p_theta:g}"] = {
            "logdet_omega_theta_P_t2_per_20V": float(
                abs(np.linalg.slogdet(d20[1][2:, 2:])[1] - np.linalg.slogdet(ref[1][2:, 2:])[1])
            ),
            "log_P_theta_t3_per_volt": float(abs(math.log(d1[3][3, 3]) - math.log(ref[3][3, 3]))),
        }
        print(p_theta, out[f"{p_theta:g}"], flush=True)
    return out


PARTS = {"table": part_table, "sweeps": part_sweeps, "d_current": part_d_current, "lock": part_lock,
         "gsf": part_gsf, "cost": part_cost, "probing": part_probing}  # fmt: skip


def _sem(x: float) -> str:
    return f"{x:.0f}" if x >= 10 else f"{x:.2g}"


def render_table(data: dict) -> str:
    lines = [
        "| scenario | runs | controller | loss mean (s.e.) | loss median | wrong direction |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for sc in scenario_names("seed"):
        for c in TABLE_CONTROLLERS:
            r = data[f"{sc}/{c}"]
            lines.append(
                f"| {sc} | {r['runs']} | {c} | {r['loss_mean']:.4g} ({_sem(r['loss_sem'])}) | {r['loss_median']:.4g} | "
                f"{r['wrong_direction']} |"
            )
    return "\n".join(lines)


def render_cost(data: dict) -> str:
    pi = data["pi"]["us_per_step"]
    lines = ["| controller | whole loop, us/step | controller, us/step |", "| --- | --- | --- |"]
    for key, r in data.items():
        name = f"`{key.split()[0]}`" + (f" ({key.split()[1]})" if " " in key else "")
        ctrl = "(reference)" if key == "pi" else f"{r['us_per_step'] - pi:.2f}"
        lines.append(f"| {name} | {r['us_per_step']:.2f} | {ctrl} |")
    loads = [r["load_average"] for r in data.values()]
    lines.append("")
    lo, hi = f"{min(loads):.1f}", f"{max(loads):.1f}"
    span = lo if lo == hi else f"{lo} to {hi}"
    lines.append(
        f"(CPU time of the measuring thread; the machine's 1-minute load average was {span} on its 2 cores while "
        "measuring)"
    )
    return "\n".join(lines)


def render_sweeps(data: dict) -> str:
    lines = [
        "| controller | options | runs | loss mean (s.e.) | speed loss | input energy |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for key, r in data.items():
        c, _, opts = key.partition(" ")
        lines.append(
            f"| {c} | {opts} | {r['runs']} | {r['loss_mean']:.4g} ({_sem(r['loss_sem'])}) | "
            f"{r['speed_loss_mean']:.4g} | {r['input_energy_mean']:.4g} |"
        )
    return "\n".join(lines)


def render(root: Path, store: dict) -> None:
    doc = root / "docs/controllers.md"
    for name, fn in (("table", render_table), ("cost", render_cost), ("sweeps", render_sweeps)):
        if name in store:
            replace_block(doc, f"controllers-{name}", fn(store[name]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--parts", default=",".join(PARTS))
    ap.add_argument("--scale", type=float, default=1.0, help="multiply the run counts (for a quick look)")
    ap.add_argument("--root", type=Path, default=Path("."))
    ap.add_argument("--fresh", action="store_true", help="recompute parts that are stored")
    args = ap.parse_args()
    path = args.root / "docs/results/controllers.json"
    store = json.loads(path.read_text()) if path.exists() else {}
    for name in args.parts.split(","):
        if name in store and not args.fresh:
            print(f"{name}: stored", flush=True)
            continue
        t0 = time.perf_counter()
        store[name] = PARTS[name](args.root, args.scale)
        store.setdefault("wall_s", {})[name] = time.perf_counter() - t0
        store["seed"], store["scale"] = SEED, args.scale
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(store, indent=1) + "\n")
    render(args.root, store)


if __name__ == "__main__":
    main()
