"""The options the commands share, each parsed and checked in one place: names of plug-ins and scenarios, lists
of values, plug-in options, the drive configuration, counts, horizons, memory and output files.

Every check fails with :func:`pmsm.cli.app.fail`: one line, exit code 2.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any

import typer

from pmsm.cli.app import UserError, fail

#: the most worker threads a command accepts
MAX_THREADS = 256

# --- parsing: one parser for each kind of option, in every command ---------------------------------------------


def _registries() -> dict[str, Any]:
    from pmsm.controllers import CONTROLLERS
    from pmsm.estimators import ESTIMATORS
    from pmsm.plugins.registry import PLANTS
    from pmsm.truth.scenarios import SCENARIOS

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
    from pmsm.plugins.registry import unknown_name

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
    from pmsm.plugins.registry import unknown_name
    from pmsm.truth.scenarios import SCENARIOS, get_scenario, scenario_names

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
    from pmsm.truth.scenarios import get_scenario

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
    from pmsm.plugins.registry import close_names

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
    from pmsm.model.params import DriveConfig, load_config

    return DriveConfig() if path is None else load_config(path)


def _check_count(flag: str, value: int, lo: int, hi: int | None = None) -> None:
    from pmsm.io.checks import check_count  # the library's rule and message (a ValueError is one line, exit 2)

    check_count(value, flag, lo, hi)


def _steps(horizon: float, config: Any) -> int:
    from pmsm.loop.simulation import horizon_steps

    try:
        return horizon_steps(horizon, config.motor.dt)
    except ValueError as e:
        raise UserError(f"--{e}") from None  # the library's message starts with "horizon"


def _memory(need: int, what: str, fix: str) -> None:
    from pmsm.loop.simulation import check_memory

    check_memory(need, what, fix)


def _out_file(path: Path, *, flag: str = "--out", suffixes: tuple[str, ...], inputs: tuple = ()) -> Path:
    from pmsm.io.paths import check_output_file

    return check_output_file(path, flag=flag, suffixes=suffixes, inputs=inputs)


def _progress():
    from pmsm.io.console import Progress

    return Progress()


def _chunk(runs: int, n_steps: int, threads: int | None) -> int:
    """Runs per chunk for the CLI: progress about 20 times per cell and at most ~5e6 steps between
    updates, so that the bar moves and Ctrl-C is answered within seconds (results do not depend on it)."""
    from pmsm.loop.engine import default_threads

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
