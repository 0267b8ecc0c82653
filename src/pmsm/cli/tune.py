"""The commands that search and measure: ``tune`` (a grid of controller options) and ``bench`` (throughput)."""

from __future__ import annotations

import itertools
import math
from typing import Annotated

import typer

from pmsm.cli.app import _print_table, command, fail
from pmsm.cli.options import (
    LQ_OPTIONS,
    HorizonOpt,
    WideOpt,
    _check_count,
    _chunk,
    _config,
    _horizons,
    _memory,
    _progress,
    _steps,
    parse_names,
    parse_values,
)
from pmsm.io.console import json_text


@command("tune")
def tune_cmd(
    controller: Annotated[str, typer.Option(help="controller to tune")] = "lqg",
    scenario: Annotated[str, typer.Option(help="scenario name(s), comma-separated, or 'all'")] = "seed-ptheta-10",
    estimator: Annotated[str, typer.Option(help="estimator")] = "ekf",
    v: Annotated[str | None, typer.Option(help="values of v, comma-separated")] = None,
    h: Annotated[str | None, typer.Option(help="values of h, comma-separated (whole numbers, 1 to 1000)")] = None,
    lam: Annotated[str | None, typer.Option("--lambda", help="values of lambda, comma-separated")] = None,
    runs: Annotated[int, typer.Option(help="runs per grid point and scenario")] = 500,
    horizon: HorizonOpt = None,
    seed: Annotated[int, typer.Option(help="tuning seed (the study uses seed 0: keep them apart)")] = 1000,
    objective: Annotated[
        str,
        typer.Option(help="loss_mean, loss_median, wrong_direction_rate or speed_loss_mean (summed over scenarios)"),
    ] = "loss_mean",
    as_json: Annotated[bool, typer.Option("--json", help="print only a JSON list of records, best first")] = False,
    wide: WideOpt = False,
) -> None:
    """Grid search of v, h and lambda on tuning seeds; prints every point, best first."""
    from pmsm.plugins.registry import unknown_name

    parse_names(controller, "controller", flag="--controller", many=False)
    parse_names(estimator, "estimator", flag="--estimator", many=False)
    scs = parse_names(scenario, "scenario", flag="--scenario", allow_all=True)
    from pmsm.controllers import CONTROLLERS
    from pmsm.io.checks import check_seed
    from pmsm.loop.simulation import study_memory
    from pmsm.studies.tuning import OBJECTIVES, tune

    if objective not in OBJECTIVES:
        fail("--objective: " + unknown_name("objective", objective, OBJECTIVES))
    if seed == 0:
        fail("--seed 0 is the study seed; tune on another seed (default 1000) so tuning and study runs differ")
    check_seed(seed, "--seed")
    _check_count("--runs", runs, 1)
    _memory(study_memory(runs), f"--runs {runs}", "lower --runs")
    n = _steps(_horizons(horizon, scs), _config(None))
    grid: dict[str, list] = {}
    for flag, key, kind, _ in LQ_OPTIONS:
        text = {"v": v, "h": h, "lam": lam}[key]
        if text is not None:
            if key not in CONTROLLERS[controller].options:
                fail(f"{flag} is not an option of controller {controller!r}")
            grid[key] = parse_values(flag, text, kind, many=True)
    if not grid:
        fail("give at least one of --v, --h, --lambda with the values to try, e.g. --v 1e-4,1e-3")
    from pmsm.model.params import DriveConfig

    for point in itertools.product(*grid.values()):  # every point is valid before the first run
        CONTROLLERS[controller].make_params(DriveConfig(), **dict(zip(grid, point, strict=True)))
    points = math.prod(len(x) for x in grid.values())
    with _progress() as prog:
        prog.start(f"tune {controller}: {points} grid point(s) x {len(scs)} scenario(s)", points * len(scs) * runs)
        records = tune(
            controller, scs, grid, estimator=estimator, runs=runs, horizon_s=horizon, seed=seed, objective=objective,
            progress=lambda done, total: prog.update(done), chunk_size=_chunk(runs, n, None),
        )  # fmt: skip
    if as_json:
        typer.echo(json_text(records))
        return
    from pmsm.io.console import Column
    from pmsm.loop.columns import fmt

    keys = [c for c in records[0] if c not in ("controller", "estimator", "seed", "runs")]
    cols = [Column(c, 0 if c in grid or c == "score" else (2 if c.endswith(":wrong_direction") else 1)) for c in keys]
    rows = [[fmt(r[c]) if isinstance(r[c], float) else str(r[c]) for c in keys] for r in records]
    title = (
        f"tune {controller}/{estimator} on {', '.join(scs)}: {runs} runs x "
        f"{'the scenario horizon' if horizon is None else f'{horizon:g} s'}, "
        f"seed {seed}, objective {objective} (best first)"
    )
    _print_table(title, cols, rows, wide)
    best = {k: records[0][k] for k in grid}
    typer.echo("best: " + " ".join(f"--{'lambda' if k == 'lam' else k} {x:g}" for k, x in best.items()))


