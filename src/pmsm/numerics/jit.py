"""The project's numba settings, in one place.

``error_model="numpy"``: a division by zero gives inf/NaN instead of raising, so a numerical
divergence propagates to the engine's finiteness check (where it is flagged and counted) and no
zero-check branches slow the small-matrix code.

No fast-math: strict IEEE arithmetic costs nothing measurable here (benchmarks/closed_loop.py), keeps
results independent of how a plug-in is inlined, and keeps ``isfinite`` checks alive (``reassoc`` with
``nsz`` lets LLVM fold ``isfinite(a + b)`` to true; tests/loop/test_engine.py pins that the check works).
numba's on-disk cache is keyed on the sources (each kernel's entries are dropped when any file of the package
changes, :func:`_key_data_files`), not on these settings: after changing them, delete the ``*.nbi``/``*.nbc``
files under ``src/pmsm/**/__pycache__``.

Closures on disk. The engine compiles one closed loop per combination of plug-ins, as a closure over their
kernels. numba caches a closure under a hash of its cells, in which a kernel appears with a per-process
random identity, so by default such a cache would never hit (and would grow by one entry per process).
:func:`kernel` therefore gives every kernel a stable identity: its module, name and a digest of the sources
it can inline (the whole ``pmsm`` package, plus its own module when defined elsewhere). A closure whose
cells and globals are all such kernels or plain constants is cached like any kernel and reloads in a
fraction of a second in a new process; any source change yields new identities, hence a recompilation.
A closure over anything else (a plain ``numba.njit`` function, say) is compiled per process, uncached.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import weakref
from pathlib import Path

from numba import njit
from numba.core.caching import IndexDataCacheFile
from numba.core.serialize import dumps

__all__ = ["FASTMATH", "inline_kernel", "kernel"]

FASTMATH: set[str] = set()

_PACKAGE = Path(__file__).resolve().parent
_STABLE: weakref.WeakSet = weakref.WeakSet()  # kernels that carry a stable identity
_CONSTANTS = (int, float, bool, str, bytes, type(None))


@functools.cache
def _package_digest() -> str:
    h = hashlib.sha256()
    for p in sorted(_PACKAGE.rglob("*.py")):
        h.update(p.relative_to(_PACKAGE).as_posix().encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:20]


@functools.cache
def _file_digest(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:20]


def _source_digest(fn) -> str | None:
    try:
        path = inspect.getsourcefile(fn)
    except TypeError:
        return None
    if path is None or not Path(path).is_file():
        return None
    own = "" if Path(path).resolve().is_relative_to(_PACKAGE) else _file_digest(path)
    return _package_digest() + own


def _is_stable(value) -> bool:
    if isinstance(value, _CONSTANTS):
        return True
    if isinstance(value, tuple):
        return all(_is_stable(v) for v in value)
    return value in _STABLE if hasattr(value, "py_func") else False


def _identity(fn) -> str | None:
    """A process-independent identity for ``fn``'s kernel, or None where none can be given."""
    src = _source_digest(fn)
    if src is None:
        return None
    closure = ""
    if fn.__closure__:
        cells = tuple(c.cell_contents for c in fn.__closure__)
        # a closure is pickled by value, globals included: every kernel it reaches must be stable too
        used = tuple(fn.__globals__[n] for n in fn.__code__.co_names if hasattr(fn.__globals__.get(n), "py_func"))
        if not (_is_stable(cells) and all(_is_stable(k) for k in used)):
            return None
        closure = hashlib.sha256(dumps(cells)).hexdigest()[:20]
    return f"pmsm:{fn.__module__}:{fn.__qualname__}:{src}:{closure}"


