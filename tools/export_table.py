"""Measure every exported pair for docs/export.md: the Cortex-M4F image under qemu, and the C library closed
around the project's plant in double and float32 against the compiled kernels' study.

    python tools/export_table.py [--runs 1000] [--estimators ekf,gsf] [--json docs/results/export.json]
    python tools/export_table.py --render-only     # rewrite docs/export.md's tables from the JSON

Per estimator (with PI): ``pmsm export`` into a temporary folder, ``make arm`` and ``make qemu`` (instructions
per step, flash and RAM, the float32 image against the host float32 build); then, on ``seed-ptheta-10`` and
``load-step``, ``--runs`` runs (seed 0) of the compiled pair, of the C double build and of the C float32 build
closed around the plant (pmsm.export.host.closed_loop): whether the double build's per-run outcomes equal the
study's, the wrong-direction and lost-lock counts with their 95% intervals, the loss, the runs whose float32
belief covariance lost definiteness. The figures go to the JSON file, and docs/export.md's blocks
``export-arm`` and ``export-loop`` are rendered from it (never typed by hand).
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from pmsm.export import ESTIMATOR_EXPORTS, default_scenario, export_library
from pmsm.export.arm import arm_check, missing_tools
from pmsm.export.host import build_host_library, closed_loop, plugins
from pmsm.loop.metrics import wilson_interval
from pmsm.loop.simulation import run_study
from pmsm.report.tables import replace_block

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ("seed-ptheta-10", "load-step")
CLOCK_HZ = 168e6  # an STM32F4-class Cortex-M4F
SAMPLE_US = 125.0
OUTCOMES = ("wrong_direction", "lost_lock", "diverged")


def _outcomes(per_run: dict) -> dict:
    n = len(per_run["loss"])
    out = {"runs": n, "loss_mean": float(np.mean(per_run["loss"]))}
    for k in OUTCOMES:
        c = int(per_run[k].sum())
        out[k] = c
        out[k + "_ci95"] = list(wilson_interval(c, n))
    return out


#: pairs measured on the emulator a second time, on a scenario that makes their step its costliest: gsf-load's
#: bundled load-step run starts with a known angle (one component); seed-ptheta-10 starts it with nine
ARM_WORST = {"gsf-load": "seed-ptheta-10"}


def measure_arm(estimator: str, scenario: str | None = None) -> dict:
    with tempfile.TemporaryDirectory(prefix="pmsm-export-arm-") as tmp:
        export_library(estimator, "pi", tmp, scenario=scenario)
        r = arm_check(tmp)
    r.pop("report")
    r["scenario"] = scenario or default_scenario(estimator)
    return r


def measure_loop(estimator: str, runs: int) -> dict:
    libs = {real: build_host_library(estimator, "pi", real=real) for real in ("double", "float")}
    plugs = {real: plugins(lib) for real, lib in libs.items()}
    out = {}
    for sc in SCENARIOS:
        t0 = time.perf_counter()
        ref = run_study(sc, estimator=estimator, controller="pi", runs=runs, seed=0, threads=2)
        cell = {"kernels": _outcomes(ref.per_run)}
        for real, lib in libs.items():
            r = closed_loop(lib, sc, runs, plugs=plugs[real])
            got = r["result"].per_run
            cell[real] = _outcomes(got)
            cell[real]["indefinite_runs"] = r["indefinite_runs"]
            cell[real]["indefinite_steps"] = r["indefinite_steps"]
            cell[real]["same_outcomes"] = bool(all(np.array_equal(got[k], ref.per_run[k]) for k in OUTCOMES))
            cell[real]["max_loss_rel_diff"] = float(
                np.max(np.abs(got["loss"] - ref.per_run["loss"]) / ref.per_run["loss"])
            )
        cell["wall_s"] = time.perf_counter() - t0
        out[sc] = cell
        print(f"  {estimator} {sc}: {json.dumps(cell)}", flush=True)
    return out


def render(data: dict) -> tuple[str, str]:
    arm_rows = [
        "| pair | bundled run | instructions / step: mean, slowest | at 168 MHz [us]: mean, slowest | "
        "slowest / 125 us | flash [B] | RAM [B] (state + stack bound + libm data) | "
        "float32 image vs host float32 (max rel.) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    loop_rows = [
        "| pair | scenario | build | wrong dir. [95% CI] | lost lock [95% CI] | diverged | loss mean | "
        "same per-run outcomes as the kernels | max loss rel. diff. | runs with an indefinite covariance |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for est, d in data["pairs"].items():
        for a in (d.get("arm"), d.get("arm_worst")):
            if not a:
                continue
            us = a["instructions_per_step"] / CLOCK_HZ * 1e6
            us_max = a["max_instructions_per_step"] / CLOCK_HZ * 1e6
            worst = max(a["max_relative"].values())
            agree = f"{worst:.2g}" if a["ok"] else f"{worst:.2g} (left the branch, see below)"
            arm_rows.append(
                f"| {est} + pi | {a['scenario']} | {a['instructions_per_step']}, {a['max_instructions_per_step']} | "
                f"{us:.1f}, {us_max:.1f} | {100 * us_max / SAMPLE_US:.0f}% | "
                f"{a['flash_bytes']} | {a['ram_bytes']} ({a['state_bytes']} + {a['stack_bound_bytes']} + "
                f"{a['ram_bytes'] - a['state_bytes'] - a['stack_bound_bytes']}) | {agree} |"
            )
        for sc, cell in d.get("loop", {}).items():
            for build in ("kernels", "double", "float"):
                c = cell[build]

                def ci(k: str, c: dict = c) -> str:
                    lo, hi = c[k + "_ci95"]
                    return f"{c[k]} [{100 * lo:.1f}%, {100 * hi:.1f}%]"

                same = "" if build == "kernels" else ("yes" if c["same_outcomes"] else "no")
                dl = "" if build == "kernels" else f"{c['max_loss_rel_diff']:.2g}"
                ind = "" if build == "kernels" else str(c["indefinite_runs"])
                loop_rows.append(
                    f"| {est} + pi | {sc} | {build} | {ci('wrong_direction')} | {ci('lost_lock')} | {c['diverged']} | "
                    f"{c['loss_mean']:.5g} | {same} | {dl} | {ind} |"
                )
    foot = (
        f"\n\nMeasured by tools/export_table.py on {data['machine']}, {data['date']}; "
        f"{data['runs']} runs per cell, seed 0."
    )
    return "\n".join(arm_rows) + foot, "\n".join(loop_rows) + foot


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--estimators", default=",".join(ESTIMATOR_EXPORTS))
    ap.add_argument("--json", type=Path, default=ROOT / "docs" / "results" / "export.json")
    ap.add_argument("--doc", type=Path, default=ROOT / "docs" / "export.md")
    ap.add_argument("--render-only", action="store_true")
    ap.add_argument("--no-loop", action="store_true", help="the ARM figures only")
    ap.add_argument("--no-arm", action="store_true", help="the closed-loop figures only")
    args = ap.parse_args()
    if not args.render_only:
        old = json.loads(args.json.read_text()) if args.json.is_file() else {"pairs": {}}
        data = {"machine": f"{platform.machine()} {platform.processor() or platform.system()}, "
                f"qemu-system-arm mps2-an386", "date": time.strftime("%Y-%m-%d"), "runs": args.runs,
                "pairs": old.get("pairs", {})}  # fmt: skip
        if missing_tools() and not args.no_arm:
            raise SystemExit(f"missing {', '.join(missing_tools())}")
        for est in args.estimators.split(","):
            print(f"{est}:", flush=True)
            entry = data["pairs"].setdefault(est, {})
            if not args.no_arm:
                entry["arm"] = measure_arm(est)
                print(f"  arm: {json.dumps(entry['arm'])}", flush=True)
                if est in ARM_WORST:
                    entry["arm_worst"] = measure_arm(est, ARM_WORST[est])
            if not args.no_loop:
                entry["loop"] = measure_loop(est, args.runs)
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(data, indent=1) + "\n")
    data = json.loads(args.json.read_text())
    arm, loop = render(data)
    replace_block(args.doc, "export-arm", arm)
    replace_block(args.doc, "export-loop", loop)
    print(arm)
    print(loop)


if __name__ == "__main__":
    main()
