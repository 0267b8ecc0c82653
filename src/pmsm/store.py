"""The results store of a study: one folder that survives interruption at any moment.

Layout of ``DIR``::

    manifest.json                  what the study is and what produced it (written atomically)
    <cell id>.parquet              a cell's per-run rows, present only once the cell is complete
    chunks/<cell id>/runs-<lo>-<hi>.parquet   finished chunks of a cell still in progress
    analysis/<k>-<kind>.json       results of the study's [[analysis]] entries
    summary.json                   one record per complete cell (as ``pmsm compare --json``)

Every file is written to a temporary name in its own folder, flushed to disk and renamed over its final
name (:func:`pmsm.io.atomic_path`), so a file under a final name is always complete. A chunk is the unit
of work: its runs and their noise are fixed by the study alone, so resuming means running the chunks
that have no file yet; a cell's final file is the merge of its chunks in run order, after which the
chunk folder is removed. Stray temporaries of a killed writer are removed when the store is opened.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import json
import os
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pmsm.io import atomic_path
from pmsm.studyfile import Study

__all__ = ["FORMAT", "Store", "compare_stores", "git_commit", "now"]

FORMAT = "pmsm-study/1"
_CHUNK = re.compile(r"^runs-(\d+)-(\d+)\.parquet$")
_META = b"pmsm.meta"  # JSON in each Parquet file's schema metadata: compute time, horizon, plant


def now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def git_commit() -> str | None:
    """The commit of the git checkout that holds the running ``pmsm`` package (``+dirty`` if modified)."""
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


def _write_json(path: Path, obj: Any) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=1, allow_nan=True))


class Store:
    """A study's results folder (see the module docstring). Open it with :meth:`create` or :meth:`open`."""

    def __init__(self, root: Path, manifest: dict) -> None:
        self.root = root
        self.manifest = manifest
        self._lock_fd: int | None = None

    # ---- opening --------------------------------------------------------------------------------------------

    @staticmethod
    def read_manifest(root: str | Path) -> dict | None:
        p = Path(root) / "manifest.json"
        if not p.is_file():
            return None
        try:
            m = json.loads(p.read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"{p}: unreadable manifest ({e}); use another folder or --force") from None
        if not isinstance(m, dict) or m.get("format") != FORMAT:
            raise ValueError(f"{p}: not a pmsm study manifest ({FORMAT}); use another folder or --force")
        return m

    @classmethod
    def open(cls, root: str | Path) -> Store:
        """Open an existing store for reading (``ValueError`` if ``root`` holds none)."""
        root = Path(root)
        if root.is_file():
            raise ValueError(f"{root} is a file; give the --out folder of a study")
        if not root.is_dir():
            raise ValueError(f"{root}: no such folder; give the --out folder of a study")
        m = cls.read_manifest(root)
        if m is None:
            raise ValueError(f"{root}: holds no study (no manifest.json); give the --out folder of `pmsm study run`")
        return cls(root, m)

    @classmethod
    def create(cls, root: str | Path, study: Study, *, force: bool = False) -> Store:
        """Open ``root`` to run ``study``: a new store, or the same study's to resume.

        A folder holding another study, or results without a manifest, is refused unless ``force``, which
        removes what a store consists of (nothing else) and starts afresh.
        """
        root = Path(root)
        if root.exists() and not root.is_dir():
            raise ValueError(f"{root}: exists and is not a folder; choose another --out")
        m = None
        try:
            m = cls.read_manifest(root)
        except ValueError:
            if not force:
                raise
        if m is not None and m["study_sha256"] != study.sha256 and not force:
            raise ValueError(
                f"{root} holds a different study ({m['study']['name']!r}, started {m['created']}); "
                "choose another --out, or --force to replace it"
            )
        if m is None and not force and root.is_dir() and _store_like(root):
            raise ValueError(
                f"{root} holds results without a study manifest (an earlier pmsm version or a foreign run); "
                "choose another --out, or --force to replace them"
            )
        root.mkdir(parents=True, exist_ok=True)
        store = cls(root, m or {})
        store._lock()
        if force and (m is None or m["study_sha256"] != study.sha256):
            store._clear()
            m = None
        if m is None:
            m = {
                "format": FORMAT,
                "study": study.canonical(),
                "study_sha256": study.sha256,
                "study_file": {
                    "path": study.file_path,
                    "text": study.file_text,
                    "sha256": _sha(study.file_text) if study.file_text else None,
                },
                "created": now(),
                "completed": None,
                "invocations": [],
            }
        store.manifest = m
        store.save_manifest()  # before any result: a folder with results always has its manifest
        store._clean_temporaries()
        return store

    def _lock(self) -> None:
        fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise ValueError(
                f"{self.root} is in use by another running study; wait for it or use another --out"
            ) from None
        self._lock_fd = fd

    def is_running(self) -> bool:
        """Whether a process holds the store's lock now (a study running into it)."""
        try:
            fd = os.open(self.root / ".lock", os.O_RDONLY)
        except OSError:
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            return True
        finally:
            os.close(fd)  # closing releases a lock we got
        return False

    def close(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def _clear(self) -> None:
        for p in self.root.iterdir():
            if (
                p.name in ("manifest.json", "summary.json", "chunks", "analysis")
                or p.suffix == ".parquet"
                or (p.is_dir() and p.name.endswith(".parts"))
            ):
                shutil.rmtree(p) if p.is_dir() else p.unlink()

    def _clean_temporaries(self) -> None:
        for folder in [self.root, self.root / "analysis", *self.root.glob("chunks/*")]:
            if folder.is_dir():
                for p in folder.glob(".*.tmp"):
                    with contextlib.suppress(OSError):
                        p.unlink()

    # ---- manifest ------------------------------------------------------------------------------------------

    def begin(self, **how: Any) -> None:
        """Record an invocation (scheduler, workers, host, command) and write the manifest."""
        self.manifest["invocations"].append(
            {
                "started": now(),
                "ended": None,
                "outcome": "running",
                "host": socket.gethostname(),
                "pid": os.getpid(),
                "argv": sys.argv,
                "versions": _versions(),
                "git_commit": git_commit(),
                **how,
            }
        )
        self.save_manifest()

    def end(self, outcome: str, wall_s: float) -> None:
        inv = self.manifest["invocations"][-1]
        inv.update(ended=now(), outcome=outcome, wall_s=wall_s)
        if outcome == "complete" and self.manifest["completed"] is None:
            self.manifest["completed"] = inv["ended"]
        self.save_manifest()

    def save_manifest(self) -> None:
        _write_json(self.root / "manifest.json", self.manifest)

    @property
    def study(self) -> dict:
        return self.manifest["study"]

    def cells(self) -> list[dict]:
        return self.study["cells"]

    # ---- cells and chunks ----------------------------------------------------------------------------------

    def cell_path(self, cell_id: str) -> Path:
        return self.root / f"{cell_id}.parquet"

    def chunk_dir(self, cell_id: str) -> Path:
        return self.root / "chunks" / cell_id

    def chunk_path(self, cell_id: str, lo: int, hi: int) -> Path:
        return self.chunk_dir(cell_id) / f"runs-{lo:09d}-{hi:09d}.parquet"

    def is_complete(self, cell_id: str) -> bool:
        return self.cell_path(cell_id).is_file()

    def done_chunks(self, cell_id: str) -> set[tuple[int, int]]:
        d = self.chunk_dir(cell_id)
        if not d.is_dir():
            return set()
        return {(int(m.group(1)), int(m.group(2))) for p in d.iterdir() if (m := _CHUNK.match(p.name))}

    def write_chunk(self, cell_id: str, lo: int, hi: int, rows: dict[str, np.ndarray], meta: dict) -> None:
        """Write one finished chunk (``meta``: its ``wall_s`` and what the run reported, e.g. ``horizon_s``)."""
        path = self.chunk_path(cell_id, lo, hi)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            pq.write_table(_with_meta(pa.table({k: pa.array(np.asarray(v)) for k, v in rows.items()}), meta), tmp)

    def finish_cell(self, cell_id: str, chunks: list[tuple[int, int]]) -> Path:
        """Merge a cell's chunks (all of ``chunks`` must be done) into its final file, then drop them."""
        rows_meta = self._read([self.chunk_path(cell_id, lo, hi) for lo, hi in chunks])
        table, meta = rows_meta
        if not np.array_equal(table.column("run").to_numpy(), np.arange(chunks[-1][1])):
            raise RuntimeError(f"{cell_id}: chunks do not cover runs 0..{chunks[-1][1] - 1} once each")
        with atomic_path(self.cell_path(cell_id)) as tmp:
            pq.write_table(_with_meta(table, meta), tmp)
        shutil.rmtree(self.chunk_dir(cell_id), ignore_errors=True)
        with contextlib.suppress(OSError):
            (self.root / "chunks").rmdir()  # only when empty
        return self.cell_path(cell_id)

    @staticmethod
    def _read(paths: list[Path]) -> tuple[pa.Table, dict]:
        tables = [pq.read_table(p) for p in paths]
        metas = [json.loads((t.schema.metadata or {}).get(_META, b"{}")) for t in tables]
        meta = {**metas[0], "wall_s": float(sum(m.get("wall_s", np.nan) for m in metas))}
        return pa.concat_tables([t.replace_schema_metadata(None) for t in tables]), meta

    def read_cell(self, cell_id: str, *, partial: bool = False) -> tuple[dict[str, np.ndarray], dict] | None:
        """A cell's per-run rows and its metadata (``wall_s``: the compute time that produced them, ...);
        with ``partial`` the finished chunks of an incomplete cell. ``None`` if nothing is there."""
        if self.is_complete(cell_id):
            paths = [self.cell_path(cell_id)]
        elif partial and self.done_chunks(cell_id):
            paths = [self.chunk_path(cell_id, lo, hi) for lo, hi in sorted(self.done_chunks(cell_id))]
        else:
            return None
        t, meta = self._read(paths)
        return {k: t.column(k).to_numpy() for k in t.column_names}, meta

    # ---- analyses and summary ------------------------------------------------------------------------------

    def analysis_path(self, k: int, kind: str) -> Path:
        return self.root / "analysis" / f"{k}-{kind}.json"

    def write_analysis(self, k: int, kind: str, result: dict) -> None:
        _write_json(self.analysis_path(k, kind), result)

    def read_analysis(self, k: int, kind: str) -> dict | None:
        p = self.analysis_path(k, kind)
        return json.loads(p.read_text()) if p.is_file() else None

    def write_summary(self, records: list[dict]) -> None:
        _write_json(self.root / "summary.json", records)

    # ---- status --------------------------------------------------------------------------------------------

    def status(self) -> list[dict]:
        """Per cell: state (done / partial / pending), runs done of runs, compute time so far."""
        out = []
        chunk_runs = self.study["chunk_runs"]
        for c in self.cells():
            if self.is_complete(c["id"]):
                n = pq.ParquetFile(self.cell_path(c["id"])).metadata.num_rows
                state = "done"
            else:
                done = self.done_chunks(c["id"])
                n = sum(hi - lo for lo, hi in done)
                state = "partial" if done else "pending"
            out.append(
                {
                    "id": c["id"],
                    "state": state,
                    "runs_done": n,
                    "runs": c["runs"],
                    "chunks": -(-c["runs"] // chunk_runs),
                }
            )
        return out


def compare_stores(a: Store, b: Store) -> dict[str, Any]:
    """Compare two stores cell by cell, run by run: the check that a rerun (another machine, thread count,
    scheduler or version of pmsm) reproduced a stored study. Complete cells present in both are compared on every
    per-run column, bit for bit (a float's bits: a NaN equals the same NaN, -0.0 differs from 0.0); the compute
    time, kept in the files' metadata, is not compared.

    Returns ``identical`` (cell ids), ``differ`` (cell id -> what differs: columns and how many runs), ``only_a``,
    ``only_b`` (cells of one study only) and ``incomplete`` (cells of both, not yet complete in both).
    """
    ids_a = {c["id"] for c in a.cells()}
    ids_b = {c["id"] for c in b.cells()}
    only_b = [c["id"] for c in b.cells() if c["id"] not in ids_a]
    out: dict[str, Any] = {"identical": [], "differ": {}, "only_a": [], "only_b": only_b, "incomplete": []}
    for cell_id in (c["id"] for c in a.cells()):
        if cell_id not in ids_b:
            out["only_a"].append(cell_id)
            continue
        if not (a.is_complete(cell_id) and b.is_complete(cell_id)):
            out["incomplete"].append(cell_id)
            continue
        rows_a, rows_b = _read_rows(a, cell_id), _read_rows(b, cell_id)
        what = [f"column {k} only in the first" for k in rows_a if k not in rows_b]
        what += [f"column {k} only in the second" for k in rows_b if k not in rows_a]
        for k in (k for k in rows_a if k in rows_b):
            x, y = rows_a[k], rows_b[k]
            if x.shape != y.shape or x.dtype != y.dtype:
                what.append(f"{k}: {x.shape[0]} runs of {x.dtype} against {y.shape[0]} of {y.dtype}")
                continue
            bits = f"u{x.itemsize}"
            same = x.view(bits) == y.view(bits) if x.dtype.kind == "f" else x == y
            if not same.all():
                what.append(f"{k} in {int((~same).sum())} runs")
        if what:
            out["differ"][cell_id] = what
        else:
            out["identical"].append(cell_id)
    return out


def _read_rows(store: Store, cell_id: str) -> dict[str, np.ndarray]:
    try:
        return store.read_cell(cell_id)[0]
    except (OSError, ValueError) as e:  # pyarrow's errors are these
        raise ValueError(f"{store.cell_path(cell_id)}: unreadable ({e}); delete it and resume the study") from None


def _with_meta(table: pa.Table, meta: dict) -> pa.Table:
    return table.replace_schema_metadata({_META: json.dumps(meta).encode()})


def _sha(text: str) -> str:
    import hashlib

    return hashlib.sha256(text.encode()).hexdigest()


def _store_like(root: Path) -> bool:
    return any(
        p.suffix == ".parquet" or p.name in ("summary.json", "chunks") or p.name.endswith(".parts")
        for p in root.iterdir()
    )
