"""``pmsm bound``: the posterior Cramér-Rao bound along a closed-loop study (:mod:`pmsm.studies.bound`).

Registered on the app in :mod:`pmsm.cli.app`; user errors are ``ValueError`` with one line, which
:func:`pmsm.cli.app.main` prints with exit code 2.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from pmsm.io.console import json_text

__all__ = ["bound_cmd"]


def _f(x: float) -> str:
    return f"{x:.4g}" if math.isfinite(x) else "nan"


def bound_cmd(
    scenario: Annotated[str, typer.Option(help="scenario name or .toml path")] = "seed-ptheta-0.01",
    controller: Annotated[str, typer.Option(help="controller in the loop")] = "pi",
    estimator: Annotated[str, typer.Option(help="estimator in the loop (measured against the bound)")] = "ekf",
    runs: Annotated[int, typer.Option(help="Monte Carlo runs the expectations are taken over")] = 2000,
    seed: Annotated[int, typer.Option(help="study seed; run i uses the noise of (seed, i)")] = 0,
    horizon: Annotated[float | None, typer.Option(help="horizon in seconds (default: the scenario's)")] = None,
    threads: Annotated[int | None, typer.Option(help="worker threads (default: all cores)")] = None,
    out: Annotated[Path, typer.Option(help="output table (.csv or .parquet), one row per sample")] = Path("bound.csv"),
    as_json: Annotated[bool, typer.Option("--json", help="print only the summary as JSON on stdout")] = False,
) -> None:
    """Posterior Cramér-Rao bound on the RMSE of omega and theta over time, along a closed-loop study
    (docs/bound.md), with the loop estimator's RMSE on the same runs."""
    from pmsm.io.checks import check_count
    from pmsm.io.console import Progress
    from pmsm.io.files import WRITE_FORMATS, write_table
    from pmsm.io.paths import check_output_file
    from pmsm.loop.simulation import check_memory
    from pmsm.studies.bound import bound_memory, posterior_crb

    check_output_file(out, suffixes=WRITE_FORMATS)
    check_count(runs, "--runs")
    if threads is not None:
        check_count(threads, "--threads")
    check_memory(bound_memory(scenario, runs, horizon), f"--runs {runs}", "lower --runs or --horizon")
    with Progress() as prog:
        prog.start(f"bound {scenario} {controller}/{estimator}", runs)
        res = posterior_crb(
            scenario,
            controller=controller,
            estimator=estimator,
            runs=runs,
            seed=seed,
            horizon_s=horizon,
            threads=threads,
            progress=lambda done, total: prog.update(done),
        )
        prog.finish()
    write_table(out, res.columns())
    s = res.summary()
    if as_json:
        typer.echo(json_text(s))
        return
    typer.echo(
        f"{res.scenario} {res.controller}/{res.estimator}: {res.used} runs x {res.horizon_s:g} s, seed {seed}"
        + (f" ({res.runs - res.used} diverged, left out)" if res.used < res.runs else "")
    )
    for label, sfx in (("t = 1..N", ""), ("t >= 0.25 s", "_settled")):
        if not math.isfinite(s[f"rmse_omega_bound{sfx}"]):
            continue  # a horizon shorter than 0.25 s has no settled part
        for name in ("omega", "theta"):
            typer.echo(
                f"  {label:<12} RMSE {name:<5} bound {_f(s[f'rmse_{name}_bound{sfx}'])} "
                f"± {_f(s[f'rmse_{name}_bound{sfx}_se'])}, {res.estimator} {_f(s[f'rmse_{name}{sfx}'])} "
                f"± {_f(s[f'rmse_{name}{sfx}_se'])}, efficiency {_f(s[f'efficiency_{name}{sfx}'])}"
            )
    if not res.model_is_truth:
        typer.echo("  note: the truth differs from model (3)/(4); the bound is the model's (docs/bound.md)")
    typer.echo(f"wrote {out}")
