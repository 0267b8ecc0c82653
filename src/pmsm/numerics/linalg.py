"""Small dense linear algebra for the compiled kernels (n <= 6), allocation-free.

Written as explicit loops over caller-provided arrays so that a filter step allocates nothing; numba
unrolls and vectorises them well at these sizes.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.lib.stride_tricks import as_strided

from pmsm.numerics.jit import inline_kernel

__all__ = [
    "chol_solve_quad",
    "inv2",
    "lower_gram",
    "lower_solve_into",
    "psd_sqrt_into",
    "sandwich_add4",
    "symmetrize",
    "tria_lower",
    "view2",
    "view3",
]


@inline_kernel
def view2(ws: np.ndarray, start: int, n: int, m: int) -> np.ndarray:
    """``ws[start : start + n m]`` as an (n, m) row-major matrix, for a kernel's work array carved into matrices.

    numba's ``reshape`` calls a C helper that costs about 20 ns, as much as 30 multiply-adds: a controller
    that carves its work array into seven matrices per step paid for it. The view is ``as_strided``, free; the
    caller's layout constants guarantee the range lies in ``ws`` (as they do for the slice).

    Parameters
    ----------
    ws : ndarray
        The 1-D work array.
    start : int
        Offset of the matrix's first entry in ``ws``.
    n, m : int
        Rows and columns.

    Returns
    -------
    ndarray
        A view of ``ws``, shape (n, m).
    """
    size = ws.itemsize
    return as_strided(ws[start:], shape=(n, m), strides=(m * size, size))


@inline_kernel
def view3(ws: np.ndarray, start: int, k: int, n: int, m: int) -> np.ndarray:
    """``ws[start : start + k n m]`` as a (k, n, m) row-major array (:func:`view2`).

    Parameters
    ----------
    ws : ndarray
        The 1-D work array.
    start : int
        Offset of the first entry in ``ws``.
    k, n, m : int
        The shape.

    Returns
    -------
    ndarray
        A view of ``ws``, shape (k, n, m).
    """
    size = ws.itemsize
    return as_strided(ws[start:], shape=(k, n, m), strides=(n * m * size, m * size, size))


@inline_kernel
def sandwich_add4(A: np.ndarray, P: np.ndarray, Q: np.ndarray, tmp: np.ndarray, out: np.ndarray) -> None:
    """``out = A P A' + Q`` for 4x4 ``A``, ``P``, ``Q`` (fixed size, so the loops unroll).

    ``out`` may alias ``P``: ``P`` is only read before ``out`` is written.

    Parameters
    ----------
    A, P, Q : ndarray
        4x4 matrices; ``Q`` symmetric.
    tmp : ndarray
        4x4 scratch.
    out : ndarray
        4x4 output, written symmetric.
    """
    for i in range(4):
        for j in range(4):
            s = 0.0
            for k in range(4):
                s += A[i, k] * P[k, j]
            tmp[i, j] = s
    for i in range(4):
        for j in range(i, 4):
            s = Q[i, j]
            for k in range(4):
                s += tmp[i, k] * A[j, k]
            out[i, j] = s
            out[j, i] = s


@inline_kernel
def symmetrize(P: np.ndarray) -> None:
    """Replace ``P`` by ``(P + P') / 2`` in place, so rounding cannot make a covariance asymmetric.

    Parameters
    ----------
    P : ndarray
        A square matrix, shape (n, n).
    """
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            s = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = s
            P[j, i] = s


@inline_kernel
def inv2(a: float, b: float, c: float, d: float) -> tuple[float, float, float, float, float]:
    """Inverse of ``[[a, b], [c, d]]`` and its determinant.

    Parameters
    ----------
    a, b, c, d : float
        The matrix's entries, row by row.

    Returns
    -------
    tuple of float
        The inverse's entries row by row, then the determinant (inf/NaN where it is 0: numpy error model).
    """
    det = a * d - b * c
    r = 1.0 / det
    return d * r, -b * r, -c * r, a * r, det


@inline_kernel
def chol_solve_quad(P: np.ndarray, e: np.ndarray, b: int, start: int, L: np.ndarray, w: np.ndarray) -> float:
    """``e' P^-1 e`` of lane ``b`` over the trailing block ``[start:, start:]``; NaN if that block is not PD.

    Square-root-free Cholesky ``P = L D L'`` (unit lower ``L``; ``D`` kept on L's diagonal), then
    ``e' P^-1 e = sum_i w_i^2 / D_i`` with ``L w = e``. Inlined, so a constant ``start`` unrolls the loops. The
    lane is an index rather than a view (``P[:, :, b]``): a block of runs calls it once per run and step, and a
    view costs its construction and reference count there; one run is the lane 0 of ``P.reshape((n, n, 1))``.

    Parameters
    ----------
    P : ndarray
        Symmetric matrices, shape (n, n, lanes).
    e : ndarray
        Vectors, shape (n, lanes).
    b : int
        The lane.
    start : int
        First index of the block.
    L : ndarray
        Scratch, shape (n, n).
    w : ndarray
        Scratch, shape (n,).

    Returns
    -------
    float
        The quadratic form, or NaN.
    """
    n = P.shape[0]
    ok = True
    for j in range(start, n):
        dj = P[j, j, b]
        for k in range(start, j):
            dj -= L[j, k] * L[j, k] * L[k, k]
        ok = ok and dj > 0.0  # no early exit: straight-line code, which a block of runs interleaves
        L[j, j] = dj
        inv = 1.0 / dj
        for i in range(j + 1, n):
            s = P[i, j, b]
            for k in range(start, j):
                s -= L[i, k] * L[j, k] * L[k, k]
            L[i, j] = s * inv
    q = 0.0
    for i in range(start, n):
        s = e[i, b]
        for k in range(start, i):
            s -= L[i, k] * w[k]
        w[i] = s
        q += s * s / L[i, i]
    return q if ok else math.nan


@inline_kernel
def psd_sqrt_into(S: np.ndarray, F: np.ndarray) -> None:
    """Lower-triangular ``F`` with ``F F' = S`` for a symmetric PSD ``S`` (Cholesky that tolerates rank loss).

    A pivot at or below ``1e-13`` times the largest diagonal entry is taken as zero and its column of ``F``
    zeroed: in a PSD matrix a zero pivot has a zero column below it, so nothing but rounding is dropped.

    Parameters
    ----------
    S : ndarray
        Symmetric PSD matrix, shape (n, n).
    F : ndarray
        Output, shape (n, n).
    """
    n = S.shape[0]
    scale = 0.0
    for i in range(n):
        scale = max(scale, S[i, i])
    tol = 1e-13 * scale
    for j in range(n):
        for i in range(j):
            F[i, j] = 0.0
        d = S[j, j]
        for k in range(j):
            d -= F[j, k] * F[j, k]
        if not d > tol:
            for i in range(j, n):
                F[i, j] = 0.0
            continue
        r = math.sqrt(d)
        F[j, j] = r
        for i in range(j + 1, n):
            s = S[i, j]
            for k in range(j):
                s -= F[i, k] * F[j, k]
            F[i, j] = s / r


@inline_kernel
def lower_solve_into(L: np.ndarray, B: np.ndarray, X: np.ndarray) -> None:
    """``X = L^-1 B`` for a lower-triangular ``L`` with a nonzero diagonal (forward substitution by columns).

    Parameters
    ----------
    L : ndarray
        Lower triangular, shape (n, n).
    B : ndarray
        Right-hand sides, shape (n, k).
    X : ndarray
        Output, shape (n, k); may not alias ``B``.
    """
    n = L.shape[0]
    for c in range(B.shape[1]):
        for i in range(n):
            s = B[i, c]
            for k in range(i):
                s -= L[i, k] * X[k, c]
            X[i, c] = s / L[i, i]


@inline_kernel
def tria_lower(M: np.ndarray, m: int, k: int) -> None:
    """Triangularise ``M[:m, :k]`` (m <= k) in place by Householder reflections applied from the right.

    On return ``M[:m, :m]`` is lower triangular with a non-negative diagonal and ``M[:m, m:k]`` is zero:
    ``M Theta = [L 0]`` for an orthogonal ``Theta``, so ``L L' = M M'`` (Golub and Van Loan, "Matrix
    Computations", sec. 5.1 and 5.2: the QR factorisation of ``M'``). Orthogonal transformations keep the
    rounding error relative to ``||M||``, which is what makes the square-root filters' updates stable. The
    sign of each reflection is the one that avoids cancellation; a column is then negated so that the
    diagonal is >= 0 (``L`` is then the Cholesky factor of ``M M'`` when that is definite).

    Parameters
    ----------
    M : ndarray
        The matrix, at least (m, k), overwritten.
    m, k : int
        Rows and columns of the block triangularised.
    """
    for i in range(m):
        x0 = M[i, i]
        sigma = 0.0
        for j in range(i + 1, k):
            sigma += M[i, j] * M[i, j]
        if sigma > 0.0:
            norm = math.sqrt(x0 * x0 + sigma)
            alpha = -norm if x0 >= 0.0 else norm
            v0 = x0 - alpha
            beta = 1.0 / (norm * (norm + abs(x0)))  # 2 / (v'v), v = [v0, M[i, i+1:]]
            M[i, i] = alpha  # M[i, i+1:] still holds the rest of v until the rows below are reflected
            for r in range(i + 1, m):  # row <- row - (row . v) beta v
                w = M[r, i] * v0
                for j in range(i + 1, k):
                    w += M[r, j] * M[i, j]
                w *= beta
                M[r, i] -= w * v0
                for j in range(i + 1, k):
                    M[r, j] -= w * M[i, j]
            for j in range(i + 1, k):
                M[i, j] = 0.0
        if M[i, i] < 0.0:
            for r in range(i, m):
                M[r, i] = -M[r, i]


@inline_kernel
def lower_gram(S: np.ndarray, P: np.ndarray) -> None:
    """``P = S S'`` for lower-triangular ``S`` (n x n): symmetric and PSD up to rounding by construction.

    Parameters
    ----------
    S : ndarray
        Lower triangular, shape (n, n).
    P : ndarray
        Output, shape (n, n).
    """
    n = S.shape[0]
    for i in range(n):
        for j in range(i + 1):
            s = 0.0
            for k in range(j + 1):
                s += S[i, k] * S[j, k]
            P[i, j] = s
            P[j, i] = s
