"""Why the dual controller turns every run of the ``inverter`` scenario backwards (robustness study, issue 7).

The robustness study finds dual LQG with 1,000 of 1,000 runs in the wrong direction on ``inverter`` (dead time
and sensor offsets), on every estimator, where PI and cautious LQG have none. This script separates the two
non-idealities and the dual term: CE-LQG (the dual's own certainty-equivalent part, ``lam = 0``), cautious and
dual, each on the dead time alone and on the offsets alone, seed 0, 50 runs; and for dual and CE-LQG on the
scenario itself the mean wrapped angle error of the EKF and the mean true and estimated speed over time, and
the mean d current (in the true rotor frame). Writes docs/results/inverter_dual.json.

    python examples/inverter_dual.py
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pmsm.loop.simulation import run_study, simulate
from pmsm.truth.scenarios import get_scenario

RUNS = 50
TIMES_S = (0.25, 0.5, 1.0, 2.0)


def variants() -> dict:
    sc = get_scenario("inverter")
    truth = sc.truth
    return {
        "inverter": sc,
        "dead time only": sc.model_copy(update={"truth": truth.model_copy(update={"sensor": type(truth.sensor)()})}),
        "offsets only": sc.model_copy(update={"truth": truth.model_copy(update={"inverter": type(truth.inverter)()})}),
    }


def traces(controller: str, runs: int = 10) -> dict:
    """Means over ``runs`` runs at TIMES_S: wrapped angle error, true and estimated speed; mean d current."""
    err, om, omh, i_d = [], [], [], []
    for run in range(runs):
        d = simulate("inverter", controller=controller, estimator="ekf", seed=0, run=run).data
        idx = [min(round(t / 125e-6), len(d["t"]) - 1) for t in TIMES_S]
        e = np.angle(np.exp(1j * (d["theta"] - d["theta_hat"])))
        err.append(e[idx])
        om.append(d["omega"][idx])
        omh.append(d["omega_hat"][idx])
        i_d.append(np.mean(np.cos(d["theta"]) * d["i_alpha"] + np.sin(d["theta"]) * d["i_beta"]))
    return {
        "t_s": list(TIMES_S),
        "angle_error_mean": np.mean(err, axis=0).tolist(),
        "omega_mean": np.mean(om, axis=0).tolist(),
        "omega_hat_mean": np.mean(omh, axis=0).tolist(),
        "i_d_mean": float(np.mean(i_d)),
        "runs": runs,
    }


def main() -> None:
    out: dict = {"runs": RUNS, "seed": 0, "estimator": "ekf", "cells": [], "traces": {}}
    for name, sc in variants().items():
        for c in ("lqg", "cautious", "dual"):
            s = run_study(sc, controller=c, estimator="ekf", runs=RUNS, seed=0).summary
            wd = int(s["wrong_direction"])
            out["cells"].append({"truth": name, "controller": c, "wrong_direction": wd, "loss_mean": s["loss_mean"]})
            print(name, c, s["wrong_direction"], f"{s['loss_mean']:.4g}", flush=True)
    for c in ("lqg", "dual"):
        out["traces"][c] = traces(c)
        print(c, out["traces"][c], flush=True)
    path = Path("docs/results/inverter_dual.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
