"""The project's numba settings, in one place.

``error_model="numpy"``: a division by zero gives inf/NaN instead of raising, so a numerical
divergence propagates to the engine's finiteness check (where it is flagged and counted) and no
zero-check branches slow the small-matrix code. The fast-math flags allow contraction and
reassociation only: never ``nnan``/``ninf``, which would let LLVM delete the NaN checks that detect
divergence.
"""

from __future__ import annotations

from numba import njit

__all__ = ["FASTMATH", "inline_kernel", "kernel"]

FASTMATH = {"contract", "reassoc", "nsz", "arcp"}


def kernel(fn=None, **options):
    """``numba.njit`` with the project's settings (cached, numpy error model, safe fast-math)."""
    opts = {"cache": True, "error_model": "numpy", "fastmath": FASTMATH, **options}
    if fn is None:
        return lambda f: njit(**opts)(f)
    return njit(**opts)(fn)


def inline_kernel(fn):
    """:func:`kernel`, inlined into its callers at numba-IR level (tiny helpers in hot loops)."""
    return kernel(fn, inline="always")
