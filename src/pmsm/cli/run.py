"""The commands that run closed loops: ``scenarios``, ``compare``, ``simulate`` and ``estimate``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from pmsm.cli.app import SESSION, _print_table, command, fail
from pmsm.cli.options import (
    MAX_THREADS,
    ConfigOpt,
    CoptOpt,
    EoptOpt,
    HOpt,
    HorizonOpt,
    LamOpt,
    PlantOpt,
    QOpt,
    VOpt,
    WideOpt,
    _check_count,
    _config,
    _controller_options,
    _estimator_options,
    _horizons,
    _memory,
    _out_file,
    _registries,
    _steps,
    parse_names,
)
from pmsm.io.console import json_text


@command("scenarios")
def scenarios_cmd(
    show_format: Annotated[
        bool, typer.Option("--format", help="print the format of a scenario file (every key, what it means)")
    ] = False,
) -> None:
    """List the scenarios, estimators, controllers and plants, with one-line descriptions.

    A scenario of your own is a TOML file given wherever a scenario name goes (--scenario FILE.toml, a study
    file's scenarios); `pmsm scenarios --format` prints its format, docs/scenarios.md explains it.
    """
    if show_format:
        from pmsm.truth.scenarios import FORMAT

        typer.echo(FORMAT, nl=False)
        return
    reg = _registries()
    for title, what in (("scenarios", "scenario"), ("estimators", "estimator"), ("controllers", "controller"),
                        ("plants", "plant")):  # fmt: skip
        table = reg[what]
        typer.echo(f"{title}:")
        described = {n: s.description for n, s in table.items()} if what == "scenario" else table.descriptions()
        for name, desc in described.items():
            typer.echo(f"  {name:<18} {desc}")


def _compare_table(scenario: str, records: list[dict], wide: bool, pole_pairs: float) -> None:
    """One scenario's records as a table: every per-cell figure of ``--json`` that a table can show (``--wide``
    shows them all; a narrow terminal drops the higher ranks first). Speeds are electrical rad/s with the
    shaft's rpm beside them (``pole_pairs`` of the drive configuration)."""
    from pmsm.io.console import Column
    from pmsm.loop.columns import columns_for

    r0 = records[0]
    options = any(r.get("option", "default") != "default" for r in records)
    plants = len({r.get("plant") for r in records}) > 1
    ctx = {"pole_pairs": pole_pairs}
    figures = columns_for("cli", records)
    spec: list[tuple[Column, Any]] = [
        (Column("controller", 0, "<"), lambda r: r["controller"]),
        (Column("estimator", 0, "<"), lambda r: r["estimator"]),
        *([(Column("option", 0, "<"), lambda r: r["option"])] if options else []),
        *([(Column("plant", 3, "<"), lambda r: str(r["plant"]))] if plants else []),
        *[(Column(f.header, f.views["cli"]), lambda r, f=f: f.cell(r, ctx)) for f in figures],
    ]
    rows = [[cell(r) for _, cell in spec] for r in records]
    title = f"{scenario}: {r0['runs']} runs x {r0['horizon_s']:g} s, seed {r0['seed']}, q = {r0['q']:g}"
    _print_table(title, [c for c, _ in spec], rows, wide)


def _cells(scs: list[str], ests: list[str], ctrls: list[str]) -> list[tuple[str, str, str]]:
    return [(sc, ctrl, est) for sc in scs for est in ests for ctrl in ctrls]


