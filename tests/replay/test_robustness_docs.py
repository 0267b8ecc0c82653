"""The robustness study (issue 7): its stored rows, the tables generated from them, and docs/results.md's reading."""

from __future__ import annotations

import json
import re
import runpy
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pmsm.studies.results import store_records
from pmsm.studies.study import run_chunk, tasks_of
from pmsm.studies.studyfile import load_study

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
RESULTS = ROOT / "docs/results.md"
DOC = ROOT / "docs/robustness.md"
STORE = ROOT / "docs/results/robustness_study"
tables = runpy.run_path(str(ROOT / "examples/robustness_tables.py"))
ESTIMATORS, CONTROLLERS = tables["ESTIMATORS"], tables["CONTROLLERS"]


def _block(path: Path, name: str) -> str:
    m = re.search(rf"<!-- {name}:begin -->\n(.*?)\n<!-- {name}:end -->", path.read_text(), re.S)
    assert m, f"{path.name} has no block {name}"
    return m.group(1)


def _flat(text: str) -> str:
    return " ".join(text.split())


@pytest.fixture(scope="module")
def blocks() -> dict[str, str]:
    return tables["render"](ROOT)


@pytest.fixture(scope="module")
def records() -> dict[tuple[str, str, str], dict]:
    recs, _ = store_records(STORE)
    return {(r["scenario"], r["controller"], r["estimator"]): r for r in recs}


def test_the_store_is_the_whole_study_file():
    """Every cell of studies/robustness.toml is stored complete, with the study file's hash."""
    study = load_study(ROOT / "studies/robustness.toml")
    recs, _ = store_records(STORE)
    assert {(r["scenario"], r["controller"], r["estimator"]) for r in recs} == {
        (c.scenario, c.controller, c.estimator) for c in study.cells
    }
    assert all(r["runs"] == 1000 for r in recs)
    assert not (STORE / "chunks").exists()


@pytest.mark.parametrize(
    ("name", "path"),
    [
        ("robustness", RESULTS),
        ("robustness-controllers", RESULTS),
        ("robustness-full", DOC),
        ("robustness-paired", DOC),
        ("robustness-rare", DOC),
        ("robustness-rare-paired", DOC),
    ],
)
def test_tables_are_rendered_from_the_stored_rows(blocks, name, path):
    assert name in blocks, f"{name}: its store (docs/results/robustness_rare) is missing"
    assert _block(path, name) == blocks[name]


@pytest.mark.parametrize(("name", "file"), [("robustness_imm", "robustness_imm")])
def test_the_extension_stores_are_their_whole_study_files(name, file):
    """Issue 22's extension: every cell of its study files stored complete, 1,000 runs, with the file's hash."""
    study = load_study(ROOT / f"studies/{file}.toml")
    store = ROOT / "docs/results" / name
    recs, _ = store_records(store)
    assert {(r["scenario"], r["controller"], r["estimator"]) for r in recs} == {
        (c.scenario, c.controller, c.estimator) for c in study.cells
    }
    assert all(r["runs"] == 1000 and r["seed"] == 0 for r in recs)
    assert json.loads((store / "manifest.json").read_text())["study_sha256"] == study.sha256
    assert not (store / "chunks").exists()


@pytest.mark.parametrize("name", tables["IMM_BLOCKS"])
def test_the_extension_tables_are_rendered_from_the_stored_rows(blocks, name):
    assert name in blocks, f"{name}: a store of the extension is missing"
    assert _block(DOC, name) == blocks[name]


@pytest.mark.parametrize(
    ("file", "cell"),
    [("robustness_imm", "load-constant__dual__gsf-imm"), ("robustness_imm", "load-step__pi__ekf-imm")],
)
def test_the_extension_study_files_reproduce_stored_rows(file, cell):
    """The first two runs of an extension cell, as its study file defines it, are bit for bit the stored ones."""
    study = load_study(ROOT / f"studies/{file}.toml")
    (task,) = tasks_of(study, cell, [(0, 2)])
    got, _ = run_chunk(task, 1)
    t = pq.read_table(ROOT / "docs/results" / file / f"{cell}.parquet")
    for k in t.column_names:
        np.testing.assert_array_equal(got[k], t[k].to_numpy()[:2], err_msg=k)


