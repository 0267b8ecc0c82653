"""Figures: one trajectory (speed, wrapped angle error with its 2-sigma band, i_d and i_q, load, inputs) and loss
distributions; all written atomically (:func:`save_figure`)."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import IO

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from pmsm.loop.simulation import StudyResult, Trajectory

__all__ = ["plot_belief_comparison", "plot_loss_distributions", "plot_trajectory", "save_figure"]


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * a))


def _angle_error(ax, d: dict, color: str, label: str, alpha: float) -> None:
    """Wrapped ``theta_hat - theta`` with the belief's +-2 sigma band (clipped at pi)."""
    sig = np.minimum(2.0 * np.sqrt(np.clip(d["var_theta"], 0.0, None)), math.pi)
    ax.fill_between(d["t"], -sig, sig, color=color, alpha=alpha)
    ax.plot(d["t"], _wrap(d["theta_hat"] - d["theta"]), color=color, lw=1.0, label=label)
    ax.set_ylim(-math.pi, math.pi)
    ax.set_ylabel("theta_hat - theta [rad]")


def save_figure(fig, path: str | os.PathLike[str] | IO[bytes], *, dpi: int = 110) -> None:
    """Save ``fig`` to ``path`` atomically (:func:`pmsm.io.files.atomic_path`) and close it.

    ``savefig`` writes the final name in place: an error part-way (a full disk) or a kill leaves a truncated
    image where a good one was. Here the image is written to a temporary beside it, in the format of the
    final name's extension, and renamed over it only when complete. A file object (an in-memory buffer) is
    written directly, as PNG.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : str, path-like or binary file object
        Where to write it.
    dpi : int
        Resolution [dots per inch].
    """
    from pmsm.io.files import atomic_path

    try:
        if isinstance(path, str | os.PathLike):
            p = Path(path)
            with atomic_path(p) as tmp:
                fig.savefig(tmp, dpi=dpi, format=p.suffix.lstrip(".").lower() or None)
        else:
            fig.savefig(path, dpi=dpi, format="png")
    finally:
        plt.close(fig)


def _finish(fig, path: str | Path, title: str) -> None:
    if title:
        fig.suptitle(title, fontsize=10)
    save_figure(fig, path)


def _rpm_axis(ax, pole_pairs: float | None) -> None:
    """The shaft's speed in rpm on the right of a panel of electrical rad/s (a person reads rpm)."""
    if pole_pairs is None:
        return
    from pmsm.model.params import rpm

    sec = ax.secondary_yaxis("right", functions=(lambda w: rpm(w, pole_pairs), lambda n: n * pole_pairs * np.pi / 30))
    sec.set_ylabel("shaft [rpm]")


