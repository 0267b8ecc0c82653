"""Finite-horizon discrete LQ: the Riccati recursion (docs/model.md, 'LQG, cautious and dual control'), compiled for
small fixed sizes.

Problem. For ``z_{k+1} = A z_k + B u_k`` minimise ``sum_{k=1..h} z_k' Xi z_k + sum_{k=0..h-1} u_k' Upsilon u_k``.
Dynamic programming from the end (``S_h = Xi``) gives, for ``k = h-1, ..., 0``::

    G_k = B' S_{k+1} B + Upsilon
    L_k = -G_k^{-1} B' S_{k+1} A                                   (u_k = L_k z_k)
    S_k = A' (S_{k+1} - S_{k+1} B G_k^{-1} B' S_{k+1}) A + Xi

The recursion is evaluated in the equivalent "Joseph" form ``S_k = F' S_{k+1} F + L_k' Upsilon L_k + Xi`` with
``F = A + B L_k``: a sum of PSD terms, so ``S`` stays symmetric PSD in floating point even when ``Xi`` is
singular and some modes are uncontrollable (the constant mode of an affine model, an angle with zero weight),
where the subtraction form can lose definiteness. ``G_k >= Upsilon > 0``, so every stage is well posed
for any finite ``h``; no regularisation is needed.

Outputs of the kernel (:func:`riccati_kernel`): the first-step gain ``L_0``, the *predicted-state gain*
``K = -G_0^{-1} B' S_1`` (so ``u_0 = K E[A z_0]``, which for a known ``A`` is ``L_0 z_0``), ``S_1`` and ``S_0``.
The kernel is compiled per ``(n, m)`` with the sizes as compile-time constants, so the small loops unroll.

Unrolled kernels (speed). The controllers solve one recursion of fixed sparsity per sample, thousands of times
per run. The generator tools/riccati_codegen.py writes the recursion for given zero patterns of ``A`` and ``B`` as
straight-line
code over local variables: the structurally zero terms are gone, and the matrices live in registers instead of
scratch arrays (whose possible aliasing made every ``+=`` a store and a load). Each entry is accumulated in the
same order as here, so for finite inputs the result is bit for bit this kernel's (tested): a term this kernel
skips because a factor is zero at run time adds ``x * 0 = +-0`` there, which leaves a sum unchanged (a sum
that starts from ``+0`` is never ``-0``). Only where an entry is non-finite (a diverged run) may the two differ.
The generated kernels are checked in (:mod:`pmsm.controllers.riccati_unrolled`, so numba caches them like any
kernel) and a test regenerates them: ``python tools/riccati_codegen.py`` rewrites the module (a generator is a
tool, not part of the package). They take the controller's work array and offsets instead of array views.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

import numpy as np

from pmsm.numerics.jit import kernel

__all__ = [
    "ANY",
    "NO_AFF",
    "UNIT",
    "ZERO",
    "dlq_gain",
    "pattern",
    "riccati_kernel",
    "riccati_work_size",
]


def riccati_work_size(n: int, m: int) -> int:
    """Length of the scratch array the kernel of :func:`riccati_kernel` needs for ``n`` states and ``m`` inputs.

    Parameters
    ----------
    n, m : int
        States and inputs.

    Returns
    -------
    int
        Number of float entries.
    """
    return 3 * n * m + 3 * m * m + 3 * n * n


@kernel
def _spd_inverse(G: np.ndarray, Ginv: np.ndarray, Lc: np.ndarray) -> None:
    """``Ginv = G^{-1}`` for a small symmetric positive definite ``G`` (Cholesky); ``Lc`` is scratch."""
    m = G.shape[0]
    if m == 1:
        Ginv[0, 0] = 1.0 / G[0, 0]
        return
    if m == 2:
        det = G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]
        r = 1.0 / det
        Ginv[0, 0] = G[1, 1] * r
        Ginv[1, 1] = G[0, 0] * r
        Ginv[0, 1] = -G[0, 1] * r
        Ginv[1, 0] = -G[1, 0] * r
        return
    for j in range(m):  # G = Lc Lc'
        s = G[j, j]
        for k in range(j):
            s -= Lc[j, k] * Lc[j, k]
        Lc[j, j] = np.sqrt(s)
        for i in range(j + 1, m):
            s = G[i, j]
            for k in range(j):
                s -= Lc[i, k] * Lc[j, k]
            Lc[i, j] = s / Lc[j, j]
        for i in range(j):
            Lc[i, j] = 0.0
    for col in range(m):  # solve Lc Lc' x = e_col
        for i in range(m):
            s = 1.0 if i == col else 0.0
            for k in range(i):
                s -= Lc[i, k] * Ginv[k, col]
            Ginv[i, col] = s / Lc[i, i]
        for i in range(m - 1, -1, -1):
            s = Ginv[i, col]
            for k in range(i + 1, m):
                s -= Lc[k, i] * Ginv[k, col]
            Ginv[i, col] = s / Lc[i, i]


@cache
def riccati_kernel(n: int, m: int) -> Callable[..., None]:
    """The recursion compiled for ``n`` states and ``m`` inputs (compile-time sizes, about 3x faster).

    Signature ``(A, B, Xi, Upsilon, h, L, K, S_next, S, work, aff, col)``: run ``h >= 1`` stages from
    ``S_h = Xi``, allocation-free. ``A`` (n, n), ``B`` (n, m), ``Xi`` (n, n) PSD, ``Upsilon`` (m, m) PD.
    A time-varying model whose stages differ in one column only (the affine column of a tracking problem
    whose reference changes over the horizon) passes ``aff`` (h, n): stage ``k`` uses ``A`` with column
    ``col`` replaced by ``aff[k]``; an ``aff`` with no rows means the time-invariant ``A`` at every stage.
    Writes ``L`` (m, n) = ``L_0``, ``K`` (m, n) = ``-G_0^{-1} B' S_1``,
    ``S_next`` = ``S_1`` and ``S`` = ``S_0``; ``work`` has :func:`riccati_work_size` ``(n, m)`` entries.
    """

    @kernel
    def riccati(A0, B, Xi, Upsilon, h, L, K, S_next, S, work, aff, col):
        o = 0
        SB = work[o : o + n * m].reshape(n, m)
        o += n * m
        M = work[o : o + n * m].reshape(m, n)
        o += n * m
        G = work[o : o + m * m].reshape(m, m)
        o += m * m
        Ginv = work[o : o + m * m].reshape(m, m)
        o += m * m
        Lc = work[o : o + m * m].reshape(m, m)
        o += m * m
        UL = work[o : o + m * n].reshape(m, n)
        o += m * n
        F = work[o : o + n * n].reshape(n, n)
        o += n * n
        SF = work[o : o + n * n].reshape(n, n)
        o += n * n
        Ak = work[o : o + n * n].reshape(n, n)
        varying = aff.shape[0] > 0
        if varying:
            for i in range(n):
                for j in range(n):
                    Ak[i, j] = A0[i, j]
        for i in range(n):
            for j in range(n):
                S[i, j] = Xi[i, j]
        for stage in range(h):
            A = A0
            if varying:
                k = h - 1 - stage
                for i in range(n):
                    Ak[i, col] = aff[k, i]
                A = Ak
            for i in range(n):
                for j in range(n):
                    S_next[i, j] = S[i, j]
            # SB = S_next B, G = B' SB + Upsilon, M = SB' A = B' S_next A (zeros of B and A skipped)
            for i in range(n):
                for j in range(m):
                    SB[i, j] = 0.0
            for k in range(n):
                for j in range(m):
                    b = B[k, j]
                    if b != 0.0:
                        for i in range(n):
                            SB[i, j] += S_next[i, k] * b
            for i in range(m):
                for j in range(m):
                    s = Upsilon[i, j]
                    for k in range(n):
                        b = B[k, i]
                        if b != 0.0:
                            s += b * SB[k, j]
                    G[i, j] = s
            for i in range(m):
                for j in range(n):
                    M[i, j] = 0.0
            for k in range(n):
                for j in range(n):
                    a = A[k, j]
                    if a != 0.0:
                        for i in range(m):
                            M[i, j] += SB[k, i] * a
            _spd_inverse(G, Ginv, Lc)
            # L = -G^-1 M, K = -G^-1 SB', UL = Upsilon L
            for i in range(m):
                for j in range(n):
                    s = 0.0
                    sk = 0.0
                    for k in range(m):
                        s += Ginv[i, k] * M[k, j]
                        sk += Ginv[i, k] * SB[j, k]
                    L[i, j] = -s
                    K[i, j] = -sk
            for i in range(m):
                for j in range(n):
                    s = 0.0
                    for k in range(m):
                        s += Upsilon[i, k] * L[k, j]
                    UL[i, j] = s
            # F = A + B L; S = F' S_next F + L' Upsilon L + Xi (F keeps most zeros of A: skipped)
            for i in range(n):
                for j in range(n):
                    s = A[i, j]
                    for k in range(m):
                        s += B[i, k] * L[k, j]
                    F[i, j] = s
                    SF[i, j] = 0.0
            for k in range(n):
                for j in range(n):
                    f = F[k, j]
                    if f != 0.0:
                        for i in range(n):
                            SF[i, j] += S_next[i, k] * f
            for i in range(n):
                for j in range(i, n):
                    s = Xi[i, j]
                    for k in range(m):
                        s += L[k, i] * UL[k, j]
                    S[i, j] = s
            for k in range(n):
                for i in range(n):
                    f = F[k, i]
                    if f != 0.0:
                        for j in range(i, n):
                            S[i, j] += f * SF[k, j]
            for i in range(n):
                for j in range(i + 1, n):
                    S[j, i] = S[i, j]

    return riccati


def dlq_gain(
    A: np.ndarray, B: np.ndarray, Xi: np.ndarray, Upsilon: np.ndarray, h: int
) -> tuple[np.ndarray, np.ndarray]:
    """First-step gain ``L`` (``u_0 = L z_0``) and cost matrix ``S_0`` of the ``h``-step LQ problem.

    ``control.dlqr`` returns ``K`` with ``u = -K x``: for a long horizon ``L -> -K``.

    Parameters
    ----------
    A : array_like
        State matrix, shape (n, n).
    B : array_like
        Input matrix, shape (n, m) or (n,).
    Xi : array_like
        State weight (PSD), shape (n, n), at every stage and at the end.
    Upsilon : array_like
        Input weight (PD), shape (m, m).
    h : int
        Horizon [samples], >= 1.

    Returns
    -------
    L : ndarray
        The gain, shape (m, n).
    S : ndarray
        The cost-to-go matrix at stage 0, shape (n, n).
    """
    A = np.ascontiguousarray(A, dtype=float)
    B = np.ascontiguousarray(B, dtype=float)
    if B.ndim == 1:
        B = B[:, None]
    Xi = np.ascontiguousarray(Xi, dtype=float)
    Upsilon = np.ascontiguousarray(np.atleast_2d(Upsilon), dtype=float)
    n, m = B.shape
    if A.shape != (n, n) or Xi.shape != (n, n) or Upsilon.shape != (m, m):
        raise ValueError(f"inconsistent shapes A {A.shape}, B {B.shape}, Xi {Xi.shape}, Upsilon {Upsilon.shape}")
    if not (isinstance(h, int | np.integer) and h >= 1):
        raise ValueError(f"h must be an integer >= 1, got {h!r}")
    if np.any(np.linalg.eigvalsh(0.5 * (Upsilon + Upsilon.T)) <= 0.0):
        raise ValueError("Upsilon must be positive definite")
    L = np.empty((m, n))
    K = np.empty((m, n))
    S1 = np.empty((n, n))
    S = np.empty((n, n))
    riccati_kernel(n, m)(A, B, Xi, Upsilon, int(h), L, K, S1, S, np.empty(riccati_work_size(n, m)), NO_AFF, 0)
    return L, S


#: The ``aff`` argument of a time-invariant problem.
NO_AFF = np.empty((0, 0))


#: Entries of a zero pattern: structurally zero, any value, exactly one (in every model the kernel sees).
ZERO, ANY, UNIT = 0, 1, 2
Pattern = tuple[tuple[int, ...], ...]


def pattern(*rows: str) -> Pattern:
    """A zero pattern from one string per row.

    ``"0"`` where the entry is exactly zero, ``"u"`` where it is exactly one, ``"1"`` where it may be anything:
    ``pattern("u0", "01")``.

    Parameters
    ----------
    *rows : str
        One string per row.

    Returns
    -------
    tuple of tuple of int
        Entries :data:`ZERO`, :data:`ANY` or :data:`UNIT` (``bool(entry)``: may be nonzero).
    """
    code = {"0": ZERO, "1": ANY, "u": UNIT}
    if any(c not in code for row in rows for c in row):
        raise ValueError(f"pattern: rows are strings of 0, 1 and u; got {rows!r}")
    return tuple(tuple(code[c] for c in row) for row in rows)
