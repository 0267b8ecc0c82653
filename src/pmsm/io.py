"""Data I/O: recorded drive data in, result tables out.

* :func:`read_recorded` loads measured currents and applied voltages (``.csv``, ``.parquet`` or ``.mat``) for
  :func:`pmsm.simulation.estimate_offline`, with one-line :class:`RecordedDataError` messages that say what is
  wrong, where (file, column, row) and how to mend it.
* :func:`write_table` writes equal-length columns to ``.csv`` or ``.parquet`` atomically.
* :class:`ParquetSink` appends rows chunk by chunk so that an interrupted study loses no finished chunk.
"""

from __future__ import annotations

import contextlib
import csv
import os
import re
import shutil
import uuid
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = [
    "MAX_RESAMPLE_FACTOR",
    "READ_FORMATS",
    "REQUIRED_COLUMNS",
    "RESAMPLE_ROW_BYTES",
    "WRITE_FORMATS",
    "ParquetSink",
    "Recorded",
    "RecordedDataError",
    "WriteError",
    "atomic_path",
    "check_time_step",
    "read_memory",
    "read_recorded",
    "recover_parts",
    "remove_stale_temporaries",
    "resample",
    "resampled_rows",
    "write_error",
    "write_table",
]

#: Columns a recorded data file must have (names are case-sensitive; surrounding whitespace is ignored).
REQUIRED_COLUMNS = ("t", "i_alpha", "i_beta", "u_alpha", "u_beta")
#: The measured currents in a trajectory written by ``pmsm simulate`` (:data:`pmsm.engine.TRAJECTORY`), where
#: ``i_alpha``, ``i_beta`` are the *true* currents. A file with these columns is read by this schema.
SIMULATED_MEASUREMENT = ("y_alpha", "y_beta")
#: Extensions :func:`read_recorded` understands.
READ_FORMATS = (".csv", ".parquet", ".mat")
#: Extensions :func:`write_table` understands.
WRITE_FORMATS = (".csv", ".parquet", ".mat")

_REQ = ", ".join(REQUIRED_COLUMNS)
_CSV_HEADER = ",".join(REQUIRED_COLUMNS)
_CSV_ROWS_PER_BLOCK = 65536  # rows formatted at a time: memory stays bounded whatever the table's length


def _schema(found: list[str] | tuple[str, ...]) -> dict[str, str]:
    """Canonical column -> the file's column: a simulated trajectory's ``y_alpha, y_beta`` are its measurement."""
    names = dict(zip(REQUIRED_COLUMNS, REQUIRED_COLUMNS, strict=True))
    if any(m in found for m in SIMULATED_MEASUREMENT):
        names["i_alpha"], names["i_beta"] = SIMULATED_MEASUREMENT
    return names


def _one_line(text: str) -> str:
    return re.sub(r"\s*[\r\n]+\s*", " ", text).strip()


def _short(text: object, limit: int = 40) -> str:
    r = repr(text)
    return r if len(r) <= limit else r[: limit - 4] + "...'"


class RecordedDataError(ValueError):
    """A recorded data file cannot be used; the message is one line naming the file, the place and the fix.

    ``path``, ``column`` and ``row`` (1-based data row) repeat the place for programs; each may be ``None``.

    Parameters
    ----------
    message : str
        The message, made one line.
    path : str, optional
        The file.
    column : str, optional
        The column.
    row : int, optional
        The 1-based data row.
    """

    def __init__(self, message: str, *, path: str | None = None, column: str | None = None, row: int | None = None):
        super().__init__(_one_line(message))
        self.path = path
        self.column = column
        self.row = row


@dataclass(frozen=True, eq=False)
class Recorded:
    """Recorded drive data: row ``k`` holds ``y_k`` and the ``u_k`` applied from ``k`` to ``k + 1``.

    ``t`` (N,) in seconds, ``y`` (N, 2) = [i_alpha, i_beta], ``u`` (N, 2) = [u_alpha, u_beta], all float64.
    ``measured`` names the file's columns ``y`` came from (``y_alpha, y_beta`` in a simulated trajectory).

    Attributes
    ----------
    t : ndarray
        Sample times [s], shape (N,).
    y : ndarray
        Measured currents ``[i_alpha, i_beta]`` [A], shape (N, 2).
    u : ndarray
        Applied voltages ``[u_alpha, u_beta]`` [V], shape (N, 2).
    measured : tuple of str
        The file's columns ``y`` came from.
    """

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    measured: tuple[str, str] = ("i_alpha", "i_beta")

    def __post_init__(self) -> None:
        n = self.t.shape[0] if self.t.ndim == 1 else -1
        if n < 0 or self.y.shape != (n, 2) or self.u.shape != (n, 2):
            raise ValueError(
                f"Recorded needs t (N,), y (N, 2), u (N, 2); got {self.t.shape}, {self.y.shape}, {self.u.shape}"
            )

    def __len__(self) -> int:
        return int(self.t.shape[0])


# --------------------------------------------------------------------------------------------------------------
# reading


