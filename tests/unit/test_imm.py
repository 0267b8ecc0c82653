"""The IMM load estimator (ekf-imm): against an independent IMM over filterpy's 5-state EKFs, option checks,
and what it is for: a load step followed as the load-aware EKF follows it, no load as the EKF sees it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats
from test_ekf_load import filterpy_load_step, make_filterpy_load_ekf
from test_estimators import wrap

from pmsm.estimators.imm import EKF_IMM, make_params
from pmsm.loop.engine import offline_kernel
from pmsm.loop.simulation import simulate
from pmsm.model.params import DriveConfig
from pmsm.plugins.contracts import AUX


@pytest.fixture(scope="module")
def step_data():
    return load_step_record()


def load_step_record():
    """A closed-loop run of load-step (0.5 N m at 1 s) from 0.95 s to 1.1 s: the measured currents, the
    applied voltages (the last row, never applied, set to 0) and ekf-load's belief at 0.95 s."""
    d = simulate("load-step", estimator="ekf-load", seed=4, horizon_s=1.1).data
    k0 = int(0.95 / 125e-6)
    y = np.column_stack([d["y_alpha"], d["y_beta"]])[k0:]
    u = np.column_stack([d["u_alpha"], d["u_beta"]])[k0:]
    u[-1] = 0.0
    x0 = np.array([d["i_alpha_hat"][k0], d["i_beta_hat"][k0], d["omega_hat"][k0], d["theta_hat"][k0]])
    return y, u, x0


def _reference_imm(p, x0, P0, y, u):
    """Bar-Shalom's IMM cycle written out over filterpy's EKFs (mixing, filtering, mode update, output).

    Returns the mixture's means (N, 5) and covariances (N, 5, 5), the mode probabilities (N, 2) and the
    likelihood of each sample under the whole IMM, ``sum_j c_j N(r_j; 0, S_j)`` (N,; 1 at the prior)."""
    config = DriveConfig()
    models = [make_filterpy_load_ekf(x0, P0, config, m.q_load, m.P0_load) for m in p.models]
    mu = p.mu0.copy()
    Pi = p.Pi

    def mixture(xs, Ps, w):
        ref = xs[0][3]
        d = [x - xs[0] for x in xs]
        for di in d:
            di[3] = wrap(di[3])
        x = xs[0] + sum(wk * dk for wk, dk in zip(w, d, strict=True))
        x[3] = wrap(ref + sum(wk * dk[3] for wk, dk in zip(w, d, strict=True)))
        P = np.zeros((5, 5))
        for wk, xk, Pk in zip(w, xs, Ps, strict=True):
            e = xk - x
            e[3] = wrap(e[3])
            P += wk * (Pk + np.outer(e, e))
        return x, P

    out_x, out_P, out_mu, out_lik = (
        [mixture([f.x.ravel() for f in models], [f.P for f in models], mu)[0]],
        [],
        [mu.copy()],
        [1.0],
    )
    out_P.append(mixture([f.x.ravel() for f in models], [f.P for f in models], mu)[1])
    for k in range(1, y.shape[0]):
        c = Pi.T @ mu
        xs = [f.x.ravel().copy() for f in models]
        Ps = [f.P.copy() for f in models]
        lik = np.empty(2)
        for j, f in enumerate(models):
            x0j, P0j = mixture(xs, Ps, Pi[:, j] * mu / c[j])
            f.x, f.P = x0j.reshape(5, 1), P0j
            filterpy_load_step(f, u[k - 1], y[k])
            lik[j] = stats.multivariate_normal(np.zeros(2), f.S).pdf(f.y.ravel())
        mu = c * lik / (c @ lik)
        x, P = mixture([f.x.ravel() for f in models], [f.P for f in models], mu)
        out_x.append(x)
        out_P.append(P)
        out_mu.append(mu.copy())
        out_lik.append(c @ lik)
    return np.array(out_x), np.array(out_P), np.array(out_mu), np.array(out_lik)


@pytest.mark.parametrize(
    "options", [{}, {"p_up": 1e-2, "p_down": 0.05, "mu_fast": 0.2}, {"P0_load": 1e-6, "P0_load_fast": 1.0}]
)
def test_ekf_imm_matches_an_imm_over_filterpy_ekfs(step_data, options):
    y, u, x0 = step_data
    p = make_params(DriveConfig(), **options)
    P0 = np.diag([1e-4, 1e-4, 0.1, 0.01])  # the belief just before the step, as a prior
    n = y.shape[0]
    xh, Ph, nis, aux = np.empty((n, 4)), np.empty((n, 4, 4)), np.empty(n), np.empty((n, len(AUX)))
    offline_kernel(EKF_IMM)(p, x0, P0, np.ascontiguousarray(y), np.ascontiguousarray(u), 0, xh, Ph, nis, aux)
    xf, Pf, mu, _ = _reference_imm(p, x0, P0, y, u)
    np.testing.assert_allclose(xh[:, :3], xf[:, :3], rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(wrap(xh[:, 3] - xf[:, 3]), 0.0, atol=1e-9)
    np.testing.assert_allclose(Ph, Pf[:, :4, :4], rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(aux[:, 0], xf[:, 4], rtol=1e-8, atol=1e-9)  # T_L_hat
    np.testing.assert_allclose(aux[:, 1], Pf[:, 4, 4], rtol=1e-7, atol=1e-12)  # var_T_L
    assert np.all(np.isfinite(nis[1:]))
    if not options:  # the defaults: the step (at sample 400) moved the fast mode from under 0.05 to over 0.5
        step = int(0.05 / 125e-6)
        assert mu[step - 1, 1] < 0.05 and mu[step:, 1].max() > 0.5
        assert aux[-1, 0] == pytest.approx(0.5, abs=0.15)  # and the load estimate followed the 0.5 N m step


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"q_slow": -1.0}, "q_slow"),
        ({"q_fast": 1e-12, "q_slow": 1e-10}, "q_fast"),
        ({"p_up": 1.0}, "p_up"),
        ({"p_down": math.nan}, "p_down"),
        ({"mu_fast": 2.0}, "mu_fast"),
        ({"P0_load": 0.0}, "P0_load"),
        ({"P0_load_fast": -1.0}, "P0_load_fast"),
        ({"p_up": True}, "p_up"),
    ],
)
def test_bad_imm_options_are_refused_in_one_line(options, message):
    with pytest.raises(ValueError, match=message) as e:
        make_params(DriveConfig(), **options)
    assert "\n" not in str(e.value)


def test_imm_costs_less_than_ekf_load_without_a_load_and_follows_a_step_better():
    """What the IMM is for, on the tuning seed (1000, where its defaults were chosen; 20 runs, PI): without a
    load it pays less than half of what the single random walk of ekf-load pays, and after a 0.5 N m step it
    follows the load with a lower loss still (its tuning runs: 405 and 1,611; ekf-load at seed 0, 50 runs:
    1,570 and 2,749)."""
    from pmsm.loop.simulation import run_study

    def loss(scenario, estimator):
        r = run_study(scenario, estimator=estimator, controller="pi", runs=20, seed=1000, threads=2)
        assert r.per_run["wrong_direction"].sum() == 0
        return r.summary["loss_mean"]

    assert loss("seed-ptheta-0.01", "ekf-imm") < 0.5 * loss("seed-ptheta-0.01", "ekf-load")
    assert loss("load-step", "ekf-imm") < 0.8 * loss("load-step", "ekf-load")
