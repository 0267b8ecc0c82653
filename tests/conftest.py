"""Shared fixtures for the core test suite.

Studies that several tests read are run once per session (numba compiles each closed loop once per
process, so sharing them keeps the suite fast). Every random figure below comes from a fixed seed.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from pmsm.model.params import DriveConfig, coeffs

# numba compiles on the first call: no per-example deadline, a moderate number of examples
settings.register_profile(
    "pmsm", deadline=None, max_examples=100, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile("pmsm")

EASY = "seed-ptheta-0.01"
#: Settings of the shared consistency studies (easy scenario, PI on the estimate).
NEES_RUNS = 200
NEES_HORIZON_S = 0.25
NEES_SEED = 1


@pytest.fixture(scope="session")
def drive() -> DriveConfig:
    return DriveConfig()


@pytest.fixture(scope="session")
def co(drive):
    return coeffs(drive)


@pytest.fixture(scope="session")
def ekf_study():
    """PI + 4-state EKF, easy scenario: 200 runs of 0.25 s (2000 steps) with seed 1."""
    from pmsm.loop.simulation import run_study

    return run_study(
        EASY, estimator="ekf", controller="pi", runs=NEES_RUNS, horizon_s=NEES_HORIZON_S, seed=NEES_SEED, threads=2
    )


@pytest.fixture(scope="session")
def reduced_study():
    """PI + reduced-order EKF, same scenario, runs, horizon and seed as :func:`ekf_study`."""
    from pmsm.loop.simulation import run_study

    return run_study(
        EASY,
        estimator="reduced-ekf",
        controller="pi",
        runs=NEES_RUNS,
        horizon_s=NEES_HORIZON_S,
        seed=NEES_SEED,
        threads=2,
    )


@pytest.fixture(scope="session")
def recorded_data():
    """Closed-loop voltages of one run (seed-ptheta-1, seed 3, 0.05 s) and currents measured with numpy noise.

    Returns ``(y, u, x)``: ``y`` (N, 2) the true currents plus N(0, R) noise drawn by numpy (seed 11),
    ``u`` (N, 2) the applied voltages (last row, never applied, set to 0) and ``x`` (N, 4) the truth.
    """
    from pmsm.loop.simulation import simulate

    tr = simulate("seed-ptheta-1", seed=3, horizon_s=0.05)
    x = np.column_stack([tr.data[c] for c in ("i_alpha", "i_beta", "omega", "theta")])
    u = np.column_stack([tr.data["u_alpha"], tr.data["u_beta"]])
    u[-1] = 0.0
    R = DriveConfig().noise.R_array
    rng = np.random.default_rng(11)
    y = x[:, :2] + rng.multivariate_normal(np.zeros(2), R, size=x.shape[0])
    return y, u, x
