"""The project's numba settings, in one place.

``error_model="numpy"``: a division by zero gives inf/NaN instead of raising, so a numerical
divergence propagates to the engine's finiteness check (where it is flagged and counted) and no
zero-check branches slow the small-matrix code.

No fast-math: strict IEEE arithmetic costs nothing measurable here (benchmarks/closed_loop.py), keeps
results independent of how a plug-in is inlined, and keeps ``isfinite`` checks alive (``reassoc`` with
``nsz`` lets LLVM fold ``isfinite(a + b)`` to true; tests/test_engine.py pins that the check works).
numba's on-disk cache is keyed on each module's source, not on these settings: after changing them,
delete the ``*.nbi``/``*.nbc`` files under ``src/pmsm/**/__pycache__``.
"""

from __future__ import annotations

from numba import njit

__all__ = ["FASTMATH", "inline_kernel", "kernel"]

FASTMATH: set[str] = set()


def kernel(fn=None, **options):
    """``numba.njit`` with the project's settings (cached, numpy error model, safe fast-math)."""
    opts = {"cache": True, "error_model": "numpy", "fastmath": FASTMATH, **options}
    if fn is None:
        return lambda f: njit(**opts)(f)
    return njit(**opts)(fn)


def inline_kernel(fn):
    """:func:`kernel`, inlined into its callers at numba-IR level (tiny helpers in hot loops)."""
    return kernel(fn, inline="always")
