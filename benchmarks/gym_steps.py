"""Environment steps per second of pmsm.gym (the policy excluded): the single environment and the vector one.

Each figure steps a fixed, precomputed action array (no policy in the timing), after an untimed warm-up that
compiles the kernels. ``single``: ``PMSMEnv.step`` as the class itself (the Python call, the compiled step,
the fresh observation and info), and the same through ``gymnasium.make`` (its order-enforcing and passive
checker wrappers). ``vector``: ``PMSMVectorEnv.step`` over ``--envs`` runs, one compiled call per step, with
``--threads``. Episodes auto-reset inside the timing (the horizon is the scenario's, 16,000 samples). Beside
them, in the same process, the engine's own closed loop with PI (``run_study``, 1 thread, the per-run path and
blocks of 32 runs): what the environment's loop costs against the study's on the same machine at the same time.

    python benchmarks/gym_steps.py [--estimator ekf] [--envs 1024] [--threads 1] [--seconds 3] [--store]
                                   [--json FILE] [--before FILE]

``--store`` records the figures in docs/results/gym_steps.json and rewrites the ``gym-speed`` block of docs/gym.md
from it (tests/test_gym.py checks that the block is the stored figures). ``--json`` writes the figures to a file;
``--before`` takes such a file, measured just before on the same machine with an older version, and stores and
shows its environment figures beside these (its ``label`` says which version).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STORE = ROOT / "docs/results/gym_steps.json"


def render(f: dict) -> str:
    """The figures as docs/gym.md shows them."""
    return "\n".join([
        f"`{f['scenario']}`, estimator `{f['estimator']}`; {f['machine']} (shared with other work: noisy)",
        "",
        "| measurement | steps per second | target |",
        "|---|---|---|",
        f"| `PMSMEnv.step` (one environment) | {f['single_steps_per_s'] / 1e3:.1f} k | 100 k |",
        f"| the same through `gymnasium.make` | {f['single_gymnasium_make_steps_per_s'] / 1e3:.1f} k | |",
        f"| `PMSMVectorEnv.step`, {f['vector_envs']} runs, {f['vector_threads']} thread(s) "
        f"| {f['vector_steps_per_s'] / 1e6:.2f} M | 2 M |",
        f"| the same, {f['vector_more_threads']} threads | {f['vector_more_threads_steps_per_s'] / 1e6:.2f} M | |",
        f"| the engine's own loop (`run_study`, PI, 64 runs, 1 thread), per-run path "
        f"| {f['engine_per_run_steps_per_s'] / 1e6:.2f} M | |",
        f"| the same in blocks of 32 runs (PI + EKF's default) | {f['engine_blocks_steps_per_s'] / 1e6:.2f} M | |",
        *_before(f),
    ])  # fmt: skip


def _before(f: dict) -> list[str]:
    b = f.get("before")
    if not b:
        return []
    return [
        f"| before ({b['label']}, same machine, same session): `PMSMEnv.step` "
        f"| {b['single_steps_per_s'] / 1e3:.1f} k | |",
        f"| before: `PMSMVectorEnv.step`, {b['vector_envs']} runs, {b['vector_threads']} thread(s) "
        f"| {b['vector_steps_per_s'] / 1e6:.2f} M | |",
    ]


def per_second(step, actions, seconds: float, per_call: int) -> float:
    """Calls of ``step`` cycling through ``actions`` for about ``seconds``: env steps per second (best of 3)."""
    best = 0.0
    for _ in range(3):
        n, k = 0, len(actions)
        t0 = time.perf_counter()
        while True:
            for i in range(256):
                step(actions[(n + i) % k])
            n += 256
            wall = time.perf_counter() - t0
            if wall >= seconds / 3:
                break
        best = max(best, n * per_call / wall)
    return best


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="seed-ptheta-1")
    ap.add_argument("--estimator", default="ekf")
    ap.add_argument("--envs", type=int, default=1024)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--store", action="store_true", help="record in docs/results/gym_steps.json and docs/gym.md")
    ap.add_argument("--json", help="write the figures to this file")
    ap.add_argument("--before", help="an older version's figures (--json) to store and show beside these")
    ap.add_argument("--label", default="", help="what this version is (kept with --json)")
    args = ap.parse_args(argv)

    import gymnasium

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from closed_loop import machine

    from pmsm.gym import PMSMEnv, PMSMVectorEnv

    rng = np.random.default_rng(0)
    single_actions = rng.uniform(-0.05, 0.05, size=(4096, 2)).astype(np.float32)
    figures = {"machine": machine(), "scenario": args.scenario, "estimator": args.estimator}

    env = PMSMEnv(args.scenario, args.estimator)

    def step_single(a, env=env):
        if env.step(a)[3]:
            env.reset()

    env.reset(seed=0)
    per_second(step_single, single_actions, 0.3, 1)  # compile
    figures["single_steps_per_s"] = per_second(step_single, single_actions, args.seconds, 1)

    made = gymnasium.make("pmsm/Sensorless-v0", scenario=args.scenario, estimator=args.estimator)

    def step_made(a, env=made):
        if env.step(a)[3]:
            env.reset()

    made.reset(seed=0)
    per_second(step_made, single_actions, 0.3, 1)
    figures["single_gymnasium_make_steps_per_s"] = per_second(step_made, single_actions, args.seconds, 1)

    venv = PMSMVectorEnv(args.envs, args.scenario, args.estimator, threads=args.threads)
    vec_actions = rng.uniform(-0.05, 0.05, size=(16, args.envs, 2)).astype(np.float32)
    venv.reset(seed=0)
    per_second(venv.step, vec_actions, 0.3, args.envs)
    figures["vector_envs"] = args.envs
    figures["vector_threads"] = args.threads
    figures["vector_steps_per_s"] = per_second(venv.step, vec_actions, args.seconds, args.envs)
    venv2 = PMSMVectorEnv(args.envs, args.scenario, args.estimator, threads=2 * args.threads)
    venv2.reset(seed=0)
    per_second(venv2.step, vec_actions, 0.3, args.envs)
    figures["vector_more_threads"] = 2 * args.threads
    figures["vector_more_threads_steps_per_s"] = per_second(venv2.step, vec_actions, args.seconds, args.envs)
    venv2.close()

    from pmsm.loop.simulation import run_study

    for label, block in (("engine_per_run_steps_per_s", 1), ("engine_blocks_steps_per_s", None)):
        run_study(args.scenario, estimator=args.estimator, runs=8, horizon_s=0.01, threads=1, block_size=block)
        figures[label] = max(
            run_study(args.scenario, estimator=args.estimator, runs=64, horizon_s=0.5, threads=1,
                      block_size=block).steps_per_s
            for _ in range(3)
        )  # fmt: skip
    if args.label:
        figures["label"] = args.label
    if args.before:
        figures["before"] = json.loads(Path(args.before).read_text())
    print(render(figures))
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1) + "\n")
    if args.store:
        STORE.write_text(json.dumps(figures, indent=1) + "\n")
        from pmsm.report.tables import replace_block

        replace_block(ROOT / "docs/gym.md", "gym-speed", render(figures))
        print(f"wrote {STORE} and docs/gym.md")
    return figures


if __name__ == "__main__":
    main()