@command("compare")
def compare_cmd(
    scenario: Annotated[
        str, typer.Option(help="scenario names or .toml paths, comma-separated, or 'all' (the library) or 'seed'")
    ] = "all",
    controller: Annotated[str, typer.Option(help="controller name(s), comma-separated")] = "pi",
    estimator: Annotated[str, typer.Option(help="estimator name(s), comma-separated")] = "ekf,gsf",
    plant: PlantOpt = None,
    runs: Annotated[int, typer.Option(help="Monte Carlo runs per cell")] = 1000,
    horizon: HorizonOpt = None,
    seed: Annotated[int, typer.Option(help="study seed; run i uses the noise of (seed, i)")] = 0,
    q: QOpt = 1e-4,
    v: VOpt = None,
    h: HOpt = None,
    lam: LamOpt = None,
    copt: CoptOpt = None,
    eopt: EoptOpt = None,
    threads: Annotated[int | None, typer.Option(help="worker threads (default: all cores)")] = None,
    config: ConfigOpt = None,
    # text, not Path: Path("") is ".", and an empty --out must not make the current folder a store
    out: Annotated[str | None, typer.Option(help="results folder (a study store; resumed if interrupted)")] = None,
    force: Annotated[bool, typer.Option("--force", help="replace a different study's results in --out")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="print only a JSON list of records on stdout")] = False,
    wide: WideOpt = False,
) -> None:
    """Monte Carlo comparison: a table per scenario (or JSON records) of loss, wrong direction, RMSE, NEES."""
    scs = parse_names(scenario, "scenario", flag="--scenario", allow_all=True)
    ctrls = parse_names(controller, "controller", flag="--controller")
    ests = parse_names(estimator, "estimator", flag="--estimator")
    if plant is not None:
        parse_names(plant, "plant", flag="--plant", many=False)
    _check_count("--runs", runs, 1)
    if threads is not None:
        _check_count("--threads", threads, 1, MAX_THREADS)
    cfg = _config(config)
    _steps(_horizons(horizon, scs), cfg)
    from pmsm.io.checks import check_number, check_seed
    from pmsm.loop.simulation import study_memory

    check_seed(seed, "--seed")
    check_number(q, "--q")
    _memory(study_memory(runs), f"--runs {runs}", "lower --runs (a later call can continue with other run indices)")
    options = _controller_options(ctrls, {"v": v, "h": h, "lam": lam}, copt, cfg)
    eoptions = _estimator_options(ests, eopt, cfg)
    if out is not None:
        from pmsm.io.paths import check_output_dir
        from pmsm.studies.store import check_root

        check_output_dir(check_root(out), flag="--out", inputs=[config] if config else [])
    import tempfile

    from pmsm.studies.study import run_study_file
    from pmsm.studies.studyfile import study_from_grid

    # the command line as a study grid, run through the same store as `pmsm study run`
    grid = [(c, options[c]) for c in ctrls]
    est_grid = [{"estimator": e, **eoptions[e]} if eoptions[e] else e for e in ests]
    study = study_from_grid(scs, est_grid, grid, runs=runs, horizon_s=horizon, seed=seed, q=q, plant=plant, config=cfg)
    with tempfile.TemporaryDirectory(prefix="pmsm-compare-") as tmp:
        try:
            records = run_study_file(study, out if out is not None else tmp, threads=threads, force=force).records
        except KeyboardInterrupt as e:
            if out is None:  # the chunks were in a temporary folder
                e.kept = "no file was written (--out DIR keeps every finished chunk)"
            raise
    if as_json:
        typer.echo(json_text(records))
        return
    for sc in dict.fromkeys(r["scenario"] for r in records):  # a scenario file's records carry its own name
        _compare_table(sc, [r for r in records if r["scenario"] == sc], wide, cfg.motor.p)


_TRAJECTORY_SUFFIXES = (".csv", ".parquet", ".mat")


@command("simulate")
def simulate_cmd(
    scenario: Annotated[str, typer.Option(help="scenario name")] = "seed-ptheta-1",
    controller: Annotated[str, typer.Option(help="controller name")] = "pi",
    estimator: Annotated[str, typer.Option(help="estimator name")] = "ekf",
    plant: PlantOpt = None,
    seed: Annotated[int, typer.Option(help="study seed")] = 0,
    run: Annotated[int, typer.Option(help="run index within the study (same noise as in compare)")] = 0,
    horizon: HorizonOpt = None,
    q: QOpt = 1e-4,
    v: VOpt = None,
    h: HOpt = None,
    lam: LamOpt = None,
    copt: CoptOpt = None,
    eopt: EoptOpt = None,
    config: ConfigOpt = None,
    out: Annotated[Path, typer.Option(help="trajectory file (.csv, .parquet or .mat)")] = Path("run.csv"),
    plot: Annotated[Path | None, typer.Option(help="figure file (.png, .pdf, .svg)")] = None,
) -> None:
    """Simulate one closed-loop run and write its trajectories (true and estimated states, variances, inputs)."""
    parse_names(scenario, "scenario", flag="--scenario", many=False)
    parse_names(controller, "controller", flag="--controller", many=False)
    parse_names(estimator, "estimator", flag="--estimator", many=False)
    if plant is not None:
        parse_names(plant, "plant", flag="--plant", many=False)
    from pmsm.io.checks import check_index, check_number, check_seed
    from pmsm.loop.simulation import trajectory_memory

    check_seed(seed, "--seed")
    check_index(run, "--run")
    check_number(q, "--q")
    cfg = _config(config)
    n = _steps(_horizons(horizon, [scenario]), cfg)
    inputs = (config,) if config else ()
    _out_file(out, suffixes=_TRAJECTORY_SUFFIXES, inputs=inputs)
    if plot is not None:
        _out_file(plot, flag="--plot", suffixes=(".png", ".pdf", ".svg"), inputs=(*inputs, out))
    copies = 1 + (out.suffix.lower() != ".csv") + (4 if plot is not None else 0)  # writers' and the figure's copies
    _memory(trajectory_memory(n, copies), f"a horizon of {n} samples", "choose a shorter --horizon")
    options = _controller_options([controller], {"v": v, "h": h, "lam": lam}, copt, cfg)[controller]
    eoptions = _estimator_options([estimator], eopt, cfg)[estimator]
    from pmsm.io.files import write_table
    from pmsm.loop.simulation import simulate
    from pmsm.model.params import rpm

    tr = simulate(
        scenario, estimator=estimator, controller=controller, plant=plant, horizon_s=horizon, seed=seed, run=run,
        q=q, config=cfg, controller_options=options, estimator_options=eoptions,
    )  # fmt: skip
    write_table(out, tr.data)
    SESSION.kept = f"{out} was written"
    m = tr.metrics
    typer.echo(
        f"{scenario} {controller}/{estimator} seed {seed} run {run}: loss {m['loss']:.4g} "
        f"(speed {m['speed_loss']:.4g}, input energy {m['input_energy']:.4g}), "
        f"RMSE omega {m['rmse_omega']:.3g} rad/s ({float(rpm(m['rmse_omega'], cfg.motor.p)):.3g} rpm), "
        f"RMSE theta {m['rmse_theta']:.3g} rad, "
        f"wrong direction {'yes' if m['wrong_direction'] else 'no'}, diverged {'yes' if m['diverged'] else 'no'}"
    )
    typer.echo(f"wrote {out}")
    if plot is not None:
        from pmsm.report.figures import plot_trajectory

        title = f"{scenario}, {controller}/{estimator}, seed {seed}, run {run}"
        plot_trajectory(tr, plot, title=title, pole_pairs=cfg.motor.p)
        typer.echo(f"wrote {plot}")


