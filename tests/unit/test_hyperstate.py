"""The hyper-state wrapper of Conjecture 1 and the controller replay used to compare decisions."""

from __future__ import annotations

import numpy as np
import pytest

from pmsm.controllers import CONTROLLERS
from pmsm.loop.engine import replay_kernel
from pmsm.loop.simulation import estimate_offline, simulate
from pmsm.model.params import DriveConfig

DUAL, DUAL_H, DUAL_H34 = (CONTROLLERS[n] for n in ("dual", "dual-h", "dual-h34"))


def _beliefs(n: int = 400):
    tr = simulate("seed-ptheta-10", controller="dual", seed=2, run=1, horizon_s=n * 125e-6)
    d = tr.data
    y = np.column_stack([d["y_alpha"], d["y_beta"]])
    u = np.column_stack([d["u_alpha"], d["u_beta"]])
    xh, Ph, _ = estimate_offline(y, u, scenario="seed-ptheta-10")
    return tr, xh, Ph, u


def _replay(ctrl, xh, Ph, omega_bar):
    cp = ctrl.make_params(DriveConfig())
    out = np.empty((xh.shape[0], 2))
    replay_kernel(ctrl)(
        cp, np.zeros(ctrl.work_size(cp)), xh, np.ascontiguousarray(Ph), np.ascontiguousarray(omega_bar), out
    )
    return out


def test_replay_reproduces_the_closed_loop_inputs():
    tr, xh, Ph, u = _beliefs()
    np.testing.assert_array_equal(_replay(DUAL, xh, Ph, tr.omega_bar)[:-1], u[:-1])


def test_wrappers_equal_the_inner_controller_on_a_belief_that_is_already_reduced():
    tr, xh, Ph, _ = _beliefs()
    H34 = np.zeros_like(Ph)
    H34[:, 2:, 2:] = Ph[:, 2:, 2:]
    H = H34.copy()
    H[:, 2, 3] = H[:, 3, 2] = 0.0
    np.testing.assert_array_equal(_replay(DUAL_H34, xh, Ph, tr.omega_bar), _replay(DUAL, xh, H34, tr.omega_bar))
    np.testing.assert_array_equal(_replay(DUAL_H, xh, Ph, tr.omega_bar), _replay(DUAL, xh, H, tr.omega_bar))


def test_dropping_p34_changes_the_dual_decisions():
    """Both halves of Conjecture 1's test on the same beliefs (0.25 s of a recorded run): without P34 the inputs
    change a lot (measured 0.76 relative RMS), with P34 kept and every current moment dropped by less than 1%
    (measured 0.004); docs/hyperstate.md has the 2 s figures."""
    tr, xh, Ph, _ = _beliefs(2000)
    full = _replay(DUAL, xh, Ph, tr.omega_bar)

    def rel(ctrl):
        return np.linalg.norm(_replay(ctrl, xh, Ph, tr.omega_bar) - full) / np.linalg.norm(full)

    assert rel(DUAL_H) > 0.3
    assert rel(DUAL_H34) < 0.01


@pytest.mark.parametrize("name", ["dual-h", "dual-h34"])
def test_wrappers_keep_the_inner_options(name):
    assert CONTROLLERS[name].options == DUAL.options
    with pytest.raises(ValueError, match="lam"):
        CONTROLLERS[name].make_params(DriveConfig(), lam=-1.0)
