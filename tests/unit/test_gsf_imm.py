"""The Gaussian sum over load IMMs (gsf-imm): one component is ekf-imm bit for bit, the component weights and
the mixture against Gaussian-sum updates over independent IMMs of filterpy's EKFs, merging mode by mode keeps
the moments, consistency where the truth is its own model, and option checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_ekf_load import _simulate_random_walk_load
from test_estimators import _band, wrap
from test_gsf import mixture_moments
from test_imm import _reference_imm, load_step_record

from pmsm.estimators import gsf, imm
from pmsm.estimators.gsf import _merge_imm, gaussian_sum_imm, gsf_imm_init, gsf_imm_step, make_imm_params
from pmsm.loop.simulation import estimate_offline, run_study
from pmsm.model.params import DriveConfig, coeffs
from pmsm.truth.scenarios import get_scenario

SWITCHING = {"p_up": 1e-3, "p_down": 1e-2, "mu_fast": 0.2}  # modes that switch within a short record
# gsf-imm's own IMM defaults (the walks and p_down are ekf-imm's), passed to ekf-imm to compare like with like
SUM_DEFAULTS = {
    "p_up": gsf.IMM_P_UP,
    "mu_fast": gsf.IMM_MU_FAST,
    "P0_load": gsf.IMM_P0_LOAD,
    "P0_load_fast": gsf.IMM_P0_LOAD_FAST,
}


@pytest.fixture(scope="module")
def step_data():
    """load-step's measured currents and voltages from 0.95 s to 1.1 s (the 0.5 N m step at sample 400)."""
    return load_step_record()


@pytest.mark.parametrize(
    ("scenario", "estimator"),
    [("seed-ptheta-1", gaussian_sum_imm(M=1)), ("seed-ptheta-0.01", "gsf-imm"), ("load-step", "gsf-imm")],
)  # one component; a prior narrower than split_sigma is one component too
def test_one_component_is_ekf_imm_bit_for_bit(step_data, scenario, estimator):
    y, u, _ = step_data
    opts = SUM_DEFAULTS
    xe, Pe, ne, ae = estimate_offline(
        y, u, estimator="ekf-imm", scenario=scenario, estimator_options=opts, return_aux=True
    )
    xg, Pg, ng, ag = estimate_offline(y, u, estimator=estimator, scenario=scenario, return_aux=True)
    np.testing.assert_array_equal(xg, xe)
    np.testing.assert_array_equal(Pg, Pe)
    np.testing.assert_array_equal(ng[1:], ne[1:])
    np.testing.assert_array_equal(ag[:, :2], ae[:, :2])  # the load's mean and variance
    assert np.all(ag[:, 2] == 0.0)  # no mirror hypothesis
    assert ae[-1, 0] == pytest.approx(0.5, abs=0.15)  # the record holds the step, which the load estimate follows


