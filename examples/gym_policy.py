"""Learn a linear policy through the Gymnasium environment (the cross-entropy method, numpy only) and compare it
with PI in a study: the same scenario, estimator, seed and runs, paired run by run.

Training: each iteration draws ``--population`` candidate weights ``(W, b)`` of ``a = clip(b + W f, -1, 1)`` on
the observation ``f`` (pmsm.gym), runs every candidate on the same ``--runs`` runs of the training seed (common
random numbers: one :class:`pmsm.gym.PMSMVectorEnv` of population x runs sub-environments, stepped in one
compiled call), keeps the ``--elite`` best by mean return and refits the sampling distribution to them. The
initial mean is zero (no voltage); the first candidates are that plus noise.

Evaluation is a study, not the environment: the learned weights are written as a ``linear`` controller file
(:mod:`pmsm.controllers.linear`), and ``run_study`` runs PI and ``linear`` on ``--eval-runs`` runs of an evaluation
seed the training never saw, on the full horizon; the table pairs them run by run (the loss difference with
its interval, wrong-direction runs with McNemar's test), as the study tables do.

    python examples/gym_policy.py                       # about 10 minutes on a shared 2-core machine
    python examples/gym_policy.py --iterations 2 --population 4 --runs 2 --horizon 0.01 --eval-runs 3 \\
        --eval-horizon 0.05 --root /tmp/x                # a smoke run

Writes ``src/pmsm/controllers/linear_policy.json`` (the ``linear`` controller's default weights) and
``docs/results/gym_policy.json`` under ``--root``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def cem(venv, args, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """The cross-entropy method over the flattened ``(W, b)``; returns the final mean's ``W, b`` and the history."""
    K = venv.single_observation_space.shape[0]
    P, E = args.population, args.runs
    dim = 2 * K + 2
    mean = np.zeros(dim)
    std = np.full(dim, args.init_std)
    runs = np.tile(np.arange(E), P)  # candidate c's sub-environments run runs 0..E-1: common random numbers
    history = []
    for it in range(args.iterations):
        theta = mean + std * rng.standard_normal((P, dim))
        theta[0] = mean  # the current mean is always a candidate (its return is the iteration's figure)
        W = np.repeat(theta[:, : 2 * K].reshape(P, 2, K), E, axis=0)  # (P * E, 2, K)
        b = np.repeat(theta[:, 2 * K :], E, axis=0)
        obs, _ = venv.reset(seed=args.train_seed, options={"run": runs})
        ret = np.zeros(P * E)
        done = np.zeros(P * E, dtype=bool)
        while not done.all():
            a = np.clip(b + np.einsum("njk,nk->nj", W, obs), -1.0, 1.0)
            obs, r, term, trunc, _ = venv.step(a)
            ret += np.where(done, 0.0, r)
            done |= term | trunc
        score = ret.reshape(P, E).mean(axis=1)
        elite = np.argsort(score)[::-1][: args.elite]
        mean = theta[elite].mean(axis=0)
        std = theta[elite].std(axis=0) + args.extra_std
        history.append({"iteration": it, "mean_return": float(score[0]), "best_return": float(score[elite[0]])})
        print(f"iteration {it:3d}: return of the mean {score[0]:10.4g}, best {score[elite[0]]:10.4g}")
    return mean[: 2 * K].reshape(2, K), mean[2 * K :], history


def compare(args, weights: Path) -> dict:
    """PI and the learned policy in a study on the same runs, paired."""
    from pmsm.loop.metrics import paired_comparison
    from pmsm.loop.simulation import run_study

    kw = {"estimator": args.estimator, "runs": args.eval_runs, "seed": args.eval_seed, "horizon_s": args.eval_horizon}
    pi = run_study(args.scenario, controller="pi", **kw)
    lin = run_study(args.scenario, controller="linear", controller_options={"weights": str(weights)}, **kw)
    rows = {}
    for name, res in (("pi", pi), ("linear", lin)):
        s = res.summary
        rows[name] = {k: s[k] for k in ("loss_mean", "wrong_direction", "lost_lock", "diverged", "runs")}
    return {"controllers": rows, "paired": paired_comparison(lin.per_run, pi.per_run)}  # linear - pi


