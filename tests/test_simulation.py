"""The in-loop estimator and the offline one are the same filter on the same data."""

from __future__ import annotations

import numpy as np
import pytest

from pmsm.simulation import estimate_offline, simulate


@pytest.mark.parametrize("estimator", ["ekf", "reduced-ekf"])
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