def test_the_extension_pairs_with_the_study_run_by_run():
    """Common random numbers across the stores: a cell of the extension starts its runs where the study's do."""
    a = pq.read_table(STORE / "load-step__pi__ekf.parquet", columns=["run"])["run"].to_numpy()
    b = pq.read_table(ROOT / "docs/results/robustness_imm/load-step__pi__gsf-imm.parquet", columns=["run"])
    np.testing.assert_array_equal(a, b["run"].to_numpy())


def test_robustness_figure_exists():
    assert (ROOT / "docs/figures/robustness_loss.png").stat().st_size > 10_000
    assert "(figures/robustness_loss.png)" in RESULTS.read_text()


@pytest.mark.parametrize(
    "cell", ["load-step__pi__ekf-load", "continuous__dual__gsf", "inverter__cautious__reduced-ekf", "reversal__pi__ekf"]
)
def test_the_study_file_reproduces_stored_rows(cell):
    """The first two runs of a cell, as the study file defines it, are bit for bit the stored ones."""
    study = load_study(ROOT / "studies/robustness.toml")
    (task,) = tasks_of(study, cell, [(0, 2)])
    got, _ = run_chunk(task, 1)
    t = pq.read_table(STORE / f"{cell}.parquet")
    for k in t.column_names:
        np.testing.assert_array_equal(got[k], t[k].to_numpy()[:2], err_msg=k)


def test_euler_against_continuous_table_is_the_stored_measurement():
    ex = runpy.run_path(str(ROOT / "examples/euler_vs_continuous.py"))
    stored = json.loads((ROOT / "docs/results/euler_vs_continuous.json").read_text())
    assert _block(RESULTS, "euler-continuous") == ex["render"](stored)
    # the reading's claim: every one-step difference is well inside the process noise (99% below 0.8 sigma)
    assert max(d[s]["p99"] for d in stored["scenarios"].values() for s in d) < 0.8


