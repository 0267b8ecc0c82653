"""Markdown tables from study records (the dicts of :meth:`pmsm.loop.simulation.StudyResult.record`).

The generated tables of README and docs/ (``examples/readme_results.py`` and the other example scripts write
them through :func:`results_table` and its siblings) lie between ``<!-- name:begin -->`` / ``<!-- name:end -->``
markers; the tests re-render them from the stored data so the documents cannot drift from it.
"""

from __future__ import annotations

import re
from pathlib import Path

from pmsm.loop.columns import columns_for, render_cells

__all__ = ["paired_table", "replace_block", "results_table", "scenario_table"]


def count_ci(k: int, ci: list[float]) -> str:
    """A count with its rate's 95% interval in percent: ``3 [0.10, 0.88]%``.

    Parameters
    ----------
    k : int
        The count.
    ci : list of float
        The rate's interval (fractions).

    Returns
    -------
    str
        The text.
    """
    return f"{k} [{100 * ci[0]:.2f}, {100 * ci[1]:.2f}]%"


def results_table(records: list[dict]) -> str:
    """The Markdown table of cell records: one row per record, the ``"markdown"`` view of :mod:`pmsm.loop.columns`.

    Parameters
    ----------
    records : list of dict
        Cell records (``scenario``, ``controller``, ``estimator`` and the figures of
        :data:`pmsm.loop.columns.FIGURES`).

    Returns
    -------
    str
        The table.
    """
    cols = columns_for("markdown", records)
    head = "| scenario | controller | estimator | " + " | ".join(c.header for c in cols) + " |"
    lines = [head, "|" + "---|" * (len(cols) + 3)]
    for r in records:
        cells = [r["scenario"], r["controller"], r["estimator"], *render_cells(cols, r)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def replace_block(path: str | Path, name: str, body: str) -> None:
    """Replace the text between ``<!-- name:begin -->`` and ``<!-- name:end -->`` in ``path``.

    So generated tables live in hand-written documents, and a test can re-render them.

    Parameters
    ----------
    path : str or Path
        The Markdown file, rewritten in place; ``ValueError`` where it has no such block.
    name : str
        The block's name.
    body : str
        The new text.
    """
    p = Path(path)
    text = p.read_text()
    pattern = re.compile(rf"(<!-- {re.escape(name)}:begin -->).*?(<!-- {re.escape(name)}:end -->)", re.S)
    if not pattern.search(text):
        raise ValueError(f"{p} has no block {name!r}; add <!-- {name}:begin --> and <!-- {name}:end --> lines")
    from pmsm.io.files import atomic_path

    with atomic_path(p) as tmp:  # a README half written is worse than one not updated
        tmp.write_text(pattern.sub(lambda m: m.group(1) + "\n" + body + "\n" + m.group(2), text))


def paired_table(tests: list[dict]) -> str:
    """Paired comparisons of study cells against a reference cell (examples/controller_study.py).

    The exact McNemar test on the wrong-direction outcomes and a paired t interval on the loss.

    Parameters
    ----------
    tests : list of dict
        The comparisons, as the study's ``paired`` records.

    Returns
    -------
    str
        The Markdown table.
    """
    lines = [
        "| scenario | controller | estimator | vs | runs | wrong dir. only this / only ref. | McNemar p | "
        "loss difference (this - ref.) [95% CI] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for t in tests:
        lines.append(
            f"| {t['scenario']} | {t['controller']} | {t['estimator']} | {t['reference']} | {t['runs']} | "
            f"{t['wd_only_a']} / {t['wd_only_b']} | {t['wd_p_value']:.2g} | "
            f"{t['dloss_mean']:.4g} [{t['dloss_ci_low']:.4g}, {t['dloss_ci_high']:.4g}] |"
        )
    return "\n".join(lines)


def scenario_table(scenarios) -> str:
    """The scenario library as a Markdown table.

    Name, horizon, the truth's plant and what differs from the seed, and the one-line description (the
    ``scenarios`` block of docs/scenarios.md; a test re-renders it from the library).

    Parameters
    ----------
    scenarios : iterable of Scenario
        The scenarios, in the table's order (the library's values).

    Returns
    -------
    str
        The table.
    """
    lines = ["| scenario | horizon | plant | description |", "|---|---|---|---|"]
    for sc in scenarios:
        lines.append(f"| `{sc.name}` | {sc.horizon_s:g} s | {sc.truth.plant} | {sc.description} |")
    return "\n".join(lines)
