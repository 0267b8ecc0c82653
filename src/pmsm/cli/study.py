"""``pmsm study run|status|export|diff`` and ``pmsm report``: studies as jobs, on the ``pmsm`` command line.

User errors are ``ValueError``s with one line, which :func:`pmsm.cli.app.main` prints with exit code 2.
"""

from __future__ import annotations

import datetime as _dt
import shlex
from pathlib import Path
from typing import Annotated

import typer

from pmsm.cli.app import command
from pmsm.io.console import json_text

__all__ = ["register", "study_app"]

study_app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Studies as jobs: run a study file, see where it stands, export it, compare two runs of it.",
)

SchedulerOpt = Annotated[
    str, typer.Option("--scheduler", help="local (this machine's threads), dask (a LocalCluster) or tcp://HOST:PORT")
]
WorkersOpt = Annotated[int | None, typer.Option("--workers", help="worker processes of --scheduler dask (default 2)")]
ThreadsOpt = Annotated[int | None, typer.Option("--threads", help="threads of --scheduler local (default: all cores)")]


@command("run", study_app)
def run_cmd(
    file: Annotated[Path, typer.Argument(help="study file (TOML)")],
    # text, not Path: Path("") is ".", and an empty --out must not make the current folder a store
    out: Annotated[str, typer.Option("--out", help="results folder (resumed if it holds this study)")],
    scheduler: SchedulerOpt = "local",
    workers: WorkersOpt = None,
    threads: ThreadsOpt = None,
    force: Annotated[bool, typer.Option("--force", help="replace a different study's results in --out")] = False,
    first_runs: Annotated[
        int | None, typer.Option("--first-runs", help="only the first N runs of every cell (a quick look or a check)")
    ] = None,
) -> None:
    """Run a study file into a results folder; rerun the same command to finish an interrupted study."""
    from pmsm.io.paths import check_output_dir
    from pmsm.studies.store import check_root
    from pmsm.studies.study import limit_runs, run_study_file
    from pmsm.studies.studyfile import load_study

    study = load_study(file)
    if first_runs is not None:
        study = limit_runs(study, first_runs)
    check_output_dir(check_root(out), inputs=[file])  # run_study_file checks the rest before the store exists
    res = run_study_file(study, out, scheduler=scheduler, workers=workers, threads=threads, force=force)
    typer.echo(
        f"{study.name}: {len(res.records)} cells complete in {out} ({res.runs_computed} runs computed now, "
        f"{res.wall_s:.1f} s); `pmsm report {shlex.quote(out)} --out report.html` renders it"
    )


def _duration(start: str | None, end: str | None) -> float | None:
    if not start or not end:
        return None
    return (_dt.datetime.fromisoformat(end) - _dt.datetime.fromisoformat(start)).total_seconds()


def _wall_s(manifest: dict, running: bool = False) -> tuple[float | None, int]:
    """The wall time of the invocations that wrote a store, from what the manifest recorded: the sum over those
    whose time is known (None if none is), and how many have none (killed: ``kill -9`` records no end).

    A running study's last invocation counts its time so far. A killed one's time is not guessed: 0 s beside
    cells done would be a wrong number, not an unknown one."""
    known, unknown = [], 0
    invs = manifest["invocations"]
    for i in invs:
        t = i.get("wall_s") or _duration(i["started"], i["ended"])
        if t is None and running and i is invs[-1]:
            t = _duration(i["started"], _dt.datetime.now(_dt.UTC).isoformat())
        if t is None:
            unknown += 1
        else:
            known.append(t)
    return (sum(known) if known else None), unknown


def _provenance(folder: Path, manifest: dict) -> dict:
    invs = manifest["invocations"]
    return {
        "path": str(folder),
        "study": manifest["study"]["name"],
        "study_sha256": manifest["study_sha256"],
        "created": manifest["created"],
        "completed": manifest["completed"],
        "wall_s": _wall_s(manifest)[0],
        "invocations": [
            {k: i.get(k) for k in ("started", "ended", "outcome", "scheduler", "workers", "threads", "host")}
            | {"git_commit": i.get("git_commit"), "versions": i.get("versions", {})}
            for i in invs
        ],
    }


