"""The ``pmsm`` command line (typer).

Contract (:func:`main`): every user error (a bad name, number, file, path, size or configuration) is one
line on stderr, ``error: ...``, with exit code 2 and no traceback, and is found before any work starts, so
that it never lands after a progress line and never leaves a file behind. Ctrl-C prints one line,
``interrupted; <what was kept>``, exit code 130. Progress goes to stderr (:mod:`pmsm.console`), results
to stdout, so ``--json`` output stays parseable.

Start-up: this module imports only typer; a command imports what it needs when it runs (numba, the
plug-ins it uses, pyarrow, matplotlib), and names and descriptions come from the light registries
(:mod:`pmsm.registry`). ``benchmarks/startup.py`` measures it.

Other modules may add commands to :data:`app` and use :class:`UserError`, :func:`fail`, :func:`parse_names`
and :func:`command` (which turns Ctrl-C into the one-line message); the reusable checks are library
functions: :mod:`pmsm.paths` (output paths) and :func:`pmsm.simulation.check_memory`.
"""

from __future__ import annotations

import functools
import itertools
import math
import re
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from pmsm import __version__
from pmsm.console import INTERRUPT, json_text

__all__ = ["UserError", "app", "command", "fail", "main", "parse_names", "parse_values"]

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    help="Sensorless PMSM drives: Monte Carlo studies of Bayesian estimators and (dual) LQG control.",
)

#: exit codes: user error, interrupted (128 + SIGINT, as a shell reports it)
EXIT_USER, EXIT_INTERRUPTED = 2, 130
MAX_THREADS = 256


class UserError(Exception):
    """A problem with what the user gave; printed as one line, exit code 2."""


class CommandInterruptedError(Exception):
    """Ctrl-C inside a command (click would print a bare newline for a KeyboardInterrupt)."""


class _Session:
    """What an interruption leaves behind, kept up to date by the running command for the Ctrl-C line."""

    kept = "nothing was written"
    interrupted = False  # a Ctrl-C arrived (numba's compiler can swallow the KeyboardInterrupt, then fail)


SESSION = _Session()


def fail(msg: str) -> None:
    """Stop the command with one line on stderr and exit code 2 (:class:`UserError`, caught by :func:`main`).

    Parameters
    ----------
    msg : str
        What is wrong and how to mend it.
    """
    raise UserError(msg)


def command(name: str, target: typer.Typer | None = None) -> Callable:
    """``app.command(name)`` (or ``target``'s) whose Ctrl-C becomes :class:`CommandInterruptedError`.

    One line in :func:`main`; a ``KeyboardInterrupt`` that carries ``kept`` (a study's) says what was kept.

    Parameters
    ----------
    name : str
        The command's name.
    target : typer.Typer, optional
        The app to register it in (default the ``pmsm`` app).

    Returns
    -------
    callable
        The decorator.
    """

    def register(fn: Callable) -> Callable:
        @functools.wraps(fn)
        def run(*args: Any, **kwargs: Any) -> Any:
            SESSION.kept = "nothing was written"
            try:
                return fn(*args, **kwargs)
            except KeyboardInterrupt as e:
                if getattr(e, "kept", None):
                    SESSION.kept = e.kept
                raise CommandInterruptedError() from None

        return (target or app).command(name)(run)

    return register


def _version(value: bool) -> None:
    if value:
        typer.echo(f"pmsm {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="print the version and exit")
    ] = False,
) -> None:
    """Sensorless PMSM drives: Monte Carlo studies of Bayesian estimators and (dual) LQG control."""


# --- parsing: one parser for each kind of option, in every command ---------------------------------------------


def _registries() -> dict[str, Any]:
    from pmsm.controllers import CONTROLLERS
    from pmsm.estimators import ESTIMATORS
    from pmsm.registry import PLANTS
    from pmsm.scenarios import SCENARIOS

    return {"scenario": SCENARIOS, "estimator": ESTIMATORS, "controller": CONTROLLERS, "plant": PLANTS}


