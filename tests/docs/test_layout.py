"""The package's layout: packages by concern, no import cycle, no hand-written module above about 500 lines."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[2] / "src"
PKG = SRC / "pmsm"

#: Generated modules (their generator and its regeneration test live elsewhere) are not hand-written.
GENERATED = {"pmsm.controllers.riccati_unrolled"}
MAX_LINES = 520  # "about 500", docstrings not counted


def _module(path: Path) -> str:
    rel = path.relative_to(SRC).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module(p): p for p in sorted(PKG.rglob("*.py"))}


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The pmsm modules ``name`` imports, at module level or inside functions (a lazy import is still a
    dependency), resolved to modules (``from pkg import mod`` names the module ``pkg.mod``)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name in known}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                out.add(sub if sub in known else node.module)
    return {m for m in out if m in known and m != name}


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    return {m: _imports(m, p, known) for m, p in mods.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle():
    cycles = _cycles(_graph())
    assert not cycles, f"import cycles: {cycles}"


#: The packages from the bottom up: each may import only those before it.
LAYERS = ["numerics", "io", "model", "plugins", "truth", "estimators", "controllers", "loop", "studies", "report",
          "gym", "export", "cli"]  # fmt: skip


def _package(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] != "__main__" else None


def test_each_package_imports_only_the_layers_below_it():
    wrong = []
    for m, deps in _graph().items():
        a = _package(m)
        for d in deps:
            b = _package(d)
            if a and b and a != b and LAYERS.index(b) > LAYERS.index(a):
                wrong.append(f"{m} -> {d}")
    assert not wrong, f"imports against the layers {LAYERS}: {wrong}"


def test_every_package_has_its_layer():
    pkgs = sorted(p.name for p in PKG.iterdir() if (p / "__init__.py").exists())
    assert pkgs == sorted(LAYERS)


def test_cycle_check_can_fail():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def _code_lines(path: Path) -> int:
    """Lines of a module without its docstrings (numpydoc sections are documentation, not code to read)."""
    text = path.read_text()
    doc = set()
    for node in ast.walk(ast.parse(text)):
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr):
            v = body[0].value
            if isinstance(v, ast.Constant) and isinstance(v.value, str):
                doc.update(range(body[0].lineno, body[0].end_lineno + 1))
    return len(text.splitlines()) - len(doc)


def test_no_hand_written_module_above_about_500_lines():
    sizes = {m: _code_lines(p) for m, p in _modules().items() if m not in GENERATED}
    long = {m: n for m, n in sizes.items() if n > MAX_LINES}
    assert not long, f"modules above {MAX_LINES} lines: {long}"


def test_the_top_level_is_packages_by_concern():
    loose = sorted(p.name for p in PKG.glob("*.py") if p.name not in {"__init__.py", "__main__.py"})
    assert not loose, f"modules outside the packages: {loose}"