@command("estimate")
def estimate_cmd(
    recorded: Annotated[
        Path,
        typer.Argument(
            help="recorded data (.csv, .parquet or .mat): t, i_alpha, i_beta, u_alpha, u_beta, or a file written "
            "by `pmsm simulate` (its measured y_alpha, y_beta are used)"
        ),
    ],
    estimator: Annotated[str, typer.Option(help="estimator name")] = "ekf",
    scenario: Annotated[str, typer.Option(help="scenario whose prior and noise model to use")] = "seed-ptheta-1",
    eopt: EoptOpt = None,
    config: ConfigOpt = None,
    out: Annotated[Path, typer.Option(help="output file (.csv, .parquet or .mat)")] = Path("estimates.csv"),
    resample: Annotated[
        bool, typer.Option("--resample", help="interpolate a recording not sampled at the drive's dt onto dt")
    ] = False,
    keep_going: Annotated[
        bool, typer.Option("--keep-going", help="write the estimates even if the filter diverges (NaN from there)")
    ] = False,
) -> None:
    """Run an estimator offline on recorded data (row k: y_k and the u_k applied from k to k+1); writes the
    belief and, for estimators that publish them, T_L_hat, var_T_L (load-aware) and mirror_mass."""
    parse_names(estimator, "estimator", flag="--estimator", many=False)
    parse_names(scenario, "scenario", flag="--scenario", many=False)
    cfg = _config(config)
    eoptions = _estimator_options([estimator], eopt, cfg)[estimator]
    inputs = (recorded, config) if config else (recorded,)
    _out_file(out, suffixes=_TRAJECTORY_SUFFIXES, inputs=inputs)
    from pmsm.io.files import write_table
    from pmsm.io.recorded import read_recorded
    from pmsm.io.timebase import RESAMPLE_ROW_BYTES, check_time_step, read_memory, resampled_rows
    from pmsm.io.timebase import resample as resample_recording
    from pmsm.loop.simulation import diverged_at, estimate_offline, offline_memory

    _memory(read_memory(recorded), f"reading {recorded}", "split the recording into smaller files")
    rec = read_recorded(recorded)
    dt = cfg.motor.dt
    if resample:
        n = resampled_rows(rec, dt, name=str(recorded))  # the grid and the filter over it, before either is built
        need = n * RESAMPLE_ROW_BYTES + offline_memory(n)
        _memory(need, f"resampling {recorded} onto {n} samples", "resample a shorter span (split the recording)")
        rec = resample_recording(rec, dt)
    else:
        check_time_step(rec, dt, name=str(recorded))
    _memory(offline_memory(len(rec)), f"filtering {len(rec)} samples", "split the recording into smaller files")
    xh, Ph, _, aux = estimate_offline(
        rec.y, rec.u, estimator=estimator, scenario=scenario, config=cfg, return_aux=True, estimator_options=eoptions
    )
    bad = diverged_at(xh, Ph)
    if bad is not None and not keep_going:
        fail(
            f"the {estimator} diverged at data row {bad + 1} (t = {rec.t[bad]:.6g} s): its estimate is not finite "
            f"from there; check the recording near that row, or pass --keep-going to write the rows anyway"
        )
    cols = {"t": rec.t}
    for k, name in enumerate(("i_alpha", "i_beta", "omega", "theta")):
        cols[name] = xh[:, k]
    for k, name in enumerate(("i_alpha", "i_beta", "omega", "theta")):
        cols[f"var_{name}"] = Ph[:, k, k]
    import numpy as np

    from pmsm.plugins.contracts import AUX

    for k, name in enumerate(AUX):  # what the estimator publishes beside its belief (load, mirror mass)
        if np.isfinite(aux[:, k]).any():
            cols[name] = aux[:, k]
    write_table(out, cols)
    typer.echo(f"wrote {out} ({len(rec)} rows; measured currents from {', '.join(rec.measured)})")
    if bad is not None:
        typer.echo(f"warning: the filter diverged at data row {bad + 1}; the rows from there are not finite", err=True)
