"""Result files out, and nothing half-written: :func:`write_table` writes equal-length columns to ``.csv``,
``.parquet`` or ``.mat`` atomically; :class:`ParquetSink` appends rows chunk by chunk so that an interrupted
study loses no finished chunk; temporaries of dead writers are removed (:func:`remove_stale_temporaries`).
"""

from __future__ import annotations

import contextlib
import csv
import os
import re
import shutil
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pmsm.io.recorded import _one_line

__all__ = [
    "WRITE_FORMATS",
    "ParquetSink",
    "WriteError",
    "atomic_path",
    "recover_parts",
    "remove_stale_temporaries",
    "write_error",
    "write_table",
]

#: Extensions :func:`write_table` understands.
WRITE_FORMATS = (".csv", ".parquet", ".mat")
_CSV_ROWS_PER_BLOCK = 65536  # rows formatted at a time: memory stays bounded whatever the table's length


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
    from pmsm.io.paths import write_mend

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