def test_reading_quotes_the_stored_figures(records):
    """docs/results.md's robustness reading is written by hand; every figure it quotes is checked against the stores."""
    text = _flat(_block(RESULTS, "robustness-reading"))
    _, tests = store_records(STORE)
    pair = {(t["scenario"], t["controller"], t["estimator"], t["reference"]): t for t in tests}
    scenarios = list(dict.fromkeys(k[0] for k in records))
    realistic = [s for s in scenarios if not s.startswith("seed-")]

    def wd(sc, c, e):
        return records[(sc, c, e)]["wrong_direction"]

    def loss(sc, c, e, fmt="{:.0f}"):
        return fmt.format(records[(sc, c, e)]["loss_mean"])

    def diff(sc, c, e, d=0, neg=False):
        t = pair[(sc, c, e, f"pi/{e}")]
        m = -t["dloss_mean"] if neg else t["dloss_mean"]
        return f"{m:.{d}f} [{t['dloss_ci_low']:.{d}f}, {t['dloss_ci_high']:.{d}f}]"

    loads = ("load-constant", "load-step", "load-step-2")
    # a load the filter does not model: every run backwards, whatever the controller
    assert all(wd(s, c, e) == 1000 for s in loads for c in CONTROLLERS for e in ("ekf", "gsf", "reduced-ekf"))
    assert f"mean loss {loss('load-step', 'cautious', 'ekf', '{:.3g}')} against PI's" in text
    assert f"PI's {loss('load-step', 'pi', 'ekf', '{:.3g}')})" in text
    # the load as a state
    assert all(wd(s, c, e) == 0 for s in loads[1:] for c in CONTROLLERS for e in ("ekf-load", "gsf-load"))
    assert f"still turns {wd('load-constant', 'pi', 'ekf-load')} of 1,000 runs" in text
    assert f"({wd('seed-ptheta-10', 'pi', 'ekf-load')} of 1,000 on `seed-ptheta-10`" in text
    assert all(wd("load-constant", c, "gsf-load") == 0 for c in CONTROLLERS)
    # what a load step costs (the unloaded 3 s runs are docs/load.md's)
    load = json.loads((ROOT / "docs/results/load.json").read_text())["study"]
    load = {(r["scenario"], r["estimator"]): r["loss_mean"] for r in (load["records"] if "records" in load else load)}
    step, step2 = records[("load-step", "pi", "ekf-load")]["loss_mean"], records[("load-step-2", "pi", "ekf-load")]
    none, plain = load[("seed-ptheta-0.01", "ekf-load")], load[("seed-ptheta-0.01", "ekf")]
    assert abs(step - load[("load-step", "ekf-load")]) < 1e-6 * step  # the same runs in both stores
    assert f"mean loss {step:.0f} on `load-step` against {none:.0f} on the same runs" in text
    assert f"{100 * (step / none - 1):.0f}% more" in text
    assert f"costs {step2['loss_mean']:.0f}, {step2['loss_mean'] / none:.1f} times" in text
    assert f"plain EKF's loss is {plain:.0f}, nine times less" in text and round(none / plain) == 9
    assert f"by {diff('load-step', 'dual', 'ekf-load', neg=True)} on `load-step`".replace("by -", "by ") in text
    assert f"{diff('load-step-2', 'dual', 'ekf-load', neg=True)} on `load-step-2`" in text
    assert f"{diff('load-constant', 'dual', 'gsf-load', neg=True)} on `load-constant`" in text
    assert f"cautious by {diff('load-step-2', 'cautious', 'ekf-load', neg=True)}" in text
    assert f"costs {diff('load-step', 'cautious', 'ekf-load')} more" in text
    # an unknown position
    assert f"EKF turns {wd('seed-ptheta-10', 'pi', 'ekf')} and {wd('continuous', 'pi', 'ekf')} runs" in text
    assert (
        f"reduced EKF {wd('seed-ptheta-10', 'pi', 'reduced-ekf')} and {wd('continuous', 'pi', 'reduced-ekf')}" in text
    )
    assert all(wd(s, "pi", e) == 0 for s in ("seed-ptheta-10", "continuous") for e in ("gsf", "gsf-load"))
    assert (
        f"mean loss {loss('seed-ptheta-10', 'pi', 'gsf')} on the Euler plant, {loss('continuous', 'pi', 'gsf')}" in text
    )
    # parameter errors
    assert f"EKF from {loss('seed-ptheta-0.01', 'pi', 'ekf')} to {loss('mismatch-psi', 'pi', 'ekf')}" in text
    assert f"(dual {diff('mismatch-psi', 'dual', 'ekf', 1)})" in text
    assert f"on the EKF ({loss('mismatch-rs', 'pi', 'ekf')} again)" in text
    assert wd("mismatch-rs", "dual", "ekf-load") == wd("mismatch-rs", "dual", "gsf-load") == 15 and "15 runs" in text
    assert (
        f"(mean loss {loss('mismatch-rs', 'dual', 'ekf-load')} against PI's {loss('mismatch-rs', 'pi', 'ekf-load')})"
        in text
    )
    # inverter dead time: the study, then examples/inverter_dual.py's separation
    assert all(wd("inverter", "dual", e) == 1000 for e in ESTIMATORS) and "all 1,000 runs backwards" in text
    assert all(wd("inverter", c, e) == 0 for c in ("pi", "cautious") for e in ESTIMATORS)
    assert f"rises to {loss('inverter', 'pi', 'ekf')} with no failure" in text
    assert records[("inverter", "dual", "ekf")]["lost_lock"] == 0
    inv = json.loads((ROOT / "docs/results/inverter_dual.json").read_text())
    cell = {(c["truth"], c["controller"]): c["wrong_direction"] for c in inv["cells"]}
    n = inv["runs"]
    assert f"{n} runs: {cell[('dead time only', 'dual')]} backwards with the dead time alone" in text
    assert f"{cell[('offsets only', 'dual')]} with the offsets alone" in text
    assert cell[("dead time only", "dual")] == n and cell[("offsets only", "dual")] == 0
    assert all(cell[(v, c)] == 0 for v in ("inverter", "dead time only", "offsets only") for c in ("lqg", "cautious"))
    dual, ce = inv["traces"]["dual"], inv["traces"]["lqg"]
    assert f"(in the first {dual['runs']} runs, mean error" in text
    assert (
        f"({1000 * dual['i_d_mean']:.0f} mA on average, against {1000 * abs(ce['i_d_mean']):.1f} mA for CE-LQG)" in text
    )
    err, om, omh = dual["angle_error_mean"], dual["omega_mean"], dual["omega_hat_mean"]
    assert dual["t_s"][0] == 0.25 and dual["t_s"][-1] == 2.0
    assert f"runs, mean error {err[0]:.2f} rad at 0.25 s, {err[-1]:.2f} rad at 2 s)" in text
    assert f"on the request ({omh[-1]:.2f} rad/s)" in text and f"(mean {om[-1]:.2f} rad/s at 2 s)" in text
    assert max(abs(e) for e in err) < np.pi / 2
    # speed profiles and a salient machine
    assert all(wd(s, c, e) == 0 for s in ("reversal", "staircase", "salient") for c in CONTROLLERS for e in ESTIMATORS)
    assert all(
        records[(s, c, e)]["lost_lock"] == 0 for s in ("reversal", "staircase") for c in CONTROLLERS for e in ESTIMATORS
    )
    st = {c: loss("staircase", c, "ekf", "{:.3g}") for c in CONTROLLERS}
    assert f"dual {st['dual']} and cautious {st['cautious']} against PI's {st['pi']} on the EKF" in text
    # the conclusion
    assert all(wd(s, c, "gsf-load") == 0 for s in scenarios for c in ("pi", "cautious"))
    broken = {s for s in realistic if wd(s, "dual", "gsf-load")}
    assert broken == {"inverter", "mismatch-rs"}
    best = {s: min(CONTROLLERS, key=lambda c: records[(s, c, "gsf-load")]["loss_mean"]) for s in realistic}
    assert {s for s in realistic if best[s] != "dual"} == broken | {"load-step-2"} and best["load-step-2"] == "cautious"


