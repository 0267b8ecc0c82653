"""Closed-loop throughput: plant + 4-state EKF + PI on a single trajectory and in the 10,000 x 16,000 batch, on
today's per-run path and on the block path (pmsm.loop.blocks) in the same run, with the ratios; each estimator
with each controller on a single trajectory, against real time (one sample every 125 us).

    python benchmarks/closed_loop.py [--batch-runs 10000] [--update-readme]

Prints the figures with the machine they came from; ``--update-readme`` writes them into the ``bench`` block of
docs/results.md, ``--update-doc`` into the ``estimator-bench`` block of docs/estimators.md. ``--ratios`` lists the
controller:estimator loops whose per-run and block paths are compared on one thread (a loop with a plug-in
that has no block form runs per-run only, and says so); ``--block-sizes`` sweeps the block size. The floor row
is the scalar work a block cannot vectorise (the normals and the sine-cosine pairs of a step), timed alone.
Controllers named with ``--controllers`` are timed single-trajectory too, with each estimator of
``--estimators``; every other registered estimator (``--pi-estimators``, default all) is timed with PI, and its
cost per sample is compared with the drive's 125 us sampling period.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

from pmsm.estimators import ESTIMATORS
from pmsm.loop.bench import bench_batch, bench_floor, bench_riccati, bench_single
from pmsm.loop.engine import BLOCK, LoopSpec
from pmsm.report.tables import replace_block

SAMPLE_US = 125.0  # the drive's sampling period: a closed-loop step must take less to run in real time


def machine() -> str:
    model = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()}"


def lanes(controller: str, estimator: str) -> str:
    """Which of the two runs lane by lane from its single step (pmsm.loop.blocks), as a note for the table."""
    from pmsm.controllers import CONTROLLERS
    from pmsm.loop.blocks import native_forms
    from pmsm.truth.plants import PLANTS

    _, e, c = native_forms(LoopSpec(PLANTS["euler-ab"], ESTIMATORS[estimator], CONTROLLERS[controller]))
    names = [n for n, native in ((estimator, e), (controller, c)) if not native]
    return f" ({' and '.join(names)} lane by lane)" if names else ""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch-runs", type=int, default=10000, help="0 skips the batch measurement")
    ap.add_argument("--steps", type=int, default=16000)
    ap.add_argument("--block", type=int, default=BLOCK, help="runs per block on the block path")
    ap.add_argument("--block-sizes", default="8,16,32,64,128", help="block sizes swept on one thread ('' skips)")
    ap.add_argument(
        "--ratios",
        default="pi:ekf,oracle:ekf,pi:ekf-load,pi:reduced-ekf,pi:flux-observer,pi:ekf:continuous,pi:gsf,lqg:ekf,"
        "cautious:ekf,dual:ekf",
        help="controller:estimator[:scenario] loops compared per-run against block on one thread",
    )
    ap.add_argument("--ratio-runs", type=int, default=256, help="runs of each one-thread comparison")
    ap.add_argument("--lq-batch", default="lqg,cautious,dual", help="LQ controllers timed in a batch on all threads")
    ap.add_argument("--lq-batch-runs", type=int, default=512)
    ap.add_argument("--controllers", default="pi,oracle")
    ap.add_argument("--estimators", default="ekf,gsf,mpf,flux-observer", help="estimators to time the controllers with")
    ap.add_argument(
        "--early", default="gsf", help="estimators also timed over the first 400 steps (all GSF components alive)"
    )
    ap.add_argument(
        "--pi-estimators", default="all", help="estimators timed with PI only ('all': those not in --estimators)"
    )
    ap.add_argument(
        "--truths", default="continuous,inverter", help="library scenarios whose truth PI + ekf is also timed on"
    )
    ap.add_argument("--cpu-time", action="store_true", help="time single trajectories by the thread's CPU time")
    ap.add_argument("--update-readme", action="store_true", help="rewrite the bench block of docs/results.md")
    ap.add_argument(
        "--update-doc", action="store_true", help="write the figures into docs/estimators.md's estimator-bench block"
    )
    args = ap.parse_args()
    clock = time.thread_time if args.cpu_time else time.perf_counter
    B = args.block
    notes: list[str] = []
    bench_single("pi", args.steps, trajectories=32)  # warm-up, discarded: a core fresh from idle runs slow at first
    single = bench_single("pi", args.steps)
    rows = [
        "| measurement | figure |",
        "|---|---|",
        f"| single trajectory, 1 thread (plant + EKF + PI) | {single / 1e6:.2f} M steps/s |",
    ]
    if args.batch_runs > 0:  # 0: only the single-trajectory figures
        per_run = bench_batch(args.batch_runs, args.steps, block_size=1)
        block = bench_batch(args.batch_runs, args.steps, block_size=B)
        n = f"{args.batch_runs} runs x {args.steps} steps, {block['threads']} threads"
        rows += [
            f"| batch {n}, per-run path | {per_run['steps_per_s'] / 1e6:.2f} M steps/s, {per_run['wall_s']:.1f} s |",
            f"| batch {n}, blocks of {B} runs | {block['steps_per_s'] / 1e6:.2f} M steps/s, {block['wall_s']:.1f} s "
            f"(**{block['steps_per_s'] / per_run['steps_per_s']:.2f}x** the per-run path) |",
        ]
    for pair in [p for p in args.ratios.split(",") if p]:
        c, e, *sc = pair.split(":")
        kw = {"threads": 1, "controller": c, "estimator": e, "repeats": 3}
        where = ""
        if sc:
            kw["scenario"] = sc[0]
            where = f" on the `{sc[0]}` truth"
        a = bench_batch(args.ratio_runs, args.steps, block_size=1, **kw)
        b = bench_batch(args.ratio_runs, args.steps, block_size=B, **kw)
        ra, rb = a["steps_per_s"], b["steps_per_s"]
        rows.append(
            f"| `{c}` + `{e}`{lanes(c, e)}{where}, {args.ratio_runs} runs, 1 thread | per-run {ra / 1e6:.2f} M, "
            f"blocks of {B} {rb / 1e6:.2f} M steps/s (**{rb / ra:.2f}x**) |"
        )
    sizes = [int(s) for s in args.block_sizes.split(",") if s]
    if sizes:
        one = {"threads": 1, "repeats": 3}
        figs = [bench_batch(args.ratio_runs, args.steps, block_size=s, **one)["steps_per_s"] for s in sizes]
        rows.append(
            "| `pi` + `ekf`, 1 thread, by block size | "
            + ", ".join(f"{s}: {f / 1e6:.2f} M" for s, f in zip(sizes, figs, strict=True))
            + " steps/s |"
        )
    for name, (loop, unrolled) in bench_riccati().items():
        rows.append(
            f"| Riccati recursion of `{name}` (10 stages), 1 thread | loop kernel {loop:.2f} us, unrolled "
            f"{unrolled:.2f} us (**{loop / unrolled:.2f}x**) |"
        )
    lq_target = 1.5e6
    lq_figs = []
    for c in [c for c in args.lq_batch.split(",") if c]:
        r = bench_batch(args.lq_batch_runs, args.steps, controller=c, block_size=1)
        lq_figs.append(f"{c} {r['steps_per_s'] / 1e6:.2f} M")
        rows.append(
            f"| `{c}` + `ekf` batch {args.lq_batch_runs} runs x {args.steps} steps, {r['threads']} threads | "
            f"{r['steps_per_s'] / 1e6:.2f} M steps/s (target {lq_target / 1e6:.1f} M) |"
        )
    if lq_figs:
        notes.append(
            f"LQ controllers: batched on all threads {', '.join(lq_figs)} steps/s against the target "
            f"{lq_target / 1e6:.1f} M; the recursion itself is the Riccati rows' unrolled figure, the rest of a "
            "step is the controller's setup (linearisation, sigma points), the estimator and the plant."
        )
    floor = bench_floor(B)
    ns = floor["normals_ns"] + floor["sincos_ns"]
    rows.append(
        f"| floor of a block's run-step, 1 thread: 6 normals + 3 sin/cos pairs, scalar | {floor['normals_ns']:.1f} + "
        f"{floor['sincos_ns']:.1f} ns = at most {1e3 / ns:.1f} M steps/s per thread |"
    )
    if args.batch_runs > 0:
        ceiling = 1e9 / ns * block["threads"]
        notes.append(
            f"Blocks: PI + EKF batched runs {block['steps_per_s'] / per_run['steps_per_s']:.2f}x the per-run path "
            f"(target 6x, 4e7 steps/s). The floor alone caps a block at {ceiling / 1e6:.1f} M steps/s on "
            f"{block['threads']} threads ({ceiling / per_run['steps_per_s']:.1f}x the per-run path) while the noise "
            "and the sines stay the C library's scalar calls, which every stored result depends on bit for bit."
        )
    for e in args.estimators.split(","):
        for c in [c for c in args.controllers.split(",") if c]:
            sps = bench_single(c, args.steps, estimator=e, clock=clock)
            rows.append(
                f"| controller `{c}` + `{e}`, single trajectory | {sps / 1e6:.3f} M steps/s "
                f"({1e6 / sps:.2f} us per closed-loop step, {125e-6 * sps:.0f}x real time) |"
            )
    grid = {e for e in args.estimators.split(",") if e}
    names = list(ESTIMATORS) if args.pi_estimators == "all" else [e for e in args.pi_estimators.split(",") if e]
    for e in [e for e in names if e not in grid]:
        sps = bench_single("pi", args.steps, estimator=e)
        us = 1e6 / sps
        rows.append(
            f"| controller `pi` + `{e}`, single trajectory | {sps / 1e6:.3f} M steps/s "
            f"({us:.2f} us per closed-loop step, {SAMPLE_US / us:.0f}x faster than real time) |"
        )
    for sc in [s for s in args.truths.split(",") if s]:
        sps = bench_single("pi", args.steps, scenario=sc)
        rows.append(
            f"| `pi` + `ekf` on the `{sc}` scenario's truth, single trajectory | {sps / 1e6:.3f} M steps/s "
            f"({1e6 / sps:.2f} us per closed-loop step) |"
        )
    for e in [e for e in args.early.split(",") if e]:
        for c in [c for c in args.controllers.split(",") if c]:
            sps = bench_single(c, 400, estimator=e, trajectories=64)
            rows.append(
                f"| controller `{c}` + `{e}`, first 400 steps only | {sps / 1e6:.3f} M steps/s "
                f"({1e6 / sps:.2f} us per closed-loop step) |"
            )
    timer = "thread CPU time" if args.cpu_time else "wall time"
    text = "\n".join(rows) + f"\n\nMachine: {machine()}; single trajectories timed by {timer}, best of 3."
    text += "".join(f"\n\n{n}" for n in notes)
    print(text)
    if args.update_readme:
        replace_block("docs/results.md", "bench", text)
    if args.update_doc:
        replace_block("docs/estimators.md", "estimator-bench", text)


if __name__ == "__main__":
    main()
