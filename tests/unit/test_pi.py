"""The PI cascade (and its oracle twin) against the formulas of docs/model.md, 'The PI cascade', evaluated here in
numpy.

The law, as the project reads the seed: ``PI(eps) = P eps + I (S_{t-1} + eps)``, ``S_t = S_{t-1} + eps``;
``i_q* = PI(omega_bar - omega; Pi, Ii)``, ``u_d = PI(-i_d; Pu, Iu)``, ``u_q = PI(i_q* - i_q; Pu, Iu)``; the
compensation ``u_d -= Ls omega i_q*``, ``u_q += Psi_pm omega``; the inverse Park transform; the voltage circle.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pmsm.loop.simulation import simulate
from pmsm.model.params import DriveConfig

PI_GAINS = (3.0, 0.00375, 20.0, 0.5)  # Pi, Ii, Pu, Iu (docs/model.md, 'The PI cascade')
M = DriveConfig().motor


def section_2_2(beliefs: np.ndarray, omega_bar: float, u_max: float = 100.0) -> np.ndarray:
    """u_t for each row [i_alpha, i_beta, omega, theta] of ``beliefs``, the integrators running from zero."""
    Pi, Ii, Pu, Iu = PI_GAINS
    S_w = S_d = S_q = 0.0
    out = np.empty((beliefs.shape[0], 2))
    for t, (ia, ib, w, th) in enumerate(beliefs):
        i_d = ia * math.cos(th) + ib * math.sin(th)
        i_q = ib * math.cos(th) - ia * math.sin(th)
        e_w = omega_bar - w
        iq_ref = Pi * e_w + Ii * (S_w + e_w)
        S_w += e_w
        e_d = -i_d
        u_d = Pu * e_d + Iu * (S_d + e_d)
        S_d += e_d
        e_q = iq_ref - i_q
        u_q = Pu * e_q + Iu * (S_q + e_q)
        S_q += e_q
        u_d -= M.Ls * w * iq_ref
        u_q += M.Psi_pm * w
        ua = u_d * math.cos(th) - u_q * math.sin(th)
        ub = u_d * math.sin(th) + u_q * math.cos(th)
        r = math.hypot(ua, ub)
        f = min(1.0, u_max / r) if r > 0 else 1.0
        out[t] = (ua * f, ub * f)
    return out


def test_one_step_by_hand():
    """theta = 0 (d-q = alpha-beta): every term written out."""
    ia, ib, w, wbar = 0.1, 0.2, 0.5, 1.0015
    e_w = wbar - w
    iq_ref = 3.0 * e_w + 0.00375 * e_w
    u_d = 20.0 * (-ia) + 0.5 * (-ia) - M.Ls * w * iq_ref
    u_q = 20.0 * (iq_ref - ib) + 0.5 * (iq_ref - ib) + M.Psi_pm * w
    assert iq_ref == pytest.approx(1.50638, abs=1e-5) and u_d == pytest.approx(-2.052610, abs=1e-6)
    assert u_q == pytest.approx(26.880253, abs=1e-6)
    np.testing.assert_allclose(section_2_2(np.array([[ia, ib, w, 0.0]]), wbar)[0], [u_d, u_q], rtol=1e-15)


def _columns(d: dict, names: tuple[str, ...]) -> np.ndarray:
    return np.column_stack([d[n] for n in names])


@pytest.mark.parametrize(
    ("controller", "state"),
    [
        ("pi", ("i_alpha_hat", "i_beta_hat", "omega_hat", "theta_hat")),
        ("oracle", ("i_alpha", "i_beta", "omega", "theta")),
    ],
)
def test_the_closed_loop_applies_section_2_2(controller, state):
    """pi acts on the belief, oracle on the true state; every input of a recorded run is the formula's."""
    for scenario, run in (("seed-ptheta-0.01", 0), ("seed-ptheta-10", 124)):
        tr = simulate(scenario, controller=controller, seed=0, run=run, horizon_s=0.25)
        d = tr.data
        u = _columns(d, ("u_alpha", "u_beta"))[:-1]
        expected = section_2_2(_columns(d, state)[:-1], tr.omega_bar[0])
        np.testing.assert_allclose(u, expected, rtol=1e-9, atol=1e-9)
        assert np.abs(u).max() > 1.0  # the test sees real voltages, not an idle loop


def test_the_voltage_circle_limits_the_pi_output():
    cfg = DriveConfig(limit={"kind": "circle", "u_max": 2.0})
    tr = simulate("seed-ptheta-1", controller="oracle", seed=0, horizon_s=0.05, config=cfg)
    d = tr.data
    u = _columns(d, ("u_alpha", "u_beta"))[:-1]
    expected = section_2_2(_columns(d, ("i_alpha", "i_beta", "omega", "theta"))[:-1], tr.omega_bar[0], u_max=2.0)
    np.testing.assert_allclose(u, expected, rtol=1e-9, atol=1e-9)
    r = np.hypot(u[:, 0], u[:, 1])
    assert np.all(r <= 2.0 + 1e-12) and np.isclose(r, 2.0).sum() >= 3  # the limit acts at the start