def test_main_job_time_is_the_stored_one():
    cells = json.loads((STORE / "summary.json").read_text())
    wall = sum(r["wall_s"] for r in cells if r["controller"] == "pi" and r["estimator"] in ("ekf", "gsf"))
    n = sum(1 for r in cells if r["controller"] == "pi" and r["estimator"] in ("ekf", "gsf"))
    text = _flat(README.read_text())
    from pmsm.truth.scenarios import SCENARIOS

    stored = {r["scenario"] for r in cells}
    added = sorted(s for s in SCENARIOS if s not in stored)
    assert f"It has {2 * len(SCENARIOS)} cells. {n} of them are the PI rows" in text
    assert f"they took {wall:.0f} s of computing" in text
    assert f"The other {2 * len(added)} are the five scenarios added since" in text
    assert ", ".join(f"`{s}`" for s in added) in text


def test_reading_quotes_the_rare_event_cells():
    rare = ROOT / "docs/results/robustness_rare"
    recs, tests = store_records(rare)
    r = {(x["scenario"], x["estimator"]): x for x in recs}
    p = {(t["scenario"], t["estimator"]): t for t in tests if t["reference"] == "pi/ekf"}
    text = _flat(_block(RESULTS, "robustness-reading"))
    sc = ("seed-ptheta-10", "continuous")
    assert all(r[(s, e)]["runs"] == 10000 for s in sc for e in ("ekf", "reduced-ekf", "gsf", "gsf-load"))
    assert (
        f"the EKF turns {r[(sc[0], 'ekf')]['wrong_direction']} and {r[(sc[1], 'ekf')]['wrong_direction']} backwards"
        in text
    )
    assert all(r[(s, e)]["wrong_direction"] == 0 for s in sc for e in ("gsf", "gsf-load"))
    assert r[("load-constant", "gsf-load")]["wrong_direction"] == 0
    assert f"(McNemar p = {p[(sc[0], 'gsf')]['wd_p_value']:.0e})" in text
    red = [r[(s, "reduced-ekf")]["wrong_direction"] for s in sc]
    assert f"the reduced EKF {red[0]} and {red[1]}, not significantly" in text
    pv = [p[(s, "reduced-ekf")]["wd_p_value"] for s in sc]
    assert all(v > 0.05 for v in pv) and f"(p = {pv[0]:.2g} and {pv[1]:.2g})" in text


