"""README and the docs cannot drift: their tables are re-rendered from the stored results, their code runs."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from pmsm.report.tables import replace_block, results_table

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
RESULTS = ROOT / "docs" / "results.md"  # the results moved out of README (issue 21)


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
    names = re.findall(r"\]\((docs/figures/[^)]+)\)", README.read_text())
    names += [f"docs/{n}" for n in re.findall(r"\]\((figures/[^)]+)\)", RESULTS.read_text())]
    assert names
    for name in names:
        assert (ROOT / name).stat().st_size > 10_000, name


@pytest.mark.parametrize("doc", ["README.md", "docs/python.md"])
def test_readme_python_example_runs(doc):
    code = re.findall(r"```python\n(.*?)```", (ROOT / doc).read_text(), re.S)
    assert code
    for snippet in code:
        exec(compile(snippet, doc, "exec"), {})


def test_replace_block(tmp_path):
    p = tmp_path / "x.md"
    p.write_text("a\n<!-- t:begin -->\nold\n<!-- t:end -->\nb\n")
    replace_block(p, "t", "new\nlines")
    assert p.read_text() == "a\n<!-- t:begin -->\nnew\nlines\n<!-- t:end -->\nb\n"
    with pytest.raises(ValueError, match="no block 'u'"):
        replace_block(p, "u", "x")


def test_study_tables_are_rendered_from_the_stored_results():
    from pmsm.report.tables import paired_table

    study = json.loads((ROOT / "docs/results/study.json").read_text())
    text = RESULTS.read_text()
    hard = "seed-ptheta-10"  # docs/results.md shows the hardest scenario; docs/study-tables.md has them all
    assert _block(text, "study") == results_table([r for r in study["records"] if r["scenario"] == hard])
    short = [t for t in study["paired"] if t["scenario"] == hard and t["reference"] == "pi/ekf"]
    assert _block(text, "study-tests") == paired_table(short)
    runs = {(r["scenario"], r["controller"], r["estimator"]): r["runs"] for r in study["records"]}
    assert {c for _, c, _ in runs} == {"pi", "lqg", "cautious", "dual", "oracle"}
    assert {e for _, _, e in runs} == {"ekf", "gsf"}
    assert len(runs) == 3 * 5 * 2
    assert all(n >= (10000 if sc == "seed-ptheta-10" else 2000) for (sc, _, _), n in runs.items())


def test_study_paired_tests_follow_from_the_stored_runs():
    """Recompute every paired comparison in README from the per-run outcomes stored beside it."""
    import pyarrow.parquet as pq

    from pmsm.loop.metrics import mcnemar_exact, paired_difference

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

    from pmsm.loop.simulation import run_study

    t = pq.read_table(ROOT / "docs/results/study_runs" / f"seed-ptheta-10__{controller}__{estimator}.parquet")
    stored = {k: t[k].to_numpy() for k in t.column_names}
    for first, runs in ((0, 2), (124, 1)):
        res = run_study("seed-ptheta-10", controller=controller, estimator=estimator, runs=runs, first_run=first)
        for k in ("loss", "wrong_direction"):
            np.testing.assert_array_equal(res.per_run[k], stored[k][first : first + runs], err_msg=k)


def test_study_reading_quotes_the_stored_figures():
    """The prose under the study tables is written by hand; every figure it quotes must match the data."""
    study = json.loads((ROOT / "docs/results/study.json").read_text())
    text = _block(RESULTS.read_text(), "study-reading")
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


# --- docs/cli.md ---------------------------------------------------------------------------------------------------

CLI_DOC = ROOT / "docs" / "cli.md"


def _keys_in(block: str) -> list[str]:
    """The backquoted names in the first column of a markdown table."""
    rows = [line for line in block.splitlines()[2:] if line.startswith("| ")]
    return [k for row in rows for k in re.findall(r"`([^`]+)`", row.split(" | ")[0])]


def test_cli_doc_lists_every_json_key_of_compare(capsys):
    import json

    from pmsm.cli import main

    main(
        ["compare", "--scenario", "seed-ptheta-1", "--estimator", "ekf", "--runs", "2", "--horizon", "0.001", "--json"]
    )
    record = json.loads(capsys.readouterr().out)[0]
    assert _keys_in(_block(CLI_DOC.read_text(), "compare-json-keys")) == list(record)


def test_cli_doc_lists_every_trajectory_column():
    from pmsm.loop.engine import TRAJECTORY

    assert _keys_in(_block(CLI_DOC.read_text(), "trajectory-columns")) == list(TRAJECTORY)


def test_startup_figures_are_rendered_from_the_stored_measurements():
    import importlib.util

    spec = importlib.util.spec_from_file_location("startup", ROOT / "benchmarks" / "startup.py")
    startup = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(startup)
    store = json.loads((ROOT / "docs/results/startup.json").read_text())
    assert _block(CLI_DOC.read_text(), "startup") == startup.render(store)
    assert set(store) == {"before", "after"}
    after = store["after"]["figures"]
    assert after["pmsm scenarios"]["median_s"] < 1.0  # the issue's targets, on the machine that measured them
    assert after["pmsm simulate --horizon 0.1"]["median_s"] < 2.0


# --- docs/hyperstate.md and the results' hyper-state paragraph ---------------------------------------------------


def _hyperstate_example():
    import importlib.util

    spec = importlib.util.spec_from_file_location("hyperstate_study", ROOT / "examples" / "hyperstate_study.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _hyper(suffix: str = "") -> tuple[dict, dict]:
    data = json.loads((ROOT / f"docs/results/hyperstate{suffix}.json").read_text())
    loop = {(r["scenario"], r["controller"]): r for r in data["closed_loop"]}
    dec = {d["scenario"]: d for d in data["decisions"]}
    return loop, dec


def test_first_run_compile_time_is_rendered_from_the_stored_measurement():
    import importlib.util

    spec = importlib.util.spec_from_file_location("first_run", ROOT / "benchmarks" / "first_run.py")
    first_run = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(first_run)
    rec = json.loads((ROOT / "docs/results/first_run.json").read_text())
    from pmsm.truth.scenarios import SCENARIOS

    assert rec["cells"] == 2 * len(SCENARIOS) and rec["cold_s"] > rec["warm_s"] > 0  # the main job as it is now
    assert _block(README.read_text(), "first-run") == first_run.render(rec)


@pytest.mark.parametrize("suffix", ["", "-gsf"])
def test_hyperstate_tables_are_rendered_from_the_stored_results(suffix):
    ex = _hyperstate_example()
    data = json.loads((ROOT / f"docs/results/hyperstate{suffix}.json").read_text())
    text = (ROOT / "docs/hyperstate.md").read_text()
    assert _block(text, f"hyperstate-loop{suffix}") == ex.loop_table(data["closed_loop"])
    assert _block(text, f"hyperstate-decisions{suffix}") == ex.decisions_table(data["decisions"])
    assert all(r["runs"] == 2000 for r in data["closed_loop"]) and all(
        d["trajectories"] == 20 for d in data["decisions"]
    )
    assert all(d["rel_rms_du_full"] == 0.0 for d in data["decisions"])  # the replay reproduces the loop exactly


def _pct(x: float, digits: int = 0) -> str:
    return f"{round(100 * x, digits):.{digits}f}" if digits else f"{round(100 * x)}"


def test_hyperstate_reading_quotes_the_stored_figures():
    text = (ROOT / "docs/hyperstate.md").read_text()
    reading = text[text.index("## Reading") : text.index("## On the Gaussian-sum EKF")]
    loop, dec = _hyper()
    s1, s10 = "seed-ptheta-1", "seed-ptheta-10"
    assert {_pct(dec[s]["rel_rms_du_h"]) for s in (s1, s10)} == {"56"}
    assert "inputs by about 56% RMS" in reading
    lo, hi = sorted(dec[s]["rel_rms_du_h34"] for s in (s1, s10))
    assert f"changes them by {100 * lo:.2f}-{100 * hi:.2f}%" in reading.replace("\n  ", " ")
    for s in (s1, s10):
        h34 = loop[(s, "dual-h34")]
        assert abs(h34["dloss"]["mean"]) / loop[(s, "dual")]["loss_mean"] < 0.0002  # "within 0.02% of the loss"
        assert h34["dloss"]["ci_low"] < 0 < h34["dloss"]["ci_high"]
        assert h34["mcnemar"]["only_a"] == h34["mcnemar"]["only_b"] == 0  # the same wrong-direction runs
    assert "within 0.02% of the loss" in reading
    med = [round(loop[(s, c)]["loss_median"]) for s in (s1, s10) for c in ("dual", "dual-h")]
    assert f"from {med[0]} to {med[1]} (`P_theta = 1`) and\n  from {med[2]} to {med[3]} (`P_theta = 10`)" in reading
    h, full = loop[(s10, "dual-h")], loop[(s10, "dual")]
    d = h["dloss"]
    assert f"({round(h['loss_mean'])}\n  against {round(full['loss_mean'])}, paired difference {round(d['mean'])} " \
        f"[{round(d['ci_low'])}, {round(d['ci_high'])}])" in reading  # fmt: skip
    assert f"({h['wrong_direction']} against {full['wrong_direction']}, McNemar p = {h['mcnemar']['p_value']:.2g})" in (
        reading.replace("\n  ", " ")
    )
    assert f"~{100 * full['wrong_direction'] / full['runs']:.1f}% mirror-locked runs" in reading.replace("\n  ", " ")


def test_hyperstate_gsf_reading_quotes_the_stored_figures():
    text = (ROOT / "docs/hyperstate.md").read_text()
    reading = " ".join(text[text.index("<!-- hyperstate-decisions-gsf:end -->") :].split())
    loop, dec = _hyper("-gsf")
    s1, s10 = "seed-ptheta-1", "seed-ptheta-10"
    lo, hi = sorted(_pct(dec[s]["rel_rms_du_h"]) for s in (s1, s10))
    assert f"inputs change by {lo}-{hi}% RMS" in reading
    rises = [loop[(s, "dual-h")]["dloss"]["mean"] / loop[(s, "dual")]["loss_mean"] for s in (s1, s10)]
    assert all(abs(100 * r - 28) < 1 for r in rises) and "mean loss rises by about 28%" in reading
    for s, p in ((s1, "`P_theta = 1`"), (s10, "`P_theta = 10`")):
        d = loop[(s, "dual-h")]["dloss"]
        assert f"{round(d['mean'])} [{round(d['ci_low'])}, {round(d['ci_high'])}] at {p}" in reading
    lo, hi = sorted(dec[s]["rel_rms_du_h34"] for s in (s1, s10))
    assert f"with `P34` the inputs change by {100 * lo:.2f}-{100 * hi:.1f}%" in reading
    assert all(abs(loop[(s, "dual-h34")]["dloss"]["mean"]) < 0.001 for s in (s1, s10))
    assert all(r["wrong_direction"] == 0 for r in loop.values()) and "No run goes backwards" in reading


def test_readme_hyperstate_paragraph_quotes_the_stored_figures():
    text = RESULTS.read_text()
    para = " ".join(text[text.index("Conjecture 1 (is") : text.index("## Speed")].split())
    loop, dec = _hyper()
    gloop, _ = _hyper("-gsf")
    s1, s10 = "seed-ptheta-1", "seed-ptheta-10"
    assert {_pct(dec[s]["rel_rms_du_h"]) for s in (s1, s10)} == {"56"} and "by about 56% when `P34` is dropped" in para
    thirds = [loop[(s, "dual-h")]["loss_median"] / loop[(s, "dual")]["loss_median"] for s in (s1, s10)]
    assert all(abs(t - 4 / 3) < 0.02 for t in thirds) and "the median loss rises by a third" in para
    # "0.1%": the stored changes are 0.07% and 0.18%, i.e. of the order of 0.1% (the docs give both figures)
    assert all(0.0005 < dec[s]["rel_rms_du_h34"] < 0.002 for s in (s1, s10)) and "its inputs by 0.1%" in para
    assert all(abs(loop[(s, "dual-h34")]["dloss"]["mean"]) / loop[(s, "dual")]["loss_mean"] < 0.0002 for s in (s1, s10))
    assert "its loss by 0.02%" in para
    assert loop[(s10, "dual-h")]["loss_mean"] < loop[(s10, "dual")]["loss_mean"] and "lower *mean* loss" in para
    rises = [gloop[(s, "dual-h")]["dloss"]["mean"] / gloop[(s, "dual")]["loss_mean"] for s in (s1, s10)]
    assert all(abs(100 * r - 28) < 1 for r in rises) and "by about 28% in both uncertain scenarios" in para


def test_mutation_table_lists_every_mutation_and_each_was_caught():
    """docs/mutation.md is the output of tools/mutation_check.py for its current list of mutations."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("mutation_check", ROOT / "tools" / "mutation_check.py")
    mc = importlib.util.module_from_spec(spec)
    sys.modules["mutation_check"] = mc  # its dataclass looks its module up
    spec.loader.exec_module(mc)
    text = (ROOT / "docs" / "mutation.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| ") and not line.startswith("| mutation |")]
    assert [r.split(" | ")[0][2:] for r in rows] == [m.name for m in mc.M]
    assert all("**not caught**" not in r and "`test_" in r.split(" | ")[-1] for r in rows)
    assert all("test_docs.py" not in r.split(" | ")[-1] for r in rows)  # never the stored-result replays
    n = len(mc.M)
    assert f"{n} mutations, {n} caught, 0 not caught." in text
    # every planted bug still plants: its text occurs exactly once in the code as it is now (16 of them had
    # gone stale when the block engine moved the formulas into shared scalar kernels)
    stale = {m.name: (ROOT / "src/pmsm" / m.path).read_text().count(m.old) for m in mc.M}
    assert not {k: v for k, v in stale.items() if v != 1}, "update the mutation's text and rerun it (--only)"