def _dq(alpha: np.ndarray, beta: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """alpha-beta -> d-q at the angle ``theta``, over arrays (:func:`pmsm.model.transforms.park`: the scalar one)."""
    c, s = np.cos(theta), np.sin(theta)
    return c * alpha + s * beta, -s * alpha + c * beta


def plot_trajectory(tr: Trajectory, path: str | Path, title: str = "", *, pole_pairs: float | None = None) -> None:
    """One run's figure: speed, angle error, currents, load and inputs.

    Speed (true, estimated, requested; rpm beside rad/s given ``pole_pairs``), the wrapped theta error with
    +-2 sigma, i_d and i_q (the true currents in the true rotor frame, the estimated ones in the estimated frame
    the controller acts in), the load against the estimate of a load-aware filter (``T_L_hat`` finite), and the
    inputs.

    Parameters
    ----------
    tr : Trajectory
        The run.
    path : str or Path
        The image file (:func:`save_figure`).
    title : str
        The figure's title.
    pole_pairs : float, optional
        The motor's pole pairs [-], to show the shaft's speed in rpm.
    """
    d = tr.data
    t = d["t"]
    load = "T_L_hat" in d and bool(np.isfinite(d["T_L_hat"]).any())
    n = 6 if load else 5
    fig, ax = plt.subplots(n, 1, figsize=(8, 2.1 * n + 0.6), sharex=True, constrained_layout=True)
    ax[0].plot(t, d["omega"], label="true omega", lw=1.2)
    ax[0].plot(t, d["omega_hat"], label="estimated omega", lw=1.0, alpha=0.8)
    ax[0].plot(t, d["omega_bar"], color="k", ls="--", lw=0.8, label="requested")
    ax[0].set_ylabel("omega [rad/s, electrical]")
    _rpm_axis(ax[0], pole_pairs)
    ax[0].legend(loc="best", fontsize=8)
    _angle_error(ax[1], d, "C1", "theta error (wrapped), +-2 sigma band", alpha=0.25)
    ax[1].legend(loc="best", fontsize=8)
    true_dq = _dq(d["i_alpha"], d["i_beta"], d["theta"])
    est_dq = _dq(d["i_alpha_hat"], d["i_beta_hat"], d["theta_hat"])
    for k, name in enumerate(("i_d", "i_q")):
        a = ax[2 + k]
        a.plot(t, true_dq[k], lw=1.0, label=f"{name}, true currents in the true rotor frame")
        a.plot(t, est_dq[k], lw=0.9, alpha=0.8, label=f"{name}, estimated currents in the estimated frame")
        a.set_ylabel(f"{name} [A]")
        a.legend(loc="best", fontsize=7)
    if load:
        a = ax[4]
        sig = 2.0 * np.sqrt(np.clip(d["var_T_L"], 0.0, None)) if "var_T_L" in d else np.zeros_like(t)
        a.fill_between(t, d["T_L_hat"] - sig, d["T_L_hat"] + sig, color="C1", alpha=0.25, label="+-2 sigma")
        a.plot(t, d["T_L"], color="C0", lw=1.2, label="true load T_L")
        a.plot(t, d["T_L_hat"], color="C1", lw=1.0, label="estimated load T_L_hat")
        a.set_ylabel("T_L [N m]")
        a.legend(loc="best", fontsize=7)
    ax[-1].plot(t, d["u_alpha"], lw=0.8, label="u_alpha")
    ax[-1].plot(t, d["u_beta"], lw=0.8, label="u_beta")
    ax[-1].set_ylabel("u [V]")
    ax[-1].set_xlabel("t [s]")
    ax[-1].legend(loc="best", fontsize=8)
    _finish(fig, path, title)


def plot_loss_distributions(results: Sequence[StudyResult], path: str | Path) -> None:
    """Per scenario, the empirical complementary CDF of the loss for each controller/estimator.

    A log-log survival plot shows the rare wrong-direction runs as the heavy right tail that
    dominates the mean, which a box plot would hide.

    Parameters
    ----------
    results : sequence of StudyResult
        The study cells, with their per-run losses.
    path : str or Path
        The image file.
    """
    scenarios = list(dict.fromkeys(r.scenario for r in results))
    fig, axes = plt.subplots(
        1, len(scenarios), figsize=(4.2 * len(scenarios), 3.6), squeeze=False, constrained_layout=True
    )
    # a colour per controller, a line style per estimator
    colour = {c: f"C{k}" for k, c in enumerate(dict.fromkeys(r.controller for r in results))}
    style = dict(zip(dict.fromkeys(r.estimator for r in results), ("-", "--", ":", "-."), strict=False))
    for ax, sc in zip(axes[0], scenarios, strict=True):
        for r in (r for r in results if r.scenario == sc):
            ok = r.per_run["diverged"] == 0
            loss = np.sort(r.per_run["loss"][ok])
            surv = 1.0 - np.arange(loss.size) / loss.size
            ax.loglog(
                loss, surv, lw=1.2, color=colour[r.controller], ls=style.get(r.estimator, "-"),
                label=f"{r.controller}/{r.estimator}",
            )  # fmt: skip
        ax.set_title(sc, fontsize=9)
        ax.set_xlabel("loss per run")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("fraction of runs with loss >= x")
    axes[0][-1].legend(fontsize=7)
    save_figure(fig, path)


def plot_belief_comparison(
    trajs: Sequence[Trajectory], labels: Sequence[str], path: str | Path, title: str = ""
) -> None:
    """The same run under several estimators/controllers.

    True and estimated speed, and the wrapped angle error with each belief's +-2 sigma band (how a filter
    that locks onto the mirror differs from one that keeps both hypotheses).

    Parameters
    ----------
    trajs : sequence of Trajectory
        The runs, on common random numbers.
    labels : sequence of str
        One legend entry per run.
    path : str or Path
        The image file.
    title : str
        The figure's title.
    """
    fig, ax = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True, constrained_layout=True)
    for k, (tr, label) in enumerate(zip(trajs, labels, strict=True)):
        d = tr.data
        t = d["t"]
        c = f"C{k}"
        ax[0].plot(t, d["omega"], color=c, lw=1.4, label=f"{label}: true omega")
        ax[0].plot(t, d["omega_hat"], color=c, lw=0.9, ls=":", label=f"{label}: estimate")
        _angle_error(ax[1], d, c, f"{label}: theta error, +-2 sigma band", alpha=0.15)
    ax[0].plot(trajs[0].data["t"], trajs[0].omega_bar, color="k", ls="--", lw=0.8, label="requested")
    ax[0].set_ylabel("omega [rad/s]")
    ax[0].legend(loc="best", fontsize=7)
    ax[1].set_xlabel("t [s]")
    ax[1].legend(loc="best", fontsize=7)
    _finish(fig, path, title)


