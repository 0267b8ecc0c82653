"""The time base of a recording: its sampling period checked against the drive's (with the unit mistakes it
catches named), resampling onto the drive's period, and the memory a read will need.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pmsm.io.recorded import Recorded, RecordedDataError

__all__ = ["MAX_RESAMPLE_FACTOR", "RESAMPLE_ROW_BYTES", "check_time_step", "read_memory", "resample", "resampled_rows"]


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
