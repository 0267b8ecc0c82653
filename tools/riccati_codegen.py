"""Generate :mod:`pmsm.controllers.riccati_unrolled`: the Riccati recursion of :mod:`pmsm.controllers.lq` unrolled
for each LQ controller's zero pattern, as straight-line code (see that module's docstring for why and how it
stays bit for bit the generic kernel's). tests/unit/test_lq.py regenerates it and compares.

    python tools/riccati_codegen.py
"""

from __future__ import annotations

from pathlib import Path

from pmsm.controllers.lq import ANY, UNIT, ZERO, Pattern

OUT = Path(__file__).resolve().parents[1] / "src" / "pmsm" / "controllers" / "riccati_unrolled.py"


def unrolled_source(name: str, a_nz: Pattern, b_nz: Pattern, col: int) -> str:
    """Source of :func:`riccati_kernel` unrolled for the zero patterns ``a_nz`` (n, n) and ``b_nz`` (n, m), m <= 2.

    ``a_nz[i][j]`` is :data:`ZERO` where ``A[i, j]`` is exactly zero for every model the kernel will see (in
    every stage, the affine column ``col`` of a varying preview included) and :data:`UNIT` where it is exactly
    one; ``b_nz`` likewise for ``B`` (zeros only). A unit's products are its other factor: ``x * 1.0`` is ``x``
    for every ``x``, so dropping them changes no bit.

    Signature ``(ws, a0, B, Xi, Upsilon, h, l, k, s1, s0, g, aff)``. The matrices a controller builds per step
    live in its flat work array ``ws``, row-major at the offsets given: ``A`` at ``a0``; the outputs ``L_0``
    at ``l``, ``K`` at ``k``, ``S_1`` at ``s1``, ``S_0`` at ``s0``, ``G_0`` at ``g``; the ``(h, n)`` affine
    columns of a varying preview at ``aff`` (``aff < 0``: the time-invariant ``A`` at every stage). Offsets
    instead of views: a matrix view of a flat array is a ``reshape``, which numba does through a C helper (about
    20 ns, as much as a third of a stage of the recursion). ``B``, ``Xi`` and ``Upsilon`` are 2-D arrays, as for
    :func:`riccati_kernel`.
    """
    n, m = len(a_nz), len(b_nz[0])
    if m not in (1, 2) or len(b_nz) != n or any(len(r) != n for r in a_nz) or not 0 <= col < n:
        raise ValueError(f"unrolled_source: need n x n and n x m patterns with m <= 2, col < n; got {n}, {m}, {col}")
    if any(v == UNIT for row in b_nz for v in row):
        raise ValueError("unrolled_source: units are supported in A's pattern only")
    F_nz = [[a_nz[i][j] or any(b_nz[i]) for j in range(n)] for i in range(n)]  # F = A + B L
    F_one = [[a_nz[i][j] == UNIT and not any(b_nz[i]) for j in range(n)] for i in range(n)]  # rows B leaves alone
    lines: list[str] = []

    def out(text: str, depth: int = 2) -> None:
        lines.append("    " * depth + text)

    def acc(target: str, start: str, terms: list[tuple[str, str]]) -> None:
        """``target = start + x_1 f_1 + x_2 f_2 + ...`` as a chain of single additions, in order."""
        out(f"{target} = {start}")
        for x, f in terms:
            out(f"{target} = {target} + {x}" + ("" if f == "1" else f" * {f}"))

    def a(i: int, j: int) -> str:
        return "1" if a_nz[i][j] == UNIT else f"a{i}_{j}"

    def f(i: int, j: int) -> str:
        return "1" if F_one[i][j] else f"f{i}_{j}"

    out(f"def {name}(ws, a0, B, Xi, Upsilon, h, l, k, s1, s0, g, aff):", 0)
    for i in range(n):
        for j in range(n):
            if a_nz[i][j] == ANY and j != col:
                out(f"a{i}_{j} = ws[a0 + {i * n + j}]", 1)
    for i in range(n):
        for j in range(m):
            if b_nz[i][j]:
                out(f"b{i}_{j} = B[{i}, {j}]", 1)
    for i in range(m):
        for j in range(m):
            out(f"u{i}_{j} = Upsilon[{i}, {j}]", 1)
    for i in range(n):
        for j in range(n):
            out(f"s{i}_{j} = Xi[{i}, {j}]", 1)
    out("for stage in range(h):", 1)
    rows = [i for i in range(n) if a_nz[i][col] == ANY]
    if rows:
        out("if aff >= 0:  # stage h - 1 - stage has its own affine column")
        out(f"o = aff + (h - 1 - stage) * {n}", 3)
        for i in rows:
            out(f"a{i}_{col} = ws[o + {i}]", 3)
        out("else:")
        for i in rows:
            out(f"a{i}_{col} = ws[a0 + {i * n + col}]", 3)
    out("# S_next = S")
    for i in range(n):
        for j in range(n):
            out(f"p{i}_{j} = s{i}_{j}")
    out("# SB = S_next B, G = B' SB + Upsilon, M = SB' A")
    for i in range(n):
        for j in range(m):
            acc(f"sb{i}_{j}", "0.0", [(f"p{i}_{k}", f"b{k}_{j}") for k in range(n) if b_nz[k][j]])
    for i in range(m):
        for j in range(m):
            acc(f"g{i}_{j}", f"u{i}_{j}", [(f"b{k}_{i}", f"sb{k}_{j}") for k in range(n) if b_nz[k][i]])
    for i in range(m):
        for j in range(n):
            acc(f"m{i}_{j}", "0.0", [(f"sb{k}_{i}", a(k, j)) for k in range(n) if a_nz[k][j]])
    out("# G^-1 (as _spd_inverse)")
    if m == 1:
        out("q0_0 = 1.0 / g0_0")
    else:
        out("r = 1.0 / (g0_0 * g1_1 - g0_1 * g1_0)")
        out("q0_0 = g1_1 * r")
        out("q1_1 = g0_0 * r")
        out("q0_1 = -g0_1 * r")
        out("q1_0 = -g1_0 * r")
    out("# L = -G^-1 M, UL = Upsilon L, F = A + B L")
    for i in range(m):
        for j in range(n):
            acc("t", "0.0", [(f"q{i}_{k}", f"m{k}_{j}") for k in range(m)])
            out(f"l{i}_{j} = -t")
    for i in range(m):
        for j in range(n):
            acc(f"ul{i}_{j}", "0.0", [(f"u{i}_{k}", f"l{k}_{j}") for k in range(m)])
    for i in range(n):
        for j in range(n):
            if F_nz[i][j] and not F_one[i][j]:
                start = {ZERO: "0.0", ANY: f"a{i}_{j}", UNIT: "1.0"}[a_nz[i][j]]
                acc(f"f{i}_{j}", start, [(f"b{i}_{k}", f"l{k}_{j}") for k in range(m) if b_nz[i][k]])
    out("# S = F' S_next F + L' Upsilon L + Xi, via SF = S_next F")
    for i in range(n):
        for j in range(n):
            acc(f"sf{i}_{j}", "0.0", [(f"p{i}_{k}", f(k, j)) for k in range(n) if F_nz[k][j]])
    for i in range(n):
        for j in range(i, n):
            terms = [(f"l{k}_{i}", f"ul{k}_{j}") for k in range(m)]
            terms += [
                (f"sf{k}_{j}", "1") if F_one[k][i] else (f"f{k}_{i}", f"sf{k}_{j}") for k in range(n) if F_nz[k][i]
            ]
            acc(f"s{i}_{j}", f"Xi[{i}, {j}]", terms)
            if j > i:
                out(f"s{j}_{i} = s{i}_{j}")
    out("# outputs: L_0, K = -G_0^-1 SB', S_1, S_0, G_0", 1)
    for i in range(m):
        for j in range(n):
            out(f"ws[l + {i * n + j}] = l{i}_{j}", 1)
            out("t = 0.0", 1)
            for k in range(m):
                out(f"t = t + q{i}_{k} * sb{j}_{k}", 1)
            out(f"ws[k + {i * n + j}] = -t", 1)
    for i in range(n):
        for j in range(n):
            out(f"ws[s1 + {i * n + j}] = p{i}_{j}", 1)
            out(f"ws[s0 + {i * n + j}] = s{i}_{j}", 1)
    for i in range(m):
        for j in range(m):
            out(f"ws[g + {i * m + j}] = g{i}_{j}", 1)
    return "\n".join(lines) + "\n"


def unrolled_module_source() -> str:
    """The text of :mod:`pmsm.controllers.riccati_unrolled`: one kernel per controller's LQ structure."""
    from pmsm.controllers import cautious, lqg  # the patterns live with the models that fix them

    header = (
        '"""The Riccati recursion unrolled for each LQ controller\'s zero pattern.\n\n'
        "See tools/riccati_codegen.py.\n"
        "Generated by ``python tools/riccati_codegen.py`` from the ``PATTERN`` of lqg.py and cautious.py:\n"
        "do not edit.\n"
        '"""\n\n'
        "from pmsm.numerics.jit import kernel\n"
    )
    parts = [header]
    for name, (a_nz, b_nz, col) in (("riccati_lqg", lqg.PATTERN), ("riccati_cautious", cautious.PATTERN)):
        parts.append("\n\n@kernel\n" + unrolled_source(name, a_nz, b_nz, col))
    return "".join(parts)


if __name__ == "__main__":
    OUT.write_text(unrolled_module_source())
    print(f"wrote {OUT}")