# --- docs/controllers.md -------------------------------------------------------------------------------------------

CONTROLLERS_DOC = ROOT / "docs" / "controllers.md"


def _controllers_example():
    import importlib.util

    spec = importlib.util.spec_from_file_location("controllers_figures", ROOT / "examples" / "controllers_figures.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _controllers_data() -> dict:
    return json.loads((ROOT / "docs/results/controllers.json").read_text())


def _runs(scenario: str, controller: str) -> dict:
    import pyarrow.parquet as pq

    t = pq.read_table(ROOT / "docs/results/controllers_runs" / f"{scenario}__{controller}.parquet")
    return {k: t[k].to_numpy() for k in t.column_names}


def _flat(text: str) -> str:
    return " ".join(text.split())


def test_controllers_tables_are_rendered_from_the_stored_results():
    ex, data = _controllers_example(), _controllers_data()
    text = CONTROLLERS_DOC.read_text()
    for name, render in (("table", ex.render_table), ("cost", ex.render_cost), ("sweeps", ex.render_sweeps)):
        assert _block(text, f"controllers-{name}") == render(data[name]), name
    assert data["seed"] == 1000 and data["scale"] == 1.0
    assert {k: v["runs"] for k, v in data["table"].items() if k.endswith("/pi")} == {
        "seed-ptheta-0.01/pi": 1000, "seed-ptheta-1/pi": 1000, "seed-ptheta-10/pi": 2000,
    }  # fmt: skip


def test_controllers_stored_runs_are_the_table():
    """The per-run files hold the runs the table summarises (the prose's costs are recomputed from them)."""
    data = _controllers_data()["table"]
    for key, rec in data.items():
        r = _runs(*key.split("/"))
        assert len(r["loss"]) == rec["runs"] and int(r["wrong_direction"].sum()) == rec["wrong_direction"]
        assert r["loss"].mean() == pytest.approx(rec["loss_mean"], rel=1e-12)


def test_controllers_reading_quotes_the_stored_figures():
    from pmsm.loop.metrics import mcnemar_exact, paired_difference

    text = _flat(_block(CONTROLLERS_DOC.read_text(), "controllers-reading"))
    hard = "seed-ptheta-10"
    runs = {c: _runs(hard, c) for c in ("pi", "cautious", "dual", "lqg")}
    wrong = {c: r["wrong_direction"] == 1 for c, r in runs.items()}

    def cost(c, w=True):
        return runs[c]["loss"][wrong[c] == w].mean()

    assert f"costs about {round(cost('pi'), -3):,.0f}".replace(",", " ") + " under PI" in text
    assert f"{round(cost('cautious'), -3):,.0f}".replace(",", " ") + " under cautious" in text
    assert f"{round(cost('dual'), -3):,.0f}".replace(",", " ") + " under dual" in text
    others = [round(cost(c, False)) for c in ("pi", "cautious", "dual")]
    assert f"the other runs cost {others[0]} (PI), {others[1]} (cautious), {others[2]} (dual)" in text
    d = paired_difference(runs["cautious"]["loss"], runs["pi"]["loss"])
    assert (
        f"lowers the mean loss by {-round(d['mean'])} (95% interval [{round(d['ci_low'])}, {round(d['ci_high'])}])"
        in text
    )
    p = {c: mcnemar_exact(wrong[c], wrong["pi"])["p_value"] for c in ("lqg", "cautious", "dual")}
    assert min(p, key=p.get) == "dual" and max(p.values()) < 1 and min(p.values()) > 0.05
    assert f"`dual`, {wrong['dual'].sum()} against {wrong['pi'].sum()}, p = {p['dual']:.2f}" in text


def _sci(x: float) -> str:
    """Two significant figures, written as the prose writes them: 2.7e-6."""
    mant, exp = f"{x:.1e}".split("e")
    return f"{mant}e{int(exp)}"


def test_controllers_design_figures_quote_the_stored_measurements():
    data = _controllers_data()
    text = CONTROLLERS_DOC.read_text()
    table, sweeps, cost = data["table"], data["sweeps"], data["cost"]
    easy = "seed-ptheta-0.01"

    ce = _flat(_block(text, "controllers-ce"))
    dc = data["d_current"]
    assert dc["lqg"]["u_d_hat_max"] <= 1e-15 and "at most 1e-16 V in the estimate's frame over 20 trajectories" in ce
    assert dc["lqg"]["trajectories"] == dc["pi"]["trajectories"] == 20
    assert f"std {dc['lqg']['i_d_std']:.2f} A against {dc['pi']['i_d_std']:.2f} A under PI" in ce
    lqg, pi = table[f"{easy}/lqg"], table[f"{easy}/pi"]
    assert f"RMSE {lqg['rmse_omega']:.3g} against {pi['rmse_omega']:.3g} under PI" in ce
    assert f"{round(100 * (lqg['speed_loss_mean'] / pi['speed_loss_mean'] - 1))}% more speed loss" in ce
    v_losses = [round(sweeps[f"lqg v={v:g} h=10"]["loss_mean"]) for v in (1e-5, 1e-4, 1e-3)]
    h_losses = [round(sweeps[f"lqg v=0.0001 h={h}"]["loss_mean"]) for h in (10, 20, 40)]
    assert f"(1e-5 to 1e-3: {min(v_losses)} to {max(v_losses)})" in ce
    assert f"(10 to 40: {min(h_losses)} to {max(h_losses)};" in ce
    ratio = cost["lqg h=20"]["us_per_step"] / cost["lqg h=10"]["us_per_step"]
    assert f"{ratio:.1f} times as much at `h = 20`" in ce

    ca = _flat(_block(text, "controllers-cautious"))
    c = {k: round(v["loss_mean"]) for k, v in sweeps.items() if k.startswith("cautious")}
    assert f"{c['cautious v=1e-05 h=20']} and {c['cautious v=0.0001 h=40']}, against {c['cautious v=1e-05 h=10']}" in ca
    worse = sweeps["cautious v=0.0001 h=10"]["loss_mean"] / sweeps["cautious v=1e-05 h=10"]["loss_mean"] - 1
    assert f"`v = 1e-4` is {round(100 * worse)}% worse" in ca
    cr = cost["cautious h=20"]["us_per_step"] / cost["cautious h=10"]["us_per_step"]
    assert f"at {cr:.1f} times the cost per step or more" in ca

    du = _flat(_block(text, "controllers-dual"))
    lam = {k.split("=")[1]: v for k, v in sweeps.items() if k.startswith("dual")}
    assert lam["0"]["loss_mean"] == sweeps["lqg v=0.0001 h=10"]["loss_mean"]  # lam = 0 is CE-LQG, bit for bit
    assert f"easy scenario, {lam['0']['runs']} runs: loss {round(lam['0']['loss_mean'])} at `lam = 0`" in du
    assert (
        f"{round(lam['1']['loss_mean'])} at 1, {round(lam['10']['loss_mean'])} at 10, "
        f"{round(lam['100']['loss_mean'])} at 100 and {round(lam['10000']['loss_mean'])} at 1e4"
    ) in du
    assert f"{round(lam['100']['input_energy_mean'])} at 100, {round(lam['10000']['input_energy_mean'])} at 1e4" in du

    pr = data["probing"]
    a = max(v["logdet_omega_theta_P_t2_per_20V"] for v in pr.values())
    b = max(v["log_P_theta_t3_per_volt"] for v in pr.values())
    assert re.search(r"<!-- probing-a -->(.*?)<!-- /probing-a -->", text).group(1) == (
        f"20 V along the d axis change it by {_sci(a)}"
    )
    assert re.search(r"<!-- probing-b -->(.*?)<!-- /probing-b -->", text).group(1) == f"{_sci(b)} per volt"
    assert set(pr) == {"0.01", "0.1", "1"}

    lk = _flat(_block(text, "controllers-lock"))
    lock = data["lock"]
    far = lock["angle_error_above_2"]
    assert lock["samples"] == [50, 100, 400, 800]
    assert f"{far[0]} of {lock['runs']} runs have an angle error above 2 rad at sample 50, {far[1]} at 100, " \
        f"{far[2]} at 400, {far[3]} at 800" in lk  # fmt: skip
    assert f"{lock['wrong_among_far_at_800']} of those {far[3]} end in the wrong direction" in lk
    assert lock["wrong_among_far_at_800"] == lock["wrong_direction"] and "they are all the wrong-direction runs" in lk
    med = lock["median_var_theta"]
    assert f"(median {med[0]:.2g} at 50 samples, {med[2]:.2g} at 400)" in lk


def test_controllers_gsf_paragraph_quotes_the_stored_studies():
    text = _flat(_block(CONTROLLERS_DOC.read_text(), "controllers-gsf"))
    study = json.loads((ROOT / "docs/results/study.json").read_text())
    rec = {(r["scenario"], r["controller"], r["estimator"]): r for r in study["records"]}
    pair = {(t["scenario"], t["controller"], t["estimator"], t["reference"]): t for t in study["paired"]}
    hard, mid, easy = "seed-ptheta-10", "seed-ptheta-1", "seed-ptheta-0.01"
    assert rec[(hard, "pi", "ekf")]["runs"] == 10000
    assert f"({rec[(hard, 'pi', 'ekf')]['wrong_direction']} under PI + EKF, 0 under" in text
    assert all(rec[(hard, c, "gsf")]["wrong_direction"] == 0 for c in ("pi", "lqg", "cautious", "dual"))
    nees = (rec[(hard, "pi", "gsf")]["nees_mean"], rec[(hard, "pi", "ekf")]["nees_mean"])
    assert f"(NEES {nees[0]:.1f} against {nees[1]:.1f} for the EKF under PI)" in text
    assert rec[(hard, "pi", "gsf")]["loss_mean"] / rec[(easy, "pi", "gsf")]["loss_mean"] < 1.02
    diffs = {c: pair[(hard, c, "gsf", "pi/gsf")] for c in ("dual", "cautious", "lqg")}
    assert all(d["dloss_ci_low"] > 0 for d in diffs.values())  # "all intervals excluding 0"
    assert f"dual +{diffs['dual']['dloss_mean']:.1f}, cautious +{diffs['cautious']['dloss_mean']:.1f}, CE-LQG " \
        f"+{diffs['lqg']['dloss_mean']:.0f} in mean loss" in text  # fmt: skip
    tie = pair[(mid, "dual", "gsf", "pi/gsf")]
    assert tie["dloss_ci_low"] < 0 < tie["dloss_ci_high"] and f"dual ties PI ({tie['dloss_mean']:.1f}," in text
    g = _controllers_data()["gsf"]
    assert g["ekf"]["runs"] == g["gsf"]["runs"] == 10000
    e = g["ekf"]
    assert f"PI turns {e['wrong_direction']} of 10,000 runs backwards on the EKF (mean loss " \
        f"{e['loss_mean']:.0f} +- {e['loss_sem']:.0f}, NEES {e['nees_mean']:.1f})" in text  # fmt: skip
    assert g["gsf"]["wrong_direction"] == 0 and f"none on the Gaussian sum ({g['gsf']['loss_mean']:.1f} +- " \
        f"{g['gsf']['loss_sem']:.1f}, NEES {g['gsf']['nees_mean']:.2f})" in text  # fmt: skip


def test_readme_lists_the_scenario_library():
    from pmsm.report.tables import scenario_table
    from pmsm.truth.scenarios import SCENARIOS

    assert _block((ROOT / "docs" / "scenarios.md").read_text(), "scenarios") == scenario_table(SCENARIOS.values())


def test_readme_states_the_controller_study_compute_time_from_its_store():
    study = json.loads((ROOT / "docs/results/study.json").read_text())
    wall, cells = study["wall_s"], len(study["records"])
    text = " ".join(RESULTS.read_text().split())
    assert f"The study's {cells} cells took {wall / 60:.0f} min of computing" in text
