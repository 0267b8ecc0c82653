"""Block-path throughput of one loop, repeated: best and median of CPU-time rates on one thread.

A short, repeatable figure for A/B comparisons of two checkouts (run each with its own ``PYTHONPATH``, at the
same time on separate cores, then swapped): 64 runs x 2000 steps of ``seed-ptheta-1``, 25 repeats.

    python benchmarks/block_ab.py [estimator] [controller] [block]
"""

from __future__ import annotations

import statistics
import sys
import time

import pmsm
from pmsm.loop.simulation import run_study

DT = 125e-6


def main() -> None:
    est = sys.argv[1] if len(sys.argv) > 1 else "ekf"
    ctrl = sys.argv[2] if len(sys.argv) > 2 else "pi"
    block = int(sys.argv[3]) if len(sys.argv) > 3 else 32
    kw = {"controller": ctrl, "estimator": est, "threads": 1, "block_size": block}
    run_study("seed-ptheta-1", runs=4, horizon_s=8 * DT, **kw)  # compile outside the timing
    rates = []
    for r in range(25):
        t0 = time.thread_time()
        res = run_study("seed-ptheta-1", runs=64, horizon_s=2000 * DT, seed=r, **kw)
        rates.append(res.per_run["steps"].sum() / (time.thread_time() - t0))
    where = pmsm.__file__.split("/src/")[0]
    best, median = max(rates) / 1e6, statistics.median(rates) / 1e6
    print(f"{where} {est} {ctrl} {block} best {best:.2f} median {median:.2f} M steps/s")


if __name__ == "__main__":
    main()
