"""Terminal output: tables that fit the width, a progress line that leaves nothing stale, stdout kept clean."""

from __future__ import annotations

import io
import json

import pytest

from pmsm.cli import main
from pmsm.io.console import Column, Progress, render_table

COLS = [Column("name", 0, "<"), Column("a", 1), Column("bb", 3), Column("ccc", 2)]
ROWS = [["first", "1", "22", "333"], ["second-row", "10", "2", "3"]]


def test_a_table_that_fits_is_whole():
    text = render_table("T", COLS, ROWS, width=80)
    assert text.splitlines() == [
        "T",
        "name         a  bb  ccc",
        "----------  --  --  ---",
        "first        1  22  333",
        "second-row  10   2    3",
    ]


@pytest.mark.parametrize(
    ("width", "shown"),
    [(23, ["name", "a", "bb", "ccc"]), (22, ["name", "a", "ccc"]), (19, ["name", "a", "ccc"]), (18, ["name", "a"]),
     (13, ["name"]), (1, ["name"])],
)  # fmt: skip
def test_columns_are_dropped_by_rank_until_the_table_fits(width, shown):
    lines = render_table("T", COLS, ROWS, width=width).splitlines()
    assert lines[1].split() == shown
    if len(shown) > 1:  # rank 0 is always shown, even when it alone is too wide
        assert all(len(line) <= width for line in lines[1:4])
    if len(shown) < 4:
        assert len(lines) == 6 and lines[-1].startswith("(") and len(lines[-1]) <= max(width, 5)
    else:
        assert len(lines) == 5
    note = render_table("T", COLS, ROWS, width=18).splitlines()[-1]
    assert note == "(more with --w...)"


def test_the_note_names_the_columns_left_out():
    cols = [Column("name", 0, "<"), *(Column(f"column-{k}", 1) for k in range(5))]
    rows = [["x", *("1" * 8 for _ in range(5))]]
    lines = render_table("T", cols, rows, width=50).splitlines()
    assert lines[1].split() == ["name", "column-0", "column-1", "column-2", "column-3"]
    assert lines[-1] == "(more with --wide: column-4)"


def test_wide_shows_every_column():
    assert render_table("T", COLS, ROWS, width=5, wide=True) == render_table("T", COLS, ROWS, width=None)


