"""Terminal output of the commands: a progress line on stderr and tables that fit the width.

Kept free of heavy imports (a command's start-up time is the user's wait, benchmarks/startup.py).

- :class:`Progress` draws one line on stderr. On a terminal it is redrawn in place (at most 10 times a
  second) and erased when done, so what follows starts on a clean line and nothing stale stays behind;
  elsewhere (a log file, a pipe) it writes a plain line every :attr:`Progress.log_every` seconds, so a long
  run shows that it is alive without flooding the log. stdout is never touched: ``--json`` stays parseable.
- :func:`render_table` lays out a table in plain text. Columns are given in the order shown and ranked by
  importance; when all do not fit ``width``, the least important are left out and a footnote names them
  (``--wide`` shows all; ``--json`` has every figure). Rows are never wrapped as text.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass
from typing import IO

__all__ = ["Column", "Progress", "json_text", "render_table", "table_width"]


def _is_tty(stream: IO[str]) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


def _clock(s: float) -> str:
    s = round(s)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class _Interrupt:
    """A Ctrl-C that something swallowed: numba's compiler catches a KeyboardInterrupt in a ctypes callback, an
    object's ``__del__`` cannot raise one. The command line's handler sets :attr:`pending`, and the next
    progress update, a safe point between chunks, raises it again."""

    pending = False


INTERRUPT = _Interrupt()


class Progress:
    """One progress line on ``stream`` (default stderr) for one task at a time; see the module docstring.

    Parameters
    ----------
    stream : text stream, optional
        Where the line goes; a terminal gets one redrawn line, anything else a plain line every
        :attr:`log_every` seconds.
    enabled : bool
        False: draw nothing (``--quiet``), while still raising a pending interrupt on :meth:`update`.
    """

    log_every = 10.0  # seconds between plain lines when the stream is not a terminal

    def __init__(self, stream: IO[str] | None = None, *, enabled: bool = True) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = _is_tty(self.stream)
        self._desc = ""
        self._total = 0
        self._done = 0
        self._t0 = 0.0
        self._last = 0.0
        self._first: tuple[float, int] | None = None  # (time, done) of the first progress: compilation excluded
        self._drawn = False

    def start(self, description: str, total: int) -> None:
        """Begin a task: ``total`` units of work described as ``description``.

        Parameters
        ----------
        description : str
            What is being done, the head of the line.
        total : int
            Units of work (runs), at least 1.
        """
        self.clear()
        self._desc, self._total, self._done = description, max(int(total), 1), 0
        self._t0 = self._last = time.monotonic()
        self._first = None
        if self.tty:
            self._draw()

    def update(self, done: int) -> None:
        """Record that ``done`` of the task's units are finished, and redraw when it is time to.

        A Ctrl-C caught while compiled code ran is raised here, between chunks.

        Parameters
        ----------
        done : int
            Units finished so far (not an increment).
        """
        if INTERRUPT.pending:
            INTERRUPT.pending = False
            raise KeyboardInterrupt
        self._done = min(int(done), self._total)
        now = time.monotonic()
        if self._first is None and self._done > 0:
            self._first = (now, self._done)
        if not self.enabled:
            return
        if self.tty and (now - self._last >= 0.1 or self._done == self._total):
            self._last = now
            self._draw()
        elif not self.tty and now - self._last >= self.log_every and self._done < self._total:
            self._last = now
            pct = 100 * self._done / self._total
            self.stream.write(f"{self._desc}: {self._done}/{self._total} ({pct:.0f}%), {self._eta(now)}\n")
            self.stream.flush()

    def _eta(self, now: float) -> str:
        """Elapsed time, and the time left at the rate since the first progress (which follows compilation)."""
        elapsed = now - self._t0
        if self._first is None or self._done <= self._first[1]:
            return f"{_clock(elapsed)} elapsed"
        t1, d1 = self._first
        left = (now - t1) * (self._total - self._done) / (self._done - d1)
        return f"{_clock(elapsed)} elapsed, about {_clock(left)} left"

    def _draw(self) -> None:
        if not self.enabled:
            return
        width = shutil.get_terminal_size((80, 24)).columns - 1
        frac = self._done / self._total
        bar = 20
        fill = int(frac * bar)
        text = (
            f"{self._desc} [{'#' * fill}{'.' * (bar - fill)}] {self._done}/{self._total} ({100 * frac:.0f}%) "
            f"{self._eta(time.monotonic())}"
        )
        self.stream.write("\r" + text[:width] + "\x1b[K")
        self.stream.flush()
        self._drawn = True

    def finish(self) -> None:
        """Show the task complete, and end the line: what follows starts on a fresh line."""
        self._done = self._total
        if not self.enabled:
            return
        now = time.monotonic()
        if self.tty:
            self._draw()
            self.stream.write("\n")
            self._drawn = False
        else:
            self.stream.write(f"{self._desc}: {self._done}/{self._total} (100%), {_clock(now - self._t0)} elapsed\n")
        self.stream.flush()

    def clear(self) -> None:
        """Erase the line (terminal) so that the next output starts at the left margin."""
        if self._drawn:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._drawn = False

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.clear()


@dataclass(frozen=True)
class Column:
    """A column of :func:`render_table`.

    Attributes
    ----------
    header : str
        Its heading.
    rank : int
        0: always shown; larger: dropped first when the table is too wide.
    align : str
        ``">"`` (right, numbers) or ``"<"`` (left, names).
    """

    header: str
    rank: int  # 0 = always shown; larger = dropped first when the table is too wide
    align: str = ">"


def table_width(stream: IO[str] | None = None) -> int | None:
    """The width a table on ``stream`` (default stdout) must fit.

    Parameters
    ----------
    stream : text stream, optional
        Where the table goes.

    Returns
    -------
    int or None
        The terminal's width, or ``COLUMNS`` when set [characters]; None (no limit) for a pipe or a file, which
        get whole tables.
    """
    stream = stream if stream is not None else sys.stdout
    if _is_tty(stream):
        return shutil.get_terminal_size((80, 24)).columns
    cols = os.environ.get("COLUMNS", "")
    return int(cols) if cols.isdigit() and int(cols) > 0 else None


def render_table(
    title: str, columns: list[Column], rows: list[list[str]], *, width: int | None = None, wide: bool = False
) -> str:
    """A plain-text table: title, header, rule and rows, two spaces between columns.

    Unless ``wide``, columns are dropped from the highest rank down until the table fits ``width`` (rank 0
    never); a last line names the columns left out.

    Parameters
    ----------
    title : str
        The first line.
    columns : list of Column
        The columns.
    rows : list of list of str
        The cells, already formatted.
    width : int, optional
        The width to fit [characters] (:func:`table_width`); None: no limit.
    wide : bool
        Keep every column whatever the width.

    Returns
    -------
    str
        The table's lines.
    """
    sizes = [max([len(c.header)] + [len(r[j]) for r in rows]) for j, c in enumerate(columns)]
    keep = list(range(len(columns)))

    def total(idx: list[int]) -> int:
        return sum(sizes[j] for j in idx) + 2 * (len(idx) - 1)

    if not wide and width is not None:
        for j in sorted(keep, key=lambda j: (columns[j].rank, j), reverse=True):
            if total(keep) <= width or columns[j].rank == 0:
                break
            keep.remove(j)

    def line(cells: list[str]) -> str:
        return "  ".join(f"{cells[j]:{columns[j].align}{sizes[j]}}" for j in keep).rstrip()

    out = [title, line([c.header for c in columns]), "  ".join("-" * sizes[j] for j in keep)]
    out += [line(r) for r in rows]
    left = [columns[j].header for j in range(len(columns)) if j not in keep]
    if left:
        note = f"(more with --wide: {', '.join(left)})"
        out.append(note if width is None or len(note) <= width else note[: max(width - 4, 1)] + "...)")
    return "\n".join(out)


def _finite_or_none(v: object) -> object:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _finite_or_none(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite_or_none(x) for x in v]
    return v


def json_text(obj: object) -> str:
    """``obj`` as strict JSON for ``--json``: a float that is not a number (NaN, an infinity) is ``null``.

    Python's ``json`` writes ``NaN``, which JSON lacks: JavaScript's ``JSON.parse`` and other strict readers
    refuse the whole document. Stores keep their own files as they are; this is the commands' stdout.

    Parameters
    ----------
    obj : object
        JSON-able data (dicts, lists, strings, numbers, numpy scalars).

    Returns
    -------
    str
        The JSON text.
    """
    return json.dumps(_finite_or_none(obj), indent=1, allow_nan=False)
