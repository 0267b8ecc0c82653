"""How the defaults of ``mpf`` and ``flux-observer`` were chosen, on the tuning seed 1000 (the studies use seed 0).

- ``flux-observer``: PI at 1.0015, 10 and 30 rad/s, 40 runs of 2 s per point, over the observer gain
  ``k = gamma Psi_pm^2`` and the PLL bandwidth.
- ``mpf``: PI, 2 s runs, 300 in the easy scenario and 1,000 at ``P_theta = 10`` (where the rare runs whose
  particle cloud collapses early decide the NEES), with the exact angle model and with an added angle variance
  ``theta_jitter``, beside the EKF and the Gaussian sum.
- Sample impoverishment, one run (seed 0, run 1188 at ``P_theta = 10``, the run of the study whose NEES is
  the largest with the exact model): the angle error and the filter's own two-sigma band with the exact model
  (256 and 16,384 particles), with the default ``theta_jitter`` and with the Gaussian sum
  (docs/figures/mpf_impoverishment.png).

Writes docs/results/mpf-flux-tuning.json and the ``flux-tuning`` and ``mpf-tuning`` blocks of docs/estimators.md;
``--parts`` runs only some of the three parts and keeps the others' stored results.

    python examples/mpf_flux_tuning.py [--scale 1.0] [--root .] [--parts flux,mpf,impoverishment]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mpf_flux_checks import at_speed

from pmsm.loop.simulation import run_study, simulate
from pmsm.model.params import DriveConfig
from pmsm.report.tables import replace_block

SEED = 1000
GAINS = (10.0, 30.0, 60.0, 100.0, 300.0, 1000.0)  # k = gamma Psi_pm^2 [1/s]
BANDWIDTHS = (300.0, 1000.0, 2000.0)  # rad/s
JITTERS = {"seed-ptheta-0.01": (0.0, 1e-7, 3e-7, 1e-6), "seed-ptheta-10": (0.0, 3e-7)}
TRAJECTORY_RUN = 1188


def _cols(s: dict) -> dict:
    keys = ("runs", "loss_mean", "loss_median", "wrong_direction", "diverged", "rmse_omega", "rmse_theta", "nees_mean")
    return {k: s[k] for k in keys}


def _nees_p99(per_run: dict) -> float:
    v = per_run["nees_mean"][per_run["diverged"] == 0]
    return float(np.percentile(v, 99)) if v.size else float("nan")


def flux_tuning(runs: int) -> list[dict]:
    psi2 = DriveConfig().motor.Psi_pm ** 2
    rows = []
    for w in (1.0015, 10.0, 30.0):
        for k in GAINS:
            for bw in BANDWIDTHS:
                opts = {"gamma": k / psi2, "pll_bandwidth": bw}
                res = run_study(at_speed(w), estimator="flux-observer", runs=runs, seed=SEED, estimator_options=opts)
                rows.append({"omega_bar": w, "k": k, "pll_bandwidth": bw, **_cols(res.summary)})
                print(rows[-1], flush=True)
    return rows


def mpf_tuning(scale: float) -> list[dict]:
    rows = []
    for sc, runs in (("seed-ptheta-0.01", 300), ("seed-ptheta-10", 1000)):
        cells = [("ekf", {}), ("gsf", {})] + [("mpf", {"theta_jitter": j}) for j in JITTERS[sc]]
        for est, opts in cells:
            n = max(2, int(runs * scale))
            res = run_study(sc, estimator=est, runs=n, seed=SEED, estimator_options=opts)
            rows.append(
                {"scenario": sc, "estimator": est, **opts, **_cols(res.summary), "nees_p99": _nees_p99(res.per_run)}
            )
            print(rows[-1], flush=True)
    return rows


def impoverishment(path: Path, big: int) -> dict:
    """The angle error of one run against each filter's own two-sigma band."""
    from pmsm.report.figures import save_figure

    cells = {
        "mpf, exact, 256 particles": ("mpf", {"theta_jitter": 0.0}),
        f"mpf, exact, {big:,} particles": ("mpf", {"theta_jitter": 0.0, "particles": big}),
        "mpf, default (theta_jitter 3e-7), 256 particles": ("mpf", {}),
        "gsf": ("gsf", {}),
    }
    fig, ax = plt.subplots(figsize=(8, 4.5))
    out = {}
    for (label, (est, opts)), color in zip(cells.items(), ("C0", "C1", "C2", "C3"), strict=True):
        d = simulate("seed-ptheta-10", estimator=est, seed=0, run=TRAJECTORY_RUN, estimator_options=opts).data
        err = (d["theta_hat"] - d["theta"] + np.pi) % (2 * np.pi) - np.pi
        sd = np.sqrt(d["var_theta"])
        ax.plot(d["t"], err, color=color, lw=1.0, label=f"{label}: error")
        ax.fill_between(d["t"], err - 2 * sd, err + 2 * sd, color=color, alpha=0.15, lw=0)
        idx = [1000, 2000, 4000, 8000, 16000]
        out[label] = {
            "t": [float(d["t"][i]) for i in idx],
            "theta_error": [float(err[i]) for i in idx],
            "theta_sd": [float(sd[i]) for i in idx],
        }
    ax.set_ylim(-2.0, 1.0)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("wrapped angle error [rad]")
    ax.set_title(f"P_theta = 10, PI, seed 0, run {TRAJECTORY_RUN}: error, shaded ±2σ of the filter's own belief")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=120)  # atomic: a failed write keeps the old figure
    return out