def test_the_rerun_record_matches_the_store_and_readme_quotes_it():
    rec = json.loads((ROOT / "docs/results/robustness_rerun.json").read_text())
    manifest = json.loads((STORE / "manifest.json").read_text())
    assert rec["match"] and rec["cells"] == len(rec["identical"]) == len(manifest["study"]["cells"])
    assert not rec["differ"] and not rec["incomplete"] and not rec["only_a"] and not rec["only_b"]
    assert rec["first"]["study_sha256"] == rec["second"]["study_sha256"] == manifest["study_sha256"]
    assert rec["first"]["completed"] == manifest["completed"]  # the store as it is on main
    cells = json.loads((STORE / "summary.json").read_text())
    share = sum(r["wall_s"] for r in cells if r["controller"] in ("cautious", "dual")) / sum(r["wall_s"] for r in cells)
    new, old = rec["second"], rec["first"]
    text = _flat(RESULTS.read_text())
    assert (
        f"rerun from scratch on {new['completed'][:10]} (commit {new['invocations'][-1]['git_commit'][:7]}), its "
        f"{rec['cells']} cells came out identical to the store run by run" in text
    )
    assert (
        f"It took {new['wall_s'] / 60:.0f} min of this 2-core machine, as the stored run did "
        f"({old['wall_s'] / 60:.0f} min, commit {old['invocations'][-1]['git_commit'][:7]}); {100 * share:.0f}% of it "
        "is the cautious and dual cells" in text
    )
    blocks_doc = _flat((ROOT / "docs/blocks.md").read_text())
    assert (
        f"rerun from scratch took {new['wall_s'] / 60:.0f} min of this 2-core machine, and {100 * share:.0f}% of it "
        "is the cautious and dual cells" in blocks_doc
    )
    main_job = sum(r["wall_s"] for r in cells if r["controller"] == "pi" and r["estimator"] in ("ekf", "gsf"))
    assert f"(the main job) take about {main_job / 60:.0f} min" in blocks_doc