class _KeyedDataFile(IndexDataCacheFile):
    """numba's cache index and data files, with each entry's data file named by a digest of its key.

    numba numbers a function's data files in the order entries are saved: two processes that compile two
    versions of one function at the same time (two closed loops, or one kernel for two argument types) both
    take the next number, and the second file overwrites the first while the index still sends the first's
    key to it. A later process would then load the wrong machine code for that key. Naming the file by its
    key makes concurrent saves of different entries write different files; the data is written (atomically)
    before the index, and a save lost in the index race is only a later recompilation, never a wrong program.
    """

    def _load_index(self):
        """numba's index, or an empty one where it cannot be read. One index holds every entry of a function:
        for the engine's closed loop, one per combination of plug-ins. An entry whose types come from a
        module that is not importable here (a plug-in defined in a user's script, run from elsewhere) makes
        the whole index fail to unpickle, and numba would raise on every later call of that function in
        every program; read as empty, the index costs only recompilations, and the next save rewrites it."""
        try:
            return super()._load_index()
        except Exception:  # any unreadable index is a cache miss, never an error
            return {}

    def save(self, key, data) -> None:
        digest = hashlib.sha256(self._dump(key)).hexdigest()[:15]
        name = self._data_name(int(digest, 16))
        self._save_data(name, data)
        overloads = self._load_index()
        overloads[key] = name
        self._save_index(overloads)


def _key_data_files(dispatcher) -> None:
    cache = getattr(dispatcher, "_cache", None)
    cache_file = getattr(cache, "_cache_file", None)
    if type(cache_file) is IndexDataCacheFile:
        cache_file.__class__ = _KeyedDataFile
        # numba keeps a kernel's entries while its own file is unchanged, but its machine code contains the
        # kernels it calls from other modules: edit one of those and the cache would serve the old program (seen
        # here: dual.py's step kept the Riccati kernel lqg.py had replaced). The package's digest joins the stamp.
        cache_file._source_stamp = (cache_file._source_stamp, _package_digest())


def _qualify(fn, ident: str) -> None:
    """Give a closure with a stable identity a qualified name of its own (``<qualname>__<digest>``).

    numba names a compiled function's symbol after its module, qualified name, argument types and a counter
    that numbers the functions each process compiles (:class:`numba.core.bytecode.FunctionIdentity`). Two
    closures of one factory with the same argument types (the ``pi`` and ``oracle`` closed loops, whose
    parameters are both ``PIParams``; two Riccati kernels of other sizes) compiled in two processes in the
    same order thus get the same symbol. A third process that loads both from the disk cache links the second
    one's calls to the first one's code, and silently runs the wrong loop. With the identity's digest in the
    name, equal symbols mean equal code. It also gives each closure its own cache index file.
    """
    digest = hashlib.sha256(ident.encode()).hexdigest()[:16]
    fn.__qualname__ = f"{fn.__qualname__}__{digest}"


def kernel(fn=None, **options):
    """``numba.njit`` with the project's settings (cached, numpy error model, safe fast-math).

    A closure is cached only where it has a stable identity (module docstring); ``cache=False`` is respected.

    Parameters
    ----------
    fn : callable, optional
        The function to compile; without it, a decorator that takes it (``@kernel(inline="always")``).
    **options
        Further ``numba.njit`` options, over the project's.

    Returns
    -------
    numba dispatcher or callable
        The compiled kernel, or the decorator.
    """

    def build(f):
        ident = _identity(f)
        opts = {"cache": True, "error_model": "numpy", "fastmath": FASTMATH, **options}
        if ident is None and f.__closure__:
            opts["cache"] = False
        if ident is not None and f.__closure__:
            _qualify(f, ident)
        d = njit(**opts)(f)
        _key_data_files(d)
        if ident is not None and hasattr(d, "_set_uuid"):
            d._set_uuid(ident)  # numba's own memo key, which its closure cache hashes
            _STABLE.add(d)
        return d

    return build if fn is None else build(fn)


def inline_kernel(fn):
    """:func:`kernel`, inlined into its callers at numba-IR level (tiny helpers in hot loops).

    Parameters
    ----------
    fn : callable
        The function to compile.

    Returns
    -------
    numba dispatcher
        The kernel.
    """
    return kernel(fn, inline="always")