def read_recorded(path: str | os.PathLike[str]) -> Recorded:
    """Read recorded currents and voltages from ``path`` (``.csv``, ``.parquet`` or ``.mat``).

    The file needs the columns :data:`REQUIRED_COLUMNS` (other columns are ignored) and at least 2 rows; every
    value must be a finite number and ``t`` strictly increasing. One exception: ``u_alpha``/``u_beta`` may be
    NaN in the last row (no input follows the last sample; the simulation trajectories write it so) and are
    kept as NaN. A file with ``y_alpha``/``y_beta`` columns (a trajectory written by ``pmsm simulate``, whose
    ``i_alpha``, ``i_beta`` are the true currents) is read with those as the measured currents instead;
    :attr:`Recorded.measured` says which were used. A ``.mat`` file holds one vector variable per column, or a
    single struct with those fields.
    Raises :class:`RecordedDataError` (a ``ValueError``) with a one-line message otherwise.

    Parameters
    ----------
    path : str or path-like
        The file.

    Returns
    -------
    Recorded
        The recording; :class:`RecordedDataError` with one line naming the place otherwise.
    """
    p = Path(path)
    name = str(p)
    ext = p.suffix.lower()
    if ext not in READ_FORMATS:
        got = f"extension {p.suffix!r}" if p.suffix else "no extension"
        raise RecordedDataError(
            f"{name}: unsupported file type ({got}); supported: {', '.join(READ_FORMATS)} - rename or convert the file",
            path=name,
        )
    if not p.exists():
        raise RecordedDataError(f"{name}: file not found; check the path", path=name)
    if p.is_dir():
        raise RecordedDataError(f"{name}: is a directory, not a file; pass the data file itself", path=name)
    reader = {".csv": _read_csv, ".parquet": _read_parquet, ".mat": _read_mat}[ext]
    cols, labels = reader(p, name)
    return _finish(name, cols, labels)


def _not_numeric(name: str, label: str, row: int, text: object, where: str = "") -> RecordedDataError:
    what = "an empty value" if isinstance(text, str) and not text.strip() else f"non-numeric value {_short(text)}"
    return RecordedDataError(
        f"{name}: column {label!r} has {what} at data row {row}{where}; write a plain number such as 0.25",
        path=name,
        column=label,
        row=row,
    )


def _parse_numbers(
    name: str, texts: dict[str, list[str]], lines: list[int] | None = None, labels: dict[str, str] | None = None
) -> dict[str, np.ndarray]:
    """Convert text columns to float64; on failure report the first bad cell in row order (by its label)."""
    out: dict[str, np.ndarray] = {}
    bad: tuple[int, str, str] | None = None
    for col, vals in texts.items():
        try:
            out[col] = np.asarray(vals, dtype=np.float64)
        except (ValueError, TypeError):
            for i, v in enumerate(vals):
                if bad is not None and i >= bad[0]:
                    break
                try:
                    float(v)
                except (ValueError, TypeError):
                    bad = (i, col, v)
                    break
    if bad is not None:
        i, col, v = bad
        where = f" (line {lines[i]})" if lines is not None else ""
        raise _not_numeric(name, (labels or {}).get(col, col), i + 1, v, where)
    return out


def _missing_error(name: str, found: list[str], kind: str = "column", prefix: str = "") -> RecordedDataError:
    want = list(_schema(found).values())
    missing = [c for c in want if c not in found]
    lower = {f.lower(): f for f in found}
    hints = [f"{prefix}{lower[c.lower()]!r} should be {prefix}{c!r}" for c in missing if c.lower() in lower]
    shown = ", ".join(repr(prefix + f) for f in found[:12]) + (", ..." if len(found) > 12 else "")
    hint = f" (names are case-sensitive: {'; '.join(hints)})" if hints else ""
    return RecordedDataError(
        f"{name}: missing {kind}{'s' if len(missing) > 1 else ''} {', '.join(repr(prefix + c) for c in missing)}"
        f"{hint}; required: {', '.join(want)}; found: {shown or 'none'}",
        path=name,
        column=prefix + missing[0],
    )


def _looks_numeric(fields: list[str]) -> bool:
    try:
        [float(f) for f in fields]
    except ValueError:
        return False
    return bool(fields)


def _read_csv(p: Path, name: str) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    try:
        with p.open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            header: list[str] | None = None
            header_line = 0
            idx: dict[str, int] = {}
            texts: dict[str, list[str]] = {c: [] for c in REQUIRED_COLUMNS}
            labels: dict[str, str] = {}
            lines: list[int] = []
            start = 1
            for row in reader:
                line, start = start, reader.line_num + 1
                if not row or (len(row) == 1 and not row[0].strip()):
                    continue  # blank line
                if header is None:
                    header, header_line = [f.strip() for f in row], line
                    idx = _csv_header_index(name, header, header_line)
                    labels = {c: header[j] for c, j in idx.items()}
                    width = len(header)
                    continue
                if len(row) != width:
                    k = len(lines) + 1
                    raise RecordedDataError(
                        f"{name}: data row {k} (line {line}) has {len(row)} fields but the header has "
                        f"{width}; every row needs one value per header column, separated by commas",
                        path=name,
                        row=k,
                    )
                for c, j in idx.items():
                    texts[c].append(row[j])
                lines.append(line)
    except UnicodeDecodeError:
        raise RecordedDataError(
            f"{name}: is not UTF-8 text; save it as a UTF-8 CSV with the header {_CSV_HEADER}", path=name
        ) from None
    except csv.Error as exc:
        raise RecordedDataError(
            f"{name}: malformed CSV near line {reader.line_num} ({exc}); fix the quoting or remove stray bytes",
            path=name,
        ) from None
    except OSError as exc:
        raise RecordedDataError(f"{name}: cannot read the file ({exc.strerror or exc})", path=name) from None
    if header is None:
        raise RecordedDataError(
            f"{name}: the file is empty; it needs a header row '{_CSV_HEADER}' and at least 2 data rows", path=name
        )
    return _parse_numbers(name, texts, lines, labels), labels


