"""Figures: written atomically, in the format of their extension; the trajectory figure's panels."""

from __future__ import annotations

import errno
from pathlib import Path

import numpy as np
import pytest

from pmsm.engine import TRAJECTORY
from pmsm.simulation import Trajectory


def _trajectory(n: int = 60) -> Trajectory:
    rng = np.random.default_rng(0)
    data = {c: rng.standard_normal(n) for c in TRAJECTORY}
    data["t"] = np.arange(n) * 125e-6
    for c in ("var_i_alpha", "var_i_beta", "var_omega", "var_theta"):
        data[c] = np.abs(data[c])
    return Trajectory(data=data, metrics={})


def test_a_figure_that_fails_part_way_leaves_the_old_one_in_place(tmp_path: Path, monkeypatch) -> None:
    """A full disk while ``simulate --plot`` overwrites a figure left a truncated 4 KB PNG in place of the good
    one: the figure is written beside it and renamed only when complete."""
    import matplotlib.figure

    from pmsm.io import WriteError
    from pmsm.plotting import plot_trajectory

    p = tmp_path / "fig.png"
    plot_trajectory(_trajectory(), p)
    before = p.read_bytes()
    assert before.startswith(b"\x89PNG")

    def half(self, where, **kwargs):
        Path(where).write_bytes(before[:4096])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", half)
    with pytest.raises(WriteError, match=rf"cannot write {p} \(No space left on device\); free space"):
        plot_trajectory(_trajectory(), p)
    assert p.read_bytes() == before
    assert [q.name for q in tmp_path.iterdir()] == ["fig.png"]


@pytest.mark.parametrize(("ext", "magic"), [(".png", b"\x89PNG"), (".pdf", b"%PDF"), (".svg", b"<?xml")])
def test_the_format_follows_the_final_name_not_the_temporary(tmp_path: Path, ext: str, magic: bytes) -> None:
    from pmsm.plotting import plot_trajectory

    p = tmp_path / f"fig{ext}"
    plot_trajectory(_trajectory(), p)
    assert p.read_bytes().startswith(magic)
    assert [q.name for q in tmp_path.iterdir()] == [p.name]