def table(result: dict) -> str:
    """The comparison as docs/gym.md shows it (rendered from docs/results/gym_policy.json)."""
    cmp, tr = result, result["trained"]
    lines = [
        f"`{tr['scenario']}`, estimator `{tr['estimator']}`; evaluation seed {result['eval']['seed']}, "
        f"{result['eval']['horizon_s']:g} s (the policy trained on seed {tr['seed']}, {tr['runs']} runs of "
        f"{tr['horizon_s']:g} s, {tr['iterations']} iterations of {tr['population']}, {result['train_s']:.0f} s: "
        f"mean return {tr['history_first']:.4g} at first, {tr['final_return']:.4g} at the end, PI's on those runs "
        f"{tr['pi_return']:.4g})",
        "",
        "| controller | runs | mean loss | wrong direction | lost lock | diverged |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in cmp["controllers"].items():
        lines.append(
            f"| {name} | {r['runs']} | {r['loss_mean']:.4g} | {r['wrong_direction']} | {r['lost_lock']} | "
            f"{r['diverged']} |"
        )
    p = cmp["paired"]
    lines.append("")
    lines.append(
        f"linear - pi, paired over the same runs: loss {p['dloss_mean']:.4g} "
        f"[{p['dloss_ci_low']:.4g}, {p['dloss_ci_high']:.4g}]; wrong direction only linear {p['wd_only_a']}, "
        f"only pi {p['wd_only_b']} (McNemar p = {p['wd_p_value']:.3g})"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="seed-ptheta-1")
    ap.add_argument("--estimator", default="ekf")
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--population", type=int, default=24)
    ap.add_argument("--elite", type=int, default=None, help="kept per iteration (default: a quarter)")
    ap.add_argument("--runs", type=int, default=4, help="training runs per candidate")
    ap.add_argument("--horizon", type=float, default=None, help="training horizon [s] (default: the scenario's)")
    ap.add_argument("--init-std", type=float, default=0.3)
    ap.add_argument("--extra-std", type=float, default=1e-4, help="added to the refitted std (keeps exploring)")
    ap.add_argument("--train-seed", type=int, default=1)
    ap.add_argument("--eval-seed", type=int, default=1000)
    ap.add_argument("--eval-runs", type=int, default=500)
    ap.add_argument("--eval-horizon", type=float, default=None, help="[s] (default: the scenario's)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--root", type=Path, default=ROOT, help="where src/pmsm/controllers and docs/results lie")
    args = ap.parse_args(argv)
    args.elite = args.elite or max(2, args.population // 4)

    from pmsm.controllers.linear import save_policy
    from pmsm.gym import PMSMVectorEnv
    from pmsm.report.tables import replace_block
    from pmsm.truth.scenarios import get_scenario

    t0 = time.perf_counter()
    venv = PMSMVectorEnv(
        args.population * args.runs, args.scenario, args.estimator, horizon_s=args.horizon, threads=args.threads
    )  # next-step auto-reset: a run that ends early (diverged) is reset and its rewards no longer counted
    W, b, history = cem(venv, args, np.random.default_rng(args.train_seed))
    train_s = time.perf_counter() - t0
    from pmsm.loop.simulation import run_study

    pi_train = run_study(args.scenario, estimator=args.estimator, runs=args.runs, seed=args.train_seed,
                         horizon_s=args.horizon)  # fmt: skip
    pi_return = -float(pi_train.per_run["loss"].mean())  # PI on the training runs, for scale
    weights = args.root / "src/pmsm/controllers/linear_policy.json"
    weights.parent.mkdir(parents=True, exist_ok=True)
    trained = {
        "by": "examples/gym_policy.py (cross-entropy method)", "scenario": args.scenario,
        "estimator": args.estimator, "seed": args.train_seed, "runs": args.runs, "horizon_s": venv.n_steps * venv.dt,
        "iterations": args.iterations, "population": args.population, "elite": args.elite,
        "history_first": history[0]["mean_return"], "final_return": history[-1]["mean_return"],
        "pi_return": pi_return,
    }  # fmt: skip
    save_policy(weights, W, b, observe="belief", preview=0, action_scale=venv.action_scale, trained=trained)
    cmp = compare(args, weights)
    horizon = args.eval_horizon if args.eval_horizon is not None else get_scenario(args.scenario).horizon_s
    result = {"trained": trained, "history": history, "train_s": train_s, "weights": "src/pmsm/controllers/"
              "linear_policy.json", "eval": {"seed": args.eval_seed, "runs": args.eval_runs, "horizon_s": horizon},
              **cmp}  # fmt: skip
    print()
    print(table(result))
    out = args.root / "docs/results/gym_policy.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    doc = args.root / "docs/gym.md"
    if doc.exists():
        replace_block(doc, "gym-policy", table(result))
    print(f"wrote {weights}, {out}" + (f" and the table in {doc}" if doc.exists() else ""))
    return result


if __name__ == "__main__":
    main()
