"""How far the seed's Euler model (3) is from the continuous model (1) at dt = 125 us.

Takes the states and voltages of recorded closed-loop runs (PI + EKF, ``seed-ptheta-0.01`` and the
``staircase`` request up to 30 rad/s) and compares, at each sample, one Euler step of model (3) with model (1)
integrated over the sample (RK4, 100 substeps, the voltage held). The differences are shown in units of the
process noise's standard deviation ``sqrt(Q_ii)`` per step, the yardstick the filters use. Writes
docs/results/euler_vs_continuous.json and the ``euler-continuous`` block of docs/results.md (``render``, tested
against the stored figures).

    python examples/euler_vs_continuous.py [--render-only]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from pmsm.loop.simulation import simulate
from pmsm.model.dynamics import g
from pmsm.model.params import DriveConfig, NoiseModel, coeffs
from pmsm.truth.plants import continuous_step, make_continuous_params

STATES = ("i_alpha", "i_beta", "omega", "theta")


def one_step_differences(scenario: str, runs: int = 4) -> np.ndarray:
    """|g(x_t, u_t) - Phi(x_t, u_t)| / sqrt(Q_ii) over every recorded sample of ``runs`` runs."""
    config = DriveConfig()
    co = coeffs(config)
    quiet = config.model_copy(update={"noise": NoiseModel(Q=[0.0] * 4, R=config.noise.R)})
    params = make_continuous_params(quiet, n_sub=100)
    sd = np.sqrt(np.diag(config.noise.Q_array))
    out = []
    phi = np.empty(4)
    for run in range(runs):
        tr = simulate(scenario, seed=0, run=run)
        x = np.column_stack([tr.data[c] for c in STATES])
        u = np.column_stack([tr.data["u_alpha"], tr.data["u_beta"]])
        load = tr.data["T_L"]
        for t in range(0, x.shape[0] - 1, 4):
            continuous_step(params, x[t], u[t], load[t], np.zeros(6), phi)
            out.append(np.abs(g(co, x[t], u[t], load[t]) - phi) / sd)
    return np.array(out)


def render(result: dict) -> str:
    """The results table: per scenario and state, the median and 99th percentile of the one-step difference."""
    lines = [
        "| scenario (PI + EKF runs) | " + " | ".join(f"{s} median / p99" for s in STATES) + " |",
        "|---|" + "---|" * len(STATES),
    ]
    for sc, d in result["scenarios"].items():
        cells = [f"{d[s]['median']:.2g} / {d[s]['p99']:.2g}" for s in STATES]
        lines.append(f"| `{sc}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    from pmsm.report.tables import replace_block

    path = Path("docs/results/euler_vs_continuous.json")
    if "--render-only" in sys.argv:
        replace_block("docs/results.md", "euler-continuous", render(json.loads(path.read_text())))
        return
    result = {"dt_s": 125e-6, "units": "multiples of sqrt(Q_ii) per step", "scenarios": {}}
    for sc in ("seed-ptheta-0.01", "staircase"):
        d = one_step_differences(sc)
        result["scenarios"][sc] = {
            name: {"median": float(np.median(d[:, k])), "p99": float(np.percentile(d[:, k], 99))}
            for k, name in enumerate(STATES)
        }
    print(json.dumps(result, indent=1))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1) + "\n")
    replace_block("docs/results.md", "euler-continuous", render(result))


if __name__ == "__main__":
    main()