def plot_replay(tr: Trajectory, path, title: str = "", *, pole_pairs: float | None = None) -> None:
    """A replayed run: true and estimated speed with the belief's +-2 sigma band (rpm beside rad/s given
    ``pole_pairs``), and the wrapped angle error with its +-2 sigma band (how far the filter's own uncertainty
    covers its error)."""
    d = tr.data
    t = d["t"]
    fig, ax = plt.subplots(2, 1, figsize=(7.5, 4.8), sharex=True, constrained_layout=True)
    sig = 2.0 * np.sqrt(np.clip(d["var_omega"], 0.0, None))
    ax[0].fill_between(t, d["omega_hat"] - sig, d["omega_hat"] + sig, color="C1", alpha=0.25, label="+-2 sigma")
    ax[0].plot(t, d["omega"], color="C0", lw=1.2, label="true omega")
    ax[0].plot(t, d["omega_hat"], color="C1", lw=1.0, label="estimated omega")
    ax[0].plot(tr.data["t"], tr.omega_bar, color="k", ls="--", lw=0.8, label="requested")
    ax[0].set_ylabel("omega [rad/s, electrical]")
    _rpm_axis(ax[0], pole_pairs)
    ax[0].legend(loc="best", fontsize=7)
    _angle_error(ax[1], d, "C1", "theta error (wrapped), +-2 sigma band", alpha=0.25)
    ax[1].legend(loc="best", fontsize=7)
    ax[1].set_xlabel("t [s]")
    _finish(fig, path, title)


def plot_rates(
    labels: Sequence[str],
    rates: Sequence[Sequence[tuple[float, float, float]]],
    names: Sequence[str],
    path,
    title: str = "",
) -> None:
    """Event rates per cell with their 95% intervals: ``rates[k][i] = (rate, lo, hi)`` of event ``names[k]``
    in cell ``labels[i]`` (e.g. wrong direction and lost lock), in percent on a horizontal chart."""
    n = len(labels)
    fig, ax = plt.subplots(figsize=(7.5, 0.8 + 0.28 * n * max(1, len(names))), constrained_layout=True)
    y = np.arange(n)
    width = 0.8 / max(1, len(names))
    for k, (name, rs) in enumerate(zip(names, rates, strict=True)):
        r = np.array(rs, dtype=float).reshape(-1, 3) * 100.0
        yk = y + (k - (len(names) - 1) / 2) * width
        ax.barh(yk, r[:, 0], height=width, color=f"C{k}", alpha=0.6, label=name)
        ax.errorbar(r[:, 0], yk, xerr=[r[:, 0] - r[:, 1], r[:, 2] - r[:, 0]], fmt="none", ecolor="k", lw=0.8)
    ax.set_yticks(y, labels, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("rate [%] with 95% Wilson interval")
    ax.grid(True, axis="x", alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    _finish(fig, path, title)