def _csv_header_index(name: str, header: list[str], line: int) -> dict[str, int]:
    if _looks_numeric(header):
        raise RecordedDataError(
            f"{name}: no header row (line {line} holds numbers); add a first line naming the columns, "
            f"e.g. '{_CSV_HEADER}'",
            path=name,
        )
    if len(header) == 1 and any(d in header[0] for d in ";\t"):
        sep = "';'" if ";" in header[0] else "tabs"
        raise RecordedDataError(
            f"{name}: the header on line {line} is one field separated by {sep}; "
            f"separate the columns with commas (required: {_REQ})",
            path=name,
        )
    canonical = {v: k for k, v in _schema(header).items()}
    idx: dict[str, int] = {}
    for j, h in enumerate(header):
        if h in canonical:
            if canonical[h] in idx:
                raise RecordedDataError(
                    f"{name}: column {h!r} appears twice in the header (fields {idx[canonical[h]] + 1} and {j + 1}); "
                    "keep one of them",
                    path=name,
                    column=h,
                )
            idx[canonical[h]] = j
    if len(idx) < len(REQUIRED_COLUMNS):
        raise _missing_error(name, header)
    return idx


def _corrupt(name: str, kind: str, exc: BaseException) -> RecordedDataError:
    reason = _one_line(str(exc)) or type(exc).__name__
    if len(reason) > 160:
        reason = reason[:157] + "..."
    return RecordedDataError(f"{name}: not a readable {kind} file ({reason}); re-export or replace it", path=name)


def _read_parquet(p: Path, name: str) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    try:
        pf = pq.ParquetFile(p)
        names = list(pf.schema_arrow.names)
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise _corrupt(name, "Parquet", exc) from None
    stripped = [n.strip() for n in names]
    canonical = {v: k for k, v in _schema(stripped).items()}
    orig: dict[str, str] = {}  # canonical -> the file's own (unstripped) name
    labels: dict[str, str] = {}
    for n, s in zip(names, stripped, strict=True):
        if s in canonical:
            c = canonical[s]
            if c in orig:
                raise RecordedDataError(
                    f"{name}: column {s!r} appears twice ({orig[c]!r} and {n!r}); keep one of them",
                    path=name,
                    column=s,
                )
            orig[c], labels[c] = n, s
    if len(orig) < len(REQUIRED_COLUMNS):
        raise _missing_error(name, stripped)
    try:
        table = pf.read(columns=[orig[c] for c in REQUIRED_COLUMNS])
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise _corrupt(name, "Parquet", exc) from None
    cols: dict[str, np.ndarray] = {}
    texts: dict[str, list[str]] = {}
    for c in REQUIRED_COLUMNS:
        col = table.column(orig[c])
        typ = col.type
        label = labels[c]
        if col.null_count:
            first = int(np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False))[0])
            raise RecordedDataError(
                f"{name}: column {label!r} has an empty (null) value at data row {first + 1}; fill in a number",
                path=name,
                column=label,
                row=first + 1,
            )
        if pa.types.is_integer(typ) or pa.types.is_floating(typ) or pa.types.is_decimal(typ):
            try:
                as_float = col.cast(pa.float64())
            except pa.ArrowInvalid as exc:  # an integer beyond 2^53 or a decimal that float64 cannot hold
                raise RecordedDataError(
                    f"{name}: column {label!r} ({typ}) has a value that float64 cannot hold exactly "
                    f"({str(exc).splitlines()[0]}); store it as float64",
                    path=name,
                    column=label,
                ) from None
            cols[c] = np.asarray(as_float.to_numpy(zero_copy_only=False), dtype=np.float64)
        elif pa.types.is_string(typ) or pa.types.is_large_string(typ):
            texts[c] = col.to_pylist()
        else:
            raise RecordedDataError(
                f"{name}: column {label!r} has type {typ}; expected numbers - store it as float64",
                path=name,
                column=label,
            )
    cols.update(_parse_numbers(name, texts, labels=labels))
    return {c: cols[c] for c in REQUIRED_COLUMNS}, labels


