"""The exported C step against the compiled kernels on the same single trajectory, in one run.

    python benchmarks/export_speed.py [--estimators ekf,gsf] [--repeat 20] [--update-doc]

For each exported estimator with PI: one recorded closed-loop run of seed-ptheta-10 (16,000 samples, seed 0,
run 0). The C library's double build, compiled with ``-O3 -march=native``, runs ``pmsm_step`` over its
measurements and request (the estimator's update and the controller's command, as firmware would); the
compiled kernels do the same work as the estimator's offline kernel over the same measurements and commands
plus the controller's replay kernel over the same beliefs (pmsm.loop.engine.offline_kernel, replay_kernel). Best of
``--repeat`` timings of each; the ratio is a measurement for the batch-speed question (would a C engine be
faster?), not a target. ``-march=native`` lets gcc fuse multiply-adds, so the C results may differ from the
kernels' in the last bits; the largest belief difference is printed with the timings. ``--update-doc`` stores
the figures in docs/results/export_speed.json and renders docs/export.md's ``export-speed`` block from them.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from pmsm.controllers import CONTROLLERS
from pmsm.estimators import ESTIMATORS
from pmsm.export import ESTIMATOR_EXPORTS
from pmsm.export.host import build_host_library, replay
from pmsm.loop.engine import offline_kernel, replay_kernel
from pmsm.loop.simulation import simulate
from pmsm.model.params import DriveConfig
from pmsm.truth.scenarios import get_scenario

ROOT = Path(__file__).resolve().parents[1]
JSON = ROOT / "docs" / "results" / "export_speed.json"
SCENARIO = "seed-ptheta-10"
FLAGS = ("-std=c99", "-O3", "-march=native")


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def measure(estimator: str, repeat: int) -> dict:
    """Seconds per step of the C step and of the kernels on one trajectory, and the belief difference."""
    sc = get_scenario(SCENARIO)
    config = DriveConfig()
    tr = simulate(SCENARIO, estimator=estimator, controller="pi", seed=0, run=0)
    d = tr.data
    n = len(d["y_alpha"]) - 1
    inputs = np.ascontiguousarray(np.column_stack([d["y_alpha"], d["y_beta"], d["omega_bar"]])[:n])
    y = np.ascontiguousarray(inputs[:, :2])
    u = np.ascontiguousarray(np.column_stack([d["u_alpha"], d["u_beta"]])[:n])
    lib = build_host_library(estimator, "pi", flags=FLAGS)
    c_time = _best(lambda: replay(lib, sc.x0, sc.P0, inputs), repeat)
    est, ctrl = ESTIMATORS[estimator], CONTROLLERS["pi"]
    ep, cp = est.make_params(config), ctrl.make_params(config)
    off, rep = offline_kernel(est), replay_kernel(ctrl)
    xh, Ph, nis, aux = np.empty((n, 4)), np.empty((n, 4, 4)), np.empty(n), np.empty((n, 3))
    ref = np.ascontiguousarray(d["omega_bar"])
    u_out = np.empty((n, 2))

    def kernels() -> None:
        off(ep, sc.x0, sc.P0, y, u, 0, xh, Ph, nis, aux)
        rep(cp, np.zeros(ctrl.work_size(cp)), xh, Ph, ref, u_out)

    kernels()  # compile outside the timing
    k_time = _best(kernels, repeat)
    got = replay(lib, sc.x0, sc.P0, inputs)
    diff = float(np.max(np.abs(got["xh"] - xh)))
    return {"steps": n, "c_s_per_step": c_time / n, "kernels_s_per_step": k_time / n, "max_belief_diff": diff}


def _line(e: str, r: dict) -> str:
    return (
        f"pi + {e}: {r['steps']} steps, C step {1e9 * r['c_s_per_step']:.1f} ns, kernels "
        f"{1e9 * r['kernels_s_per_step']:.1f} ns, ratio kernels / C = "
        f"{r['kernels_s_per_step'] / r['c_s_per_step']:.2f} (max belief difference {r['max_belief_diff']:.1e})"
    )


def render(data: dict) -> str:
    """docs/export.md's ``export-speed`` block from the stored figures."""
    lines = [f"- {_line(e, r)}" for e, r in data["pairs"].items()]
    return "\n".join([f"Measured by benchmarks/export_speed.py on {data['machine']}, {data['date']}:", "", *lines])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--estimators", default=",".join(ESTIMATOR_EXPORTS))
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--update-doc", action="store_true")
    args = ap.parse_args()
    machine = f"{platform.machine()} {platform.processor() or platform.system()}, one thread, C: gcc {' '.join(FLAGS)}"
    print(machine)
    data = {"machine": machine, "date": time.strftime("%Y-%m-%d"), "pairs": {}}
    for e in args.estimators.split(","):
        data["pairs"][e] = measure(e, args.repeat)
        print("  " + _line(e, data["pairs"][e]), flush=True)
    if args.update_doc:
        from pmsm.report.tables import replace_block

        JSON.write_text(json.dumps(data, indent=1) + "\n")
        replace_block(ROOT / "docs" / "export.md", "export-speed", render(data))


if __name__ == "__main__":
    main()
