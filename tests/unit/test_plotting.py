"""Figures: written atomically, in the format of their extension; the trajectory figure's panels."""

from __future__ import annotations

import errno
from pathlib import Path

import numpy as np
import pytest

from pmsm.loop.engine import TRAJECTORY
from pmsm.loop.simulation import Trajectory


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

    from pmsm.io.files import WriteError
    from pmsm.report.figures import plot_trajectory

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
    from pmsm.report.figures import plot_trajectory

    p = tmp_path / f"fig{ext}"
    plot_trajectory(_trajectory(), p)
    assert p.read_bytes().startswith(magic)
    assert [q.name for q in tmp_path.iterdir()] == [p.name]


def _drawn(monkeypatch, draw) -> list:
    """The figure's axes' y labels (the secondary rpm axes among them), as drawn."""
    import pmsm.report.figures as plotting

    got = []

    def keep(fig, path, **kwargs):
        axes = fig.get_axes()
        got.append([a.get_ylabel() for a in axes] + [c.get_ylabel() for a in axes for c in a.child_axes])
        plotting.plt.close(fig)

    monkeypatch.setattr(plotting, "save_figure", keep)
    draw()
    return got[0]


def test_the_trajectory_figure_has_dq_currents_the_load_of_a_load_aware_filter_and_rpm(monkeypatch, tmp_path):
    from pmsm.report.figures import _dq, plot_trajectory

    tr = _trajectory()
    tr.data["T_L_hat"][:] = np.nan  # an estimator that estimates no load
    labels = _drawn(monkeypatch, lambda: plot_trajectory(tr, tmp_path / "a.png"))
    assert labels == ["omega [rad/s, electrical]", "theta_hat - theta [rad]", "i_d [A]", "i_q [A]", "u [V]"]
    tr = _trajectory()  # ekf-load, gsf-load: T_L_hat in the AUX columns
    labels = _drawn(monkeypatch, lambda: plot_trajectory(tr, tmp_path / "b.png", pole_pairs=4.0))
    assert labels[:6] == ["omega [rad/s, electrical]", "theta_hat - theta [rad]", "i_d [A]", "i_q [A]", "T_L [N m]",
                          "u [V]"]  # fmt: skip
    assert labels[6:] == ["shaft [rpm]"]
    d, q = _dq(np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([0.0, np.pi / 2]))
    np.testing.assert_allclose([d, q], [[1.0, 1.0], [0.0, 0.0]], atol=1e-15)  # the rotor frame follows theta


def test_rpm_is_the_shaft_speed_of_the_electrical_speed():
    from pmsm.model.params import rpm

    assert rpm(2 * np.pi * 4, 4.0) == pytest.approx(60.0)  # one electrical turn per second per pole pair