def _read_mat(p: Path, name: str) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    import scipy.io

    try:
        mat = scipy.io.loadmat(p)
    except NotImplementedError as exc:  # MATLAB v7.3 (HDF5)
        raise RecordedDataError(
            f"{name}: MATLAB v7.3 (HDF5) files are not supported ({_one_line(str(exc))}); save with "
            "save(..., '-v7') or export to .csv/.parquet",
            path=name,
        ) from None
    except Exception as exc:  # scipy raises many types (MatReadError, ValueError, IndexError, ...) on bad files
        raise _corrupt(name, "MATLAB .mat", exc) from None
    top = {k: v for k, v in mat.items() if not k.startswith("__")}
    if not top:
        raise RecordedDataError(
            f"{name}: the .mat file holds no variables; save one vector per column ({_REQ})", path=name
        )
    source: Mapping[str, Any] = top
    prefix = ""
    if not any(c in top for c in (*REQUIRED_COLUMNS, *SIMULATED_MEASUREMENT)):
        structs = {k: v for k, v in top.items() if isinstance(v, np.ndarray) and v.dtype.names and v.size == 1}
        full = {k: v for k, v in structs.items() if all(c in v.dtype.names for c in _schema(v.dtype.names).values())}
        pick = full or structs
        if len(pick) == 1:
            sname, s = next(iter(pick.items()))
            source = {f: s[f].reshape(-1)[0] for f in s.dtype.names}
            prefix = f"{sname}."
        elif len(pick) > 1:
            raise RecordedDataError(
                f"{name}: several struct variables ({', '.join(sorted(pick))}) could hold the columns; keep only one",
                path=name,
            )
    found = list(source)
    schema = _schema(found)
    if not all(c in source for c in schema.values()):
        raise _missing_error(name, found, "struct field" if prefix else "variable", prefix)
    cols: dict[str, np.ndarray] = {}
    labels: dict[str, str] = {}
    for c in REQUIRED_COLUMNS:
        label = prefix + schema[c]
        labels[c] = label
        raw = source[schema[c]]
        if hasattr(raw, "toarray"):  # a scipy.sparse matrix (MATLAB's sparse), which asarray wraps as an object
            raise RecordedDataError(
                f"{name}: variable {label!r} is a sparse matrix; save it full (full(x) in MATLAB)",
                path=name,
                column=label,
            )
        v = np.asarray(raw)
        kind = v.dtype.kind
        if kind in "USO" or v.dtype.names:
            what = {"U": "text", "S": "text", "O": "a cell array"}.get(kind, "a struct")
            raise RecordedDataError(
                f"{name}: variable {label!r} holds {what}; it must be a numeric vector", path=name, column=label
            )
        if kind not in "iuf":
            raise RecordedDataError(
                f"{name}: variable {label!r} has type {v.dtype}; it must be a real numeric vector",
                path=name,
                column=label,
            )
        if v.ndim > 2 or (v.ndim == 2 and min(v.shape) > 1):
            shape = "x".join(str(s) for s in v.shape)
            raise RecordedDataError(
                f"{name}: variable {label!r} is a {shape} array; it must be a vector (Nx1 or 1xN)",
                path=name,
                column=label,
            )
        cols[c] = v.astype(np.float64).reshape(-1)
    return cols, labels


def _finish(name: str, cols: dict[str, np.ndarray], labels: dict[str, str]) -> Recorded:
    lens = {c: cols[c].shape[0] for c in REQUIRED_COLUMNS}
    if len(set(lens.values())) > 1:
        desc = ", ".join(f"{labels[c]} has {n}" for c, n in lens.items())
        raise RecordedDataError(
            f"{name}: columns have different lengths ({desc}); every column needs one value per sample",
            path=name,
        )
    n = lens["t"]
    if n < 2:
        raise RecordedDataError(
            f"{name}: {n} data row{'s' if n != 1 else ''}; at least 2 are needed (one sample per row)", path=name
        )
    first: tuple[int, str] | None = None
    for c in REQUIRED_COLUMNS:
        ok = np.isfinite(cols[c])
        if c in ("u_alpha", "u_beta") and np.isnan(cols[c][-1]):
            ok[-1] = True  # no input follows the last sample
        if not ok.all():
            i = int(np.argmin(ok))
            if first is None or i < first[0]:
                first = (i, c)
    if first is not None:
        i, c = first
        raise RecordedDataError(
            f"{name}: column {labels[c]!r} has a non-finite value ({float(cols[c][i])!r}) at data row {i + 1}; "
            "replace it by a measured number or drop the row",
            path=name,
            column=labels[c],
            row=i + 1,
        )
    t = cols["t"]
    dec = np.flatnonzero(np.diff(t) <= 0)
    if dec.size:
        k = int(dec[0]) + 1
        raise RecordedDataError(
            f"{name}: {labels['t']!r} is not strictly increasing at data row {k + 1} "
            f"(t={float(t[k])!r} after t={float(t[k - 1])!r} at row {k}); "
            "sort the rows by time and remove repeated samples",
            path=name,
            column=labels["t"],
            row=k + 1,
        )
    y = np.column_stack([cols["i_alpha"], cols["i_beta"]])
    u = np.column_stack([cols["u_alpha"], cols["u_beta"]])
    measured = (labels["i_alpha"].rpartition(".")[2], labels["i_beta"].rpartition(".")[2])
    return Recorded(t=np.ascontiguousarray(t, dtype=np.float64), y=y, u=u, measured=measured)


# --------------------------------------------------------------------------------------------------------------
# time base


def _duration(s: float) -> str:
    for unit, f in (("s", 1.0), ("ms", 1e-3), ("us", 1e-6), ("ns", 1e-9)):
        if abs(s) >= f or unit == "ns":
            return f"{s / f:.4g} {unit}"
    return f"{s:g} s"  # pragma: no cover


