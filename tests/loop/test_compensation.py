"""The drive's dead-time compensation (pmsm.truth.inverter.compensate): the estimate against the phase-by-phase
formula written out in numpy, what reaches the motor and the estimator, and what it is for in the loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pmsm.loop.simulation import run_study
from pmsm.model.params import DriveConfig, coeffs
from pmsm.truth.inverter import ActuatorParams, compensate, dead_time_error, dead_time_estimate

CO = coeffs(DriveConfig())
currents = st.floats(-5.0, 5.0, allow_nan=False)


def _numpy_phase_error(U, i_alpha, i_beta, sign):
    """Phase currents by the inverse Clarke transform, phase errors -U sign(i), back by the Clarke transform."""
    T = np.array([[1.0, 0.0], [-0.5, math.sqrt(3) / 2], [-0.5, -math.sqrt(3) / 2]])
    v = -U * sign(T @ np.array([i_alpha, i_beta]))
    return np.linalg.pinv(T) @ v  # amplitude-invariant: the least-squares inverse of the 3x2 map


@given(currents, currents)
def test_dead_time_estimate_is_the_error_with_a_smoothed_sign(i_alpha, i_beta):
    band = 0.05
    got = dead_time_estimate(1.2, band, i_alpha, i_beta)
    np.testing.assert_allclose(got, _numpy_phase_error(1.2, i_alpha, i_beta, lambda i: np.clip(i / band, -1, 1)),
                               atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(dead_time_error(1.2, i_alpha, i_beta), _numpy_phase_error(1.2, i_alpha, i_beta, np.sign),
                               atol=1e-12)  # fmt: skip


def test_compensation_at_the_true_dead_time_delivers_the_command():
    """Away from zero current the smoothed sign is the sign: pre-compensated at the truth's own U_dt, the
    voltage reaching the motor is the controller's, and the estimator is told exactly that voltage."""
    ap = ActuatorParams(CO, 1.0, 0, 1.0, 0.05, True)
    i = (0.8, -0.3)  # every phase current above 0.05 A in magnitude
    c0, c1, v0, v1 = compensate(ap, 2.0, -1.0, *i)
    e0, e1 = dead_time_error(1.0, *i)
    assert (c0 + e0, c1 + e1) == pytest.approx((2.0, -1.0), abs=1e-12)
    assert (v0, v1) == pytest.approx((2.0, -1.0), abs=1e-12)
    # without pre-compensation the command goes out as it is, and the estimator is given command + error
    c0, c1, v0, v1 = compensate(ap._replace(precompensate=False), 2.0, -1.0, *i)
    assert (c0, c1) == (2.0, -1.0) and (v0, v1) == pytest.approx((2.0 + e0, -1.0 + e1), abs=1e-12)
    assert compensate(ap._replace(U_comp=0.0), 2.0, -1.0, *i) == (2.0, -1.0, 2.0, -1.0)  # no compensation


def test_dual_turns_the_right_way_once_the_dead_time_is_compensated():
    """Uncompensated, 1 V of dead time turns the dual controller's runs backwards (docs/robustness.md); with the
    drive compensating 1 V of the plant's 1.2 V, none of the same runs do."""
    kw = {"controller": "dual", "estimator": "ekf", "runs": 8, "seed": 0, "threads": 2}
    bad = run_study("inverter", **kw).per_run["wrong_direction"]
    good = run_study("inverter-compensated", **kw).per_run["wrong_direction"]
    assert bad.sum() >= 6 and good.sum() == 0
