"""Render docs/metrics.md's tables from the column schema (pmsm.loop.columns); tests/unit/test_columns.py checks them.

python tools/render_schema_docs.py
"""

from __future__ import annotations

from pathlib import Path

from pmsm.loop.columns import figures_table, run_columns_table
from pmsm.report.tables import replace_block

DOC = Path(__file__).resolve().parents[1] / "docs" / "metrics.md"

if __name__ == "__main__":
    replace_block(DOC, "run-columns", run_columns_table())
    replace_block(DOC, "figures", figures_table())
    print(f"wrote {DOC}")