def check_time_step(rec: Recorded, dt: float, *, name: str = "recording", rtol: float = 1e-3) -> None:
    """Refuse a recording whose samples are not ``dt`` apart (``RecordedDataError``, one line, with the figures).

    The filters step the drive's model by ``dt`` per row, so a file sampled otherwise (or whose time column is
    in milliseconds) would be filtered wrongly without a word. Every spacing must lie within ``rtol`` of
    ``dt``; the message gives the median and the extreme spacings and the ways out (``--resample``,
    ``motor.dt`` in the configuration, or the unit of ``t``).

    Parameters
    ----------
    rec : Recorded
        The recording.
    dt : float
        The drive's sampling period [s].
    name : str
        How the messages name the recording.
    rtol : float
        Relative tolerance on each spacing [-].
    """
    steps = np.diff(rec.t)
    med = float(np.median(steps))
    lo, hi = float(steps.min()), float(steps.max())
    if abs(lo - dt) <= rtol * dt and abs(hi - dt) <= rtol * dt:
        return
    if abs(med - dt) <= rtol * dt:
        k = int(np.argmax(np.abs(steps - dt)))
        raise RecordedDataError(
            f"{name}: samples are not evenly spaced: t advances by {_duration(float(steps[k]))} at data row {k + 2} "
            f"(spacings from {_duration(lo)} to {_duration(hi)}; the drive's dt is {_duration(dt)}); "
            "pass --resample to interpolate onto dt, or fill the gap",
            path=name,
            column="t",
            row=k + 2,
        )
    unit = _time_unit(med, dt)
    if unit is not None:  # --resample would interpolate a few rows onto millions: no help, and a huge file
        what, factor, after = unit
        match = "the drive's dt" if abs(after - dt) <= rtol * dt else f"{_duration(after)}, then --resample onto dt"
        raise RecordedDataError(
            f"{name}: t advances by {med:.6g} per row (median), which in seconds is {factor:g} times the drive's dt "
            f"of {_duration(dt)}: t looks like {what}; convert it to seconds (divide t by {factor:g}: {match})",
            path=name,
            column="t",
        )
    raise RecordedDataError(
        f"{name}: t advances by {_duration(med)} per row (median), but the drive samples every {_duration(dt)} "
        f"(motor.dt); pass --resample to interpolate onto dt, or set motor.dt to {med:.6g} in --config",
        path=name,
        column="t",
    )


#: Time units a recording's ``t`` may have been written in by mistake (the factor to seconds).
_UNITS = (("microseconds", 1e6), ("milliseconds", 1e3))


def _time_unit(step: float, dt: float) -> tuple[str, float, float] | None:
    """``(unit, factor, step in seconds)`` if a spacing of ``step`` "seconds" is far too long for ``dt`` but right,
    within a factor of 4, once read in that unit (``t`` in ms or us); None otherwise."""
    if not (np.isfinite(step) and step > 0) or step < 100 * dt:
        return None
    best = min(_UNITS, key=lambda u: abs(np.log(step / u[1] / dt)))
    after = step / best[1]
    return (best[0], best[1], after) if 0.25 <= after / dt <= 4 else None


#: The most rows :func:`resample` makes per row of the recording: interpolating further invents the data (and
#: a time column in the wrong unit makes millions of rows from a few).
MAX_RESAMPLE_FACTOR = 100


def _per_row(r: float) -> str:
    return f"{r:,.0f}" if r >= 1000 else f"{r:.1f}"


def resampled_rows(rec: Recorded, dt: float, *, name: str = "recording") -> int:
    """Rows of :func:`resample`'s grid, computed without building it (to check its memory first).

    Refused (``RecordedDataError``, one line with the numbers) when the grid would have more than
    :data:`MAX_RESAMPLE_FACTOR` rows per recorded row: the filter would run on interpolated values, not on data,
    and the usual cause is a time column in milliseconds or microseconds (8 rows became 7,000,001, 437 MB).

    Parameters
    ----------
    rec : Recorded
        The recording.
    dt : float
        The drive's sampling period [s].
    name : str
        How the messages name the recording.

    Returns
    -------
    int
        Rows of the grid.
    """
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    n = int(np.floor(float(rec.t[-1] - rec.t[0]) / dt * (1 + 1e-12))) + 1
    if n > MAX_RESAMPLE_FACTOR * len(rec):
        med = float(np.median(np.diff(rec.t)))
        unit = _time_unit(med, dt)
        why = (
            f"t looks like {unit[0]}: convert it to seconds (divide t by {unit[1]:g})"
            if unit is not None
            else f"a recording sampled every {_duration(med)} is too sparse for the drive's dt; record faster"
        )
        raise RecordedDataError(
            f"{name}: --resample onto dt = {_duration(dt)} would make {n:,} rows from {len(rec):,} "
            f"({_per_row(n / len(rec))} per row, more than {MAX_RESAMPLE_FACTOR}); {why}",
            path=name,
            column="t",
        )
    return n


#: Bytes per row that :func:`resample` holds at its peak: the grid, the currents, the voltages, the indices.
RESAMPLE_ROW_BYTES = 8 * (1 + 2 + 2 + 2 + 1)