def _flux_table(rows: list[dict]) -> str:
    lines = [
        "| request [rad/s] | k = γΨ² [1/s] | PLL bandwidth [rad/s] | runs | loss mean | loss median | wrong dir. "
        "| RMSE ω | RMSE θ |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['omega_bar']:g} | {r['k']:g} | {r['pll_bandwidth']:g} | {r['runs']} | {r['loss_mean']:.4g} | "
            f"{r['loss_median']:.4g} | {r['wrong_direction']} | {r['rmse_omega']:.3g} | {r['rmse_theta']:.3g} |"
        )
    return "\n".join(lines)


def _mpf_table(rows: list[dict]) -> str:
    lines = [
        "| scenario | estimator | theta_jitter | runs | loss mean | wrong dir. | RMSE ω | RMSE θ | NEES | NEES p99 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        j = f"{r['theta_jitter']:g}" if "theta_jitter" in r else ""
        lines.append(
            f"| {r['scenario']} | {r['estimator']} | {j} | {r['runs']} | {r['loss_mean']:.4g} | "
            f"{r['wrong_direction']} | {r['rmse_omega']:.4g} | {r['rmse_theta']:.4g} | {r['nees_mean']:.3g} | "
            f"{r['nees_p99']:.3g} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scale", type=float, default=1.0, help="multiply the run counts (for a quick look)")
    ap.add_argument("--root", type=Path, default=Path("."))
    ap.add_argument("--big", type=int, default=16384, help="particles of the reference run")
    ap.add_argument("--parts", default="flux,mpf,impoverishment", help="the parts to run (the others are read back)")
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    stored_path = args.root / "docs/results/mpf-flux-tuning.json"
    stored = json.loads(stored_path.read_text()) if stored_path.exists() else {}
    flux = flux_tuning(max(2, int(40 * args.scale))) if "flux" in parts else stored["flux"]
    mpf = mpf_tuning(args.scale) if "mpf" in parts else stored["mpf"]
    if "impoverishment" in parts:
        traj = impoverishment(args.root / "docs/figures/mpf_impoverishment.png", args.big)
    else:
        traj = {k: v for k, v in stored["impoverishment"].items() if k not in ("run", "seed")}
    out = {"seed": SEED, "flux": flux, "mpf": mpf, "impoverishment": {"run": TRAJECTORY_RUN, "seed": 0, **traj}}
    stored_path.write_text(json.dumps(out, indent=1))
    doc = args.root / "docs/estimators.md"
    replace_block(doc, "flux-tuning", _flux_table(flux))
    replace_block(doc, "mpf-tuning", _mpf_table(mpf))
    print(_flux_table(flux))
    print(_mpf_table(mpf))
    print(json.dumps(traj, indent=1))


if __name__ == "__main__":
    main()
