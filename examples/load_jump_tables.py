"""docs/load.md's table of the load-jump estimators against the others (issue 22), from the stored study.

pmsm study run studies/load_jump.toml --out docs/results/load_jump_study
python examples/load_jump_tables.py
"""

from __future__ import annotations

from pathlib import Path

from pmsm.report.tables import replace_block
from pmsm.studies.results import store_records

ROOT = Path(__file__).resolve().parents[1]
STORE = ROOT / "docs" / "results" / "load_jump_study"
DOC = ROOT / "docs" / "load.md"
ESTIMATORS = ("ekf", "gsf", "ekf-load", "gsf-load", "ekf-imm", "gsf-imm")
BASELINES = ESTIMATORS[:4]  # the reference: the lowest of these four


def _cell(r: dict) -> str:
    bad = max(r["wrong_direction"], r["lost_lock"])
    loss = f"{r['loss_mean']:,.0f}" if r["loss_mean"] >= 1e3 else f"{r['loss_mean']:.1f}"
    if r["loss_mean"] >= 1e6:
        loss = f"{r['loss_mean']:.3g}"
    return loss + (f" ({r['wrong_direction']} / {r['lost_lock']})" if bad else "")


def table(records: list[dict]) -> str:
    """Mean loss per scenario and estimator (wrong-direction / lost-lock runs where any), and gsf-imm's ratio
    to the lowest of ekf, gsf, ekf-load and gsf-load.

    Parameters
    ----------
    records : list of dict
        The study's cell records.

    Returns
    -------
    str
        The Markdown table.
    """
    by = {(r["scenario"], r["estimator"]): r for r in records}
    scenarios = list(dict.fromkeys(r["scenario"] for r in records))
    head = "| scenario | " + " | ".join(f"`{e}`" for e in ESTIMATORS) + " | `gsf-imm` / lowest of the first four |"
    lines = [head, "|---|" + "---|" * (len(ESTIMATORS) + 1)]
    for sc in scenarios:
        low = min(by[(sc, e)]["loss_mean"] for e in BASELINES)
        ratio = by[(sc, "gsf-imm")]["loss_mean"] / low
        lines.append(f"| {sc} | " + " | ".join(_cell(by[(sc, e)]) for e in ESTIMATORS) + f" | {ratio:.2f} |")
    runs = records[0]["runs"]
    return "\n".join(lines) + f"\n\n({runs} runs per cell, seed 0, PI; in brackets wrong-direction / lost-lock runs.)"


def main() -> None:
    records, _ = store_records(STORE)
    replace_block(DOC, "load-jump", table(records))
    print(table(records))


if __name__ == "__main__":
    main()