BENCH_MAX_STEPS = 10**7  # a run of 21 minutes of drive time; the measurement repeats it 3 x 8 times


@command("bench")
def bench_cmd(
    batch_runs: Annotated[int, typer.Option(help="runs in the batch measurement")] = 2000,
    steps: Annotated[int, typer.Option(help="steps per run")] = 16000,
    controllers: Annotated[
        str, typer.Option(help="controllers to time single-trajectory with the EKF (comma-separated, or '')")
    ] = "pi,oracle,lqg,cautious,dual",
    estimators: Annotated[
        str, typer.Option(help="estimators to time each of those controllers with (comma-separated)")
    ] = "ekf,gsf",
    as_json: Annotated[bool, typer.Option("--json", help="print only a JSON object on stdout")] = False,
) -> None:
    """Closed-loop steps per second (plant + EKF + PI): one trajectory on one thread, and a batch on all cores
    (in blocks of runs, and one run after another)."""
    from pmsm.loop.simulation import study_memory

    _check_count("--batch-runs", batch_runs, 1)
    _check_count("--steps", steps, 4, BENCH_MAX_STEPS)
    _memory(study_memory(batch_runs), f"--batch-runs {batch_runs}", "lower --batch-runs")
    ctrls = parse_names(controllers, "controller", flag="--controllers") if controllers.strip() else []
    ests = parse_names(estimators, "estimator", flag="--estimators")
    from pmsm.loop.bench import bench_batch, bench_single

    single = bench_single("pi", steps)
    per_run = bench_batch(batch_runs, steps, block_size=1)
    batch = bench_batch(batch_runs, steps)
    result = {
        "single_steps_per_s": single,
        "batch_steps_per_s": batch["steps_per_s"],
        "batch_per_run_path_steps_per_s": per_run["steps_per_s"],
        "batch_runs": batch_runs,
        "batch_steps_per_run": steps,
        "batch_wall_s": batch["wall_s"],
        "threads": batch["threads"],
        "controllers": {c: {e: bench_single(c, steps, estimator=e) for e in ests} for c in ctrls},
    }
    if as_json:
        typer.echo(json_text(result))
        return
    typer.echo(f"single trajectory (1 thread, plant + EKF + PI): {single / 1e6:.2f} M steps/s")
    typer.echo(
        f"batch {batch_runs} runs x {steps} steps on {batch['threads']} threads: "
        f"{batch['steps_per_s'] / 1e6:.2f} M steps/s, {batch['wall_s']:.2f} s in blocks of runs "
        f"({batch['steps_per_s'] / per_run['steps_per_s']:.2f}x the per-run path's "
        f"{per_run['steps_per_s'] / 1e6:.2f} M)"
    )
    for c, by_est in result["controllers"].items():
        for e, sps in by_est.items():
            typer.echo(f"  {c:<10} with {e:<12} single trajectory: {sps / 1e6:.3f} M steps/s = {1e6 / sps:.2f} us/step")
