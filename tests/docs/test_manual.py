"""The documentation stays a manual (issue 21): a short README, no reference to a file outside the repository,
links that resolve, an architecture page that names only modules that exist, and section references into
docs/model.md that name real sections. Each check is a function of text, tested here on a bad example too,
so that it can fail."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
MODEL = DOCS / "model.md"
ARCHITECTURE = DOCS / "architecture.md"

#: Where the project's own words live: every text file a reader or a developer opens.
SCANNED = ("README.md", "docs", "src", "tests", "examples", "studies", "tools", "benchmarks", ".ci")
SUFFIXES = {".md", ".py", ".toml", ".txt", ".cfg", ""}


def _texts() -> list[Path]:
    files = [README]
    for top in SCANNED[1:]:
        base = ROOT / top
        for p in sorted(base.rglob("*")) if base.is_dir() else []:
            skip = {"__pycache__", "results"} & set(p.parts) or any(x.endswith(".egg-info") for x in p.parts)
            if p.is_file() and p.suffix in SUFFIXES and not skip and p != Path(__file__).resolve():
                files.append(p)  # this file is left out: its bad examples are meant
    return files


def _flat(text: str) -> str:
    """Lines joined with single spaces and comment markers dropped, so that a reference wrapped over two
    lines of a docstring or a comment reads as one."""
    return re.sub(r"\s*\n\s*(?:#+\s+)?", " ", text)


# --- README's length ------------------------------------------------------------------------------------------


def test_readme_is_short():
    n = len(README.read_text().splitlines())
    assert n <= 220, f"README has {n} lines; the results and references belong in docs/ (docs/index.md)"


# --- no file outside the repository --------------------------------------------------------------------------

# Built from pieces so that this file does not match its own patterns.
_OUTSIDE = [
    re.compile("shared" + r"/spec", re.I),
    re.compile("NOTES" + r"\.md"),
    re.compile(r"system[- ]" + "description", re.I),
    re.compile(r"\bsections? \d+\.\d+"),  # the seed's section numbers ("section 2.2", "section 1.2.1")
    re.compile("the seed note" + r"'s section", re.I),
]


def outside_references(text: str) -> list[str]:
    """The places in ``text`` that send a reader to a file that is not in the repository."""
    flat = _flat(text)
    return [m.group(0) for pat in _OUTSIDE for m in pat.finditer(flat)]


def test_outside_reference_check_can_fail():
    bad = "as in " + "NOTES" + ".md, and " + "section" + " 2.2 of the system\n    # " + "description"
    assert len(outside_references(bad)) == 3
    assert outside_references("docs/model.md, 'The PI cascade'; model (3); 1.2 V") == []


def test_no_document_refers_to_a_file_outside_the_repository():
    found = {str(p.relative_to(ROOT)): hits for p in _texts() if (hits := outside_references(p.read_text()))}
    assert not found, f"replace these by a section of docs/model.md: {found}"


# --- links -----------------------------------------------------------------------------------------------------


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def headings(text: str) -> list[str]:
    """The markdown headings of ``text``, outside code fences."""
    out, fence = [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fence = not fence
        elif not fence and (m := re.match(r"#{1,6} (.+)", line)):
            out.append(m.group(1).strip())
    return out


def broken_links(path: Path, text: str) -> list[str]:
    """Relative links of the markdown ``text`` (lying at ``path``) whose file, or heading, does not exist."""
    bad = []
    prose = re.sub(r"```.*?```", "", text, flags=re.S)
    for target in re.findall(r"\]\(([^)\s]+)\)", prose):
        if re.match(r"[a-z]+:", target) or not re.search(r"[./#]", target):
            continue  # https:, mailto:, and f[x](u) in formulas
        file, _, anchor = target.partition("#")
        dest = (path.parent / file).resolve() if file else path
        if not dest.exists():
            bad.append(target)
        elif anchor and dest.suffix == ".md" and anchor not in {slug(h) for h in headings(dest.read_text())}:
            bad.append(target)
    return bad


def test_link_check_can_fail():
    text = "[a](model.md) [b](model.md#the-pi-cascade) [c](nowhere.md) [d](model.md#no-such-heading) [e](https://x.y)"
    text += " f[x](u)"
    assert broken_links(DOCS / "index.md", text) == ["nowhere.md", "model.md#no-such-heading"]


@pytest.mark.parametrize("path", [README, *sorted(DOCS.glob("*.md"))], ids=lambda p: p.name)
def test_every_relative_link_resolves(path):
    assert broken_links(path, path.read_text()) == []


def test_every_doc_page_is_in_the_index():
    index = (DOCS / "index.md").read_text()
    pages = {p.name for p in DOCS.glob("*.md")} - {"index.md"}
    assert {p for p in pages if f"]({p}" not in index} == set()
    assert "](docs/index.md)" in README.read_text()


# --- references into docs/model.md ---------------------------------------------------------------------------

_MODEL_REF = re.compile(r"docs/model\.md, '([^']+)'")


def unknown_model_sections(text: str, titles: set[str]) -> list[str]:
    return [t for t in _MODEL_REF.findall(_flat(text)) if t not in titles]


def test_model_reference_check_can_fail():
    titles = set(headings(MODEL.read_text()))
    text = "(docs/model.md, 'The PI\n    # cascade') and docs/model.md, 'Section 2.2'"
    assert unknown_model_sections(text, titles) == ["Section 2.2"]


def test_every_reference_into_the_model_names_a_section():
    titles = set(headings(MODEL.read_text()))
    found = {str(p.relative_to(ROOT)): bad for p in _texts() if (bad := unknown_model_sections(p.read_text(), titles))}
    assert not found, f"no such section in docs/model.md: {found}"
    assert sum(len(_MODEL_REF.findall(_flat(p.read_text()))) for p in _texts()) > 50  # the references exist


def test_model_states_the_test_system_as_the_code_does():
    """docs/model.md's parameter table is the defaults of pmsm.model.params.DriveConfig, value for value."""
    from pmsm.model.params import DriveConfig

    d = DriveConfig()
    text = MODEL.read_text()
    table = text[text.index("## The test system") : text.index("## The voltage limit")]
    row = {m.group(1): m.group(2) for m in re.finditer(r"^\| `(\w+)` \| ([^|]+) \|", table, re.M)}
    for name in ("Rs", "Ls", "Psi_pm", "kp", "p", "J", "B", "dt"):
        assert float(row[name].split()[0]) == getattr(d.motor, name), name
    q = [float(v) for v in re.findall(r"[\d.e-]+", row["Q"].removeprefix("diag"))]
    r = [float(v) for v in re.findall(r"[\d.e-]+", row["R"].removeprefix("diag"))]
    assert q == [d.noise.Q[i][i] for i in range(4)] and r == [d.noise.R[i][i] for i in range(2)]
    assert float(row["T_L"].split()[0]) == d.T_L and d.limit.kind == "circle" and d.limit.value == 100.0


