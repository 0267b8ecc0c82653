"""Warm start-up time of the ``pmsm`` command: what a user waits for before anything happens.

Times, in fresh processes, ``pmsm scenarios``, ``pmsm --help`` and ``pmsm simulate --horizon 0.1`` (one
0.1 s closed-loop run written to a temporary CSV). "Warm": one untimed call of each first, so numba's
on-disk cache is filled; the figures are the median and the minimum of ``--repeat`` timed calls.

    python benchmarks/startup.py [--repeat 5] [--src PATH] [--label NAME] [--store]

``--src`` times another source tree (for example an export of an older commit:
``git archive COMMIT src | tar -x -C /tmp/old`` then ``--src /tmp/old/src``). ``--store`` records the figures
under ``--label`` in docs/results/startup.json and rewrites the ``startup`` block of docs/cli.md from it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = {
    "pmsm scenarios": ["scenarios"],
    "pmsm --help": ["--help"],
    "pmsm simulate --horizon 0.1": ["simulate", "--horizon", "0.1", "--out", "{tmp}/run.csv"],
}


def machine() -> str:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from closed_loop import machine as describe

    return describe()


def time_command(args: list[str], src: Path, tmp: str) -> float:
    env = {**os.environ, "PYTHONPATH": str(src)}
    argv = [sys.executable, "-m", "pmsm", *(a.format(tmp=tmp) for a in args)]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, cwd=tmp)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed (exit {proc.returncode}): {proc.stderr.strip()[-300:]}")
    return wall


def render(store: dict) -> str:
    lines = ["| command | " + " | ".join(f"{label}: median (min) [s]" for label in store) + " |"]
    lines.append("|---|" + "---|" * len(store))
    for cmd in COMMANDS:
        cells = [
            f"{store[label]['figures'][cmd]['median_s']:.2f} ({store[label]['figures'][cmd]['min_s']:.2f})"
            for label in store
        ]
        lines.append(f"| `{cmd}` | " + " | ".join(cells) + " |")
    lines.append("")
    for label, entry in store.items():
        lo, hi = entry.get("load_average", (float("nan"),) * 2)
        lines.append(
            f"- {label}: {entry['source']}; {entry['repeat']} warm calls each; {entry['machine']}; "
            f"1-minute load average {lo:.1f} to {hi:.1f} (the machine is shared)."
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--src", type=Path, default=ROOT / "src", help="source tree to time (default: this checkout)")
    ap.add_argument("--label", default="after")
    ap.add_argument("--source", default=None, help="what --src is, for the record (default: its path)")
    ap.add_argument("--store", action="store_true", help="record in docs/results/startup.json and docs/cli.md")
    args = ap.parse_args()
    figures = {}
    load = [os.getloadavg()[0]]
    with tempfile.TemporaryDirectory() as tmp:
        for cmd, argv in COMMANDS.items():
            time_command(argv, args.src, tmp)  # warm numba's cache and the OS file cache
            walls = [time_command(argv, args.src, tmp) for _ in range(args.repeat)]
            figures[cmd] = {"median_s": statistics.median(walls), "min_s": min(walls)}
            print(f"{cmd:<32} median {figures[cmd]['median_s']:.2f} s, min {figures[cmd]['min_s']:.2f} s", flush=True)
    load.append(os.getloadavg()[0])
    if args.store:
        path = ROOT / "docs/results/startup.json"
        store = json.loads(path.read_text()) if path.exists() else {}
        store[args.label] = {
            "source": args.source or str(args.src),
            "repeat": args.repeat,
            "machine": machine(),
            "load_average": [min(load), max(load)],
            "figures": figures,
        }
        path.write_text(json.dumps(store, indent=1) + "\n")
        from pmsm.report.tables import replace_block

        replace_block(ROOT / "docs/cli.md", "startup", render(store))
        print(f"wrote {path} and the startup block of docs/cli.md")


if __name__ == "__main__":
    main()
