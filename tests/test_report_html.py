"""`pmsm report`: one self-contained HTML file, checked in headless Chromium (no console error, every image
decodes). Chromium is Debian's `chromium`; without it the browser check is skipped, unless
PMSM_REQUIRE_CHROMIUM=1 (CI sets it), where a missing browser fails the test."""

from __future__ import annotations

import os
import re

import pytest
from _chromium import find_chromium, inspect_page

from pmsm.cli import main
from pmsm.study import run_study_file
from pmsm.studyfile import parse_study

TEXT = """
name = "report-test"
scenarios = ["seed-ptheta-0.01", "seed-ptheta-10"]
estimators = ["ekf"]
controllers = ["pi", "oracle"]
runs = 24
horizon_s = 0.1
seed = 2
[[paired]]
reference = "pi/ekf"
"""


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    run_study_file(parse_study(TEXT), root / "store", threads=2, progress=False)
    main(["report", str(root / "store"), "--out", str(root / "r.html")])
    return root / "r.html"


def test_report_is_self_contained_with_the_sections(report):
    text = report.read_text()
    for needle in ("Aggregates", "Paired tests", "Loss survival curves", "Event rates", "Worst run of each cell",
                   "seed-ptheta-10", "oracle/ekf", "McNemar"):  # fmt: skip
        assert needle in text, needle
    # figures embedded; nothing fetched from anywhere: no src/href other than data: URIs, no script
    refs = re.findall(r"""(?:src|href)\s*=\s*["']?([^"' >]+)""", text, re.I)
    assert refs and all(r.startswith("data:image/png;base64,") for r in refs)
    assert len(refs) == 2 + 4  # survival curves, rates, one replay per cell
    assert "<script" not in text.lower() and "http://" not in text and "https://" not in text
    assert "@import" not in text and "url(" not in text


def test_report_opens_in_headless_chromium_without_errors(report):
    chromium = find_chromium()
    if chromium is None:
        if os.environ.get("PMSM_REQUIRE_CHROMIUM") == "1":
            pytest.fail("PMSM_REQUIRE_CHROMIUM=1 but no chromium on PATH (apt-get install chromium)")
        pytest.skip("chromium not installed")
    page = inspect_page(report, chromium)
    assert page["errors"] == []
    assert len(page["images"]) == 6
    assert all(img["complete"] and img["naturalWidth"] > 0 for img in page["images"]), page["images"]


def test_the_checker_sees_errors_and_broken_images(tmp_path):
    """The browser check can fail: a console error, a missing file and an undecodable image are reported."""
    chromium = find_chromium()
    if chromium is None:
        pytest.skip("chromium not installed")
    bad = tmp_path / "bad.html"
    bad.write_text(
        '<!DOCTYPE html><html><body><img src="data:image/png;base64,AAAA"><img src="missing.png">'
        '<script>console.error("boom")</script></body></html>'
    )
    page = inspect_page(bad, chromium)
    assert any("boom" in e for e in page["errors"]) and any("missing.png" in e for e in page["errors"])
    assert [img["naturalWidth"] for img in page["images"]] == [0, 0]


def test_report_errors_are_one_line(tmp_path, capsys):
    for argv, needle in (
        (["report", str(tmp_path), "--out", str(tmp_path / "r.html")], "holds no study"),
        (["report", str(tmp_path), "--out", str(tmp_path / "r.pdf")], "use a .html or .htm file name"),
    ):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        err = capsys.readouterr().err
        assert exc.value.code == 2 and needle in err and err.count("\n") == 1


def _report_error(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1, err
    return err


def test_a_replay_that_would_not_be_the_stored_run_is_refused(tmp_path, capsys):
    """The replayed worst run must be the stored one: a scenario file edited (or deleted) since the study ran,
    or stored rows that the replay does not reproduce, are refused in one line; ``--no-replay`` still reports."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    sc = tmp_path / "mine.toml"
    sc.write_text('name = "mine"\n[prior]\nx0 = [0, 0, 1, 1.5707963267948966]\nP0 = [0.01, 0.01, 0.01, 0.01]\n')
    study = tmp_path / "s.toml"
    study.write_text(f'name = "r"\nscenarios = ["{sc}"]\nestimators = ["ekf"]\ncontrollers = ["pi"]\nruns = 4\n'
                     "horizon_s = 0.02\n")  # fmt: skip
    store = tmp_path / "store"
    main(["study", "run", str(study), "--out", str(store)])
    out = str(tmp_path / "r.html")
    main(["report", str(store), "--out", out])  # the file as it was: the replay is the stored run
    capsys.readouterr()

    text = sc.read_text()
    sc.write_text(text.replace("0.01]", "3.0]"))
    report = ["report", str(store), "--out", out]
    assert "changed since the study ran; restore it or pass --no-replay" in _report_error(report, capsys)
    sc.unlink()
    assert "is unreadable" in _report_error(report, capsys)
    main(["report", str(store), "--out", out, "--no-replay"])

    sc.write_text(text)
    cell = store / "mine__pi__ekf.parquet"
    t = pq.read_table(cell)
    loss = t.column("loss").to_numpy().copy()
    loss[np.argmax(loss)] = np.nextafter(loss.max(), np.inf)  # one ulp off in the stored worst run
    pq.write_table(t.set_column(t.schema.get_field_index("loss"), "loss", pa.array(loss)), cell)
    err = _report_error(report, capsys)
    assert "the scenario, the library or pmsm changed since the study ran" in err
