"""The posterior Cramér-Rao bound on the seed's three scenarios with PI, against the EKF and the Gaussian sum.

For each scenario and estimator (in the loop with PI): the bound along that loop's true trajectories
(:func:`pmsm.studies.bound.posterior_crb`, 2,000 runs of 2 s, seed 0) and the estimator's RMSE on the same runs, the
efficiency RMSE / sqrt(bound), and the per-trajectory Kalman diagnostic. Also, on the easy scenario's
moments: the information form against the covariance form as Q(4,4) shrinks towards the seed's 1e-10, and
the bound without the Jacobians' spread V. Writes docs/results/bound.json, docs/results/bound_curves.parquet
(every 40th sample), docs/figures/bound_rmse.png and the tables of docs/bound.md.

    python examples/bound_study.py [--runs 2000] [--root .]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from pmsm.io.files import write_table
from pmsm.model.params import DriveConfig, coeffs
from pmsm.report.tables import replace_block
from pmsm.studies.bound import VARYING, crb_recursion, information_weight, posterior_crb, spread_information
from pmsm.truth.scenarios import scenario_names

C = np.hstack([np.eye(2), np.zeros((2, 2))])
EVERY = 40  # samples between stored curve points (5 ms)


def information_form(A_bar: np.ndarray, V: np.ndarray, Q: np.ndarray, R: np.ndarray, B0: np.ndarray) -> np.ndarray:
    """Tichavsky et al.'s recursion as printed, J_{t+1} = D22 - D21 (J_t + D11)^-1 D12, in float64 numpy."""
    Qi = np.linalg.inv(Q)
    D22 = Qi + C.T @ np.linalg.inv(R) @ C
    J = np.linalg.inv(B0)
    out = [B0]
    for At, Vt in zip(A_bar, V, strict=True):
        D12 = -At.T @ Qi
        J = D22 - D12.T @ np.linalg.solve(J + At.T @ Qi @ At + Vt, D12)
        out.append(np.linalg.inv(J))
    return np.array(out)


def singular_q_check(res) -> list[dict]:
    """Both forms on the same moments with Q(4,4) from 1e-4 down to the seed's 1e-10 (and 0: covariance form
    only): the largest relative difference over time, normalised by each B_t's largest entry."""
    config = DriveConfig()
    R = config.noise.R_array
    rows = []
    for q44 in (1e-4, 1e-6, 1e-8, 1e-10, 0.0):
        Q = config.noise.Q_array.copy()
        Q[3, 3] = q44
        B = crb_recursion(res.A_bar, res.V, Q, R, res.B0)
        row = {"Q44": q44, "rmse_theta_bound": math.sqrt(float(np.mean(B[1:, 3, 3])))}
        if q44 > 0:
            with np.errstate(all="ignore"):
                Bi = information_form(res.A_bar, res.V, Q, R, res.B0)
            rel = np.abs(Bi - B) / np.abs(B).max(axis=(1, 2))[:, None, None]
            row["info_vs_cov_max_rel"] = float(np.nanmax(rel)) if np.isfinite(rel).any() else math.inf
            row["info_theta_var_rel"] = float(np.max(np.abs(Bi[:, 3, 3] - B[:, 3, 3]) / B[:, 3, 3]))
        rows.append(row)
    return rows


def spread_check(res) -> dict:
    """Where the bound's extra information comes from: the bound (t = 1..N) without V (a Kalman recursion on the
    mean Jacobian), with the spread of A_23 = -e i_d only, and with all entries but A_23; and the spread of the
    d current over the runs, sqrt(mean_t Var(A_23)) / e."""
    cfg = DriveConfig()
    Q, R = cfg.noise.Q_array, cfg.noise.R_array
    W = information_weight(Q)
    others = tuple(e for e in VARYING if e != (2, 3))
    out = {}
    for label, entries in (("none", ()), ("only_A23", ((2, 3),)), ("all_but_A23", others), ("all", VARYING)):
        B = crb_recursion(res.A_bar, spread_information(res.A_cov, W, entries), Q, R, res.B0)
        out[label] = {k: math.sqrt(float(np.mean(B[1:, i, i]))) for k, i in (("rmse_omega", 2), ("rmse_theta", 3))}
    k23 = VARYING.index((2, 3))
    out["i_d_spread_A"] = math.sqrt(float(np.mean(res.A_cov[:, k23, k23]))) / coeffs(cfg).e
    return out


