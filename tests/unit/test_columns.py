"""The column schema (pmsm.loop.columns): the per-run rows, the records and every table come from one definition.

A metric added by one ``register_metric`` call, here a test-only one, must reach the stored rows, the cell
records, the CLI table, the generated Markdown table and the HTML report without any edit to the engine, the
loops or the renderers.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from pmsm.loop import columns
from pmsm.loop.columns import FIGURES, METRICS, RUN_COLUMNS, Column, Figure, RunColumn, register_metric, summarize
from pmsm.loop.engine import METRICS as ENGINE_METRICS

ROOT = Path(__file__).resolve().parents[2]


def _block(text: str, name: str) -> str:
    m = re.search(rf"<!-- {name}:begin -->\n(.*?)\n<!-- {name}:end -->", text, re.S)
    assert m, f"no {name} block"
    return m.group(1)


def test_metrics_doc_tables_are_rendered_from_the_schema():
    text = (ROOT / "docs" / "metrics.md").read_text()
    # regenerate with: python tools/render_schema_docs.py
    assert _block(text, "run-columns") == columns.run_columns_table()
    assert _block(text, "figures") == columns.figures_table()


def test_the_loop_writes_the_schemas_accumulated_columns_in_order():
    assert ENGINE_METRICS == METRICS
    assert [c.name for c in RUN_COLUMNS if c.derive is None] == ["run", *METRICS]


def _rows(seed: int = 3, n: int = 50) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = rng.random((n, len(METRICS)))
    out[:, METRICS.index("diverged")] = rng.random(n) < 0.1
    out[:, METRICS.index("wrong_direction")] = rng.random(n) < 0.2
    out[:, METRICS.index("lost_lock")] = rng.random(n) < 0.3
    out[0, METRICS.index("nees_mean")] = np.nan
    return columns.per_run_rows(out, np.arange(n), q=0.01)


def test_summary_keys_and_values_against_a_direct_computation():
    r = _rows()
    s = summarize(r, q=0.01)
    assert list(s) == [k for f in FIGURES for k in f.keys]
    ok = r["diverged"] == 0
    loss = r["speed_loss"][ok] + 0.01 * r["input_energy"][ok]
    np.testing.assert_allclose(r["loss"], r["speed_loss"] + 0.01 * r["input_energy"], rtol=0, atol=0)
    assert s["runs"] == 50 and s["diverged"] == int((~ok).sum())
    assert s["loss_mean"] == pytest.approx(loss.mean(), rel=1e-15)
    assert s["loss_sem"] == pytest.approx(loss.std(ddof=1) / math.sqrt(loss.size), rel=1e-12)
    assert s["loss_p95"] == pytest.approx(np.percentile(loss, 95), rel=1e-15)
    assert s["rmse_theta"] == pytest.approx(math.sqrt(np.mean(r["rmse_theta"][ok] ** 2)), rel=1e-15)
    nees = r["nees_mean"][ok]
    assert s["nees_mean"] == pytest.approx(np.nanmean(nees), rel=1e-15)
    assert s["wrong_direction"] == int(r["wrong_direction"][ok].sum())
    assert s["lost_lock_rate"] == pytest.approx(r["lost_lock"][ok].mean(), rel=1e-15)
    older = {k: v for k, v in r.items() if not k.startswith("lost_lock")}  # rows stored before lost lock
    assert "lost_lock" not in summarize(older, q=0.01)


@pytest.fixture
def extra_metric():
    """A test-only metric: the speed loss per completed step, with its record key and a column in every view."""
    saved = (list(RUN_COLUMNS), list(FIGURES), list(columns.COLUMNS))
    register_metric(
        RunColumn(
            "speed_loss_per_step", "(rad/s)^2", "J_omega over the steps", lambda r, q: r["speed_loss"] / r["steps"]
        ),
        (Figure(("speed_loss_per_step_mean",), lambda r, ok, q: (float(np.mean(r["speed_loss_per_step"][ok])),)),),
        (
            Column(
                "J_ω per step",
                lambda r, c: f"{r['speed_loss_per_step_mean']:.6g}",
                {"cli": 0, "markdown": 0, "html": 0},
            ),
        ),
    )
    yield "speed_loss_per_step"
    RUN_COLUMNS[:], FIGURES[:], columns.COLUMNS[:] = saved


def test_register_metric_refuses_an_accumulated_or_duplicate_column():
    with pytest.raises(ValueError, match="accumulator in the loop"):
        register_metric(RunColumn("x", "1", "x"))
    with pytest.raises(ValueError, match="already registered"):
        register_metric(RunColumn("loss", "1", "x", lambda r, q: r["speed_loss"]))


def test_a_new_metric_reaches_rows_records_and_every_table(extra_metric, tmp_path, capsys):
    from pmsm.cli import main
    from pmsm.report.html import render_report
    from pmsm.report.tables import results_table
    from pmsm.studies.store import Store
    from pmsm.studies.study import run_study_file
    from pmsm.studies.studyfile import parse_study

    text = 'name = "m"\nscenarios = ["seed-ptheta-0.01"]\nestimators = ["ekf"]\ncontrollers = ["pi"]\n'
    text += "runs = 6\nhorizon_s = 0.05\nseed = 1\n"
    run_study_file(parse_study(text), tmp_path / "s", threads=1, progress=False)
    store = Store.open(tmp_path / "s")
    (cell,) = store.cells()
    rows, _ = store.read_cell(cell["id"])
    np.testing.assert_array_equal(rows[extra_metric], rows["speed_loss"] / rows["steps"])
    summary = summarize(rows, 1e-4)
    assert summary["speed_loss_per_step_mean"] == pytest.approx(float(np.mean(rows[extra_metric])), rel=1e-15)
    record = {"scenario": "s", "controller": "pi", "estimator": "ekf", **summary}
    assert "J_ω per step" in results_table([record]).splitlines()[0]
    assert "J_ω per step" in render_report(tmp_path / "s", replay=False)
    main(["compare", "--scenario", "seed-ptheta-0.01", "--runs", "4", "--horizon", "0.05", "--estimator", "ekf"])
    assert "J_ω per step" in capsys.readouterr().out