# --- docs/architecture.md names only modules that exist ------------------------------------------------------


def unknown_names(text: str) -> list[str]:
    """Dotted ``pmsm.x.y`` names that are neither a module nor an attribute of one, and ``.py`` paths of
    ``src/pmsm`` (written ``src/pmsm/x.py`` or ``pmsm/x.py``, or in the module map) that do not exist."""
    bad = []
    for name in sorted(set(re.findall(r"\bpmsm(?:\.\w+)+", text))):
        parts = name.split(".")
        k = len(parts)
        while k > 1 and not _is_module(".".join(parts[:k])):
            k -= 1
        if k == 1:
            bad.append(name)
            continue
        if parts[k - 1] == "__main__":  # importing it runs the command
            bad += [name] if k < len(parts) else []
            continue
        obj = importlib.import_module(".".join(parts[:k]))
        for attr in parts[k:]:
            if not hasattr(obj, attr):
                bad.append(name)
                break
            obj = getattr(obj, attr)
    for path in sorted(set(re.findall(r"\b(?:src/)?pmsm/[\w/]+\.py", text))):
        if not (ROOT / "src" / path.removeprefix("src/")).exists():
            bad.append(path)
    files = {p.name for p in (ROOT / "src/pmsm").rglob("*.py")}
    tree = re.search(r"```\nsrc/pmsm/\n(.*?)```", text, re.S)
    for file in sorted(set(re.findall(r"\b\w+\.py\b", tree.group(1) if tree else ""))):
        if file not in files and not any((ROOT / d / file).exists() for d in ("benchmarks", "tools", "examples")):
            bad.append(file)
    return bad


def _is_module(name: str) -> bool:
    rel = Path("src", *name.split("."))
    return (ROOT / rel.with_suffix(".py")).exists() or (ROOT / rel / "__init__.py").exists()


def test_module_name_check_can_fail():
    text = "`pmsm.loop.engine.kernels`, `pmsm.engines`, `pmsm.studies.store.Store.nothing`, src/pmsm/nowhere.py\n"
    text += "```\nsrc/pmsm/\n  engine.py  nowhere2.py\n```\n"
    assert unknown_names(text) == [
        "pmsm.engines",
        "pmsm.studies.store.Store.nothing",
        "src/pmsm/nowhere.py",
        "nowhere2.py",
    ]


def test_architecture_names_only_modules_that_exist():
    assert unknown_names(ARCHITECTURE.read_text()) == []


@pytest.mark.parametrize("path", [README, *sorted(DOCS.glob("*.md"))], ids=lambda p: p.name)
def test_every_page_names_only_modules_that_exist(path):
    assert unknown_names(path.read_text()) == []


def test_architecture_maps_every_module():
    text = ARCHITECTURE.read_text()
    missing = [
        str(p.relative_to(ROOT / "src/pmsm"))
        for p in sorted((ROOT / "src/pmsm").rglob("*.py"))
        if p.name != "__init__.py" and not re.search(rf"\b{re.escape(p.name)}\b|pmsm\.{p.stem}\b", text)
    ]
    assert not missing, f"docs/architecture.md does not name {missing}"