def table(records: list[dict]) -> str:
    head = (
        "| scenario | estimator | runs | bound RMSE ω | RMSE ω | efficiency ω | bound RMSE θ | RMSE θ (wrapped) | "
        "efficiency θ | settled: bound θ | RMSE θ | efficiency θ | Kalman along truth θ (settled) |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]

    def g(r, k, d=3):
        return f"{r[k]:.{d}g} ± {r[k + '_se']:.1g}"

    for r in records:
        lines.append(
            f"| {r['scenario']} | {r['estimator']} | {r['used_runs']} | {g(r, 'rmse_omega_bound')} | "
            f"{g(r, 'rmse_omega')} | {r['efficiency_omega']:.3g} | {g(r, 'rmse_theta_bound')} | "
            f"{g(r, 'rmse_theta')} | {r['efficiency_theta']:.3g} | {g(r, 'rmse_theta_bound_settled')} | "
            f"{g(r, 'rmse_theta_settled')} | {r['efficiency_theta_settled']:.3g} | "
            f"{r['rmse_theta_riccati_settled']:.3g} |"
        )
    return "\n".join(lines)


def singular_table(rows: list[dict]) -> str:
    lines = [
        "| Q(4,4) | bound RMSE θ, covariance form | information form: largest relative difference | "
        "in the θ variance |",
        "|---|---|---|---|",
    ]
    for r in rows:
        info = (
            f"{r['info_vs_cov_max_rel']:.1e} | {r['info_theta_var_rel']:.1e}" if "info_vs_cov_max_rel" in r else "- | -"
        )
        lines.append(f"| {r['Q44']:g} | {r['rmse_theta_bound']:.4g} | {info} |")
    return "\n".join(lines)


def figure(curves: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scs = list(dict.fromkeys(sc for sc, _ in curves))
    fig, axes = plt.subplots(2, len(scs), figsize=(4.2 * len(scs), 6.5), sharex=True, squeeze=False)
    for j, sc in enumerate(scs):
        for i, name in enumerate(("omega", "theta")):
            ax = axes[i, j]
            styles = iter(("--", "-."))
            for (s, est), c in curves.items():
                if s != sc:
                    continue
                ax.plot(c["t"], c[f"rmse_{name}_estimator"], lw=1.2, label=f"{est} RMSE")
                ax.plot(c["t"], c[f"rmse_{name}_bound"], lw=1.0, ls=next(styles, ":"), color="0.2",
                        label=f"bound ({est} in the loop)")  # fmt: skip
                if est == "ekf":
                    ax.plot(c["t"], c[f"rmse_{name}_riccati"], lw=1.0, ls=":", color="0.5",
                            label="Kalman along the truth (ekf loop)")  # fmt: skip
            ax.set_yscale("log")
            ax.grid(True, which="both", alpha=0.3)
            ax.set_title(f"{sc}: {'ω [rad/s]' if name == 'omega' else 'θ [rad], wrapped error'}", fontsize=9)
            if i == 1:
                ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("RMSE over 2,000 runs (PI in the loop) against the posterior Cramér-Rao bound", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2000)
    ap.add_argument("--horizon", type=float, default=None, help="seconds (default: the scenarios' 2 s)")
    ap.add_argument("--estimators", default="ekf,gsf")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--root", type=Path, default=Path("."))
    ap.add_argument("--render", action="store_true", help="only re-render the docs from the stored results")
    args = ap.parse_args()
    if args.render:
        render(args.root)
        return
    records, curves, extra = [], {}, {}
    t0 = time.perf_counter()
    for sc in scenario_names("seed"):
        for est in args.estimators.split(","):
            t1 = time.perf_counter()
            res = posterior_crb(sc, estimator=est, runs=args.runs, horizon_s=args.horizon, threads=args.threads)
            rec = res.summary()
            rec["wall_s"] = time.perf_counter() - t1
            records.append(rec)
            cols = res.columns()
            curves[(sc, est)] = {k: v[::EVERY] for k, v in cols.items()}
            print(
                f"{sc} {est}: bound RMSE omega {rec['rmse_omega_bound']:.4g} theta {rec['rmse_theta_bound']:.4g} "
                f"(settled {rec['rmse_theta_bound_settled']:.4g}); {est} {rec['rmse_omega']:.4g} / "
                f"{rec['rmse_theta']:.4g}; {rec['wall_s']:.0f} s",
                flush=True,
            )
            if sc == "seed-ptheta-0.01" and est == "ekf":
                extra["singular_q"] = singular_q_check(res)
                extra["spread"] = spread_check(res)
    root = args.root
    out = {"runs": args.runs, "seed": 0, "controller": "pi", "records": records, **extra}
    (root / "docs/results").mkdir(parents=True, exist_ok=True)
    (root / "docs/results/bound.json").write_text(json.dumps(out, indent=1) + "\n")
    flat: dict[str, list] = {"scenario": [], "estimator": []}
    for (sc, est), c in curves.items():
        n = len(c["t"])
        flat["scenario"] += [sc] * n
        flat["estimator"] += [est] * n
        for k, v in c.items():
            flat.setdefault(k, []).extend(v.tolist())
    write_table(root / "docs/results/bound_curves.parquet", {k: np.asarray(v) for k, v in flat.items()})
    render(root)
    print(f"study compute time {time.perf_counter() - t0:.0f} s")


def render(root: Path) -> None:
    """The figure and docs/bound.md's tables from docs/results (so prose edits never need a rerun)."""
    import pyarrow.parquet as pq

    stored = json.loads((root / "docs/results/bound.json").read_text())
    t = pq.read_table(root / "docs/results/bound_curves.parquet").to_pydict()
    keys = list(dict.fromkeys(zip(t["scenario"], t["estimator"], strict=True)))
    curves = {}
    for sc, est in keys:
        sel = np.array([(a, b) == (sc, est) for a, b in zip(t["scenario"], t["estimator"], strict=True)])
        curves[(sc, est)] = {k: np.asarray(v)[sel] for k, v in t.items() if k not in ("scenario", "estimator")}
    figure(curves, root / "docs/figures/bound_rmse.png")
    doc = root / "docs/bound.md"
    if doc.exists():
        replace_block(doc, "bound-table", table(stored["records"]))
        replace_block(doc, "bound-singular-q", singular_table(stored.get("singular_q", [])))
    print(table(stored["records"]))
    print(singular_table(stored.get("singular_q", [])))


if __name__ == "__main__":
    main()
