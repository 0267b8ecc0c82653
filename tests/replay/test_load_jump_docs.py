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
