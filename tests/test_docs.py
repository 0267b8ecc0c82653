"""README cannot drift: its tables are re-rendered from the stored results, its code runs."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from pmsm.report import replace_block, results_table

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def _block(text: str, name: str) -> str:
    m = re.search(rf"<!-- {name}:begin -->\n(.*?)\n<!-- {name}:end -->", text, re.S)
    assert m, f"README has no {name} block"
    return m.group(1)


def test_baseline_table_is_rendered_from_the_stored_results():
    records = json.loads((ROOT / "docs/results/baseline.json").read_text())
    assert _block(README.read_text(), "baseline") == results_table(records)
    scenarios = {r["scenario"] for r in records}
    assert scenarios == {"seed-ptheta-0.01", "seed-ptheta-1", "seed-ptheta-10"}
    assert all(r["runs"] >= 1000 for r in records)


def test_readme_figures_exist():
    for name in re.findall(r"\]\((docs/figures/[^)]+)\)", README.read_text()):
        assert (ROOT / name).stat().st_size > 10_000, name


def test_readme_python_example_runs():
    code = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert code
    for snippet in code:
        exec(compile(snippet, "README.md", "exec"), {})


def test_replace_block(tmp_path):
    p = tmp_path / "x.md"
    p.write_text("a\n<!-- t:begin -->\nold\n<!-- t:end -->\nb\n")
    replace_block(p, "t", "new\nlines")
    assert p.read_text() == "a\n<!-- t:begin -->\nnew\nlines\n<!-- t:end -->\nb\n"
    with pytest.raises(ValueError, match="no block 'u'"):
        replace_block(p, "u", "x")


def test_study_tables_are_rendered_from_the_stored_results():
    from pmsm.report import paired_table

    study = json.loads((ROOT / "docs/results/study.json").read_text())
    text = README.read_text()
    assert _block(text, "study") == results_table(study["records"])
    assert _block(text, "study-tests") == paired_table(study["paired"])
    runs = {(r["scenario"], r["controller"], r["estimator"]): r["runs"] for r in study["records"]}
    assert {c for _, c, _ in runs} == {"pi", "lqg", "cautious", "dual", "oracle"}
    assert {e for _, _, e in runs} == {"ekf", "gsf"}
    assert len(runs) == 3 * 5 * 2
    assert all(n >= (10000 if sc == "seed-ptheta-10" else 2000) for (sc, _, _), n in runs.items())


def test_study_paired_tests_follow_from_the_stored_runs():
    """Recompute every paired comparison in README from the per-run outcomes stored beside it."""
    import pyarrow.parquet as pq

    from pmsm.metrics import mcnemar_exact, paired_difference

    study = json.loads((ROOT / "docs/results/study.json").read_text())

    def runs(sc, ce):
        t = pq.read_table(ROOT / "docs/results/study_runs" / f"{sc}__{ce.replace('/', '__')}.parquet")
        return {k: t[k].to_numpy() for k in t.column_names}

    for t in study["paired"]:
        a, b = runs(t["scenario"], f"{t['controller']}/{t['estimator']}"), runs(t["scenario"], t["reference"])
        ok = (a["diverged"] == 0) & (b["diverged"] == 0)
        mc = mcnemar_exact(a["wrong_direction"][ok] == 1, b["wrong_direction"][ok] == 1)
        dl = paired_difference(a["loss"][ok], b["loss"][ok])
        assert (mc["only_a"], mc["only_b"]) == (t["wd_only_a"], t["wd_only_b"])
        assert mc["p_value"] == pytest.approx(t["wd_p_value"], rel=1e-12)
        assert dl["mean"] == pytest.approx(t["dloss_mean"], rel=1e-12)


@pytest.mark.parametrize(
    ("controller", "estimator"), [("pi", "ekf"), ("pi", "gsf"), ("cautious", "gsf"), ("dual", "gsf")]
)
def test_stored_study_runs_are_reproduced_by_the_current_code(controller, estimator):
    """The stored per-run outcomes are what today's code computes (runs 0, 1 and 124, the first mirror run)."""
    import pyarrow.parquet as pq

    from pmsm.simulation import run_study

    t = pq.read_table(ROOT / "docs/results/study_runs" / f"seed-ptheta-10__{controller}__{estimator}.parquet")
    stored = {k: t[k].to_numpy() for k in t.column_names}
    for first, runs in ((0, 2), (124, 1)):
        res = run_study("seed-ptheta-10", controller=controller, estimator=estimator, runs=runs, first_run=first)
        for k in ("loss", "wrong_direction"):
            np.testing.assert_array_equal(res.per_run[k], stored[k][first : first + runs], err_msg=k)


def test_study_reading_quotes_the_stored_figures():
    """The prose under the study tables is written by hand; every figure it quotes must match the data."""
    study = json.loads((ROOT / "docs/results/study.json").read_text())
    text = _block(README.read_text(), "study-reading")
    rec = {(r["scenario"], r["controller"], r["estimator"]): r for r in study["records"]}
    pair = {(t["scenario"], t["controller"], t["estimator"], t["reference"]): t for t in study["paired"]}
    hard, mid, easy = "seed-ptheta-10", "seed-ptheta-1", "seed-ptheta-0.01"

    def wrong(c):
        return rec[(hard, c, "ekf")]["wrong_direction"]

    def loss(sc, c, e):
        return round(rec[(sc, c, e)]["loss_mean"])

    def diff(sc, c, ref, digits=1):
        t = pair[(sc, c, "gsf", ref)]
        return (round(t["dloss_mean"], digits), round(t["dloss_ci_low"], digits), round(t["dloss_ci_high"], digits))

    assert f"PI {wrong('pi')} of 10,000 runs, cautious {wrong('cautious')}, dual {wrong('dual')}" in text
    assert f"CE-LQG {wrong('lqg')}" in text
    assert f"mean loss {loss(hard, 'cautious', 'ekf')} against {loss(hard, 'pi', 'ekf')}" in text
    assert (
        f"`P_theta = 10` ({loss(hard, 'pi', 'gsf')})" in text and f"easy scenario's ({loss(easy, 'pi', 'ekf')})" in text
    )
    assert all(rec[(hard, c, "gsf")]["wrong_direction"] == 0 for c in ("pi", "lqg", "cautious", "dual", "oracle"))
    c_ekf, d_ekf = diff(hard, "cautious", "pi/ekf", 0), diff(hard, "dual", "pi/ekf", 0)
    assert f"mean losses {-c_ekf[0]:.0f} and {-d_ekf[0]:.0f} lower" in text
    assert f"[{c_ekf[1]:.0f}, {c_ekf[2]:.0f}] and\n[{d_ekf[1]:.0f}, {d_ekf[2]:.0f}]" in text
    d, c, g = diff(hard, "dual", "pi/gsf"), diff(hard, "cautious", "pi/gsf"), diff(hard, "lqg", "pi/gsf", 0)
    assert f"dual costs {d[0]} more\n([{d[1]}, {d[2]}]" in text
    assert f"cautious {c[0]} more ([{c[1]}, {c[2]}]" in text and f"CE-LQG {g[0]:.0f} more" in text
    m = diff(mid, "dual", "pi/gsf")
    assert f"{m[0]} [{m[1]}, {m[2]}]" in text and m[1] < 0 < m[2]
    assert f"{diff(easy, 'cautious', 'pi/gsf')[0]} more already" in text
    assert f"McNemar p = {pair[(hard, 'cautious', 'gsf', 'pi/ekf')]['wd_p_value']:.0e}" in text
