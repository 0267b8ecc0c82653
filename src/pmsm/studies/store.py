"""The results store of a study: one folder that survives interruption at any moment.

Layout of ``DIR``::

    manifest.json                  what the study is and what produced it (written atomically)
    <cell id>.parquet              a cell's per-run rows, present only once the cell is complete
    chunks/<cell id>/runs-<lo>-<hi>.parquet   finished chunks of a cell still in progress
    analysis/<k>-<kind>.json       results of the study's [[analysis]] entries
    summary.json                   one record per complete cell (as ``pmsm compare --json``)

Every file is written to a temporary name in its own folder, flushed to disk and renamed over its final
name (:func:`pmsm.io.files.atomic_path`), so a file under a final name is always complete. A chunk is the unit
of work: its runs and their noise are fixed by the study alone, so resuming means running the chunks
that have no file yet; a cell's final file is the merge of its chunks in run order, after which the
chunk folder is removed. Stray temporaries of a killed writer are removed when the store is opened.

Every reader (``pmsm study status|export|diff``, ``pmsm report``, :mod:`pmsm.studies.results`) opens the folder
through :meth:`Store.open`, which checks the manifest's shape and hash, and reads rows through
:meth:`Store.read_cell`, which checks them against the manifest's cell: a damaged or edited store is one line
saying which file and what to do, never a traceback or a table of the wrong runs.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
import re
import shutil
import socket
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pmsm.io.files import atomic_path
from pmsm.studies.manifest import _shape_problem, _versions, _write_json, git_commit, now
from pmsm.studies.studyfile import Study

__all__ = ["FORMAT", "Store", "check_root"]

FORMAT = "pmsm-study/1"
_CHUNK = re.compile(r"^runs-(\d+)-(\d+)\.parquet$")
_META = b"pmsm.meta"  # JSON in each Parquet file's schema metadata: compute time, horizon, plant
_ANALYSIS = re.compile(r"^\d+-[\w-]+\.json$")  # analysis/<k>-<kind>.json


class Store:
    """A study's results folder (see the module docstring). Open it with :meth:`create` or :meth:`open`.

    Parameters
    ----------
    root : Path
        The folder.
    manifest : dict
        Its manifest (the study, the cells, the invocations).
    """

    def __init__(self, root: Path, manifest: dict) -> None:
        self.root = root
        self.manifest = manifest
        self._lock_fd: int | None = None
        self._fresh = False  # create() wrote a new manifest (nothing of a study was there)
        self._made_root = False  # create() made the folder itself

    # ---- opening --------------------------------------------------------------------------------------------

    @staticmethod
    def read_manifest(root: str | Path, mend: str = "use another folder or --force") -> dict | None:
        """The manifest of ``root`` checked (None if there is none); ``mend`` ends the one-line error: a run can
        replace a damaged store, a reader cannot.

        Parameters
        ----------
        root : str or Path
            The folder.
        mend : str
            What to do, ending the message.

        Returns
        -------
        dict or None
            The manifest.
        """
        p = Path(root) / "manifest.json"
        if not p.is_file():
            return None
        try:
            m = json.loads(p.read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"{p}: unreadable manifest ({e}); {mend}") from None
        if not isinstance(m, dict) or m.get("format") != FORMAT:
            raise ValueError(f"{p}: not a pmsm study manifest ({FORMAT}); {mend}")
        problem = _shape_problem(m)
        if problem is not None:
            raise ValueError(f"{p}: unreadable manifest ({problem}); {mend}")
        return m

    @classmethod
    def open(cls, root: str | Path) -> Store:
        """Open an existing store for reading (``ValueError`` if ``root`` holds none).

        Parameters
        ----------
        root : str or Path
            The folder.

        Returns
        -------
        Store
            The store, not locked.
        """
        root = Path(root)
        if root.is_file():
            raise ValueError(f"{root} is a file; give the --out folder of a study")
        if not root.is_dir():
            raise ValueError(f"{root}: no such folder; give the --out folder of a study")
        m = cls.read_manifest(
            root, "its results cannot be trusted: run the study again (`pmsm study run` with --force)"
        )
        if m is None:
            raise ValueError(f"{root}: holds no study (no manifest.json); give the --out folder of `pmsm study run`")
        return cls(root, m)

    @classmethod
    def create(cls, root: str | Path, study: Study, *, force: bool = False) -> Store:
        """Open ``root`` to run ``study``: a new store, or the same study's to resume.

        A folder holding another study, or results without a manifest, is refused unless ``force``, which
        removes what a store consists of (nothing else) and starts afresh; a folder inside another store is
        refused always (:func:`check_root`). :meth:`discard` undoes a new store that got no result.

        Parameters
        ----------
        root : str or Path
            The folder.
        study : Study
            The study to run.
        force : bool
            Replace another study's store, or results without a manifest.

        Returns
        -------
        Store
            The store, locked against a second run into it.
        """
        root = check_root(root)
        if root.exists() and not root.is_dir():
            raise ValueError(f"{root}: exists and is not a folder; choose another --out")
        made_root = not root.exists()
        m = None
        try:
            m = cls.read_manifest(root)
        except ValueError:
            if not force:
                raise
        if m is not None and m["study_sha256"] != study.sha256 and not force:
            mine = study.canonical()
            differ = [
                k for k in mine if json.dumps(mine[k], sort_keys=True) != json.dumps(m["study"].get(k), sort_keys=True)
            ]
            what = f"; its {', '.join(differ)} differ" if differ else ""
            raise ValueError(
                f"{root} holds a different study ({m['study']['name']!r}, started {m['created']}{what}); "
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
            try:
                store._clear()
            except ValueError:
                store.close()
                raise
            m = None
        store._made_root = made_root
        store._fresh = m is None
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
        else:
            # the same study resumed: where its scenario files lie now, and their text (a store written before the
            # text was kept gets it here, so that its report can replay them wherever the files go)
            m["study"]["scenarios"] = study.canonical()["scenarios"]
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
        """Whether a process holds the store's lock now (a study running into it).

        Returns
        -------
        bool
            True while another process runs a study into it.
        """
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
        """Release the store's lock (a no-op for a store opened for reading)."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def _ours(self) -> list[Path]:
        """The files of this folder that a store writes (by name), and nothing else: a user's own files beside
        or inside its folders (``analysis/notes.txt``, ``data.parquet``) are never among them."""
        r = self.root
        files = [r / n for n in ("manifest.json", "summary.json") if (r / n).is_file()]
        files += [p for p in r.glob("*__*.parquet") if p.is_file()]  # cell files: scenario__controller__estimator
        files += [p for p in r.glob("chunks/*/runs-*-*.parquet") if _CHUNK.match(p.name)]
        files += [p for p in r.glob("analysis/*-*.json") if _ANALYSIS.match(p.name)]
        files += [p for p in r.glob("*__*.parts/part-*.parquet") if p.is_file()]
        return files

    def _remove_ours(self) -> None:
        for p in self._ours():
            p.unlink()
        for d in [
            *self.root.glob("chunks/*"),
            self.root / "chunks",
            self.root / "analysis",
            *self.root.glob("*.parts"),
        ]:
            with contextlib.suppress(OSError):
                d.rmdir()  # only when empty: a folder with anything else in it stays, with that

    def _clear(self) -> None:
        # a study nested in a folder of ours (made before that was refused) is not ours to delete
        for sub in ("chunks", "analysis"):
            for q in (self.root / sub).rglob("manifest.json"):
                if _is_store(q.parent):
                    raise ValueError(f"{q.parent} holds another study inside {self.root}; move it elsewhere first")
        self._remove_ours()

    def discard(self) -> bool:
        """Remove what :meth:`create` made if it holds no result yet (a study that failed before its first chunk),
        so the corrected command needs no ``--force``; True if removed. A store that was there before (this
        study resumed) or that holds a result is kept as it is, and so is anything else in the folder.

        Returns
        -------
        bool
            Whether the store was removed.
        """
        if not self._fresh or self._holds_results():
            return False
        self._remove_ours()
        with contextlib.suppress(OSError):
            (self.root / ".lock").unlink()
        self.close()
        if self._made_root:
            with contextlib.suppress(OSError):
                self.root.rmdir()  # only when empty: nothing but ours was in it
        return True

    def _holds_results(self) -> bool:
        return any(p.name not in ("manifest.json", "summary.json") for p in self._ours())

    def _clean_temporaries(self) -> None:
        for folder in [self.root, self.root / "analysis", *self.root.glob("chunks/*")]:
            if folder.is_dir():
                for p in folder.glob(".*.tmp"):
                    with contextlib.suppress(OSError):
                        p.unlink()

    # ---- manifest ------------------------------------------------------------------------------------------

    def begin(self, **how: Any) -> None:
        """Record an invocation (scheduler, workers, host, command) and write the manifest.

        Parameters
        ----------
        **how
            What the invocation records besides the time, host, process, arguments and versions.
        """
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
        """Record the end of the running invocation and write the manifest.

        Parameters
        ----------
        outcome : str
            ``complete``, ``interrupted`` or ``failed``; the first ``complete`` sets the study's completion time.
        wall_s : float
            Wall-clock time of the invocation [s].
        """
        inv = self.manifest["invocations"][-1]
        inv.update(ended=now(), outcome=outcome, wall_s=wall_s)
        if outcome == "complete" and self.manifest["completed"] is None:
            self.manifest["completed"] = inv["ended"]
        self.save_manifest()

    def save_manifest(self) -> None:
        """Write the manifest (atomically)."""
        _write_json(self.root / "manifest.json", self.manifest)

    @property
    def study(self) -> dict:
        """The study as the manifest holds it (:meth:`pmsm.studies.studyfile.Study.canonical`)."""
        return self.manifest["study"]

    def cells(self) -> list[dict]:
        """The manifest's cells, in table order.

        Returns
        -------
        list of dict
            One entry per cell (:meth:`pmsm.studies.studyfile.Cell.describe`).
        """
        return self.study["cells"]

    def cell(self, cell_id: str) -> dict:
        """The manifest's entry of cell ``cell_id``.

        Parameters
        ----------
        cell_id : str
            The cell's id (:attr:`pmsm.studies.studyfile.Cell.id`).

        Returns
        -------
        dict
            The entry.
        """
        return next(c for c in self.cells() if c["id"] == cell_id)

    # ---- cells and chunks ----------------------------------------------------------------------------------

    def cell_path(self, cell_id: str) -> Path:
        """The file of a complete cell.

        Parameters
        ----------
        cell_id : str
            The cell's id (:attr:`pmsm.studies.studyfile.Cell.id`).

        Returns
        -------
        Path
            ``<root>/<cell_id>.parquet``.
        """
        return self.root / f"{cell_id}.parquet"

    def chunk_dir(self, cell_id: str) -> Path:
        """The folder of a cell's finished chunks, until the cell is merged.

        Parameters
        ----------
        cell_id : str
            The cell's id (:attr:`pmsm.studies.studyfile.Cell.id`).

        Returns
        -------
        Path
            ``<root>/chunks/<cell_id>``.
        """
        return self.root / "chunks" / cell_id

    def chunk_path(self, cell_id: str, lo: int, hi: int) -> Path:
        """The file of one chunk.

        Parameters
        ----------
        cell_id : str
            The cell's id (:attr:`pmsm.studies.studyfile.Cell.id`).
        lo, hi : int
            The chunk's runs, ``lo`` included, ``hi`` not.

        Returns
        -------
        Path
            ``runs-<lo>-<hi>.parquet`` in :meth:`chunk_dir`.
        """
        return self.chunk_dir(cell_id) / f"runs-{lo:09d}-{hi:09d}.parquet"

    def is_complete(self, cell_id: str) -> bool:
        """Whether the cell's runs are merged into its file.

        Parameters
        ----------
        cell_id : str
            The cell's id (:attr:`pmsm.studies.studyfile.Cell.id`).

        Returns
        -------
        bool
            True for a complete cell.
        """
        return self.cell_path(cell_id).is_file()

    def done_chunks(self, cell_id: str) -> set[tuple[int, int]]:
        """The chunks of a cell already stored (by their file names), so a resumed study skips them.

        Parameters
        ----------
        cell_id : str
            The cell's id (:attr:`pmsm.studies.studyfile.Cell.id`).

        Returns
        -------
        set of (int, int)
            Their ``(lo, hi)``.
        """
        d = self.chunk_dir(cell_id)
        if not d.is_dir():
            return set()
        return {(int(m.group(1)), int(m.group(2))) for p in d.iterdir() if (m := _CHUNK.match(p.name))}

    def write_chunk(self, cell_id: str, lo: int, hi: int, rows: dict[str, np.ndarray], meta: dict) -> None:
        """Write one finished chunk (``meta``: its ``wall_s`` and what the run reported, e.g. ``horizon_s``).

        Parameters
        ----------
        cell_id : str
            The cell's id (:attr:`pmsm.studies.studyfile.Cell.id`).
        lo, hi : int
            The chunk's runs, ``lo`` included, ``hi`` not.
        rows : dict of str to ndarray
            The per-run columns.
        meta : dict
            Kept in the file's metadata.
        """
        path = self.chunk_path(cell_id, lo, hi)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {**meta, "cell": cell_id, "study_sha256": self.manifest["study_sha256"]}  # whose runs these are
        with atomic_path(path) as tmp:
            pq.write_table(_with_meta(pa.table({k: pa.array(np.asarray(v)) for k, v in rows.items()}), meta), tmp)

    def finish_cell(self, cell_id: str, chunks: list[tuple[int, int]]) -> Path:
        """Merge a cell's chunks (all of ``chunks`` must be done) into its final file, then drop them.

        Parameters
        ----------
        cell_id : str
            The cell's id (:attr:`pmsm.studies.studyfile.Cell.id`).
        chunks : list of (int, int)
            The cell's chunks, in order.

        Returns
        -------
        Path
            The cell's file.
        """
        table, meta = self._read(cell_id, [(self.chunk_path(cell_id, lo, hi), lo, hi, True) for lo, hi in chunks])
        with atomic_path(self.cell_path(cell_id)) as tmp:
            pq.write_table(_with_meta(table, meta), tmp)
        shutil.rmtree(self.chunk_dir(cell_id), ignore_errors=True)
        with contextlib.suppress(OSError):
            (self.root / "chunks").rmdir()  # only when empty
        return self.cell_path(cell_id)

    def _read(self, cell_id: str, files: list[tuple[Path, int, int, bool]]) -> tuple[pa.Table, dict]:
        """The rows of ``(path, lo, hi, chunk)`` files of cell ``cell_id``, each checked to hold the runs
        ``lo .. hi-1`` of this cell of this study, merged."""
        tables, metas = [], []
        for path, lo, hi, chunk in files:
            tables.append(_parquet(path, pq.read_table))
            _check_runs(path, tables[-1], lo, hi, chunk)
            metas.append(json.loads((tables[-1].schema.metadata or {}).get(_META, b"{}")))
            self._check_owner(path, metas[-1], self.cell(cell_id))
        meta = {**metas[0], "wall_s": float(sum(m.get("wall_s", np.nan) for m in metas))}
        return pa.concat_tables([t.replace_schema_metadata(None) for t in tables]), meta

    def _files(self, cell_id: str, partial: bool) -> list[tuple[Path, int, int, bool]]:
        """The files holding a cell's stored runs, as :meth:`_read` takes them: its final file once complete,
        else (with ``partial``) its finished chunks in run order; none if nothing is stored."""
        if self.is_complete(cell_id):
            return [(self.cell_path(cell_id), 0, self.cell(cell_id)["runs"], False)]
        if not partial:
            return []
        return [(self.chunk_path(cell_id, lo, hi), lo, hi, True) for lo, hi in sorted(self.done_chunks(cell_id))]

    def read_cell(self, cell_id: str, *, partial: bool = False) -> tuple[dict[str, np.ndarray], dict] | None:
        """A cell's per-run rows and its metadata (``wall_s``: the compute time that produced them, ...);
        with ``partial`` the finished chunks of an incomplete cell. ``None`` if nothing is there.

        Parameters
        ----------
        cell_id : str
            The cell's id (:attr:`pmsm.studies.studyfile.Cell.id`).
        partial : bool
            Read the finished chunks of an incomplete cell.

        Returns
        -------
        tuple of (dict of str to ndarray, dict) or None
            The rows and the metadata.
        """
        files = self._files(cell_id, partial)
        if not files:
            return None
        t, meta = self._read(cell_id, files)
        return {k: t.column(k).to_numpy() for k in t.column_names}, meta

    def _check_owner(self, path: Path, meta: dict, cell: dict) -> None:
        """A file's metadata names the cell and study that wrote it (files of older versions: their plant
        only); a file copied from another cell or study, with the same run indices, is refused by name."""
        if (
            meta.get("cell", cell["id"]) != cell["id"]
            or meta.get("study_sha256", self.manifest["study_sha256"]) != self.manifest["study_sha256"]
            or (cell["plant"] is not None and meta.get("plant", cell["plant"]) != cell["plant"])
        ):
            other = meta.get("cell", f"plant {meta.get('plant')}")
            raise ValueError(
                f"{path}: holds the runs of another cell or study ({other}); delete it and resume the study"
            )

    def columns(self, cell_id: str) -> list[str]:
        """The per-run columns stored for a complete cell (read from its file's footer).

        Parameters
        ----------
        cell_id : str
            The cell's id (:attr:`pmsm.studies.studyfile.Cell.id`).

        Returns
        -------
        list of str
            The column names.
        """
        return _parquet(self.cell_path(cell_id), pq.read_schema).names

    # ---- analyses and summary ------------------------------------------------------------------------------

    def analysis_path(self, k: int, kind: str) -> Path:
        """The file of analysis ``k``'s result.

        Parameters
        ----------
        k : int
            The analysis' index in the study file.
        kind : str
            Its kind.

        Returns
        -------
        Path
            ``<root>/analysis/<k>-<kind>.json``.
        """
        return self.root / "analysis" / f"{k}-{kind}.json"

    def write_analysis(self, k: int, kind: str, result: dict) -> None:
        """Store analysis ``k``'s result (atomically).

        Parameters
        ----------
        k : int
            The analysis' index in the study file.
        kind : str
            Its kind.
        result : dict
            The JSON-able result.
        """
        _write_json(self.analysis_path(k, kind), result)

    def read_analysis(self, k: int, kind: str) -> dict | None:
        """The stored result of analysis ``k`` (``{"rows": [...]}``), None if not yet run; a damaged file is a
        one-line error naming it (the study reruns the analysis once the file is gone).

        Parameters
        ----------
        k : int
            The analysis' index in the study file.
        kind : str
            Its kind.

        Returns
        -------
        dict or None
            The result.
        """
        p = self.analysis_path(k, kind)
        if not p.is_file():
            return None
        mend = "delete it and resume the study (the analysis runs again)"
        try:
            res = json.loads(p.read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"{p}: unreadable ({e}); {mend}") from None
        rows = res.get("rows") if isinstance(res, dict) else None
        if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
            raise ValueError(f"{p}: not an analysis result (no list of rows); {mend}")
        return res

    def write_summary(self, records: list[dict]) -> None:
        """Write the study's records to ``summary.json`` (atomically).

        Parameters
        ----------
        records : list of dict
            One record per complete cell.
        """
        _write_json(self.root / "summary.json", records)

    # ---- status --------------------------------------------------------------------------------------------

    def status(self, *, check: bool = True) -> list[dict]:
        """Per cell: state (done / partial / pending), runs done of runs, and ``compute_s``, the compute time
        that produced its stored runs (from the files' metadata; None where unknown).

        With ``check`` (the default) every stored file is read with the checks of :meth:`read_cell`, which is
        what ``pmsm study run`` applies when it merges the chunks: a damaged or foreign file is the same one-line
        error here as there, never counted as kept. Without it only the file names are listed (the count of a
        Ctrl-C's message, which must not fail on a file that the next run will name).

        Parameters
        ----------
        check : bool
            Read every stored file with its checks.

        Returns
        -------
        list of dict
            Per cell: ``id``, ``state``, ``runs_done``, ``runs``, ``chunks`` and ``compute_s`` [s].
        """
        out = []
        chunk_runs = self.study["chunk_runs"]
        for c in self.cells():
            state, n, compute = self._stored(c, check)
            out.append(
                {
                    "id": c["id"],
                    "state": state,
                    "runs_done": n,
                    "runs": c["runs"],
                    "chunks": -(-c["runs"] // chunk_runs),
                    "compute_s": compute,
                }
            )
        return out

    def _stored(self, cell: dict, check: bool) -> tuple[str, int, float | None]:
        """A cell's state, runs stored and their compute time (see :meth:`status`).

        A study running into the store may merge a cell's chunks into its final file between the listing and the
        reading (the chunks are then gone): that is retried on the new listing, not reported as damage."""
        for attempt in range(3):
            files = self._files(cell["id"], partial=True)
            state = "pending" if not files else ("partial" if files[0][3] else "done")
            if not files or not check:
                return state, sum(hi - lo for _, lo, hi, _ in files), None
            try:
                table, meta = self._read(cell["id"], files)
            except ValueError:
                if attempt < 2 and not all(f[0].exists() for f in files):
                    continue
                raise
            wall = meta.get("wall_s", math.nan)
            return state, table.num_rows, (float(wall) if math.isfinite(wall) else None)
        raise AssertionError  # pragma: no cover - the last attempt returns or raises


def check_root(root: str | os.PathLike[str], *, flag: str = "--out") -> Path:
    """``root`` as the folder of a new or resumed store, or a one-line ``ValueError``: an empty path (it would
    make the current folder a store) or a folder inside another study's store (whose ``--force`` would delete
    it). ``pmsm study run`` and ``pmsm compare --out`` give it the option's text as typed.

    Parameters
    ----------
    root : str or path-like
        The folder.
    flag : str
        The option it came from, the head of the message.

    Returns
    -------
    Path
        ``root``.
    """
    if not str(root).strip():
        raise ValueError(f"{flag} is empty; give the results folder, e.g. {flag} results/study")
    p = Path(root)
    for parent in p.resolve().parents:
        if _is_store(parent):
            raise ValueError(f"{flag} {p} lies inside the study store {parent}; choose a folder outside it")
    inner = _store_below(p)
    if inner is not None:
        raise ValueError(f"{flag} {p} holds the study store {inner}; choose a folder that holds none")
    return p


def _store_below(root: Path, depth: int = 3, budget: int = 10_000) -> Path | None:
    """A study store in a folder under ``root`` (a few levels down, a bounded number of entries: a large tree
    is not walked), or None. A store made around it would then be refused by that store's own checks."""
    if not root.is_dir() or (root / "manifest.json").is_file():
        return None
    level = [root]
    for _ in range(depth):
        below = []
        for folder in level:
            try:
                subs = [q for q in folder.iterdir() if q.is_dir() and not q.is_symlink()]
            except OSError:
                continue
            budget -= len(subs)
            if budget < 0:
                return None
            for q in subs:
                if _is_store(q):
                    return q
            below += subs
        level = below
    return None


def _is_store(folder: Path) -> bool:
    """Whether ``folder`` holds a study's manifest (a damaged one too, if results lie beside it)."""
    p = folder / "manifest.json"
    try:
        m = json.loads(p.read_text())
    except (OSError, ValueError):
        return p.is_file() and _store_like(folder)
    return isinstance(m, dict) and m.get("format") == FORMAT


def _parquet(path: Path, read: Any) -> Any:
    """``read(path)`` of a store's Parquet file; a damaged one (truncated, overwritten) is a one-line error."""
    try:
        return read(path)
    except (OSError, ValueError) as e:  # pyarrow's errors are these
        why = re.sub(r"^Could not open Parquet input source '.*?': ", "", " ".join(str(e).split()))  # the path again
        raise ValueError(f"{path}: unreadable ({why}); delete it and resume the study") from None


def _mismatch(path: Path, n: int, runs: int) -> str:
    return f"{path}: holds {n} runs, but its cell in the manifest has {runs}; delete it and resume the study"


def _check_runs(path: Path, table: pa.Table, lo: int, hi: int, chunk: bool) -> None:
    """The rows of ``path`` are the runs ``lo .. hi-1`` (a chunk's, by its name; a cell's, by the manifest), or a
    one-line error naming the file: a file copied from another study would otherwise give wrong tables."""
    got = table.column("run").to_numpy() if "run" in table.column_names else None
    if got is not None and np.array_equal(got, np.arange(lo, hi)):
        return
    if not chunk and (got is None or got.size != hi - lo):
        raise ValueError(_mismatch(path, 0 if got is None else got.size, hi - lo))
    what = f"runs {lo}..{hi - 1} (its name)" if chunk else f"the runs 0..{hi - 1} of its cell in the manifest"
    raise ValueError(f"{path}: does not hold {what}; delete it and resume the study")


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
