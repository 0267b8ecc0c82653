"""docs/load.md's table of the load-jump estimators is rendered from the stored study (studies/load_jump.toml)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_load_jump_table_is_rendered_from_the_stored_study():
    from pmsm.studies.results import store_records

    spec = importlib.util.spec_from_file_location("load_jump_tables", ROOT / "examples" / "load_jump_tables.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    records, _ = store_records(mod.STORE)
    text = (ROOT / "docs" / "load.md").read_text()
    block = re.search(r"<!-- load-jump:begin -->\n(.*?)\n<!-- load-jump:end -->", text, re.S).group(1)
    assert block == mod.table(records)


def test_the_thousand_run_ratios_are_the_stored_cells():
    """docs/load.md's 1,000-run ratios quote the robustness stores' cells (issue 22's extension and issue 7's)."""
    from pmsm.studies.results import store_records

    def cells(store):
        return {(r["scenario"], r["controller"], r["estimator"]): r for r in store_records(ROOT / store)[0]}

    imm, base = cells("docs/results/robustness_imm"), cells("docs/results/robustness_study")
    text = " ".join((ROOT / "docs" / "load.md").read_text().split())
    for sc, e in (("seed-ptheta-0.01", "ekf"), ("reversal", "ekf"), ("seed-ptheta-10", "gsf")):
        a, b = imm[(sc, "pi", "gsf-imm")], base[(sc, "pi", e)]
        assert a["wrong_direction"] == a["lost_lock"] == 0 and a["runs"] == b["runs"] == 1000
        quoted = f"{a['loss_mean']:.1f} ± {a['loss_sem']:.1f} against "
        assert quoted in text, quoted
        assert f"{b['loss_mean']:.1f} ± {b['loss_sem']:.1f} ({a['loss_mean'] / b['loss_mean']:.2f}" in text, sc
