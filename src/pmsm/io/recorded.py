"""Recorded drive data in: :func:`read_recorded` loads measured currents and applied voltages (``.csv``,
``.parquet`` or ``.mat``) for :func:`pmsm.loop.simulation.estimate_offline`, with one-line
:class:`RecordedDataError` messages that say what is wrong, where (file, column, row) and how to mend it.
"""

from __future__ import annotations

import csv
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = [
    "READ_FORMATS",
    "REQUIRED_COLUMNS",
    "SIMULATED_MEASUREMENT",
    "Recorded",
    "RecordedDataError",
    "read_recorded",
]

#: Columns a recorded data file must have (names are case-sensitive; surrounding whitespace is ignored).
REQUIRED_COLUMNS = ("t", "i_alpha", "i_beta", "u_alpha", "u_beta")
#: The measured currents in a trajectory written by ``pmsm simulate`` (:data:`pmsm.loop.engine.TRAJECTORY`), where
#: ``i_alpha``, ``i_beta`` are the *true* currents. A file with these columns is read by this schema.
SIMULATED_MEASUREMENT = ("y_alpha", "y_beta")
#: Extensions :func:`read_recorded` understands.
READ_FORMATS = (".csv", ".parquet", ".mat")

_REQ = ", ".join(REQUIRED_COLUMNS)
_CSV_HEADER = ",".join(REQUIRED_COLUMNS)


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
