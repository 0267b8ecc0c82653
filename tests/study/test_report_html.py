"""`pmsm report`: one self-contained HTML file, checked in headless Chromium (no console error, every image
decodes). Chromium is Debian's `chromium`; without it the browser check is skipped, unless
PMSM_REQUIRE_CHROMIUM=1 (CI sets it), where a missing browser fails the test."""

from __future__ import annotations

import os
import re

import pytest
from _chromium import find_chromium, inspect_page

from pmsm.cli import main
from pmsm.studies.study import run_study_file
from pmsm.studies.studyfile import parse_study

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


def _scenario_study(root, capsys):
    """A study of one scenario file of its own, run into ``root/store``; returns (scenario, study file, store)."""
    root.mkdir(parents=True, exist_ok=True)
    sc = root / "mine.toml"
    sc.write_text('name = "mine"\n[prior]\nx0 = [0, 0, 1, 1.5707963267948966]\nP0 = [0.01, 0.01, 0.01, 0.01]\n')
    study = root / "s.toml"
    study.write_text('name = "r"\nscenarios = ["mine.toml"]\nestimators = ["ekf"]\ncontrollers = ["pi"]\nruns = 4\n'
                     "horizon_s = 0.02\n")  # fmt: skip
    store = root / "store"
    main(["study", "run", str(study), "--out", str(store)])
    capsys.readouterr()
    return sc, study, store


def _worst_replay(html_text: str) -> str:
    return re.findall(r"data:image/png;base64,([^\"]+)", html_text)[-1]  # the one cell's replay


def test_a_moved_store_replays_the_scenario_that_ran_wherever_the_file_went(tmp_path, capsys):
    """The manifest keeps the scenario file's text: a store moved (the old file gone) or copied (the old file
    still there, but edited since) replays the scenario that ran, never the edited file, and says nothing."""
    import shutil

    _, _, store = _scenario_study(tmp_path / "a", capsys)
    main(["report", str(store), "--out", str(tmp_path / "a.html")])
    before = _worst_replay((tmp_path / "a.html").read_text())

    moved = tmp_path / "b"
    shutil.move(tmp_path / "a", moved)  # the old file is gone
    main(["report", str(moved / "store"), "--out", str(tmp_path / "b.html")])
    assert capsys.readouterr().err == ""
    assert _worst_replay((tmp_path / "b.html").read_text()) == before

    copy = tmp_path / "c"
    shutil.copytree(moved / "store", copy)
    old = tmp_path / "a" / "mine.toml"
    old.parent.mkdir()
    old.write_text('name = "mine"\n[prior]\nx0 = [0, 0, 1, 1.5707963267948966]\nP0 = [0.01, 0.01, 0.01, 3.0]\n')
    main(["report", str(copy), "--out", str(tmp_path / "c.html")])  # the old path holds an edited file
    assert _worst_replay((tmp_path / "c.html").read_text()) == before


def test_a_store_without_the_scenarios_text_refuses_a_changed_or_missing_file(tmp_path, capsys):
    """A store written before the text was kept has only the path: what lies there must be what ran (its sha256),
    else one line with the mend; resuming the study keeps the text, after which the report replays again."""
    import json

    sc, study, store = _scenario_study(tmp_path, capsys)
    manifest = store / "manifest.json"
    m = json.loads(manifest.read_text())
    del m["study"]["scenarios"]["mine"]["text"]  # as an earlier pmsm wrote it (the hash does not count the text)
    manifest.write_text(json.dumps(m))
    out = str(tmp_path / "r.html")
    report = ["report", str(store), "--out", out]
    text = sc.read_text()
    sc.write_text(text.replace("0.01]", "3.0]"))
    err = _report_error(report, capsys)
    assert f"scenario file {sc} changed since the study ran, and this store keeps no copy of it; restore it" in err
    assert "`pmsm study run`" in err and "--no-replay" in err
    sc.unlink()
    assert f"scenario file {sc} (that the study ran, for 'mine') is unreadable" in _report_error(report, capsys)
    main(["report", str(store), "--out", out, "--no-replay"])
    sc.write_text(text)
    main(["study", "run", str(study), "--out", str(store)])  # resumed: nothing to run, the text is kept
    sc.unlink()
    capsys.readouterr()
    main(["report", str(store), "--out", out])
    assert capsys.readouterr().err == ""


def test_a_replay_that_would_not_be_the_stored_run_is_refused(tmp_path, capsys):
    """The replayed worst run must be the stored one: the store's copy of a scenario edited, or stored rows that
    the replay does not reproduce, are refused in one line; ``--no-replay`` still reports."""
    import json

    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    _, _, store = _scenario_study(tmp_path, capsys)
    out = str(tmp_path / "r.html")
    report = ["report", str(store), "--out", out]
    manifest = store / "manifest.json"
    good = manifest.read_text()
    m = json.loads(good)
    m["study"]["scenarios"]["mine"]["text"] = m["study"]["scenarios"]["mine"]["text"].replace("0.01]", "3.0]")
    manifest.write_text(json.dumps(m))
    err = _report_error(report, capsys)
    assert "its copy of scenario file mine.toml does not match the sha256 the study ran with" in err
    main(["report", str(store), "--out", out, "--no-replay"])

    manifest.write_text(good)
    cell = store / "mine__pi__ekf.parquet"
    t = pq.read_table(cell)
    loss = t.column("loss").to_numpy().copy()
    loss[np.argmax(loss)] = np.nextafter(loss.max(), np.inf)  # one ulp off in the stored worst run
    pq.write_table(t.set_column(t.schema.get_field_index("loss"), "loss", pa.array(loss)), cell)
    err = _report_error(report, capsys)
    assert "the scenario, the library or pmsm changed since the study ran" in err
