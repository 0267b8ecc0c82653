"""The simulated truth's noise is the model's: process noise against Q, sensor noise against R.

From recorded runs (``simulate``), the process noise is ``w_t = x_{t+1} - g(x_t, u_t)`` with ``g`` model (3)
written out here in numpy (theta differences wrapped), and the sensor noise ``v_t = y_t - [i_alpha, i_beta]_t``.
Their sample means and covariances are compared with 0, Q and R entry by entry: for n independent Gaussian
vectors the sample covariance ``S_ij`` has standard deviation ``sqrt((C_ii C_jj + C_ij^2) / n)``, and the bands
are 4.5 of those (the seeds are fixed, so each check is deterministic).
"""

from __future__ import annotations

import numpy as np
import pytest

from pmsm.loop.simulation import simulate
from pmsm.model.params import DriveConfig

RUNS = 6
HORIZON_S = 1.0  # 8000 steps: 48,000 noise samples


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def model_3(x: np.ndarray, u: np.ndarray, cfg: DriveConfig) -> np.ndarray:
    m = cfg.motor
    a = 1 - m.Rs * m.dt / m.Ls
    b = m.Psi_pm * m.dt / m.Ls
    c = m.dt / m.Ls
    d = 1 - m.B * m.dt / m.J
    e = m.dt * m.kp * m.p**2 * m.Psi_pm / m.J
    ia, ib, w, th = x.T
    return np.column_stack([
        a * ia + b * w * np.sin(th) + c * u[:, 0],
        a * ib - b * w * np.cos(th) + c * u[:, 1],
        d * w + e * (ib * np.cos(th) - ia * np.sin(th)),
        th + m.dt * w,
    ])  # fmt: skip


def noise(cfg: DriveConfig, scenario: str = "seed-ptheta-1") -> tuple[np.ndarray, np.ndarray]:
    ws, vs = [], []
    for run in range(RUNS):
        d = simulate(scenario, controller="pi", plant="euler-ab", seed=4, run=run, horizon_s=HORIZON_S, config=cfg).data
        x = np.column_stack([d[c] for c in ("i_alpha", "i_beta", "omega", "theta")])
        u = np.column_stack([d["u_alpha"], d["u_beta"]])
        w = x[1:] - model_3(x[:-1], u[:-1], cfg)
        w[:, 3] = wrap(w[:, 3])
        ws.append(w)
        vs.append(np.column_stack([d["y_alpha"], d["y_beta"]]) - x[:, :2])
    return np.vstack(ws), np.vstack(vs)


def assert_gaussian_moments(z: np.ndarray, C: np.ndarray, k: float = 4.5) -> None:
    n = z.shape[0]
    sd_mean = np.sqrt(np.diag(C) / n)
    np.testing.assert_array_less(np.abs(z.mean(axis=0)), k * sd_mean + 1e-300)
    S = np.cov(z, rowvar=False, bias=True) + np.outer(z.mean(axis=0), z.mean(axis=0))  # about the known mean 0
    sd = np.sqrt((np.outer(np.diag(C), np.diag(C)) + C**2) / n)
    zs = np.abs(S - C) / sd
    assert zs.max() < k, (zs.max(), np.unravel_index(zs.argmax(), zs.shape))


@pytest.fixture(scope="module")
def default_noise():
    return noise(DriveConfig())


def test_process_noise_has_covariance_q(default_noise):
    w, _ = default_noise
    assert w.shape == (RUNS * 8000, 4)
    assert_gaussian_moments(w, DriveConfig().noise.Q_array)


def test_sensor_noise_has_covariance_r(default_noise):
    _, v = default_noise
    assert v.shape == (RUNS * 8001, 2)
    assert_gaussian_moments(v, DriveConfig().noise.R_array)


def test_a_full_q_and_r_are_reproduced_too():
    """Correlated entries (the factor F F' = Q is not diagonal) and another scale."""
    Q = np.array([[2e-3, 5e-4, 1e-5, 0], [5e-4, 1e-3, 0, 0], [1e-5, 0, 4e-6, 1e-8], [0, 0, 1e-8, 1e-9]])
    R = np.array([[8e-4, -3e-4], [-3e-4, 5e-4]])
    cfg = DriveConfig(noise={"Q": Q.tolist(), "R": R.tolist()})
    w, v = noise(cfg, scenario="seed-ptheta-0.01")
    assert_gaussian_moments(w, Q)
    assert_gaussian_moments(v, R)


def test_the_check_has_the_power_to_see_a_ten_percent_error(default_noise):
    """The band is narrow enough that Q(3,3) off by 10% would fail (the mutation check's case)."""
    w, _ = default_noise
    Q = DriveConfig().noise.Q_array
    wrong = Q.copy()
    wrong[3, 3] *= 1.1
    with pytest.raises(AssertionError):
        assert_gaussian_moments(w, wrong)