def parse_names(value: str, what: str, *, flag: str, many: bool = True, allow_all: bool = False) -> list[str]:
    """Names from ``--flag a,b`` checked against the registry of ``what`` (close names suggested).

    Parameters
    ----------
    value : str
        The option's text.
    what : str
        ``scenario``, ``estimator``, ``controller`` or ``plant``: which registry.
    flag : str
        The option, for the messages.
    many : bool
        Allow a comma-separated list.
    allow_all : bool
        Accept ``all``: every registered name.

    Returns
    -------
    list of str
        The names (for scenarios: library names or scenario-file paths).
    """
    from pmsm.registry import unknown_name

    table = _registries()[what]
    if what == "scenario":
        return _scenario_names(value, flag, many)
    if allow_all and value.strip() == "all":
        return list(table)
    names = [v.strip() for v in value.split(",")]
    if not value.strip() or not all(names):
        fail(f"{flag} takes {what} names separated by commas, got {value!r}; choose from {', '.join(table)}")
    if not many and len(names) > 1:
        fail(f"{flag} takes one {what}, got {len(names)} ({value}); run the command once per {what}")
    for n in names:
        if n not in table:
            fail(f"{flag}: " + unknown_name(what, n, tuple(table)))
        if names.count(n) > 1:
            fail(f"{flag}: {what} {n!r} is given twice; name each once")
    return names


def _scenario_names(value: str, flag: str, many: bool) -> list[str]:
    """Library names, paths of scenario files (``.toml``), or a group of the library: ``all`` or ``seed``."""
    from pmsm.registry import unknown_name
    from pmsm.scenarios import SCENARIOS, get_scenario, scenario_names

    if value.strip() in ("all", "seed"):
        if not many:
            fail(f"{flag} takes one scenario here, not the group {value.strip()!r}")
        return scenario_names(value.strip())
    names = [v.strip() for v in value.split(",")]
    if not value.strip() or not all(names):
        fail(f"{flag} takes scenario names or .toml paths separated by commas, got {value!r}")
    if not many and len(names) > 1:
        fail(f"{flag} takes one scenario, got {len(names)} ({value}); run the command once per scenario")
    for n in names:
        if n not in SCENARIOS and not (n.endswith(".toml") or Path(n).is_file()):
            fail(f"{flag}: " + unknown_name("scenario", n, tuple(SCENARIOS)) + ", all, seed, or a .toml file")
        get_scenario(n)  # a file is read and checked here: one line naming the file and the key
        if names.count(n) > 1:
            fail(f"{flag}: scenario {n!r} is given twice; name each once")
    return names


def _horizons(horizon: float | None, scenarios: list[str]) -> float:
    """The longest horizon the command will run: ``--horizon``, else the scenarios' own."""
    from pmsm.scenarios import get_scenario

    return horizon if horizon is not None else max(get_scenario(s).horizon_s for s in scenarios)


#: The LQ controllers' options: flag, keyword, type and what it is (their ranges are the controllers' own).
LQ_OPTIONS = (("--v", "v", float, "input weight v"), ("--h", "h", int, "horizon h in samples"),
              ("--lambda", "lam", float, "dual weight lambda"))  # fmt: skip
_INT = re.compile(r"^[+-]?\d+$")


def parse_values(flag: str, text: str, kind: type, *, many: bool) -> list[float | int]:
    """The number(s) of ``--flag text``: one, or comma-separated when ``many`` (``pmsm tune``'s grids).

    Integers must be written as integers (``--h 2.5`` is refused, never truncated).

    Parameters
    ----------
    flag : str
        The option, for the messages.
    text : str
        The option's text.
    kind : type
        ``int`` or ``float``.
    many : bool
        Allow a comma-separated list.

    Returns
    -------
    list of float or int
        The values.
    """
    items = [x.strip() for x in text.split(",")]
    shape = "comma-separated numbers" if many else "one number"
    if not text.strip() or not all(items):
        fail(f"{flag} takes {shape}, got {text!r}")
    if not many and len(items) > 1:
        fail(f"{flag} takes one number here, got {text!r} (grids of values are for `pmsm tune`)")
    out: list[float | int] = []
    for x in items:
        if kind is int:
            if not _INT.match(x):
                fail(f"{flag} takes whole numbers, got {x!r}")
            out.append(int(x))
        else:
            try:
                out.append(float(x))
            except ValueError:
                fail(f"{flag} takes {shape}, got {x!r}")
    if len(set(out)) < len(out):
        fail(f"{flag} repeats a value in {text!r}; give each value once")
    return out