def resample(rec: Recorded, dt: float) -> Recorded:
    """``rec`` on the grid ``t_0 + k dt`` up to its last sample: currents interpolated linearly, voltages held.

    A voltage ``u_k`` is applied from ``t_k`` to ``t_{k+1}`` (zero-order hold), so each grid instant takes the
    last voltage applied at or before it; the measured currents are samples, so they are interpolated. Linear
    interpolation averages neighbouring samples, which lowers their noise: the filter's ``R`` then overstates
    it (the estimate is conservative, not wrong).

    Parameters
    ----------
    rec : Recorded
        The recording.
    dt : float
        The drive's sampling period [s].

    Returns
    -------
    Recorded
        The recording on the grid.
    """
    n = resampled_rows(rec, dt)
    span = float(rec.t[-1] - rec.t[0])
    if n < 2:
        raise RecordedDataError(f"the recording spans {_duration(span)}, less than one step of {_duration(dt)}")
    t = rec.t[0] + dt * np.arange(n)
    y = np.column_stack([np.interp(t, rec.t, rec.y[:, j]) for j in range(2)])
    k = np.clip(np.searchsorted(rec.t, t, side="right") - 1, 0, len(rec) - 1)
    u = rec.u[k]
    return Recorded(t=t, y=y, u=np.ascontiguousarray(u), measured=rec.measured)


def read_memory(path: str | os.PathLike[str]) -> int:
    """Bytes that reading ``path`` with :func:`read_recorded` takes at its peak, estimated without reading it.

    CSV cells of the five used columns are held as Python strings (about 80 bytes each) before conversion; the
    row count is estimated from the first 64 KiB. Parquet's row count is in its footer. A ``.mat`` file is
    loaded whole.

    Parameters
    ----------
    path : str or path-like
        The file.

    Returns
    -------
    int
        The estimate [bytes].
    """
    p = Path(path)
    if not p.is_file():
        return 0  # read_recorded says what is wrong with it
    size = p.stat().st_size
    ext = p.suffix.lower()
    if ext == ".parquet":
        try:
            rows = pq.ParquetFile(p).metadata.num_rows
        except (pa.ArrowException, OSError, ValueError):
            return size
        return rows * 5 * 8 * 3
    if ext == ".csv":
        with p.open("rb") as fh:
            head = fh.read(65536)
        lines = max(head.count(b"\n"), 1)
        rows = size * lines // max(len(head), 1) + 1
        return rows * 5 * (80 + 8 * 2)
    return 2 * size


# --------------------------------------------------------------------------------------------------------------
# writing


#: A temporary of :func:`_atomic`: ``.<name>.<host tag>-<pid>.<12 hex>.tmp`` beside the file it will become.
_TEMP = re.compile(r"^\.(?P<name>.+)\.(?P<host>[0-9a-f]{8})-(?P<pid>\d+)\.[0-9a-f]{12}\.tmp$")


def _host_tag() -> str:
    """8 hex digits of this machine's name: a process id is only meaningful on the machine that issued it (a folder
    may be shared over the network), so only temporaries of this host are judged by their pid."""
    import hashlib
    import socket

    return hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True  # it exists (another user's), or cannot be asked: keep its file
    return True