def test_compare_table_fits_80_columns(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    with pytest.raises(SystemExit):
        main(["compare", "--scenario", "seed-ptheta-0.01", "--runs", "4", "--horizon", "0.01", "--estimator", "ekf"])
        raise SystemExit(0)
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("seed-ptheta-0.01: 4 runs x 0.01 s")
    assert max(len(line) for line in out) <= 80, out
    assert out[1].split()[:3] == ["controller", "estimator", "loss"] and "wrong dir." in out[1]
    assert out[-1].startswith("(more with --wide: ") and "diverged" in out[-1]
    monkeypatch.setenv("COLUMNS", "80")
    with pytest.raises(SystemExit):
        main(["compare", "--scenario", "seed-ptheta-0.01", "--runs", "4", "--horizon", "0.01", "--estimator", "ekf",
              "--wide"])  # fmt: skip
        raise SystemExit(0)
    wide = capsys.readouterr().out.splitlines()
    assert all(h in wide[1] for h in ("p95", "diverged", "RMSE ω", "RMSE θ", "NEES", "steps/s"))


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_on_a_terminal_is_erased_and_ends_at_the_total():
    term = _Terminal()
    with Progress(term) as p:
        p.start("cell", 3000)
        for done in (512, 1024, 2560, 3000):
            p.update(done)
        drawn = term.getvalue()
    assert "3000/3000" in drawn  # the last update is always drawn: no stale 2560/3000
    assert term.getvalue().endswith("\r\x1b[K")  # erased: what follows starts on a clean line
    p.clear()
    assert term.getvalue().count("\r\x1b[K") == 1  # clearing twice writes nothing more


def test_progress_in_a_log_is_a_line_per_interval(monkeypatch):
    log = io.StringIO()
    p = Progress(log)
    clock = iter([0.0, 1.0, 11.0, 12.0, 25.0])
    monkeypatch.setattr("pmsm.io.console.time.monotonic", lambda: next(clock))
    p.start("cell", 100)  # t = 0
    p.update(10)  # t = 1: too soon
    p.update(20)  # t = 11: a line
    p.update(30)  # t = 12: too soon
    p.update(40)  # t = 25: a line, with the time left at the rate since the first update
    assert log.getvalue().splitlines() == [
        "cell: 20/100 (20%), 0:11 elapsed, about 1:20 left",
        "cell: 40/100 (40%), 0:25 elapsed, about 0:48 left",
    ]


def test_progress_goes_to_stderr_and_stdout_stays_json(capsys, monkeypatch):
    """With stderr a terminal and stdout a pipe, the bar is drawn on stderr and --json stays parseable."""
    import sys

    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    with pytest.raises(SystemExit):
        main(["compare", "--scenario", "seed-ptheta-0.01", "--runs", "40", "--horizon", "0.01", "--estimator", "ekf",
              "--json"])  # fmt: skip
        raise SystemExit(0)
    records = json.loads(capsys.readouterr().out)
    assert [r["runs"] for r in records] == [40]
    assert "study compare [" in term.getvalue() and "] 40/40 (100%) " in term.getvalue()
    assert term.getvalue().endswith("\n") and "\n" not in term.getvalue()[:-1]  # one line, finished at 100%


def test_compare_wide_shows_every_per_cell_figure_of_the_json(capsys, monkeypatch):
    """README says --wide shows every column; lost lock and the speed loss were in --json only. Every per-cell
    figure of a record is in the wide table (the ones common to the scenario in its title), speeds with rpm."""
    from pmsm.loop.columns import fmt as _fmt
    from pmsm.model.params import DriveConfig, rpm

    argv = ["compare", "--scenario", "seed-ptheta-0.01", "--runs", "4", "--horizon", "0.01", "--estimator", "ekf"]
    with pytest.raises(SystemExit):
        main([*argv, "--json"])
        raise SystemExit(0)
    (rec,) = json.loads(capsys.readouterr().out)
    monkeypatch.setenv("COLUMNS", "80")
    with pytest.raises(SystemExit):
        main([*argv, "--wide"])
        raise SystemExit(0)
    title, head, _, row = capsys.readouterr().out.splitlines()
    for key in ("runs", "horizon_s", "seed", "q"):
        assert f"{rec[key]:g}" in title, key
    shown = {  # JSON key -> what the wide table shows for it
        "loss_mean": f"{_fmt(rec['loss_mean'])} ± {_fmt(rec['loss_sem'], 2)}",
        "loss_median": _fmt(rec["loss_median"]),
        "loss_p95": _fmt(rec["loss_p95"]),
        "speed_loss_mean": f"{_fmt(rec['speed_loss_mean'])} ± {_fmt(rec['speed_loss_sem'], 2)}",
        "input_energy_mean": _fmt(rec["input_energy_mean"]),
        "wrong_direction_rate": f"{100 * rec['wrong_direction_rate']:.2f}% [",
        "lost_lock_rate": f"{100 * rec['lost_lock_rate']:.2f}% [{100 * rec['lost_lock_ci95'][0]:.2f}, ",
        "lost_lock_s_mean": _fmt(rec["lost_lock_s_mean"], 3),
        "rmse_omega": f"{_fmt(rec['rmse_omega'], 3)} ({_fmt(float(rpm(rec['rmse_omega'], DriveConfig().motor.p)), 3)})",
        "rmse_theta": _fmt(rec["rmse_theta"], 3),
        "nees_mean": _fmt(rec["nees_mean"], 3),
        "nis_mean": _fmt(rec["nis_mean"], 3),
    }
    for key, text in shown.items():
        assert text in row, (key, text, row)
    for header in ("lost lock", "lock rate [95% CI]", "lost-lock s", "speed loss ± s.e.", "input energy", "NIS",
                   "RMSE ω rad/s (rpm)", "wall s", "steps/s", "diverged", "wrong dir."):  # fmt: skip
        assert header in head, header
    counted = {"loss_sem", "speed_loss_sem", "wrong_direction", "wrong_direction_ci95", "lost_lock", "lost_lock_ci95",
               "diverged", "controller", "estimator", "scenario", "option", "plant",
               "wall_s", "steps_per_s"}  # fmt: skip  # timings: another run's, shown under their headers
    assert set(rec) <= set(shown) | counted | {"runs", "horizon_s", "seed", "q"}, set(rec) - set(shown) - counted