#: The option flag of each kind of plug-in, with an example for its messages.
_OPTION_FLAGS = {"estimator": ("--eopt", "particles=512"), "controller": ("--copt", "Pi=3")}


def _option_values(what: str, names: list[str], given: list[str] | None) -> dict[str, float | int]:
    """The ``--eopt`` / ``--copt NAME=VALUE`` options, each a number and an option of one of ``names`` (the
    estimators or controllers the command runs); close names are suggested for a misspelt one."""
    from pmsm.registry import close_names

    flag, example = _OPTION_FLAGS[what]
    table = _registries()[what]
    values: dict[str, float | int] = {}
    for text in given or []:
        name, sep, value = text.partition("=")
        name, value = name.strip(), value.strip()
        if not sep or not name or not value:
            fail(f"{flag} takes NAME=VALUE (e.g. {flag} {example}), got {text!r}")
        if name in values:
            fail(f"{flag} {name} is given twice; give each option once")
        known = sorted({o for n in names for o in table[n].options})
        if name not in known:
            near = close_names(name, known)
            hint = f"did you mean {' or '.join(near)}? " if near else ""
            fail(
                f"{flag} {name}: not an option of {what}(s) {', '.join(names)}; {hint}"
                f"their options are {', '.join(known) or 'none'}"
            )
        values[name] = parse_values(f"{flag} {name}", value, int if _INT.match(value) else float, many=False)[0]
    return values


def _per_plugin(what: str, names: list[str], values: dict[str, float | int], config: Any) -> dict[str, dict]:
    """Per plug-in, the options of ``values`` it takes, validated by the plug-in itself (``make_params``)."""
    table = _registries()[what]
    out = {}
    for n in names:
        opts = {k: v for k, v in values.items() if k in table[n].options}
        table[n].make_params(config, **opts)  # ValueError: one line naming the option
        out[n] = opts
    return out


def _estimator_options(estimators: list[str], given: list[str] | None, config: Any) -> dict[str, dict]:
    """Per estimator, the ``--eopt NAME=VALUE`` options it takes, each validated by the estimator itself."""
    return _per_plugin("estimator", estimators, _option_values("estimator", estimators, given), config)


def _controller_options(
    controllers: list[str], given: dict[str, str | None], copt: list[str] | None, config: Any
) -> dict[str, dict]:
    """Per controller, the options it takes from ``--v/--h/--lambda`` (``given``, by keyword) and from
    ``--copt NAME=VALUE`` (the PI gains ``Pi``, ``Ii``, ``Pu``, ``Iu``, or any controller option), each validated
    by the controller itself; an option set both ways is refused."""
    from pmsm.controllers import CONTROLLERS

    values = {}
    for flag, key, kind, _ in LQ_OPTIONS:
        text = given[key]
        if text is None:
            continue
        if not any(key in CONTROLLERS[c].options for c in controllers):
            fail(f"{flag} is not used by controller(s) {', '.join(controllers)}; drop it")
        values[key] = parse_values(flag, text, kind, many=False)[0]
    for key, value in _option_values("controller", controllers, copt).items():
        if key in values:
            flag = next(f for f, k, _, _ in LQ_OPTIONS if k == key)
            fail(f"--copt {key} and {flag} both set {key}; give it once")
        values[key] = value
    return _per_plugin("controller", controllers, values, config)


def _config(path: Path | None) -> Any:
    from pmsm.params import DriveConfig, load_config

    return DriveConfig() if path is None else load_config(path)


def _check_count(flag: str, value: int, lo: int, hi: int | None = None) -> None:
    if value < lo or (hi is not None and value > hi):
        fail(f"{flag} must be {'from ' + str(lo) + ' to ' + str(hi) if hi else '>= ' + str(lo)}, got {value}")


def _steps(horizon: float, config: Any) -> int:
    from pmsm.simulation import horizon_steps

    try:
        return horizon_steps(horizon, config.motor.dt)
    except ValueError as e:
        raise UserError(f"--{e}") from None  # the library's message starts with "horizon"


