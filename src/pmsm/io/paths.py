"""Checks on the paths a command will write, made before any work starts.

A command that runs for minutes and then cannot write its result has wasted the minutes, and a Python
traceback does not say which option to change. :func:`check_output_file` and :func:`check_output_dir` ask
the file system up front (by creating and removing a probe file, which answers for permissions, read-only
mounts and pseudo file systems alike) and raise ``ValueError`` with one line that names the option, the
problem and the fix. They create nothing that stays.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterable
from pathlib import Path

__all__ = ["check_output_dir", "check_output_file", "not_utf8", "same_file", "write_mend"]


def same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """Whether ``a`` and ``b`` name the same file (links and relative paths resolved; either may not exist).

    Parameters
    ----------
    a, b : str or path-like
        The two paths.

    Returns
    -------
    bool
        True where they are one file.
    """
    pa, pb = Path(a), Path(b)
    with contextlib.suppress(OSError):
        if pa.exists() and pb.exists():
            return os.path.samefile(pa, pb)
    return pa.resolve() == pb.resolve()


def write_mend(err: int | None) -> str:
    """What to do about a write that the system refused with ``errno`` ``err`` (None: unknown), in a few words.

    A full disk and a read-only folder are found only when the bytes are written (the checks before the work
    cannot see how much room the result will need); the message must then say what to change, not only what
    the system said.

    Parameters
    ----------
    err : int or None
        The ``errno`` of the failed write.

    Returns
    -------
    str
        The mend, to end a message with.
    """
    import errno

    if err in (errno.ENOSPC, getattr(errno, "EDQUOT", -1), errno.EFBIG):
        return "free space on that disk (or raise the quota), or write to another place"
    if err in (errno.EACCES, errno.EPERM, errno.EROFS):
        return "write to a folder you may write in"
    if err in (errno.ENAMETOOLONG, errno.ENOENT, errno.ENOTDIR, errno.EISDIR):
        return "choose another file name"
    return "check the disk and the folder, or write to another place"


def not_utf8(path: str | os.PathLike[str], err: UnicodeDecodeError, what: str) -> str:
    """One line for a ``what`` file (TOML, so UTF-8 by definition) that is not UTF-8.

    The file, the first bad byte and where it is, and the mend. Python's own text (``'utf-8' codec can't
    decode byte 0xe9 in position 12: invalid continuation byte``) names neither the file nor what to do.

    Parameters
    ----------
    path : str or path-like
        The file.
    err : UnicodeDecodeError
        What decoding it raised.
    what : str
        What the file is (``study file``).

    Returns
    -------
    str
        The message.
    """
    byte = err.object[err.start : err.start + 1].hex() if isinstance(err.object, bytes | bytearray) else "?"
    line = err.object[: err.start].count(b"\n") + 1 if isinstance(err.object, bytes | bytearray) else None
    where = f" on line {line}" if line is not None else ""
    return (
        f"{path}: the {what} is not UTF-8 text (byte 0x{byte}{where}, e.g. an accented letter saved as Latin-1); "
        "save it as UTF-8 in your editor (or convert it: iconv -f latin1 -t utf-8)"
    )


def _probe(folder: Path, flag: str, shown: str) -> None:
    """Create and remove a file in ``folder``: the only test that every file system answers truthfully."""
    probe = folder / f".pmsm-write-test-{uuid.uuid4().hex[:12]}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as e:
        reason = e.strerror or type(e).__name__
        raise ValueError(f"{flag} {shown}: cannot write in folder {folder} ({reason}); choose another place") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def _parent(path: Path, flag: str) -> Path:
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.exists():
        raise ValueError(f"{flag} {path}: folder {parent} does not exist; create it first or choose another path")
    if not parent.is_dir():
        raise ValueError(f"{flag} {path}: {parent} is a file, not a folder; choose another path")
    return parent


def check_output_file(
    path: str | os.PathLike[str],
    *,
    flag: str = "--out",
    suffixes: Iterable[str] | None = None,
    inputs: Iterable[str | os.PathLike[str]] = (),
) -> Path:
    """Check that ``path`` can be written as a file and returns it as a :class:`Path`.

    Refused, with the fix: a suffix not in ``suffixes`` (lower case, with the dot), an existing directory, a
    folder that does not exist or cannot be written, and a path that is one of ``inputs`` (writing it would
    destroy the data being read). An existing file is fine (it is replaced atomically when written).

    Parameters
    ----------
    path : str or path-like
        The path given.
    flag : str
        The option it came from (``--out``), the head of every message.
    suffixes : iterable of str, optional
        The extensions allowed (``.png``); None: any.
    inputs : iterable of path-like
        The files the command reads; the output may not be one of them.

    Returns
    -------
    Path
        ``path``; ``ValueError`` with one line otherwise.
    """
    p = Path(path)
    if suffixes is not None:
        allowed = tuple(suffixes)
        if p.suffix.lower() not in allowed:
            names = ", ".join(allowed[:-1]) + (" or " if len(allowed) > 1 else "") + allowed[-1]
            raise ValueError(f"{flag} {p}: use a {names} file name (the format follows the extension)")
    if p.is_dir():
        raise ValueError(f"{flag} {p} is a directory; give a file name, e.g. {p / ('out' + p.suffix)}")
    for i in inputs:
        if same_file(p, i):
            raise ValueError(f"{flag} {p} is the input {i}; writing it would replace the data, choose another name")
    _probe(_parent(p, flag), flag, str(p))
    return p


def check_output_dir(
    path: str | os.PathLike[str], *, flag: str = "--out", inputs: Iterable[str | os.PathLike[str]] = ()
) -> Path:
    """Check that ``path`` is, or can be created as, a writable folder; returns it as a :class:`Path`.

    A missing folder is created later by the command (its parent must exist); an existing file is refused.

    Parameters
    ----------
    path : str or path-like
        The path given.
    flag : str
        The option it came from (``--out``), the head of every message.
    inputs : iterable of path-like
        The files the command reads; the output may not be one of them.

    Returns
    -------
    Path
        ``path``; ``ValueError`` with one line otherwise.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag} {p} is a file; this option takes a folder, give a folder name (e.g. results/)")
    for i in inputs:
        if same_file(p, i):
            raise ValueError(f"{flag} {p} is the input {i}; choose another folder")
    _probe(p if p.is_dir() else _parent(p, flag), flag, str(p))
    return p
