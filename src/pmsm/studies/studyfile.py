"""Study files: a Monte Carlo study as a TOML file, validated key by key, resolved into cells and chunks.

The simplest file is flat::

    name = "small"
    scenarios = ["seed-ptheta-1", "seed-ptheta-10"]   # names or paths of scenario files
    estimators = ["ekf", "gsf"]
    controllers = ["pi"]
    runs = 3000
    horizon_s = 1.0
    seed = 77

The grid is scenarios x estimators x controllers x plants, where an entry may carry options, each a value
or a list of values to sweep (``{controller = "dual", v = [1e-5, 1e-4], h = 20}``) and a scenario entry
may carry its own run count (``{scenario = "seed-ptheta-10", runs = 10000}``). Further keys: ``q``,
``plants``, ``config`` (a drive configuration: an inline table or the path of a JSON/TOML file),
``chunk_runs`` (runs per task), ``order`` (which of estimator and controller varies fastest in the
tables), ``exclude`` (``"controller/estimator"`` cells to leave out), ``[[paired]]`` comparisons
(``reference = "pi/ekf"`` or ``"pi/*"``, ``*`` standing for the cell's own estimator or controller, and
an optional ``cells`` filter) and ``[[analysis]]`` hooks (:mod:`pmsm.studies.analyses`).

Every problem is a ``ValueError`` of one line naming the file and the key; nothing is run or written
before the whole file has been checked (options are checked by building the plug-ins' parameters).
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pmsm.controllers import CONTROLLERS
from pmsm.estimators import ESTIMATORS
from pmsm.io.checks import check_count, check_number, check_seed
from pmsm.model.params import DriveConfig, config_from_data, load_config
from pmsm.truth.plants import PLANTS
from pmsm.truth.scenarios import Scenario, get_scenario

__all__ = ["DEFAULT_OPTION", "Cell", "Study", "load_study", "parse_study", "study_from_grid", "study_hash"]

#: The option label of a cell whose plug-ins run with their default options.
DEFAULT_OPTION = "default"
_MAX_CELLS = 100_000


class _Paired(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    reference: str
    cells: list[str] | None = Field(None, min_length=1)


class _File(BaseModel):
    """The top-level keys of a study file (lists of plug-ins and scenarios are checked entry by entry)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    name: str | None = Field(None, min_length=1)
    description: str = ""
    scenarios: list[Any] = Field(min_length=1)
    estimators: list[Any] = Field(min_length=1)
    controllers: list[Any] = Field(min_length=1)
    plants: list[str] | None = Field(None, min_length=1)
    runs: int = Field(gt=0, le=10**9)
    horizon_s: float | None = Field(None, gt=0, allow_inf_nan=False)
    seed: int = Field(0, ge=0, lt=2**63)
    q: float = Field(1e-4, ge=0, allow_inf_nan=False)
    config: str | dict | None = None
    chunk_runs: int = Field(256, gt=0)
    order: list[Literal["estimator", "controller"]] = ["estimator", "controller"]
    exclude: list[str] = []
    paired: list[_Paired] = []
    analysis: list[dict] = []


@dataclass(frozen=True)
class Cell:
    """One cell of the grid: a (scenario, estimator, controller, option, plant) run over ``runs`` runs.

    Attributes
    ----------
    scenario, estimator, controller : str
        The names.
    option : str
        The name of the controller's option set (:data:`DEFAULT_OPTION` for none).
    plant : str or None
        The truth's plant; None: the scenario's.
    estimator_options, controller_options : dict
        The plug-ins' options.
    runs : int
        Monte Carlo runs.
    plant_in_id : bool
        Whether the plant is part of :attr:`id` (a study with several plants).
    """

    scenario: str
    estimator: str
    controller: str
    option: str
    plant: str | None  # None: the default of run_study
    estimator_options: dict = field(hash=False, compare=False)
    controller_options: dict = field(hash=False, compare=False)
    runs: int
    plant_in_id: bool = field(default=False, compare=False)  # several plants in the study

    @property
    def key(self) -> tuple[str, str, str, str, str | None]:
        """The cell's identity in the grid: ``(scenario, estimator, controller, option, plant)``."""
        return (self.scenario, self.estimator, self.controller, self.option, self.plant)

    @property
    def id(self) -> str:
        """The cell's file name stem: ``scenario__controller__estimator[__option][__plant]``."""
        parts = [self.scenario, self.controller, self.estimator]
        if self.option != DEFAULT_OPTION:
            parts.append(self.option)
        if self.plant_in_id:
            parts.append(str(self.plant))
        return "__".join(_safe(p) for p in parts)

    @property
    def label(self) -> str:
        """How tables and messages name the cell: ``scenario controller/estimator [option] on plant``."""
        opt = "" if self.option == DEFAULT_OPTION else f" [{self.option}]"
        plant = "" if self.plant is None else f" on {self.plant}"
        return f"{self.scenario} {self.controller}/{self.estimator}{opt}{plant}"

    def describe(self) -> dict[str, Any]:
        """The cell as the manifest stores it.

        Returns
        -------
        dict
            Its id, names, options and run count (JSON-able).
        """
        return {
            "id": self.id,
            "scenario": self.scenario,
            "estimator": self.estimator,
            "controller": self.controller,
            "option": self.option,
            "plant": self.plant,
            "estimator_options": self.estimator_options,
            "controller_options": self.controller_options,
            "runs": self.runs,
        }