def _memory(need: int, what: str, fix: str) -> None:
    from pmsm.simulation import check_memory

    check_memory(need, what, fix)


def _out_file(path: Path, *, flag: str = "--out", suffixes: tuple[str, ...], inputs: tuple = ()) -> Path:
    from pmsm.paths import check_output_file

    return check_output_file(path, flag=flag, suffixes=suffixes, inputs=inputs)


def _progress():
    from pmsm.console import Progress

    return Progress()


def _chunk(runs: int, n_steps: int, threads: int | None) -> int:
    """Runs per chunk for the CLI: progress about 20 times per cell and at most ~5e6 steps between
    updates, so that the bar moves and Ctrl-C is answered within seconds (results do not depend on it)."""
    from pmsm.engine import default_threads

    t = threads or default_threads()
    return max(t, min(512, runs // 20, int(5e6 // max(n_steps, 1))))


# Options shared by several commands (one definition each, so their help cannot drift apart)
PlantOpt = Annotated[str | None, typer.Option("--plant", help="plant (simulated truth); default: the scenario's")]
HorizonOpt = Annotated[float | None, typer.Option("--horizon", help="horizon in seconds (default: the scenario's)")]
QOpt = Annotated[float, typer.Option("--q", help="input weight in the loss L = J_omega + q J_u")]
VOpt = Annotated[str | None, typer.Option("--v", help="LQ input weight (Upsilon = v I, > 0)")]
HOpt = Annotated[str | None, typer.Option("--h", help="LQ horizon in samples (1 to 1000)")]
LamOpt = Annotated[str | None, typer.Option("--lambda", help="dual-term weight (>= 0)")]
EoptOpt = Annotated[
    list[str] | None,
    typer.Option("--eopt", help="an estimator option NAME=VALUE, e.g. particles=512 (repeat for several)"),
]
CoptOpt = Annotated[
    list[str] | None,
    typer.Option("--copt", help="a controller option NAME=VALUE, e.g. the PI gain Pi=3 (repeat for several)"),
]
ConfigOpt = Annotated[Path | None, typer.Option("--config", help="drive configuration JSON (motor, noise, limit)")]
WideOpt = Annotated[bool, typer.Option("--wide", help="show every column, however wide the table")]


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
        from pmsm.scenarios import FORMAT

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


def _fmt(x: float | None, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "nan"
    return f"{x:.{digits}g}"


def _print_table(title: str, columns: list, rows: list[list[str]], wide: bool) -> None:
    from pmsm.console import render_table, table_width

    typer.echo(render_table(title, columns, rows, width=table_width(), wide=wide))


def _pm(mean: float, sem: float) -> str:
    return f"{_fmt(mean)} ± {_fmt(sem, 2)}"


def _rate_ci(rate: float, ci: list[float]) -> str:
    return f"{100 * rate:.2f}% [{100 * ci[0]:.2f}, {100 * ci[1]:.2f}]"


def _compare_table(scenario: str, records: list[dict], wide: bool, pole_pairs: float) -> None:
    """One scenario's records as a table: every per-cell figure of ``--json`` that a table can show (``--wide``
    shows them all; a narrow terminal drops the higher ranks first). Speeds are electrical rad/s with the
    shaft's rpm beside them (``pole_pairs`` of the drive configuration)."""
    from pmsm.console import Column
    from pmsm.params import rpm

    r0 = records[0]
    lock = all("lost_lock" in r for r in records)  # rows stored before the engine recorded lost lock have none
    options = any(r.get("option", "default") != "default" for r in records)
    plants = len({r.get("plant") for r in records}) > 1

    def shaft(omega: float) -> float:
        return float(rpm(omega, pole_pairs))

    spec: list[tuple[Column, Any]] = [
        (Column("controller", 0, "<"), lambda r: r["controller"]),
        (Column("estimator", 0, "<"), lambda r: r["estimator"]),
        *([(Column("option", 0, "<"), lambda r: r["option"])] if options else []),
        *([(Column("plant", 3, "<"), lambda r: str(r["plant"]))] if plants else []),
        (Column("loss mean ± s.e.", 0), lambda r: _pm(r["loss_mean"], r["loss_sem"])),
        (Column("median", 3), lambda r: _fmt(r["loss_median"])),
        (Column("p95", 6), lambda r: _fmt(r["loss_p95"])),
        (Column("wrong dir.", 1), lambda r: str(r["wrong_direction"])),
        (Column("rate [95% CI]", 2), lambda r: _rate_ci(r["wrong_direction_rate"], r["wrong_direction_ci95"])),
        *(
            [
                (Column("lost lock", 4), lambda r: str(r["lost_lock"])),
                (Column("lock rate [95% CI]", 5), lambda r: _rate_ci(r["lost_lock_rate"], r["lost_lock_ci95"])),
                (Column("lost-lock s", 9), lambda r: _fmt(r["lost_lock_s_mean"], 3)),
            ]
            if lock
            else []
        ),
        (Column("diverged", 4), lambda r: str(r["diverged"])),
        (Column("speed loss ± s.e.", 7), lambda r: _pm(r["speed_loss_mean"], r["speed_loss_sem"])),
        (Column("input energy", 9), lambda r: _fmt(r["input_energy_mean"])),
        (Column("RMSE ω rad/s (rpm)", 5), lambda r: f"{_fmt(r['rmse_omega'], 3)} ({_fmt(shaft(r['rmse_omega']), 3)})"),
        (Column("RMSE θ", 5), lambda r: _fmt(r["rmse_theta"], 3)),
        (Column("NEES", 7), lambda r: _fmt(r["nees_mean"], 3)),
        (Column("NIS", 8), lambda r: _fmt(r["nis_mean"], 3)),
        (Column("wall s", 10), lambda r: _fmt(r["wall_s"], 3)),
        (Column("steps/s", 8), lambda r: f"{r['steps_per_s'] / 1e6:.2f}M"),
    ]  # fmt: skip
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
    from pmsm.simulation import check_seed, study_memory

    check_seed(seed)
    if not (math.isfinite(q) and q >= 0):
        fail(f"--q must be a finite number >= 0, got {q:g}")
    _memory(study_memory(runs), f"--runs {runs}", "lower --runs (a later call can continue with other run indices)")
    options = _controller_options(ctrls, {"v": v, "h": h, "lam": lam}, copt, cfg)
    eoptions = _estimator_options(ests, eopt, cfg)
    if out is not None:
        from pmsm.paths import check_output_dir
        from pmsm.store import check_root

        check_output_dir(check_root(out), flag="--out", inputs=[config] if config else [])
    import tempfile

    from pmsm.study import run_study_file
    from pmsm.studyfile import study_from_grid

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
    from pmsm.simulation import check_index, trajectory_memory

    check_index(seed, "--seed")
    check_index(run, "--run")
    if not (math.isfinite(q) and q >= 0):
        fail(f"--q must be a finite number >= 0, got {q:g}")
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
    from pmsm.io import write_table
    from pmsm.params import rpm
    from pmsm.simulation import simulate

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
        from pmsm.plotting import plot_trajectory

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
    from pmsm.io import RESAMPLE_ROW_BYTES, check_time_step, read_memory, read_recorded, resampled_rows, write_table
    from pmsm.io import resample as resample_recording
    from pmsm.simulation import diverged_at, estimate_offline, offline_memory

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

    from pmsm.plugins import AUX

    for k, name in enumerate(AUX):  # what the estimator publishes beside its belief (load, mirror mass)
        if np.isfinite(aux[:, k]).any():
            cols[name] = aux[:, k]
    write_table(out, cols)
    typer.echo(f"wrote {out} ({len(rec)} rows; measured currents from {', '.join(rec.measured)})")
    if bad is not None:
        typer.echo(f"warning: the filter diverged at data row {bad + 1}; the rows from there are not finite", err=True)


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
    from pmsm.registry import unknown_name

    parse_names(controller, "controller", flag="--controller", many=False)
    parse_names(estimator, "estimator", flag="--estimator", many=False)
    scs = parse_names(scenario, "scenario", flag="--scenario", allow_all=True)
    from pmsm.controllers import CONTROLLERS
    from pmsm.simulation import check_seed, study_memory
    from pmsm.tuning import OBJECTIVES, tune

    if objective not in OBJECTIVES:
        fail("--objective: " + unknown_name("objective", objective, OBJECTIVES))
    if seed == 0:
        fail("--seed 0 is the study seed; tune on another seed (default 1000) so tuning and study runs differ")
    check_seed(seed)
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
    from pmsm.params import DriveConfig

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
    from pmsm.console import Column

    keys = [c for c in records[0] if c not in ("controller", "estimator", "seed", "runs")]
    cols = [Column(c, 0 if c in grid or c == "score" else (2 if c.endswith(":wrong_direction") else 1)) for c in keys]
    rows = [[_fmt(r[c]) if isinstance(r[c], float) else str(r[c]) for c in keys] for r in records]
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
    from pmsm.simulation import study_memory

    _check_count("--batch-runs", batch_runs, 1)
    _check_count("--steps", steps, 4, BENCH_MAX_STEPS)
    _memory(study_memory(batch_runs), f"--batch-runs {batch_runs}", "lower --batch-runs")
    ctrls = parse_names(controllers, "controller", flag="--controllers") if controllers.strip() else []
    ests = parse_names(estimators, "estimator", flag="--estimators")
    from pmsm.bench import bench_batch, bench_single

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


def _register_others() -> None:
    from pmsm.cli_bound import bound_cmd
    from pmsm.cli_drive import drive_cmd
    from pmsm.cli_study import register

    command("bound")(bound_cmd)
    command("drive")(drive_cmd)
    register(app)
    from pmsm.cli_export import export_cmd  # pmsm export: the estimator and controller as C (issue 23)

    command("export")(export_cmd)


_register_others()


# --- the entry point -----------------------------------------------------------------------------------------------


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split()) if str(e).strip() else type(e).__name__
    return text if len(text) <= 400 else text[:397] + "..."


def _given(args: list[str], opts: list[str]) -> str | None:
    """The text given on the command line for an option (``--opt value`` or ``--opt=value``; the last one given
    wins, as for click)."""
    for i, a in reversed(list(enumerate(args))):
        for o in opts:
            if a == o and i + 1 < len(args):
                return args[i + 1]
            if a.startswith(o + "="):
                return a[len(o) + 1 :]
    return None


_KINDS = (("integer", "a whole number"), ("float", "a number"), ("number", "a number"), ("bool", "true or false"))


def _click_message(e: Exception, args: list[str]) -> str:
    """A click usage error in one line, with close names only (click's own guesses include far ones)."""
    from pmsm.registry import close_names

    ctx = getattr(e, "ctx", None)
    where = getattr(ctx, "command_path", None) or "pmsm"  # e.g. "pmsm study run"
    name = type(e).__name__
    param = getattr(e, "param", None)
    if name == "BadParameter" and param is not None and getattr(param, "opts", None):
        value = _given(args, list(param.opts))
        text = e.format_message().lower()  # type: ignore[attr-defined]
        kind = next((k for word, k in _KINDS if word in text), "")
        if value is not None and kind:
            return f"{param.opts[0]} takes {kind}, got {value!r} (see `{where} --help`)"
    if name == "NoSuchOption" and ctx is not None:
        opt = e.option_name  # type: ignore[attr-defined]
        known = sorted({o for p in ctx.command.params for o in (*p.opts, *p.secondary_opts) if o.startswith("--")})
        near = close_names(opt.lstrip("-"), [o.lstrip("-") for o in known], n=2)
        hint = f"; did you mean {' or '.join('--' + n for n in near)}?" if near else ""
        return f"unknown option {opt} for `{where}`{hint} (see `{where} --help`)"
    if name == "UsageError" and ctx is not None and "No such command" in e.format_message():  # type: ignore[attr-defined]
        m = re.search(r"No such command '(.*?)'", e.format_message())  # type: ignore[attr-defined]
        cmd = m.group(1) if m else "?"
        names = sorted(ctx.command.commands)  # type: ignore[attr-defined]
        near = close_names(cmd, names, n=2)
        hint = f"did you mean {' or '.join(near)}? " if near else ""
        return f"unknown command {cmd!r}; {hint}the commands are {', '.join(names)} (see `pmsm --help`)"
    msg = " ".join(e.format_message().split())  # type: ignore[attr-defined]
    return f"{msg} (see `{where} --help`)"


#: What to lower when a command runs out of memory that its checks could not foresee.
_MEMORY_FIX = {
    "compare": "lower --runs or --horizon",
    "tune": "lower --runs or --horizon, or give fewer grid values",
    "bound": "lower --runs or --horizon",
    "simulate": "lower --horizon",
    "estimate": "split the recording into smaller files",
    "bench": "lower --batch-runs or --steps",
    "study": "lower the study's runs or chunk_runs",
}


def _note_interrupts():
    """Record each Ctrl-C in :data:`SESSION` before raising it as usual; returns the handler it replaced (None
    off the main thread, where no handler can be set). A KeyboardInterrupt raised inside numba's compiler is
    caught by a ctypes callback, and the compiler then fails with a RuntimeError: the flag says what it was."""

    def handler(signum, frame):
        SESSION.interrupted = INTERRUPT.pending = True
        raise KeyboardInterrupt

    try:
        return signal.signal(signal.SIGINT, handler)
    except ValueError:
        return None


def _quiet_interrupts(hook):
    """``sys.unraisablehook`` that drops a KeyboardInterrupt (raised where it cannot propagate, see
    :class:`pmsm.console._Interrupt`; Python would print its traceback) and passes anything else to ``hook``."""

    def quiet(unraisable) -> None:
        if not isinstance(unraisable.exc_value, KeyboardInterrupt):
            hook(unraisable)

    return quiet


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the app; every user error becomes one line on stderr and exit code 2, Ctrl-C one line
    and exit code 130.

    Click's exceptions are recognised by their interface (``format_message``, ``exit_code``) because typer
    releases differ in whether they vendor click.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default ``sys.argv[1:]``).
    """
    command_ = typer.main.get_command(app)
    args = sys.argv[1:] if argv is None else list(argv)
    if not args:
        args = ["--help"]
    SESSION.interrupted = INTERRUPT.pending = False
    previous, unraisable = _note_interrupts(), sys.unraisablehook
    sys.unraisablehook = _quiet_interrupts(unraisable)
    try:
        rv = command_.main(args=args, prog_name="pmsm", standalone_mode=False)
    except CommandInterruptedError:
        print(f"interrupted; {SESSION.kept}", file=sys.stderr)
        sys.exit(EXIT_INTERRUPTED)
    except (UserError, ValueError) as e:  # RecordedDataError and pydantic's ValidationError are ValueErrors
        print(f"error: {_one_line(e)}", file=sys.stderr)
        sys.exit(EXIT_USER)
    except MemoryError:
        fix = _MEMORY_FIX.get(args[0] if args else "", "ask for less work")
        print(f"error: out of memory; {fix}", file=sys.stderr)
        sys.exit(EXIT_USER)
    except OSError as e:  # the file system refused a write the checks could not foresee (disk full, ...)
        from pmsm.io import WriteError
        from pmsm.paths import write_mend

        if isinstance(e, WriteError):  # names the file being written and the mend already
            print(f"error: {e}", file=sys.stderr)
        else:
            where = f"{e.filename}: " if e.filename else ""
            print(f"error: {where}{e.strerror or _one_line(e)}; {write_mend(e.errno)}", file=sys.stderr)
        sys.exit(EXIT_USER)
    except Exception as e:
        if SESSION.interrupted or type(e).__name__ == "Abort":  # the error is the interruption's echo
            print(f"interrupted; {SESSION.kept}", file=sys.stderr)
            sys.exit(EXIT_INTERRUPTED)
        if hasattr(e, "format_message") and hasattr(e, "exit_code"):
            print(f"error: {_click_message(e, args)}", file=sys.stderr)
            sys.exit(EXIT_USER)
        raise
    finally:
        sys.unraisablehook = unraisable
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    if rv == EXIT_INTERRUPTED:  # Ctrl-C while click was still parsing
        print(f"interrupted; {SESSION.kept}", file=sys.stderr)
        sys.exit(EXIT_INTERRUPTED)
    if isinstance(rv, int) and rv != 0:
        sys.exit(rv)
