"""A store's manifest (``manifest.json``): what the study is and what produced it (versions, git commit,
invocations), its expected shape (pydantic models, so a damaged or edited manifest is one line naming the key)
and the atomic JSON writer.
"""

from __future__ import annotations

import datetime as _dt
import json
import subprocess
import sys
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import pyarrow as pa
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError

from pmsm.io.files import atomic_path
from pmsm.studies.studyfile import study_hash

__all__ = ["git_commit", "now"]


def now() -> str:
    """The current time, UTC, to the second, as the manifest records it.

    Returns
    -------
    str
        ISO 8601, e.g. ``2026-01-01T12:00:00+00:00``.
    """
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def git_commit() -> str | None:
    """The commit of the git checkout that holds the running ``pmsm`` package (``+dirty`` if modified).

    Returns
    -------
    str or None
        The commit hash, or None outside a git checkout (an installed package).
    """
    src = Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(src), "status", "--porcelain", "--untracked-files=no", "--", "."],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "") if head else None


def _versions() -> dict[str, str]:
    import numba

    import pmsm

    return {
        "pmsm": pmsm.__version__,
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "numba": numba.__version__,
        "pyarrow": pa.__version__,
    }


# ---- the manifest's shape -----------------------------------------------------------------------------------
# What the readers index, checked once where the manifest is read; unknown keys are allowed (a later version
# may add some). Strict: a JSON string is not a number, null not an object.


def _iso(text: str) -> str:
    if _dt.datetime.fromisoformat(text).tzinfo is None:  # ValueError: pydantic reports it at its key
        raise ValueError("a time with its UTC offset, as pmsm writes it")  # durations subtract aware times
    return text


_Time = Annotated[str, AfterValidator(_iso)]


class _Shape(BaseModel):
    model_config = ConfigDict(extra="allow", strict=True)


class _CellShape(_Shape):
    id: str = Field(pattern=r"^[\w\-=,+][\w\-.=,+]*$")  # a file name in the store, never a path
    scenario: str
    estimator: str
    controller: str
    option: str
    plant: str | None
    estimator_options: dict[str, Any]
    controller_options: dict[str, Any]
    runs: int = Field(gt=0)


class _AnalysisShape(_Shape):
    kind: str


class _ScenarioSourceShape(_Shape):
    given: str
    path: str | None = None
    sha256: str | None = None
    text: str | None = None


class _StudyShape(_Shape):
    name: str
    seed: int = Field(ge=0)
    q: float
    horizon_s: float | None
    chunk_runs: int = Field(gt=0)
    config: dict[str, Any]
    scenarios: dict[str, _ScenarioSourceShape]
    cells: list[_CellShape] = Field(min_length=1)
    paired: list[Annotated[list[str], Field(min_length=2, max_length=2)]]
    analyses: list[_AnalysisShape]


class _StudyFileShape(_Shape):
    path: str | None
    text: str | None
    sha256: str | None


class _InvocationShape(_Shape):
    started: _Time
    ended: _Time | None
    outcome: str
    versions: dict[str, Any] = {}
    wall_s: float | None = None


class _ManifestShape(_Shape):
    format: str
    study: _StudyShape
    study_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    study_file: _StudyFileShape
    created: _Time
    completed: _Time | None
    invocations: list[_InvocationShape]


def _shape_problem(m: dict) -> str | None:
    """What is wrong with the manifest ``m`` (one phrase naming the key), or None."""
    try:
        shape = _ManifestShape.model_validate(m)
    except ValidationError as err:
        e = err.errors()[0]
        key = "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in e["loc"]).lstrip(".")
        if e["type"] == "missing":
            return f"missing key {key!r}"
        got = e.get("input")
        shown = f" (got {_short(repr(got))})" if not isinstance(got, dict | list) else ""
        text = e["msg"].removeprefix("Value error, ")
        msg = "should be an object" if e["type"] in ("model_type", "dict_type") else text[:1].lower() + text[1:]
        return f"{key}: {msg}{shown}"
    st = shape.study
    ids = [c.id for c in st.cells]
    if len(set(ids)) != len(ids):
        return "study.cells: a cell id appears twice"
    for i, c in enumerate(st.cells):
        if c.scenario not in st.scenarios:
            return f"study.cells[{i}].scenario: {c.scenario!r} is not among study.scenarios"
    for i, pair in enumerate(st.paired):
        if not set(pair) <= set(ids):
            return f"study.paired[{i}]: {pair} names a cell the study does not have"
    if study_hash(m["study"]) != m["study_sha256"]:
        return "its study does not match its study_sha256 (was it edited?)"
    return None


def _short(text: str, n: int = 60) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def _write_json(path: Path, obj: Any) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=1, allow_nan=True))