def _safe(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_.=,+" else "_" for ch in text)


@dataclass(frozen=True)
class Study:
    """A resolved study: its cells in table order, the paired comparisons and the analyses to run.

    Attributes
    ----------
    name, description : str
        The study's name and one-line description.
    seed : int
        The study seed: run i of every cell sees the noise of ``(seed, i)``.
    q : float
        Input weight of the loss ``L = J_omega + q J_u`` [(rad/s)^2/V^2].
    horizon_s : float or None
        Horizon of each run [s]; None: each scenario's.
    chunk_runs : int
        Runs per task (fixed by the study, so the stored chunks do not depend on the scheduler).
    config : DriveConfig
        The drive.
    scenarios : dict of str to Scenario
        By name, in file order.
    scenario_sources : dict of str to dict
        Name -> ``{"given", "path", "sha256", "text"}`` of a scenario file (what the manifest keeps).
    cells : tuple of Cell
        The grid, in table order.
    paired : tuple of (str, str)
        ``(cell id, reference cell id)`` comparisons.
    analyses : tuple of dict
        The checked ``[[analysis]]`` entries.
    file_text : str
        The study file's text, kept in the store.
    file_path : str or None
        Where it was read from.
    """

    name: str
    description: str
    seed: int
    q: float
    horizon_s: float | None
    chunk_runs: int
    config: DriveConfig
    scenarios: dict[str, Scenario]  # by name, in file order
    scenario_sources: dict[str, dict]  # name -> {"given": ..., "path": ..., "sha256": ..., "text": ...}
    cells: tuple[Cell, ...]
    paired: tuple[tuple[str, str], ...]  # (cell id, reference cell id)
    analyses: tuple[dict, ...]
    file_text: str = ""
    file_path: str | None = None

    def chunks(self, cell: Cell) -> list[tuple[int, int]]:
        """The tasks of a cell: run ranges ``[lo, hi)`` of ``chunk_runs`` runs (fixed by the study alone).

        Parameters
        ----------
        cell : Cell
            The cell.

        Returns
        -------
        list of (int, int)
            The run ranges.
        """
        return [(lo, min(lo + self.chunk_runs, cell.runs)) for lo in range(0, cell.runs, self.chunk_runs)]

    def cell(self, cell_id: str) -> Cell:
        """The cell whose :attr:`Cell.id` is ``cell_id`` (``KeyError`` if none).

        Parameters
        ----------
        cell_id : str
            The id.

        Returns
        -------
        Cell
            The cell.
        """
        for c in self.cells:
            if c.id == cell_id:
                return c
        raise KeyError(cell_id)

    def canonical(self) -> dict[str, Any]:
        """Everything that fixes the numbers (not comments or layout): equal for equal studies.

        Returns
        -------
        dict
            JSON-able; its hash is :attr:`sha256`.
        """
        return {
            "name": self.name,
            "seed": self.seed,
            "q": self.q,
            "horizon_s": self.horizon_s,
            "chunk_runs": self.chunk_runs,
            "config": self.config.model_dump(mode="json"),
            "scenarios": self.scenario_sources,
            "cells": [c.describe() for c in self.cells],
            "paired": [list(p) for p in self.paired],
            "analyses": list(self.analyses),
        }

    @property
    def sha256(self) -> str:
        """The study's identity: :func:`study_hash` of :meth:`canonical` (a store resumes only its own study)."""
        return study_hash(self.canonical())

    @property
    def total_runs(self) -> int:
        """Runs over all cells."""
        return sum(c.runs for c in self.cells)


_UNHASHED = {"path", "text"}  # a scenario source's keys that do not make another study (sha256 counts the content)


def study_hash(canonical: dict[str, Any]) -> str:
    """The hash of a study's :meth:`Study.canonical` form (also of one read back from a manifest's JSON).

    A scenario file counts by its content (``sha256``), not by where it lies: the absolute ``path`` and the
    ``text`` the manifest keeps (to replay from; the text is what ``sha256`` is the digest of) are left out, so a
    study moved with its files, or run from another checkout, is the same study and resumes, and a store
    written before the text was kept keeps its hash.

    Parameters
    ----------
    canonical : dict
        :meth:`Study.canonical`, or the same read back from a manifest.

    Returns
    -------
    str
        The SHA-256 digest, hex.
    """
    sources = canonical.get("scenarios") or {}
    if any(isinstance(v, dict) and _UNHASHED & set(v) for v in sources.values()):
        canonical = {
            **canonical,
            "scenarios": {k: {f: x for f, x in v.items() if f not in _UNHASHED} for k, v in sources.items()},
        }
    text = json.dumps(canonical, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


# --------------------------------------------------------------------------------------------------------------
# parsing


class _FailError(ValueError):
    pass


def _where(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _validation_line(err: ValidationError, allowed: list[str]) -> str:
    e = err.errors()[0]
    key = _where(e["loc"])
    if e["type"] == "extra_forbidden":
        return f"unknown key {key!r}; the keys are {', '.join(allowed)}"
    if e["type"] == "missing":
        return f"missing key {key!r}"
    got = e.get("input")
    shown = f" (got {got!r})" if not isinstance(got, dict | list) else ""
    return f"{key}: {e['msg'].lower()}{shown}"


def load_study(path: str | Path) -> Study:
    """Read and resolve the study file at ``path`` (``ValueError``, one line naming the key, if it is wrong).

    Parameters
    ----------
    path : str or Path
        The TOML study file.

    Returns
    -------
    Study
        The resolved study.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{p}: study file not found; check the path") from None
    except UnicodeDecodeError as e:
        from pmsm.io.paths import not_utf8

        raise ValueError(not_utf8(p, e, "study file")) from None
    except OSError as e:
        raise ValueError(f"{p}: cannot read the study file ({e.strerror or e})") from None
    return parse_study(text, path=p)


def parse_study(text: str, path: str | Path | None = None) -> Study:
    """Resolve a study from TOML ``text``; relative paths in it are taken from ``path``'s folder.

    Parameters
    ----------
    text : str
        The study file's text.
    path : str or Path, optional
        Where it came from (messages, relative paths); None: the working folder.

    Returns
    -------
    Study
        The resolved study.
    """
    where = str(path) if path is not None else "study"
    base = Path(path).resolve().parent if path is not None else Path.cwd()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{where}: not valid TOML ({e})") from None
    if "prior" in data and "scenarios" not in data:  # "unknown key 'prior'" would not say what it is
        raise ValueError(
            f"{where} is a scenario file, not a study; name it in a study file's scenarios, or run it with "
            "`pmsm compare --scenario FILE`"
        )
    try:
        f = _File.model_validate(data)
    except ValidationError as e:
        raise ValueError(f"{where}: {_validation_line(e, list(_File.model_fields))}") from None
    try:
        study = _resolve(f, base, Path(path).stem if path is not None else "study")
    except _FailError as e:
        raise ValueError(f"{where}: {e}") from None
    return Study(**{**study.__dict__, "file_text": text, "file_path": str(path) if path is not None else None})


def _config(value: str | dict | None, base: Path) -> DriveConfig:
    """The study's drive: read by the same strict validation as ``--config`` (:mod:`pmsm.model.params`), inline or
    from a file (JSON, or TOML by its name); a file's messages name it as the study file writes it."""
    if value is None:
        return DriveConfig()
    try:
        if isinstance(value, str):
            return load_config(base / value, name=repr(value))
        return config_from_data(value, "config")
    except ValueError as e:
        raise _FailError(str(e) if isinstance(value, dict) else f"config: {e}") from None


def _looks_like_path(s: str) -> bool:
    return "/" in s or s.endswith(".toml") or s.endswith(".json")


def _scenarios(entries: list[Any], runs: int, base: Path) -> tuple[dict[str, Scenario], dict[str, dict], dict]:
    scs: dict[str, Scenario] = {}
    sources: dict[str, dict] = {}
    runs_of: dict[str, int] = {}
    for i, entry in enumerate(entries):
        key = f"scenarios[{i}]"
        n = runs
        if isinstance(entry, dict):
            extra = sorted(set(entry) - {"scenario", "runs"})
            if extra:
                raise _FailError(f"unknown key {f'{key}.{extra[0]}'!r}; a scenario entry has the keys scenario, runs")
            if not isinstance(entry.get("scenario"), str):
                raise _FailError(f"{key}.scenario: give the scenario's name or path as a string")
            n = entry.get("runs", runs)
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise _FailError(f"{key}.runs: must be a positive integer (got {n!r})")
            entry = entry["scenario"]
        if not isinstance(entry, str) or not entry:
            raise _FailError(f"{key}: a scenario is a name, a path or a table {{scenario = ..., runs = ...}}")
        source: dict[str, Any] = {"given": entry}
        arg = entry
        if _looks_like_path(entry):
            p = (base / entry).resolve()
            if not p.is_file():
                raise _FailError(f"{key}: scenario file {entry!r} not found (paths are relative to the study file)")
            arg = str(p)
            data = p.read_bytes()
            source["path"] = str(p)
            source["sha256"] = hashlib.sha256(data).hexdigest()
            with contextlib.suppress(UnicodeDecodeError):  # not UTF-8: get_scenario says so, naming the file
                # the content itself, kept in the store: a report of a moved or copied store replays the scenario
                # that ran, wherever (and whether) the file now lies
                source["text"] = data.decode("utf-8")
        try:
            sc = get_scenario(arg)
        except ValueError as e:
            raise _FailError(f"{key}: {str(e).splitlines()[0]}") from None
        if sc.name in scs:
            raise _FailError(f"{key}: scenario {sc.name!r} appears twice")
        scs[sc.name] = sc
        sources[sc.name] = source
        runs_of[sc.name] = int(n)
    return scs, sources, runs_of


def _fmt_value(v: object) -> str:
    return repr(v) if isinstance(v, float) else str(v)


def _variants(entries: list[Any], table: dict, what: str, config: DriveConfig) -> list[tuple[str, dict]]:
    """Expand ``[name | {<what> = name, option = value | [values]}]`` into (name, options) in file order."""
    out: list[tuple[str, dict]] = []
    for i, entry in enumerate(entries):
        key = f"{what}s[{i}]"
        opts: dict[str, Any] = {}
        if isinstance(entry, dict):
            opts = {k: v for k, v in entry.items() if k != what}
            if not isinstance(entry.get(what), str):
                raise _FailError(f'{key}.{what}: give the {what}\'s name as a string, e.g. {{{what} = "...", ...}}')
            entry = entry[what]
        if not isinstance(entry, str):
            raise _FailError(
                f"{key}: an {what} is a name or a table {{{what} = name, option = value, ...}}".replace(
                    "an controller", "a controller"
                )
            )
        if entry not in table:
            raise _FailError(f"{key}: unknown {what} {entry!r}; choose one of {', '.join(table)}")
        plugin = table[entry]
        for k, v in opts.items():
            if k not in plugin.options:
                raise _FailError(
                    f"unknown key {f'{key}.{k}'!r}: {what} {entry!r} has no option {k!r}; "
                    f"its options are {', '.join(plugin.options) or 'none'}"
                )
            values = v if isinstance(v, list) else [v]
            if not values or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in values):
                raise _FailError(f"{key}.{k}: an option value is a number or a non-empty list of numbers (got {v!r})")
        names = list(opts)
        grids = [opts[k] if isinstance(opts[k], list) else [opts[k]] for k in names]
        for combo in itertools.product(*grids):
            o = dict(zip(names, combo, strict=True))
            try:
                plugin.make_params(config, **o)
            except (ValueError, TypeError) as e:
                raise _FailError(f"{key}: {what} {entry!r} with {_label(o)}: {str(e).splitlines()[0]}") from None
            if (entry, o) in out:
                raise _FailError(f"{key}: {what} {entry!r} with {_label(o) if o else 'its defaults'} appears twice")
            out.append((entry, o))
    return out


def _label(opts: dict) -> str:
    return ",".join(f"{k}={_fmt_value(v)}" for k, v in opts.items()) if opts else DEFAULT_OPTION


def _pattern(text: str, key: str, ests: set[str], ctrls: set[str]) -> tuple[str, str]:
    parts = text.split("/")
    if len(parts) != 2 or not all(parts):
        raise _FailError(f"{key}: write a cell as 'controller/estimator' ('*' for any), got {text!r}")
    c, e = parts
    if c != "*" and c not in ctrls:
        raise _FailError(f"{key}: controller {c!r} is not among the study's controllers ({', '.join(sorted(ctrls))})")
    if e != "*" and e not in ests:
        raise _FailError(f"{key}: estimator {e!r} is not among the study's estimators ({', '.join(sorted(ests))})")
    return c, e


def _resolve(f: _File, base: Path, stem: str, config: DriveConfig | None = None) -> Study:
    config = config if config is not None else _config(f.config, base)
    scs, sources, runs_of = _scenarios(f.scenarios, f.runs, base)
    ests = _variants(f.estimators, ESTIMATORS, "estimator", config)
    ctrls = _variants(f.controllers, CONTROLLERS, "controller", config)
    plants: list[str | None] = [None]
    if f.plants is not None:
        for i, p in enumerate(f.plants):
            if p not in PLANTS:
                raise _FailError(f"plants[{i}]: unknown plant {p!r}; choose one of {', '.join(PLANTS)}")
        if len(set(f.plants)) != len(f.plants):
            raise _FailError("plants: a plant appears twice")
        plants = list(f.plants)
    if sorted(f.order) != ["controller", "estimator"]:
        raise _FailError("order: list both 'estimator' and 'controller', the slower-varying first")
    est_names = {e for e, _ in ests}
    ctrl_names = {c for c, _ in ctrls}
    excluded = [_pattern(x, f"exclude[{i}]", est_names, ctrl_names) for i, x in enumerate(f.exclude)]
    if f.horizon_s is not None and not math.isfinite(f.horizon_s):
        raise _FailError("horizon_s: must be a finite number of seconds")
    _check_horizons(f.horizon_s, scs, config)
    cells: list[Cell] = []
    for sc in scs:
        pairs = (
            [(e, c) for e in ests for c in ctrls]
            if f.order == ["estimator", "controller"]
            else [(e, c) for c in ctrls for e in ests]
        )
        for (e, eo), (c, co) in pairs:
            if any(_matches(pat, c, e) for pat in excluded):
                continue
            both = set(eo) & set(co)
            if both:
                raise _FailError(
                    f"option {sorted(both)[0]!r} is set on both {c!r} and {e!r}; option labels would clash"
                )
            for pl in plants:
                cells.append(Cell(sc, e, c, _label({**co, **eo}), pl, dict(eo), dict(co), runs_of[sc], len(plants) > 1))
    if not cells:
        raise _FailError("the grid is empty: every cell is excluded")
    if len(cells) > _MAX_CELLS:
        raise _FailError(f"the grid has {len(cells)} cells (more than {_MAX_CELLS}); split the study")
    paired = _paired(f, cells, est_names, ctrl_names)
    from pmsm.studies.analyses import check_analyses

    try:
        analyses = check_analyses(f.analysis, list(scs), list(dict.fromkeys(e for e, _ in ests)), config.motor.dt)
    except ValueError as e:
        raise _FailError(str(e)) from None
    return Study(
        name=f.name or stem,
        description=f.description,
        seed=f.seed,
        q=float(f.q),
        horizon_s=None if f.horizon_s is None else float(f.horizon_s),
        chunk_runs=f.chunk_runs,
        config=config,
        scenarios=scs,
        scenario_sources=sources,
        cells=tuple(cells),
        paired=tuple(paired),
        analyses=tuple(analyses),
    )


def _check_horizons(horizon_s: float | None, scs: dict[str, Scenario], config: DriveConfig) -> None:
    """The horizon of every scenario in samples, as a run will count them: refused here, not after the store
    is created (too short, or more samples than a run can hold)."""
    from pmsm.loop.simulation import horizon_steps

    for name, sc in scs.items():
        try:
            horizon_steps(sc.horizon_s if horizon_s is None else horizon_s, config.motor.dt)
        except ValueError as e:
            where = "horizon_s" if horizon_s is not None else f"scenario {name!r} (its own horizon; set horizon_s)"
            raise _FailError(f"{where}: {e}") from None


def _matches(pattern: tuple[str, str], controller: str, estimator: str) -> bool:
    c, e = pattern
    return c in ("*", controller) and e in ("*", estimator)


def _paired(f: _File, cells: list[Cell], ests: set[str], ctrls: set[str]) -> list[tuple[str, str]]:
    by_key = {c.key: c for c in cells}
    rules = []
    for i, rule in enumerate(f.paired):
        ref = _pattern(rule.reference, f"paired[{i}].reference", ests, ctrls)
        pats = [_pattern(x, f"paired[{i}].cells[{j}]", ests, ctrls) for j, x in enumerate(rule.cells or ["*/*"])]
        rules.append((i, ref, pats))
    out: list[tuple[str, str]] = []
    used = set()
    for cell in cells:
        for i, (rc, re_), pats in rules:
            if not any(_matches(p, cell.controller, cell.estimator) for p in pats):
                continue
            ctrl = cell.controller if rc == "*" else rc
            est = cell.estimator if re_ == "*" else re_
            co = cell.controller_options if rc == "*" else {}
            eo = cell.estimator_options if re_ == "*" else {}
            ref = by_key.get((cell.scenario, est, ctrl, _label({**co, **eo}), cell.plant))
            if ref is None:
                raise _FailError(
                    f"paired[{i}].reference: {ctrl}/{est} ({_label({**co, **eo})}) is not a cell of the study "
                    f"for {cell.label}; add it to the grid or narrow 'cells'"
                )
            used.add(i)
            if ref is not cell:
                out.append((cell.id, ref.id))
    for i, *_ in rules:
        if i not in used:
            raise _FailError(f"paired[{i}]: its 'cells' match no cell of the study")
    return out


def study_from_grid(
    scenarios: list[str],
    estimators: list[str],
    controllers: list[tuple[str, dict]],
    *,
    runs: int,
    horizon_s: float | None,
    seed: int,
    q: float,
    plant: str | None = None,
    config: DriveConfig | None = None,
    name: str = "compare",
) -> Study:
    """The study ``pmsm compare`` runs (its command line as a grid), validated like a study file.

    Parameters
    ----------
    scenarios, estimators : list of str
        The names.
    controllers : list of (str, dict)
        Each controller with its options.
    runs : int
        Monte Carlo runs per cell.
    horizon_s : float or None
        Horizon of each run [s]; None: each scenario's.
    seed : int
        The study seed.
    q : float
        Input weight of the loss ``L = J_omega + q J_u`` [(rad/s)^2/V^2].
    plant : str, optional
        The truth's plant for every cell.
    config : DriveConfig, optional
        The drive (default the test system).
    name : str
        The study's name.

    Returns
    -------
    Study
        The resolved study.
    """
    # the messages of run_study, which the command line has always given
    check_count(runs, "runs")
    if horizon_s is not None and not (math.isfinite(horizon_s) and horizon_s > 0):
        raise ValueError(f"horizon must be a positive number of seconds, got {horizon_s}")
    check_number(q, "q")
    check_seed(seed)
    f = _File(
        name=name,
        scenarios=list(scenarios),
        estimators=list(estimators),
        runs=runs,
        horizon_s=horizon_s,
        seed=seed,
        q=q,
        plants=None if plant is None else [plant],
        controllers=[{"controller": c, **o} if o else c for c, o in controllers],
    )
    try:
        return _resolve(f, Path.cwd(), name, config or DriveConfig())
    except _FailError as e:  # name the option, not the study-file key it stands for
        raise ValueError(re.sub(r"^(scenario|estimator|controller|plant)s(\[\d+\])?", r"--\1", str(e))) from None
