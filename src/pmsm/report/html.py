"""``pmsm report``: one self-contained HTML file from a study's results store.

Everything is in the file: inline CSS, figures as base64 PNG ``data:`` URIs, no script, no external link,
so it can be mailed or archived as it is. Sections: what the study is and what produced it; the aggregate
table (loss mean with its 95% interval, median, p95, wrong-direction and lost-lock counts with Wilson
intervals, divergences, RMSE, NEES); the paired tests; loss survival curves per scenario; the event rates
with their intervals; each cell's worst run replayed (speed and angle error with the belief's 2-sigma
bands); the analyses' tables.
"""

from __future__ import annotations

import base64
import hashlib
import html
import io
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from pmsm.loop.columns import columns_for, render_cells
from pmsm.loop.metrics import wilson_interval

__all__ = ["render_report", "write_report"]

_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1400px; color: #222; padding: 0 1em; }
h1 { font-size: 1.6em; } h2 { font-size: 1.25em; margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; font-size: 0.82em; margin: 0.5em 0 1em; display: block; overflow-x: auto; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.5em; text-align: right; white-space: nowrap; }
th { background: #f0f0f0; } td.l, th.l { text-align: left; }
.meta td { text-align: left; } .note { color: #555; font-size: 0.9em; }
figure { margin: 1em 0; } figcaption { font-size: 0.85em; color: #444; }
img { max-width: 100%; height: auto; }
"""


def _g(x, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "nan"
    return f"{x:.{digits}g}" if isinstance(x, float) else str(x)


def _table(head: list[str] | None, rows: list[list[str]], left: int = 0) -> str:
    def cell(tag: str, k: int, v: str) -> str:
        return f"<{tag}{' class=l' if k < left else ''}>{html.escape(str(v))}</{tag}>"

    out = ["<table>" + ("<tr>" + "".join(cell("th", k, h) for k, h in enumerate(head)) + "</tr>" if head else "")]
    for r in rows:
        out.append("<tr>" + "".join(cell("td", k, v) for k, v in enumerate(r)) + "</tr>")
    return "\n".join(out) + "</table>"


def _png(draw) -> str:
    buf = io.BytesIO()
    draw(buf)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _figure(b64: str, alt: str, caption: str) -> str:
    return (
        f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{b64}">'
        f"<figcaption>{html.escape(caption)}</figcaption></figure>"
    )


def _label(rec: dict) -> str:
    opt = "" if rec.get("option", "default") == "default" else f" [{rec['option']}]"
    return f"{rec['controller']}/{rec['estimator']}{opt}"


def _rate(rows: dict, name: str) -> tuple[int, int] | None:
    if name not in rows:
        return None
    ok = rows["diverged"] == 0
    return int(np.sum(rows[name][ok] != 0)), int(ok.sum())


def _scenario_that_ran(src: dict, name: str, root: Path):
    """The scenario a study ran, as its manifest's ``study.scenarios[name]`` (``src``) records it.

    A scenario file's text is kept in the store (checked against its ``sha256``, which the study's hash counts),
    so a moved or copied store replays what ran wherever the file now lies, and an edit of the file since does
    not change the replay. A store written before the text was kept has only the file's absolute path: the file
    there must still have the content that ran (its ``sha256``), or the replay is refused, with the mend."""
    from pmsm.truth.scenarios import get_scenario, parse_scenario

    path, text = src.get("path"), src.get("text")
    if path is None:  # a library scenario, by name (its replayed loss is checked against the stored one)
        return get_scenario(src["given"])
    mend = (
        "restore it, or resume the study with `pmsm study run` (which keeps a copy in the store), or pass --no-replay"
    )
    if text is not None:
        if hashlib.sha256(text.encode("utf-8")).hexdigest() != src["sha256"]:
            raise ValueError(
                f"cannot replay the worst runs: {root}/manifest.json: its copy of scenario file {src['given']} does "
                "not match the sha256 the study ran with (was it edited?); rerun the study or pass --no-replay"
            )
        return parse_scenario(text, f"{root}/manifest.json's copy of scenario file {src['given']}")
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise ValueError(
            f"cannot replay the worst runs: scenario file {path} (that the study ran, for {name!r}) is unreadable "
            f"({e.strerror}), and this store keeps no copy of it; {mend}"
        ) from None
    if hashlib.sha256(data).hexdigest() != src["sha256"]:
        raise ValueError(
            f"cannot replay the worst runs: scenario file {path} changed since the study ran, and this store keeps "
            f"no copy of it; {mend}"
        )
    return get_scenario(path)


def _replay(store, cell: dict, rows: dict):
    """Simulate the cell's worst non-diverged run (largest loss) again, with its trajectory."""
    from pmsm.loop.simulation import simulate
    from pmsm.model.params import DriveConfig

    ok = np.flatnonzero(rows["diverged"] == 0)
    if ok.size == 0:
        return None, None
    k = ok[np.argmax(rows["loss"][ok])]
    run = int(rows["run"][k])
    st = store.study
    sc = _scenario_that_ran(st["scenarios"][cell["scenario"]], cell["scenario"], store.root)
    extra = {} if cell["plant"] is None else {"plant": cell["plant"]}
    tr = simulate(
        sc,
        estimator=cell["estimator"],
        controller=cell["controller"],
        horizon_s=st["horizon_s"],
        seed=st["seed"],
        run=run,
        q=st["q"],
        config=DriveConfig.model_validate(st["config"]),
        controller_options=cell["controller_options"],
        estimator_options=cell["estimator_options"],
        **extra,
    )
    if tr.metrics["loss"] != rows["loss"][k]:  # a run is fixed by its seed: anything else changed the numbers
        raise ValueError(
            f"the replay of {cell['id']} run {run} gives loss {tr.metrics['loss']:.10g}, the store "
            f"{rows['loss'][k]:.10g}: the scenario, the library or pmsm changed since the study ran; pass --no-replay "
            "or rerun the study"
        )
    return run, tr


def render_report(folder: str | Path, *, replay: bool = True) -> str:
    """The HTML text of the report on the store at ``folder``.

    Parameters
    ----------
    folder : str or Path
        The study's store.
    replay : bool
        Replay each cell's worst run for its figure (checked against the stored loss); False leaves the section
        out, for a store whose scenario files are gone.

    Returns
    -------
    str
        One self-contained HTML page.
    """
    from pmsm.report.figures import plot_loss_distributions, plot_rates, plot_replay
    from pmsm.studies.analyses import ANALYSES
    from pmsm.studies.results import cell_record, paired_records
    from pmsm.studies.store import Store

    store = Store.open(folder)
    m = store.manifest
    st = store.study
    cells, rows, records = [], {}, []
    for c in store.cells():
        got = store.read_cell(c["id"])
        if got is not None:
            cells.append(c)
            rows[c["id"]] = got[0]
            records.append(cell_record(c, got[0], got[1], st))
    tests = paired_records(st, rows)
    parts = [f"<h1>Study {html.escape(st['name'])}</h1>"]
    inv = m["invocations"][-1] if m["invocations"] else {}
    v = inv.get("versions", {})
    meta = [
        ["study file", m["study_file"]["path"] or "(pmsm compare)"],
        ["study sha256", m["study_sha256"]],
        ["cells complete", f"{len(cells)} of {len(store.cells())}"],
        ["seed, q", f"{st['seed']}, {st['q']:g}"],
        ["horizon", "scenario's own" if st["horizon_s"] is None else f"{st['horizon_s']:g} s"],
        ["created / completed", f"{m['created']} / {m['completed'] or 'not yet'}"],
        [
            "produced by",
            f"pmsm {v.get('pmsm')} (git {inv.get('git_commit') or 'unknown'}), python {v.get('python')}, "
            f"numba {v.get('numba')}, scheduler {inv.get('scheduler')}, host {inv.get('host')}",
        ],
    ]
    parts.append(_table(None, meta, left=2).replace("<table>", "<table class=meta>", 1))
    if not records:
        parts.append("<p>No cell is complete yet.</p>")
        return _page(st["name"], parts)
    has_lock = all("lost_lock" in r for r in rows.values())
    cols = columns_for("html", records)
    head = ["scenario", "controller/estimator", "plant", *(c.header for c in cols)]
    ctx = {"pole_pairs": float(st["config"]["motor"]["p"])}
    body = [[r["scenario"], _label(r), r["plant"], *render_cells(cols, r, ctx)] for r in records]
    parts.append("<h2>Aggregates</h2>")
    parts.append(
        "<p class=note>Loss L = J_ω + q J_u per run, over the runs that did not diverge; the interval is the "
        "mean's normal 95% interval. Wrong direction: the mean true speed over the last quarter of the horizon "
        "has the opposite sign to the request. Rates with 95% Wilson intervals.</p>"
    )
    parts.append(_table(head, body, left=3))
    if tests:
        parts.append("<h2>Paired tests (same runs)</h2>")
        parts.append(
            "<p class=note>Exact McNemar test on the wrong-direction outcomes; paired t interval on the loss "
            "difference (this − reference), over runs neither cell diverged.</p>"
        )
        parts.append(
            _table(
                [
                    "scenario",
                    "cell",
                    "vs",
                    "runs",
                    "wrong dir. only this / only ref.",
                    "McNemar p",
                    "loss difference",
                    "95% interval",
                ],
                [
                    [
                        t["scenario"],
                        _label(t),
                        t["reference"],
                        str(t["runs"]),
                        f"{t['wd_only_a']} / {t['wd_only_b']}",
                        f"{t['wd_p_value']:.2g}",
                        _g(t["dloss_mean"]),
                        f"[{_g(t['dloss_ci_low'])}, {_g(t['dloss_ci_high'])}]",
                    ]
                    for t in tests
                ],
                left=3,
            )
        )
    curves = [
        SimpleNamespace(
            scenario=r["scenario"],
            controller=r["controller"] + ("" if r["option"] == "default" else f" [{r['option']}]"),
            estimator=r["estimator"],
            per_run=rows[c["id"]],
        )
        for c, r in zip(cells, records, strict=True)
    ]
    parts.append("<h2>Loss survival curves</h2>")
    parts.append(
        _figure(
            _png(lambda buf: plot_loss_distributions(curves, buf)),
            "loss survival curves per scenario",
            "Per scenario, the fraction of runs whose loss exceeds x (log-log): the heavy right tail is the rare "
            "wrong-direction runs.",
        )
    )
    labels = [f"{r['scenario']} {_label(r)}" for r in records]
    names, rates = ["wrong direction"], [[(r["wrong_direction_rate"], *r["wrong_direction_ci95"]) for r in records]]
    if has_lock:
        names.append("lost lock")
        lock = []
        for c in cells:
            k, n = _rate(rows[c["id"]], "lost_lock")
            lock.append((k / max(n, 1), *wilson_interval(k, n)))
        rates.append(lock)
    parts.append("<h2>Event rates</h2>")
    parts.append(
        _figure(
            _png(lambda buf: plot_rates(labels, rates, names, buf)),
            "wrong-direction and lost-lock rates",
            "Rates per cell with 95% Wilson intervals"
            + ("" if has_lock else " (this study records no lost-lock column)"),
        )
    )
    if replay:
        parts.append("<h2>Worst run of each cell, replayed</h2>")
        p = float(st["config"]["motor"]["p"])  # the drive's pole pairs: the shaft's rpm beside rad/s
        for c, r in zip(cells, records, strict=True):
            run, tr = _replay(store, c, rows[c["id"]])
            if tr is None:
                parts.append(f"<p>{html.escape(c['id'])}: every run diverged.</p>")
                continue
            title = f"{r['scenario']} {_label(r)}, run {run}, loss {tr.metrics['loss']:.4g}"
            parts.append(
                _figure(
                    _png(lambda buf, tr=tr, title=title: plot_replay(tr, buf, title=title, pole_pairs=p)),
                    title,
                    f"{title}: speed and wrapped angle error with the belief's ±2σ bands.",
                )
            )
    for k, entry in enumerate(st.get("analyses", [])):
        res = store.read_analysis(k, entry["kind"])
        a = ANALYSES.get(entry["kind"])
        if res is None or a is None:
            continue
        parts.append(f"<h2>Analysis: {html.escape(a.name)}</h2><p class=note>{html.escape(a.description)}</p>")
        parts.append(
            _table(
                [t for _, t in a.columns],
                [[_g(row.get(key), 3) for key, _ in a.columns] for row in res["rows"]],
                left=2,
            )
        )
    return _page(st["name"], parts)


def _page(name: str, parts: list[str]) -> str:
    return (
        "<!DOCTYPE html>\n<html lang=en><head><meta charset=utf-8>"
        f"<title>pmsm study {html.escape(name)}</title><style>{_CSS}</style></head><body>\n"
        + "\n".join(parts)
        + "\n</body></html>\n"
    )


def write_report(folder: str | Path, out: str | Path, *, replay: bool = True) -> Path:
    """Render the report on the store at ``folder`` into the HTML file ``out`` (written atomically).

    Parameters
    ----------
    folder : str or Path
        The study's store.
    out : str or Path
        The HTML file.
    replay : bool
        As for :func:`render_report`.

    Returns
    -------
    Path
        ``out``.
    """
    from pmsm.io.files import atomic_path

    text = render_report(folder, replay=replay)
    p = Path(out)
    with atomic_path(p) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return p