@command("status", study_app)
def status_cmd(
    folder: Annotated[Path, typer.Argument(help="results folder of `pmsm study run`")],
    as_json: Annotated[bool, typer.Option("--json", help="print only a JSON object on stdout")] = False,
) -> None:
    """Where a study stands: cells done / partial / pending, runs done, wall time, and what produced it."""
    from pmsm.studies.store import Store

    store = Store.open(folder)
    cells = store.status()
    m = store.manifest
    counts = {s: sum(c["state"] == s for c in cells) for s in ("done", "partial", "pending")}
    runs_done = sum(c["runs_done"] for c in cells)
    runs = sum(c["runs"] for c in cells)
    invs = m["invocations"]
    running = store.is_running()
    wall, unknown = _wall_s(m, running)
    computed = [c["compute_s"] for c in cells if c["compute_s"] is not None]
    info = {
        "study": m["study"]["name"],
        "study_sha256": m["study_sha256"],
        "study_file": m["study_file"]["path"],
        "cells": len(cells),
        **counts,
        "runs_done": runs_done,
        "runs": runs,
        "wall_s": wall,
        "wall_s_unknown": unknown,
        "compute_s": sum(computed) if computed else None,
        "created": m["created"],
        "completed": m["completed"],
        "invocations": [
            {k: i.get(k) for k in ("started", "ended", "outcome", "scheduler", "workers", "host", "git_commit")}
            | {"pmsm": i.get("versions", {}).get("pmsm")}
            for i in invs
        ],
        "per_cell": cells,
    }
    info["running"] = running
    if as_json:
        typer.echo(json_text(info))
        return
    state = "complete" if counts["done"] == len(cells) else ("running" if running else "incomplete")
    typer.echo(f"study {info['study']!r} in {folder}: {state}")
    typer.echo(
        f"  cells: {counts['done']} done, {counts['partial']} partial, {counts['pending']} pending (of {len(cells)})"
    )
    typer.echo(f"  runs:  {runs_done} of {runs} ({100 * runs_done / runs:.1f}%)")
    killed = f"{unknown} invocation(s) killed before recording their time"
    if not invs:
        typer.echo(f"  wall time: none (no invocation recorded); created {m['created']}")
    elif wall is None:
        typer.echo(f"  wall time: unknown ({killed}); created {m['created']}")
    else:
        more = f", and unknown for {killed}" if unknown else ""
        typer.echo(f"  wall time: {wall:.1f} s over {len(invs) - unknown} invocation(s){more}; created {m['created']}")
    if info["compute_s"] is not None:
        typer.echo(f"  compute time of the {runs_done} stored runs: {info['compute_s']:.3g} s")

    def outcome(i: dict) -> str:
        if i["ended"]:
            return i["outcome"]
        return "running" if running and i is invs[-1] else "killed (no end time)"

    for i in invs:
        v = i.get("versions", {})
        typer.echo(
            f"  - {i['started']} .. {i['ended'] or '?'} {outcome(i)}: "
            f"pmsm {v.get('pmsm')} (git {i.get('git_commit') or 'unknown'}), python {v.get('python')}, "
            f"numba {v.get('numba')}, scheduler {i.get('scheduler')}, host {i.get('host')}"
        )
    for c in cells:
        if c["state"] != "done":
            typer.echo(f"  {c['state']:<8} {c['id']}: {c['runs_done']} of {c['runs']} runs")


@command("export", study_app)
def export_cmd(
    folder: Annotated[Path, typer.Argument(help="results folder of `pmsm study run`")],
    netcdf: Annotated[Path, typer.Option("--netcdf", help="netCDF file to write (.nc)")],
) -> None:
    """Export the per-run results as a netCDF file (dimensions scenario, estimator, controller, option, plant, run)."""
    from pmsm.io.paths import check_output_file
    from pmsm.studies.results import export_netcdf
    from pmsm.studies.store import Store

    check_output_file(netcdf, flag="--netcdf", suffixes=(".nc", ".netcdf", ".cdf"))
    if netcdf.suffix.lower() not in (".nc", ".netcdf", ".cdf"):
        raise ValueError(f"--netcdf {netcdf}: use a .nc file name")
    export_netcdf(folder, netcdf)
    cells = Store.open(folder).status()
    done = sum(c["state"] == "done" for c in cells)
    if done < len(cells):  # the others are NaN in the file: say so where a person looks
        note = f"note: {done} of {len(cells)} cells are complete; the others are NaN ('complete' says which)"
        typer.echo(note, err=True)
    typer.echo(f"wrote {netcdf}")


@command("diff", study_app)
def diff_cmd(
    first: Annotated[Path, typer.Argument(help="results folder of `pmsm study run`")],
    second: Annotated[Path, typer.Argument(help="another one, e.g. a rerun of the same study file")],
    as_json: Annotated[bool, typer.Option("--json", help="print only a JSON object on stdout")] = False,
) -> None:
    """Whether two stores hold the same runs, cell by cell and bit for bit (compute times aside): exit code 0
    when every cell of both is complete and identical, 1 when not. ``--json`` adds what produced each store."""
    from pmsm.studies.diff import compare_stores
    from pmsm.studies.store import Store

    a, b = Store.open(first), Store.open(second)
    res = compare_stores(a, b)
    n_cells = sum(len(res[k]) for k in ("identical", "differ", "only_a", "only_b", "incomplete"))
    match = len(res["identical"]) == n_cells
    if as_json:
        both = {"first": _provenance(first, a.manifest), "second": _provenance(second, b.manifest)}
        typer.echo(json_text({"match": match, "cells": n_cells, **res, **both}))
    else:
        same_study = a.manifest["study_sha256"] == b.manifest["study_sha256"]
        typer.echo(
            f"{len(res['identical'])} of {n_cells} cells identical run by run, {len(res['differ'])} differ"
            + ("" if same_study else " (the two stores hold different study files)")
        )
        for cell_id, what in res["differ"].items():
            typer.echo(f"  differs   {cell_id}: {'; '.join(what)}")
        for key, label in (("only_a", f"only in {first}"), ("only_b", f"only in {second}")):
            for cell_id in res[key]:
                typer.echo(f"  {label}: {cell_id}")
        for cell_id in res["incomplete"]:
            typer.echo(f"  not compared (not complete in both) {cell_id}")
    if not match:
        raise typer.Exit(1)


def report_cmd(
    folder: Annotated[Path, typer.Argument(help="results folder of `pmsm study run` or `pmsm compare --out`")],
    out: Annotated[Path, typer.Option("--out", help="HTML file to write")] = Path("report.html"),
    replay: Annotated[bool, typer.Option(help="replay each cell's worst run (speed and angle error)")] = True,
) -> None:
    """Write a self-contained HTML report of a study: tables, paired tests, loss survival curves, worst runs."""
    from pmsm.io.paths import check_output_file
    from pmsm.report.html import write_report

    check_output_file(out, suffixes=(".html", ".htm"))
    write_report(folder, out, replay=replay)
    typer.echo(f"wrote {out}")


def register(app: typer.Typer) -> None:
    """Add ``study`` and ``report`` to the ``pmsm`` app.

    Parameters
    ----------
    app : typer.Typer
        The ``pmsm`` app.
    """
    app.add_typer(study_app, name="study")
    command("report", app)(report_cmd)
