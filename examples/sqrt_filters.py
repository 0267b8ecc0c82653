"""Plain against square-root covariance arithmetic, measured: where the plain EKF's covariance stops being
positive definite, and what single precision costs each form.

Recorded data: closed-loop runs (PI + EKF, seed 0, run 3, 2 s) of the three seed scenarios. On them,
three covariance recursions are run in numpy at a chosen precision (float32 arithmetic throughout: numpy
keeps float32 operands in float32; LAPACK's ``sgeqrf`` does the square-root form's QR):

- ``joseph``: the ``ekf`` plug-in's recursion, ``P- = A P A' + Q`` symmetrised, Joseph-form update;
- ``srekf``: the ``srekf`` plug-in's, ``S- = tria([A S, Q^1/2])`` and the array measurement update;
- ``unsym``: the update ``P = P- - K S K'`` with ``K S K'`` evaluated as ``K (P- C')'``, i.e. reusing ``P- C'``
  as if ``P-`` were exactly symmetric, and no symmetrisation: the plain recursion of the seed's EKF (docs/model.md,
  'The extended Kalman filter') as a cost-conscious implementation writes it.

In float64 the first two are the plug-ins (tests/unit/test_sqrt_filters.py checks them against
``estimate_offline`` to 1e-9). Measured per step: the smallest eigenvalue of the (symmetric part of the)
covariance, its asymmetry ``max |P - P'|``, and its relative error ``max |P - P_ref| / max |P_ref|``
against the float64 plug-in. Also the conditioning of the float64 EKF over long horizons with
``Q(4,4) = 1e-10`` (the near-singular process noise), 60 s at the seed request and 10 s at 30 rad/s.

Writes docs/results/sqrt_filters.json, docs/figures/sqrt_float32.png, docs/figures/sqrt_symmetry.png and
the ``sqrt-filters`` table block of docs/estimators.md:

    python examples/sqrt_filters.py [--horizon 2.0] [--root .]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from pmsm.loop.simulation import estimate_offline, simulate
from pmsm.model.params import DriveConfig, coeffs, psd_factor
from pmsm.report.tables import replace_block
from pmsm.truth.scenarios import Scenario, get_scenario, scenario_names

SEED, RUN = 0, 3
SCENARIOS = scenario_names("seed")  # the seed's three (docs/model.md, 'Seed scenarios')
FORMS = ("joseph", "srekf", "unsym")
LABELS = {
    "joseph": "plain EKF (Joseph form, symmetrised)",
    "srekf": "square-root EKF",
    "unsym": "plain EKF, P - K (P C')', not symmetrised",
}


def record(scenario: str | Scenario, horizon_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Measured currents ``y`` and applied voltages ``u`` of one closed-loop run (PI + EKF)."""
    d = simulate(scenario, seed=SEED, run=RUN, horizon_s=horizon_s).data
    u = np.column_stack([d["u_alpha"], d["u_beta"]])
    u[-1] = 0.0
    return np.column_stack([d["y_alpha"], d["y_beta"]]), u