def test_readme_s_estimator_answer_quotes_the_stores():
    """README's section on the estimator to use is written by hand; its figures are the stores'."""
    by = tables["extension_records"](ROOT)
    rec = tables["RECOMMENDED"]
    text = _flat(README.read_text())
    section = text[text.index("## The estimator to use") : text.index("## The manual")]

    def out(sc, c, e=rec):
        return by[(sc, c, e)]["wrong_direction"] + by[(sc, c, e)]["lost_lock"]

    held = ["seed-ptheta-0.01", "seed-ptheta-1", "seed-ptheta-10", "continuous", "load-step", "load-step-2",
            "mismatch-psi", "mismatch-rs", "reversal", "staircase", "standstill"]  # fmt: skip
    assert all(out(sc, c) == 0 for sc in held for c in CONTROLLERS)
    lc, sal = by[("load-constant", "pi", rec)], ("salient", rec)
    assert f"`load-constant`: {lc['wrong_direction']} of 1,000 runs backwards with PI" in section
    assert out("load-constant", "pi", "gsf-load") == 0
    wd = {c: by[(sal[0], c, rec)]["wrong_direction"] for c in CONTROLLERS}
    assert f"({wd['pi']} with PI, {wd['cautious']} with cautious, none with dual)" in section and wd["dual"] == 0
    no_load = ["seed-ptheta-0.01", "seed-ptheta-1", "seed-ptheta-10", "continuous", "mismatch-psi", "mismatch-rs",
               "reversal"]  # fmt: skip
    ratio = {sc: by[(sc, "pi", rec)]["loss_mean"] / tables["best_baseline"](by, sc)[1] for sc in [*no_load, "salient"]}
    lo, hi = min(ratio[s] for s in no_load), max(ratio[s] for s in no_load)
    assert f"{lo:.2f} to {hi:.2f} times the loss of the best single-purpose filter ({ratio['salient']:.2f}" in section
    step = by[("load-step", "pi", rec)]["loss_mean"] / by[("load-step", "pi", "ekf-load")]["loss_mean"]
    assert f"it costs {step:.2f} times `ekf-load`'s loss" in section
    s0 = {c: by[("seed-ptheta-0.01", c, rec)]["loss_mean"] for c in CONTROLLERS}
    assert f"({s0['dual']:.0f} against PI's {s0['pi']:.0f} on `seed-ptheta-0.01`)" in section
    scenarios = list(dict.fromkeys(k[0] for k in by))
    dual_best = [sc for sc in scenarios if min(CONTROLLERS, key=lambda c: by[(sc, c, rec)]["loss_mean"]) == "dual"]
    assert 2 * len(dual_best) > len(scenarios)  # "on most truths"
    assert by[("inverter", "dual", rec)]["wrong_direction"] == 1000  # "under uncompensated dead time ... every run"


def test_the_extension_s_reading_quotes_the_stores():
    by = tables["extension_records"](ROOT)
    text = _flat(DOC.read_text())
    assert f"({by[('seed-ptheta-10', 'pi', 'ekf-imm')]['wrong_direction']} of 1,000 PI runs backwards on" in text
    assert f"({by[('load-constant', 'pi', 'ekf-imm')]['wrong_direction']} of 1,000 with PI on `load-constant`)" in text
    assert by[("inverter", "dual", "gsf-imm")]["wrong_direction"] == 1000
    assert all(by[("inverter", "dual", e)]["wrong_direction"] == 1000 for e in ESTIMATORS)


def test_the_hand_written_summaries_of_the_extension_hold():
    """docs/results.md's and docs/load.md's sentences on the 1,000-run extension, against the store."""
    by = tables["extension_records"](ROOT)
    rec = tables["RECOMMENDED"]
    scenarios = list(dict.fromkeys(r["scenario"] for r in store_records(STORE)[0]))
    held = [s for s in scenarios if all(by[(s, c, rec)]["wrong_direction"] + by[(s, c, rec)]["lost_lock"] == 0
                                         for c in CONTROLLERS)]  # fmt: skip
    assert len(scenarios) == 13 and len(held) == 10
    assert set(scenarios) - set(held) == {"inverter", "load-constant", "salient"}
    assert all(by[("inverter", c, rec)]["wrong_direction"] == 0 for c in ("pi", "cautious"))
    assert "keeps every run on ten of them with every controller" in _flat(RESULTS.read_text())
    load = _flat((ROOT / "docs/load.md").read_text())
    lc, sal = by[("load-constant", "pi", rec)]["wrong_direction"], by[("salient", "pi", rec)]["wrong_direction"]
    assert f"loses {lc} of 1,000 PI runs on `load-constant` and {sal} on `salient`" in load
