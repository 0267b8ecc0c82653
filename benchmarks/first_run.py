"""What a newcomer waits for on the first run of the main job: numba compiling its closed loops.

Runs README's main job, ``pmsm compare --scenario all``, at ``--runs`` runs per cell (default 4: the
computing is negligible, the compilation is what is measured) in fresh processes: first with an empty numba
cache (a temporary ``NUMBA_CACHE_DIR``: every closed loop compiles, as after ``pip install``), then twice
with that cache filled (every loop loads from disk). The difference is the one-off cost of a first run.

    python benchmarks/first_run.py [--runs 4] [--store]

``--store`` records the figures in docs/results/first_run.json and rewrites README's ``first-run`` block.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECORD = ROOT / "docs/results/first_run.json"


def machine() -> str:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from closed_loop import machine as describe

    return describe()


def timed_main_job(runs: int, cache: str) -> tuple[float, int]:
    """Wall seconds of the main job in a fresh process with numba's cache in ``cache``, and its cell count."""
    env = {**os.environ, "NUMBA_CACHE_DIR": cache}
    argv = [sys.executable, "-m", "pmsm", "compare", "--scenario", "all", "--runs", str(runs), "--json"]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed (exit {proc.returncode}): {proc.stderr.strip()[-300:]}")
    return wall, len(json.loads(proc.stdout))


def render(rec: dict) -> str:
    return (
        f"On a first run numba compiles the main job's closed loops once: {rec['cold_s']:.0f} s in all from an "
        f"empty cache against {rec['warm_s']:.1f} s once they are cached ({rec['cells']} cells at {rec['runs']} "
        f"runs each, `python benchmarks/first_run.py`; {rec['machine']})."
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--store", action="store_true", help="record in docs/results/first_run.json and README")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="pmsm-numba-cache-") as cache:
        cold, cells = timed_main_job(args.runs, cache)
        print(f"empty cache: {cold:.1f} s ({cells} cells)", flush=True)
        warm = min(timed_main_job(args.runs, cache)[0] for _ in range(2))
        print(f"filled cache: {warm:.1f} s", flush=True)
    rec = {"runs": args.runs, "cells": cells, "cold_s": cold, "warm_s": warm, "machine": machine()}
    print(render(rec))
    if args.store:
        RECORD.write_text(json.dumps(rec, indent=1) + "\n")
        from pmsm.report.tables import replace_block

        replace_block(ROOT / "README.md", "first-run", render(rec))
        print(f"wrote {RECORD} and README's first-run block")


if __name__ == "__main__":
    main()