class Model:
    """Model (3), its Jacobian and the noise factors in one precision (an independent numpy transcription)."""

    def __init__(self, config: DriveConfig, dtype: type) -> None:
        co = coeffs(config)
        self.t = dtype
        self.a, self.b, self.c, self.d, self.e, self.dt = (dtype(v) for v in (co.a, co.b, co.c, co.d, co.e, co.dt))
        Q, R = config.noise.Q_array, config.noise.R_array
        self.Q, self.R = Q.astype(dtype), R.astype(dtype)
        self.Qf, self.Rf = psd_factor(Q).astype(dtype), np.linalg.cholesky(R).astype(dtype)
        self.C = np.eye(2, 4, dtype=dtype)
        self.pi = dtype(np.pi)

    def step(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``g(x, u)`` and ``A = dg/dx`` at ``x``."""
        a, b, c, d, e, dt = self.a, self.b, self.c, self.d, self.e, self.dt
        s, co = np.sin(x[3]), np.cos(x[3])
        zero, one = self.t(0), self.t(1)
        A = np.array(
            [
                [a, zero, b * s, b * x[2] * co],
                [zero, a, -b * co, b * x[2] * s],
                [-e * s, e * co, d, -e * (x[1] * s + x[0] * co)],
                [zero, zero, dt, one],
            ],
            dtype=self.t,
        )
        xp = np.array(
            [
                a * x[0] + b * x[2] * s + c * u[0],
                a * x[1] - b * x[2] * co + c * u[1],
                d * x[2] + e * (x[1] * co - x[0] * s),
                x[3] + dt * x[2],
            ],
            dtype=self.t,
        )
        return xp, A

    def wrap(self, th):
        return (th + self.pi) % (2 * self.pi) - self.pi


def _tria(M: np.ndarray) -> np.ndarray:
    """Lower-triangular ``L`` with ``L L' = M M'`` (LAPACK Householder QR of ``M'``, in ``M``'s precision)."""
    R = np.linalg.qr(M.T, mode="r")
    sign = np.where(np.diag(R) < 0, -1, 1).astype(M.dtype)
    return (R * sign[:, None]).T


def run_filter(form: str, y: np.ndarray, u: np.ndarray, sc: Scenario, config: DriveConfig, dtype: type) -> dict:
    """Run one covariance recursion at precision ``dtype``; returns the means and covariances (float64 copies)."""
    m = Model(config, dtype)
    x = sc.x0.astype(dtype)
    x[3] = m.wrap(x[3])
    P = sc.P0.astype(dtype)
    S = np.linalg.cholesky(sc.P0).astype(dtype)
    n = y.shape[0]
    xs = np.full((n, 4), np.nan)
    Ps = np.full((n, 4, 4), np.nan)
    xs[0], Ps[0] = x, P
    I4 = np.eye(4, dtype=dtype)
    yd, ud = y.astype(dtype), u.astype(dtype)
    with np.errstate(all="ignore"):
        for k in range(1, n):
            xp, A = m.step(x, ud[k - 1])
            r = yd[k] - xp[:2]
            if form == "srekf":
                S = _tria(np.hstack([A @ S, m.Qf]))
                pre = np.zeros((6, 6), dtype=dtype)
                pre[:2, :2], pre[:2, 2:], pre[2:, 2:] = m.Rf, m.C @ S, S
                post = _tria(pre)
                x = xp + post[2:, :2] @ np.linalg.solve(post[:2, :2], r)
                S = post[2:, 2:]
                S64 = S.astype(float)
                P64 = S64 @ S64.T
            else:
                P = A @ P @ A.T + m.Q
                if form == "joseph":
                    P = (P + P.T) / dtype(2)
                PC = P @ m.C.T
                K = PC @ np.linalg.inv(m.C @ P @ m.C.T + m.R)
                x = xp + K @ r
                if form == "joseph":
                    M = I4 - K @ m.C
                    P = M @ P @ M.T + K @ m.R @ K.T
                else:
                    P = P - K @ PC.T
                P64 = P.astype(float)
            x[3] = m.wrap(x[3])
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P64))):
                break
            xs[k], Ps[k] = x, P64
    return {"x": xs, "P": Ps}


def measures(P: np.ndarray, P_ref: np.ndarray) -> dict[str, np.ndarray]:
    """Per step: smallest eigenvalue of the symmetric part, asymmetry, relative error against ``P_ref``."""
    ok = np.all(np.isfinite(P), axis=(1, 2))
    with np.errstate(over="ignore", invalid="ignore"):
        asym = np.abs(P - np.swapaxes(P, 1, 2)).max(axis=(1, 2))
        relerr = np.abs(P - P_ref).max(axis=(1, 2)) / np.abs(P_ref).max(axis=(1, 2))
    min_eig = np.full(P.shape[0], np.nan)
    min_eig[ok] = np.linalg.eigvalsh(0.5 * (P[ok] + np.swapaxes(P[ok], 1, 2)))[:, 0]
    return {"min_eig": min_eig, "asym": asym, "relerr": relerr}


def _first(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def _num(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def _num4(v: float) -> float | None:
    """4 significant digits (the series are for figures), None where not finite."""
    return float(f"{v:.4g}") if np.isfinite(v) else None


def summarise(meas: dict[str, np.ndarray]) -> dict[str, object]:
    """Steps are sample indices k >= 1 (the k-th update); None: never."""
    me = meas["min_eig"][1:]
    finite = np.isfinite(me)
    bad = _first(~(me > 0.0))  # NaN (overflow) counts as not PD
    return {
        "first_nonpd_step": None if bad is None else bad + 1,
        "first_nonfinite_step": None if finite.all() else int(np.flatnonzero(~finite)[0]) + 1,
        "min_eigenvalue": _num(np.nanmin(me)),
        "asymmetry_max": _num(np.nanmax(meas["asym"][1:])),  # None: overflowed
        "p_relerr_max": _num(np.nanmax(meas["relerr"][1:])),
        "p_relerr_final": _num(meas["relerr"][-1]),
    }


def conditioning(config: DriveConfig) -> list[dict[str, object]]:
    """Condition number of the float64 EKF's covariance over long horizons (Q(4,4) = 1e-10)."""
    out = []
    base = get_scenario("seed-ptheta-0.01")
    for omega_bar, horizon in ((base.omega_bar, 60.0), (30.0, 10.0)):
        label = f"seed-ptheta-0.01 at {omega_bar:g} rad/s"
        sc = Scenario.simple(
            name=f"easy-{omega_bar:g}", description=label, x0=base.x0, P0=base.P0, omega_bar=omega_bar,
            horizon_s=horizon,
        )  # fmt: skip
        y, u = record(sc, horizon)
        _, P, _ = estimate_offline(y, u, estimator="ekf", scenario=sc, config=config)
        ev = np.linalg.eigvalsh(P[1:])
        out.append(
            {
                "scenario": label,
                "horizon_s": horizon,
                "cond_max": float((ev[:, -1] / ev[:, 0]).max()),
                "min_eigenvalue": float(ev[:, 0].min()),
            }
        )
    return out


def _g(v: float | None) -> str:
    return "overflow" if v is None else f"{v:.2g}"


def table(cases: list[dict], cond: list[dict], horizon_s: float) -> str:
    lines = [
        "| scenario | arithmetic | covariance recursion | first non-PD step | smallest eigenvalue | "
        f"max asymmetry | P error vs float64: max, at {horizon_s:g} s |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in cases:
        bad, over = c["first_nonpd_step"], c["first_nonfinite_step"]
        err = f"{c['p_relerr_max']:.2g}, {c['p_relerr_final']:.2g}" if over is None else "overflows"
        lines.append(
            f"| {c['scenario']} | {c['precision']} | {LABELS[c['form']]} | "
            f"{'never' if bad is None else bad}{'' if over is None else f' (overflow at {over})'} | "
            f"{c['min_eigenvalue']:.3g} | {_g(c['asymmetry_max'])} | {err} |"
        )
    lines += ["", "| float64 EKF, Q(4,4) = 1e-10 | horizon | largest condition number of P | smallest eigenvalue |"]
    lines.append("|---|---|---|---|")
    for c in cond:
        lines.append(f"| {c['scenario']} | {c['horizon_s']:g} s | {c['cond_max']:.3g} | {c['min_eigenvalue']:.3g} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--horizon", type=float, default=2.0)
    ap.add_argument("--long", action=argparse.BooleanOptionalAction, default=True, help="the long-horizon runs")
    ap.add_argument("--root", type=Path, default=Path("."))
    args = ap.parse_args()
    config = DriveConfig()
    cases, series = [], {}
    for name in SCENARIOS:
        sc = get_scenario(name)
        y, u = record(name, args.horizon)
        _, P_ref, _ = estimate_offline(y, u, estimator="ekf", scenario=name, config=config)
        ev = np.linalg.eigvalsh(P_ref)
        cond = ev[:, -1] / ev[:, 0]
        n_win = cond.size // 20
        series[f"{name}/float64/ekf"] = {  # the largest condition number in each window of 20 samples
            "step": list(range(0, 20 * n_win, 20)),
            "cond": [_num4(c) for c in cond[: 20 * n_win].reshape(n_win, 20).max(axis=1)],
        }
        for dtype in (np.float32, np.float64):
            for form in FORMS:
                if dtype is np.float64 and form != "unsym":
                    continue  # those are the plug-ins themselves (tested)
                res = run_filter(form, y, u, sc, config, dtype)
                meas = measures(res["P"], P_ref)
                prec = np.dtype(dtype).name
                cases.append({"scenario": name, "precision": prec, "form": form, **summarise(meas)})
                stride = 1 if form == "unsym" else 20  # every sample while the unsymmetrised form runs away
                end = y.shape[0] if form != "unsym" else min(y.shape[0], 1200)
                series[f"{name}/{prec}/{form}"] = {
                    "step": list(range(0, end, stride)),
                    **{k: [_num4(v) for v in meas[k][:end:stride]] for k in meas},
                }
                print(cases[-1])
    cond = conditioning(config) if args.long else []
    data = {
        "recorded": {"controller": "pi", "estimator": "ekf", "seed": SEED, "run": RUN, "horizon_s": args.horizon},
        "dt": coeffs(config).dt,
        "cases": cases,
        "conditioning": cond,
        "series": series,
    }
    (args.root / "docs/results").mkdir(parents=True, exist_ok=True)
    (args.root / "docs/figures").mkdir(parents=True, exist_ok=True)
    (args.root / "docs/results/sqrt_filters.json").write_text(json.dumps(data, separators=(",", ":")))
    plot_float32(data, args.root / "docs/figures/sqrt_float32.png")
    plot_symmetry(data, args.root / "docs/figures/sqrt_symmetry.png")
    text = table(cases, cond, args.horizon)
    replace_block(args.root / "docs/estimators.md", "sqrt-filters", text)
    print(text)


def _s(data: dict, key: str, what: str) -> tuple[np.ndarray, np.ndarray]:
    s = data["series"][key]
    return np.array(s["step"]) * data["dt"], np.array([np.nan if v is None else v for v in s[what]], dtype=float)


def plot_float32(data: dict, path: Path) -> None:
    fig, ax = plt.subplots(2, 3, figsize=(11, 6), sharex=True, constrained_layout=True)
    for j, name in enumerate(SCENARIOS):
        for form, color in (("joseph", "C0"), ("srekf", "C2")):
            t, err = _s(data, f"{name}/float32/{form}", "relerr")
            ax[0, j].semilogy(t[1:], err[1:], color=color, lw=1.0, label=LABELS[form])
        t, cond = _s(data, f"{name}/float64/ekf", "cond")
        ax[1, j].semilogy(t, cond, color="k", lw=1.0, label="condition number of P (float64 EKF)")
        ax[1, j].axhline(1.0 / np.finfo(np.float32).eps, color="C3", ls="--", lw=0.8, label="1 / float32 eps")
        ax[1, j].set_ylim(1.0, 1e8)
        ax[0, j].set_title(name, fontsize=9)
        ax[1, j].set_xlabel("t [s]")
    ax[0, 0].set_ylabel("float32: max|P - P64| / max|P64|")
    ax[1, 0].set_ylabel("largest condition number per 2.5 ms")
    ax[0, 0].legend(fontsize=8)
    ax[1, 0].legend(fontsize=8, loc="center right")
    by = {(c["scenario"], c["form"]): c for c in data["cases"] if c["precision"] == "float32"}
    ratio = min(by[n, "joseph"]["p_relerr_max"] / by[n, "srekf"]["p_relerr_max"] for n in SCENARIOS)
    fig.suptitle(
        "float32 over recorded data: P is far better conditioned than float32 needs, so neither form loses "
        f"definiteness;\nthe square root's largest error in P is {ratio:.0f} or more times smaller",
        fontsize=10,
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_symmetry(data: dict, path: Path) -> None:
    name = "seed-ptheta-0.01"
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    big = 1e3  # drawn at the edge beyond this: the unsymmetrised recursion runs away and overflows
    last = 300
    for prec, form, color, ls in (
        ("float64", "unsym", "C3", "-"),
        ("float32", "unsym", "C1", "-"),
        ("float32", "joseph", "C0", "--"),
        ("float32", "srekf", "C2", ":"),
    ):
        s = data["series"][f"{name}/{prec}/{form}"]
        k = np.array(s["step"])
        keep = k <= last
        me = np.array([np.nan if v is None else v for v in s["min_eig"]], dtype=float)[keep]
        asym = np.array([np.nan if v is None else v for v in s["asym"]], dtype=float)[keep]
        ax[0].plot(k[keep], np.clip(me, -big, big), color=color, ls=ls, lw=1.0, label=f"{LABELS[form]}, {prec}")
        asym = np.where(asym == 0.0, 1e-20, np.clip(asym, None, big))  # exact symmetry drawn at the bottom
        ax[1].semilogy(k[keep], asym, color=color, ls=ls, lw=1.0)
    ax[0].set_yscale("symlog", linthresh=1e-6)
    ax[0].set_ylim(-big, 1e-2)
    ax[0].axhline(0.0, color="k", lw=0.6)
    ax[0].set_ylabel("smallest eigenvalue of P (symlog)")
    ax[1].set_ylim(1e-20, 2 * big)
    ax[1].set_ylabel("asymmetry max |P - P'|")
    for a in ax:
        a.set_xlabel("sample k")
        a.set_xlim(0, last)
    ax[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(
        f"{name}: an update that assumes symmetry amplifies the rounding that breaks it, then loses definiteness\n"
        "(the square root's P = S S' is exactly symmetric: drawn at 1e-20)",
        fontsize=9,
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