@pytest.mark.parametrize("options", [{}, SWITCHING, {"P0_load": 1e-6, "P0_load_fast": 1.0}])
def test_weights_follow_the_gaussian_sum_update_over_independent_imms(step_data, options):
    """No pruning or merging, the angle unknown (P_theta = 10, 5 components): each component is the IMM cycle
    written out over filterpy's EKFs (tests/unit/test_imm.py), its weight multiplied every sample by that IMM's
    likelihood ``sum_j c_j N(r_j; 0, S_j)`` and normalised (numpy); the bank's weights, mode probabilities,
    published belief and load moments agree with it."""
    y, u, x0 = step_data
    n = 300  # 250 samples before the step, 50 after
    y, u = np.ascontiguousarray(y[:n]), np.ascontiguousarray(u[:n])
    config = DriveConfig()
    P0 = np.diag([1e-4, 1e-4, 0.1, 10.0])
    M = 5
    p = make_imm_params(config, M=M, prune=0.0, merge_gate=0.0, **options)
    xh, Ph = np.empty(4), np.empty((4, 4))
    ws = gsf_imm_init(p, x0, P0, y[0], xh, Ph, np.zeros(1, dtype=np.uint64))
    X0, P0c, w0 = ws[0].copy(), ws[1].copy(), ws[2].copy()
    assert np.all(w0 > 0.01) and np.ptp(X0[:, 3]) > 3.0  # split over the circle
    refs = [_reference_imm(p.comp, X0[k, :4], P0c[k, :4, :4], y, u) for k in range(M)]
    xs = np.stack([r[0] for r in refs], axis=1)  # (n, M, 5)
    Ps = np.stack([r[1] for r in refs], axis=1)
    mus = np.stack([r[2] for r in refs], axis=1)  # (n, M, 2)
    logw = np.log(w0) + np.cumsum(np.log(np.stack([r[3] for r in refs], axis=1)), axis=0)
    w_ref = np.exp(logw - logw.max(axis=1, keepdims=True))
    w_ref /= w_ref.sum(axis=1, keepdims=True)
    seen = []
    for k in range(1, n):
        gsf_imm_step(p, xh, Ph, ws, u[k - 1], y[k])
        X, P, w, alive, (_, _, MU, _), _ = ws
        assert alive.all()
        np.testing.assert_allclose(w, w_ref[k], rtol=1e-7, atol=1e-12)
        np.testing.assert_allclose(MU, mus[k], rtol=1e-7, atol=1e-12)
        np.testing.assert_allclose(X[:, [0, 1, 2, 4]], xs[k][:, [0, 1, 2, 4]], rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(wrap(X[:, 3] - xs[k][:, 3]), 0.0, atol=1e-9)
        np.testing.assert_allclose(P, Ps[k], rtol=1e-6, atol=1e-12)
        m, C = mixture_moments(xs[k], Ps[k], w_ref[k])
        np.testing.assert_allclose(xh[:3], m[:3], rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(wrap(xh[3] - m[3]), 0.0, atol=1e-9)
        np.testing.assert_allclose(Ph, C[:4, :4], rtol=1e-6, atol=1e-12)
        seen.append(w.max())
    # the weights moved from near-uniform (0.2) as the data told the hypotheses apart (defaults: 0.23 to 0.82)
    assert min(seen) < 0.35 and max(seen) > 0.7, (min(seen), max(seen))


def test_merge_of_imm_components_matches_moments_mode_by_mode():
    """Two IMM components close in angle and speed (straddling the wrap at pi) become one: mode m's posterior
    is the moment-matched pair weighted by ``w_k mu_k,m``, its probability the pooled one, and the component's
    mixture the moments of all four mode posteriors; a third component pi away is kept apart."""
    rng = np.random.default_rng(9)
    base = np.array([0.1, 0.2, 1.0, math.pi - 0.01, 0.3])
    XM = base + 0.01 * rng.normal(size=(3, 2, 5))
    XM[1, :, 3] = -math.pi + 0.01 * rng.random(2)
    XM[2, :, 3] = 0.0
    PM = np.empty((3, 2, 5, 5))
    for k in range(3):
        for m in range(2):
            G = rng.normal(size=(5, 5))
            PM[k, m] = 0.01 * (G @ G.T) + 0.05 * np.eye(5)
    MU = np.array([[0.9, 0.1], [0.6, 0.4], [0.5, 0.5]])
    w = np.array([0.3, 0.5, 0.2])
    X, P = np.empty((3, 5)), np.empty((3, 5, 5))
    for k in range(3):
        X[k], P[k] = mixture_moments(XM[k], PM[k], MU[k])
    pooled = np.outer(w[:2], np.ones(2)) * MU[:2]  # (component, mode) weights of the pair
    want_mu = pooled.sum(axis=0) / w[:2].sum()
    want_modes = [mixture_moments(XM[:2, m], PM[:2, m], pooled[:, m] / pooled[:, m].sum()) for m in range(2)]
    want = mixture_moments(XM[:2].reshape(4, 5), PM[:2].reshape(4, 5, 5), pooled.ravel() / pooled.sum())
    alive = np.ones(3, dtype=bool)
    XM2, PM2, MU2, X2, P2, w2 = XM.copy(), PM.copy(), MU.copy(), X.copy(), P.copy(), w.copy()
    _merge_imm(X2, P2, w2, alive, 1.0, np.empty(5), XM2, PM2, MU2, imm.imm_work())
    assert list(alive) == [True, False, True]
    assert w2[0] == pytest.approx(0.8) and w2[1] == 0.0
    np.testing.assert_allclose(MU2[0], want_mu, atol=1e-14)
    for m in range(2):
        np.testing.assert_allclose(wrap(XM2[0, m] - want_modes[m][0]), 0.0, atol=1e-14)
        np.testing.assert_allclose(PM2[0, m], want_modes[m][1], atol=1e-14)
    np.testing.assert_allclose(wrap(X2[0] - want[0]), 0.0, atol=1e-14)
    np.testing.assert_allclose(P2[0], want[1], atol=1e-13)
    np.testing.assert_array_equal(XM2[2], XM[2])
    np.testing.assert_array_equal(X2[2], X[2])


def test_gsf_imm_is_consistent_where_its_model_is_the_truth(step_data):
    """The truth is the filter's own model: the angle drawn from the prior (P_theta = 1, so the prior is
    split into 9 components), the initial load mode from ``mu0`` and the load from that mode's prior
    (``P0_load`` 1e-6 or ``P0_load_fast`` 1 (N m)^2, the defaults), and a load walk whose variance switches
    between q_slow and q_fast along the Markov chain of the IMM (``SWITCHING``: about two jumps per run), in
    open loop under a recorded voltage. The NEES over all 5 states of the mixture's moments, time-averaged per
    run, has its mean over 100 runs of 0.25 s in the 99 % CLT band (test_estimators._band), as does the load's
    alone. (The IMM and the Gaussian sum are approximations of the exact posterior; these are the measured
    margins at seed 8, not a proof.)"""
    _, u_rec, _ = step_data
    config = DriveConfig()
    co = coeffs(config)
    p = make_imm_params(config, **SWITCHING)
    sc = get_scenario("seed-ptheta-1")
    steps, runs = 2000, 100
    u = np.ascontiguousarray(np.tile(u_rec[:-1], (2, 1))[:steps])
    rng = np.random.default_rng(8)
    modes = np.empty((runs, steps), dtype=int)
    modes[:, 0] = rng.random(runs) < SWITCHING["mu_fast"]
    Pi = p.comp.Pi
    for k in range(1, steps):
        modes[:, k] = np.where(rng.random(runs) < Pi[modes[:, k - 1], 1], 1, 0)
    q = np.where(modes == 1, p.comp.models[1].q_load, p.comp.models[0].q_load)
    P0_load = np.where(modes[:, 0] == 1, p.comp.models[1].P0_load, p.comp.models[0].P0_load)  # the mode's prior
    X, Y = _simulate_random_walk_load(co, config, sc.x0, sc.P0, q, P0_load, u, runs, rng)
    assert np.mean(np.diff(modes, axis=1) == 1) * steps > 1.0  # jumps happen
    nees5, nees_load = np.empty(runs), np.empty(runs)
    xh, Ph = np.empty(4), np.empty((4, 4))
    for r in range(runs):
        ws = gsf_imm_init(p, sc.x0, sc.P0, Y[r, 0], xh, Ph, np.zeros(1, dtype=np.uint64))
        s5 = s1 = 0.0
        for k in range(1, steps):
            gsf_imm_step(p, xh, Ph, ws, u[k - 1], Y[r, k])
            alive = ws[3]
            m, C = mixture_moments(ws[0][alive], ws[1][alive], ws[2][alive])
            e = X[r, k] - m
            e[3] = wrap(e[3])
            s5 += e @ np.linalg.solve(C, e)
            s1 += e[4] ** 2 / C[4, 4]
        nees5[r] = s5 / (steps - 1)
        nees_load[r] = s1 / (steps - 1)
    lo, hi = _band(5, runs)
    assert lo < nees5.mean() < hi, nees5.mean()
    lo, hi = _band(1, runs)
    assert lo < nees_load.mean() < hi, nees_load.mean()


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"M": 0}, r"M in \[1, 10000\]"),
        ({"M": 2.5}, r"M \(the number of components\) must be an integer, got 2.5"),
        ({"merge_every": 0}, "merge_every .* integer >= 1"),
        ({"q_slow": -1.0}, "q_slow"),
        ({"q_fast": 1e-12, "q_slow": 1e-10}, "q_fast"),
        ({"p_up": 1.0}, "p_up"),
        ({"mu_fast": math.nan}, "mu_fast"),
        ({"P0_load": 0.0}, "P0_load"),
        ({"P0_load_fast": math.inf}, "P0_load_fast"),
    ],
)
def test_bad_gsf_imm_options_are_refused_in_one_line(options, message):
    with pytest.raises(ValueError, match=message) as e:
        gaussian_sum_imm(**options)
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match=message):
        run_study("load-step", estimator="gsf-imm", runs=1, horizon_s=0.01, estimator_options=options)


@pytest.mark.parametrize(
    ("scenario", "first", "runs"),
    [("seed-ptheta-10", 13, 1), ("seed-ptheta-10", 107, 1), ("seed-ptheta-10", 124, 1), ("load-constant", 0, 5)],
)
def test_gsf_imm_keeps_the_runs_ekf_imm_loses(scenario, first, runs):
    """PI, seed 0: runs in which the single IMM turns backwards (at P_theta = 10 it locks onto the mirror; on
    load-constant it explains the load by an angle error: 4 of runs 0 to 4) keep their direction and lock
    with the Gaussian sum over IMMs (docs/load.md, 'gsf-imm')."""
    kw = dict(controller="pi", runs=runs, seed=0, first_run=first, threads=1)
    single = run_study(scenario, estimator="ekf-imm", **kw).per_run
    summed = run_study(scenario, estimator="gsf-imm", **kw).per_run
    assert single["wrong_direction"].sum() == (1 if runs == 1 else 4)
    assert summed["wrong_direction"].sum() == 0 and summed["lost_lock"].sum() == 0
