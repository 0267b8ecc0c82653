"""Output-path checks: refused up front with one line, and nothing created by checking."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from pmsm.io.paths import check_output_dir, check_output_file, same_file


def _listing(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def test_a_writable_new_or_existing_file_passes_and_nothing_is_created(tmp_path):
    (tmp_path / "old.csv").write_text("x")
    before = _listing(tmp_path)
    assert check_output_file(tmp_path / "new.csv", suffixes=(".csv",)) == tmp_path / "new.csv"
    assert check_output_file(tmp_path / "old.csv", suffixes=(".csv",)) == tmp_path / "old.csv"
    assert check_output_dir(tmp_path / "results") == tmp_path / "results"
    assert check_output_dir(tmp_path) == tmp_path
    assert _listing(tmp_path) == before


@pytest.mark.parametrize(
    ("name", "kw", "message"),
    [
        ("x.txt", {"suffixes": (".csv", ".parquet")}, "--out {p}: use a .csv or .parquet file name"),
        ("x", {"suffixes": (".csv",)}, "--out {p}: use a .csv file name"),
        ("adir", {}, "--out {p} is a directory; give a file name"),
        ("missing/x.csv", {}, "--out {p}: folder {d}/missing does not exist; create it first"),
        ("afile/x.csv", {}, "--out {p}: {d}/afile is a file, not a folder"),
        ("in.csv", {"inputs": ["in.csv"]}, "--out {p} is the input in.csv; writing it would replace the data"),
    ],
)
def test_bad_output_files_are_refused_in_one_line(tmp_path, monkeypatch, name, kw, message):
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("x")
    (tmp_path / "in.csv").write_text("x")
    monkeypatch.chdir(tmp_path)
    p = tmp_path / name
    before = _listing(tmp_path)
    with pytest.raises(ValueError) as e:
        check_output_file(p, **kw)
    assert str(e.value).startswith(message.format(p=p, d=tmp_path)) and "\n" not in str(e.value)
    assert _listing(tmp_path) == before


def test_the_input_is_recognised_through_links_and_relative_paths(tmp_path, monkeypatch):
    (tmp_path / "data.csv").write_text("x")
    (tmp_path / "link.csv").symlink_to(tmp_path / "data.csv")
    monkeypatch.chdir(tmp_path)
    assert same_file("./data.csv", tmp_path / "data.csv") and same_file("link.csv", "data.csv")
    assert not same_file("data.csv", "other.csv")
    with pytest.raises(ValueError, match=r"is the input data\.csv"):
        check_output_file("link.csv", inputs=["data.csv"])


def test_a_folder_where_a_file_is_wanted_and_the_reverse(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ValueError, match=r"is a file; this option takes a folder"):
        check_output_dir(tmp_path / "afile")
    with pytest.raises(ValueError, match=r"folder .*/nope does not exist"):
        check_output_dir(tmp_path / "nope" / "res")


def test_a_folder_that_refuses_writes(tmp_path):
    """As root every folder is writable, but sysfs still refuses a new file: the probe reports what the file
    system says, whatever the permission bits."""
    if os.geteuid() == 0:
        target = Path("/sys/pmsm-test.csv")
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        target = ro / "x.csv"
    with pytest.raises(ValueError, match=r"cannot write in folder .* \((Permission denied|Read-only file system)\)"):
        check_output_file(target, flag="--plot")
    with pytest.raises(ValueError, match=r"^--out .*: cannot write in folder"):
        check_output_dir(target.parent / "res")
