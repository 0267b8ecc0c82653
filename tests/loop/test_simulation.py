"""The in-loop estimator and the offline one are the same filter on the same data."""

from __future__ import annotations

import re

import numpy as np
import pytest

from pmsm.loop.simulation import estimate_offline, simulate


@pytest.mark.parametrize("estimator", ["ekf", "reduced-ekf", "gsf"])
def test_offline_filter_reproduces_the_closed_loop_beliefs(estimator):
    tr = simulate("seed-ptheta-10", estimator=estimator, seed=0, run=3, horizon_s=0.1)
    d = tr.data
    y = np.column_stack([d["y_alpha"], d["y_beta"]])
    u = np.column_stack([d["u_alpha"], d["u_beta"]])
    xh, Ph, nis = estimate_offline(y, u, estimator=estimator, scenario="seed-ptheta-10")
    for k, name in enumerate(("i_alpha_hat", "i_beta_hat", "omega_hat", "theta_hat")):
        np.testing.assert_array_equal(xh[:, k], d[name])
    np.testing.assert_array_equal(Ph[:, 3, 3], d["var_theta"])
    np.testing.assert_array_equal(Ph[:, 2, 3], d["cov_omega_theta"])
    np.testing.assert_array_equal(nis[1:], d["nis"][1:])


def test_salient_plant_with_equal_inductances_tracks_the_alpha_beta_plant():
    from pmsm.loop.simulation import run_study

    kw = dict(controller="oracle", runs=4, horizon_s=0.25, seed=3)
    ab = run_study("seed-ptheta-0.01", plant="euler-ab", **kw).per_run
    dq = run_study("seed-ptheta-0.01", plant="salient-dq", **kw).per_run
    # the two Euler discretisations differ at O(dt^2) per step; the closed loop keeps that small
    np.testing.assert_allclose(dq["omega_tail_mean"], ab["omega_tail_mean"], atol=5e-3)
    np.testing.assert_allclose(dq["speed_loss"], ab["speed_loss"], rtol=0.05)


def test_load_torque_is_applied_and_rejected_by_the_speed_integrator():
    from pmsm.model.params import DriveConfig

    T_L = 0.5
    cfg = DriveConfig(T_L=T_L)
    tr = simulate("seed-ptheta-0.01", controller="oracle", seed=1, horizon_s=1.0, config=cfg)
    d = tr.data
    tail = slice(len(d["t"]) // 2, -1)
    assert np.mean(d["omega"][tail]) == pytest.approx(1.0015, abs=0.01)
    i_q = -np.sin(d["theta"]) * d["i_alpha"] + np.cos(d["theta"]) * d["i_beta"]
    # steady state: electrical torque kp p Psi_pm i_q balances T_L
    assert np.mean(i_q[tail]) == pytest.approx(T_L / (1.5 * 4.0 * 0.1989), rel=0.05)
    free = simulate("seed-ptheta-0.01", controller="oracle", seed=1, horizon_s=1.0)
    i_q0 = -np.sin(free.data["theta"]) * free.data["i_alpha"] + np.cos(free.data["theta"]) * free.data["i_beta"]
    assert abs(np.mean(i_q0[tail])) < 0.05


# --- sizes refused up front, with the figure -------------------------------------------------------------------


def test_memory_estimates_and_refusal(monkeypatch):
    from pmsm.loop.engine import METRICS, TRAJECTORY
    from pmsm.loop.simulation import check_memory, format_bytes, offline_memory, study_memory, trajectory_memory

    assert study_memory(1000) == 1000 * 8 * (2 * len(METRICS) + 8)
    assert trajectory_memory(16000) == 16001 * len(TRAJECTORY) * 8
    assert trajectory_memory(16000, copies=3) == 3 * trajectory_memory(16000)
    assert offline_memory(10) == 10 * 8 * 25
    assert format_bytes(512) == "512 B" and format_bytes(7.28 * 2**40) == "7.28 TiB" and format_bytes(1536) == "1.5 KiB"
    monkeypatch.setattr("pmsm.loop.simulation.available_memory", lambda: 2**30)
    check_memory(2**30, "x", "fix")
    with pytest.raises(ValueError, match=r"^--runs 7 needs about 2 GiB of memory, but 1 GiB is available; lower it$"):
        check_memory(2**31, "--runs 7", "lower it")
    need = format_bytes(study_memory(99999999999))
    with pytest.raises(ValueError, match=rf"^runs=99999999999 needs about {re.escape(need)}"):
        from pmsm.loop.simulation import run_study

        run_study("seed-ptheta-1", runs=99999999999)


def test_available_memory_is_a_plausible_figure():
    from pmsm.loop.simulation import available_memory

    have = available_memory()
    assert have is not None and 2**26 < have < 2**50


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"horizon_s": 1e30}, r"horizon 1e\+30 s is 8e\+33 samples of 0.000125 s, more than a run can hold"),
        ({"horizon_s": float("nan")}, "horizon must be a positive number"),
        ({"horizon_s": True}, "horizon must be a positive number"),
        ({"run": 2**63}, r"run must be an integer in \[0, 2\^63\)"),
        ({"run": -1}, r"run must be an integer in \[0, 2\^63\)"),
        ({"run": 1.0}, r"run must be an integer in \[0, 2\^63\)"),
    ],
)
def test_simulate_refuses_sizes_a_run_cannot_hold(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        simulate("seed-ptheta-1", **kwargs)


def test_run_indices_stay_below_2_to_the_63():
    from pmsm.loop.simulation import run_study

    with pytest.raises(ValueError, match=r"run indices must stay below 2\^63"):
        run_study("seed-ptheta-1", runs=2, first_run=2**63 - 1, horizon_s=0.01)


def test_diverged_at_finds_the_first_non_finite_belief():
    from pmsm.loop.simulation import diverged_at

    xh = np.zeros((5, 4))
    Ph = np.zeros((5, 4, 4))
    assert diverged_at(xh, Ph) is None
    Ph[3, 1, 2] = np.inf
    assert diverged_at(xh, Ph) == 3
    xh[2, 0] = np.nan
    assert diverged_at(xh, Ph) == 2