def remove_stale_temporaries(folder: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporaries that :func:`atomic_path` left in ``folder`` when its writer was killed
    (``kill -9``, a power cut), and return them.

    Only files of :func:`atomic_path`'s own name pattern, written on this host by a process that no longer exists,
    are removed: a temporary whose writer still runs (another command writing into the same folder) is its
    writer's to finish, and anything else in the folder (a user's file, another program's temporary) is not ours.
    Called by every atomic write, so the next command that writes into a folder clears what a killed one left
    there; a file of a killed writer can be hundreds of MB and is hidden (its name starts with a dot).

    Parameters
    ----------
    folder : str or path-like
        The folder.

    Returns
    -------
    list of Path
        The files removed.
    """
    removed: list[Path] = []
    host = _host_tag()
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        m = _TEMP.match(entry.name)
        if m is None or m.group("host") != host or int(m.group("pid")) == os.getpid() or _alive(int(m.group("pid"))):
            continue
        with contextlib.suppress(OSError):
            os.unlink(entry.path)
            removed.append(Path(entry.path))
    return removed


class WriteError(OSError):
    """A file that could not be written: one line naming the file, what the system said and the mend
    (``errno`` is the system's; ``str()`` is the line alone, without ``[Errno N]``)."""

    def __str__(self) -> str:
        return str(self.strerror)


def write_error(path: str | os.PathLike[str], exc: BaseException) -> WriteError:
    """``exc`` (an ``OSError`` or pyarrow's error from writing ``path``) as a :class:`WriteError` whose one line
    names ``path`` (not its temporary), the reason and what to do; errors of a full disk or a read-only folder
    otherwise name no file at all (``No space left on device``) or pyarrow's internals.

    Parameters
    ----------
    path : str or path-like
        The file that was being written.
    exc : BaseException
        What the write raised.

    Returns
    -------
    WriteError
        The error to raise.
    """
    from pmsm.paths import write_mend

    err = getattr(exc, "errno", None)
    if not isinstance(err, int):  # pyarrow's text: "... Detail: [errno 28] No space left on device"
        found = re.search(r"errno (\d+)", str(exc))
        err = int(found.group(1)) if found else None
    reason = os.strerror(err) if err else (_one_line(str(exc)) or type(exc).__name__)
    if len(reason) > 160:
        reason = reason[:157] + "..."
    return WriteError(err or 0, f"cannot write {path} ({reason}); {write_mend(err)}")


def _write_failure(e: BaseException) -> bool:
    """Whether ``e`` is the system refusing a write (an errno), not a bug or a damaged input read on the way."""
    if isinstance(e, WriteError):
        return False
    if isinstance(e, OSError) and e.errno is not None:
        return True
    return isinstance(e, OSError | pa.ArrowException) and "errno" in str(e)  # pyarrow's: "... [errno 28] ..."


@contextlib.contextmanager
def _atomic(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path``, on any failure it is removed.

    The temporary's name carries this host and process (:data:`_TEMP`), so that a later write into the folder can
    tell a killed writer's leftover from a running writer's file (:func:`remove_stale_temporaries`, called here).
    An ``OSError`` (or pyarrow's error) of the write becomes a :class:`WriteError` naming ``path``.

    Parameters
    ----------
    path : Path
        The file to write.

    Yields
    ------
    Path
        The temporary to write to.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(path.parent)
        tmp = path.with_name(f".{path.name}.{_host_tag()}-{os.getpid()}.{uuid.uuid4().hex[:12]}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies, as for a plain open
        os.close(fd)
    except OSError as e:
        raise write_error(path, e) from None
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if _write_failure(e):
            raise write_error(path, e) from None
        raise
    with contextlib.suppress(OSError, AttributeError):  # make the rename durable where the OS allows
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


#: Public name of :func:`_atomic` (the study store writes every file through it).
atomic_path = _atomic


def _columns(columns: Mapping[str, Any], what: str = "columns") -> dict[str, np.ndarray]:
    if not columns:
        raise ValueError(f"no {what} to write; pass a dict of name -> 1-D array")
    out: dict[str, np.ndarray] = {}
    n = None
    for k, v in columns.items():
        if not isinstance(k, str):
            raise ValueError(f"column names must be strings, got {k!r}")
        a = np.asarray(v)
        if a.ndim != 1:
            raise ValueError(f"column {k!r} must be 1-D, got shape {a.shape}")
        if n is None:
            n, n_name = a.shape[0], k
        elif a.shape[0] != n:
            raise ValueError(
                f"column {k!r} has {a.shape[0]} values but {n_name!r} has {n}; columns must be equal length"
            )
        out[k] = a
    return out


def _csv_cells(a: np.ndarray) -> list[str]:
    if a.dtype.kind == "f":
        return a.astype(np.float64).astype(str).tolist()  # shortest repr that reads back to the same float64
    if a.dtype.kind in "iubU":
        return a.astype(str).tolist()
    return [str(v) for v in a.tolist()]


def _write_csv(path: Path, cols: dict[str, np.ndarray]) -> None:
    n = next(iter(cols.values())).shape[0]
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(list(cols))
        for lo in range(0, n, _CSV_ROWS_PER_BLOCK):
            cells = [_csv_cells(a[lo : lo + _CSV_ROWS_PER_BLOCK]) for a in cols.values()]
            w.writerows(zip(*cells, strict=True))


_MAT_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,62}$")


def _write_mat(path: Path, cols: dict[str, np.ndarray]) -> None:
    import scipy.io

    with path.open("wb") as fh:  # a file object: savemat would append ".mat" to the temporary name
        scipy.io.savemat(fh, {k: np.asarray(v).reshape(-1, 1) for k, v in cols.items()}, oned_as="column")


def _table(cols: dict[str, np.ndarray]) -> pa.Table:
    return pa.table({k: pa.array(v) for k, v in cols.items()})


def write_table(path: str | os.PathLike[str], columns: Mapping[str, Any]) -> None:
    """Write equal-length 1-D ``columns`` to ``path`` (``.csv``, ``.parquet`` or ``.mat``, by extension).

    CSV gets a header row and full float precision (shortest round-trip repr; NaN as ``nan``), formatted in
    blocks of rows so that memory stays bounded. ``.mat`` (MATLAB v5) holds one N x 1 variable per column,
    so column names must be MATLAB identifiers. Parent folders are created. The file is written to a temporary
    file in the same folder and then renamed over ``path``, so an interruption leaves either the old file or
    the new one, never half of one.

    Parameters
    ----------
    path : str or path-like
        The file; its extension picks the format.
    columns : mapping of str to array_like
        Name -> 1-D values, equal lengths.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in WRITE_FORMATS:
        what = f"{p.suffix!r} files" if p.suffix else "files without an extension"
        raise ValueError(
            f"{p}: cannot write {what}; use one of {', '.join(WRITE_FORMATS)} (the format follows the extension)"
        )
    cols = _columns(columns)
    if ext == ".mat":
        bad = [k for k in cols if not _MAT_NAME.match(k)]
        if bad:
            raise ValueError(f"{p}: column {bad[0]!r} is not a MATLAB variable name; write .csv or .parquet instead")
    with _atomic(p) as tmp:
        if ext == ".csv":
            _write_csv(tmp, cols)
        elif ext == ".mat":
            _write_mat(tmp, cols)
        else:
            pq.write_table(_table(cols), tmp)


# --------------------------------------------------------------------------------------------------------------
# incremental Parquet


_PART = re.compile(r"^part-(\d{6,})\.parquet$")


def _parts(folder: Path) -> list[Path]:
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), f) for f in folder.iterdir() if (m := _PART.match(f.name))]
    return [f for _, f in sorted(found)]


class ParquetSink:
    """Append rows to a Parquet file chunk by chunk, losing no finished chunk if the process dies.

    A Parquet file is only readable once its footer is written, so an open ``ParquetWriter`` that is killed
    leaves nothing readable. Instead each :meth:`write` stores one complete, atomically written part file
    ``<stem>.parts/part-NNNNNN.parquet`` beside ``path``; :meth:`close` merges the parts in order into ``path``
    (one row group per part, written atomically) and removes the folder. After an interruption the rows written
    so far are in the parts folder: :func:`recover_parts` (or ``ParquetSink(path, resume=True)``) picks them up.

    The schema (names and types) is fixed by the first :meth:`write`; later chunks must have the same names and
    are cast to those types. One writer per path; not thread-safe.

    Parameters
    ----------
    path : str or path-like
        The ``.parquet`` file to write.
    resume : bool
        Append to the parts an earlier, interrupted sink left (else they are refused, to be recovered first).
    """

    def __init__(self, path: str | os.PathLike[str], *, resume: bool = False) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() != ".parquet":
            raise ValueError(f"{self.path}: ParquetSink writes .parquet files; give the path a .parquet extension")
        self.parts_dir = self.path.with_name(self.path.stem + ".parts")
        self._schema: pa.Schema | None = None
        self._next = 0
        self._closed = False
        self.rows_written = 0
        parts = _parts(self.parts_dir)
        if parts and not resume:
            raise FileExistsError(
                f"{self.parts_dir} holds {len(parts)} chunk(s) of an unfinished earlier run; call "
                f"recover_parts({str(self.path)!r}) to keep them, ParquetSink(..., resume=True) to append, "
                "or delete the folder"
            )
        if parts:
            self._schema = pq.read_schema(parts[0])
            self._next = int(_PART.match(parts[-1].name).group(1)) + 1  # type: ignore[union-attr]
            self.rows_written = sum(pq.ParquetFile(f).metadata.num_rows for f in parts)

    @property
    def schema(self) -> pa.Schema | None:
        """The schema fixed by the first chunk (``None`` before it)."""
        return self._schema

    def write(self, rows: Mapping[str, Any]) -> None:
        """Append ``rows`` (name -> 1-D array, equal lengths) as one row group, durably, before returning.

        Parameters
        ----------
        rows : mapping of str to array_like
            The columns of the chunk; the first chunk fixes the schema.
        """
        if self._closed:
            raise ValueError(f"{self.path}: the sink is closed")
        table = _table(_columns(rows, "rows"))
        if self._schema is None:
            self._schema = table.schema
        else:
            want, got = set(self._schema.names), set(table.schema.names)
            if want != got:
                raise ValueError(
                    f"{self.path}: chunk columns differ from the first chunk (missing: {sorted(want - got)}, "
                    f"extra: {sorted(got - want)})"
                )
            table = table.select(self._schema.names)
            try:
                table = table.cast(self._schema, safe=True)
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
                raise ValueError(
                    f"{self.path}: chunk types do not match the first chunk's schema ({_one_line(str(exc))})"
                ) from None
        if table.num_rows == 0:
            return
        self.parts_dir.mkdir(parents=True, exist_ok=True)
        with _atomic(self.parts_dir / f"part-{self._next:06d}.parquet") as tmp:
            pq.write_table(table, tmp)
        self._next += 1
        self.rows_written += table.num_rows

    def close(self) -> Path | None:
        """Merge the chunks into :attr:`path` and remove the parts folder; returns the path (``None`` if no chunk).

        Idempotent. With a schema but no rows an empty table with that schema is written.

        Returns
        -------
        Path or None
            :attr:`path`, or None where no chunk (and no schema) was written.
        """
        if self._closed:
            return self.path if self.path.exists() else None
        parts = _parts(self.parts_dir)
        if self._schema is None:
            self._closed = True
            return None
        with _atomic(self.path) as tmp:
            with pq.ParquetWriter(tmp, self._schema) as w:
                if not parts:
                    w.write_table(self._schema.empty_table())
                for f in parts:
                    w.write_table(pq.read_table(f, schema=self._schema))
        shutil.rmtree(self.parts_dir, ignore_errors=True)
        self._closed = True
        return self.path

    def __enter__(self) -> ParquetSink:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()  # also on an exception: the chunks written so far are kept

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"ParquetSink({str(self.path)!r}, {state}, rows_written={self.rows_written})"


def recover_parts(path: str | os.PathLike[str]) -> Path | None:
    """Merge the chunks an interrupted :class:`ParquetSink` left in ``<stem>.parts/`` into ``path``.

    Returns ``path``, or ``None`` if there was nothing to recover. Safe to repeat: the merge rewrites ``path``
    from the parts, and the parts folder is removed only after the merged file is in place.

    Parameters
    ----------
    path : str or path-like
        The file.

    Returns
    -------
    Path or None
        ``path``, or None if there was nothing to recover.
    """
    sink = ParquetSink(path, resume=True)
    if sink.schema is None:
        return None
    return sink.close()
