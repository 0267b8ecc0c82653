"""The posterior Cramér-Rao bound: the covariance-form recursion against the Kalman filter (linear-Gaussian
limit) and against Tichavsky's information form computed directly in numpy, on random models and on the
drive's own trajectories; the singular Q; the bound against the EKF's measured error; reproducibility."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import EASY
from hypothesis import given
from hypothesis import strategies as st

from pmsm.loop.simulation import run_study, simulate
from pmsm.model.dynamics import jacobian_A
from pmsm.model.params import DriveConfig, NoiseModel, coeffs
from pmsm.studies.bound import (
    VARYING,
    crb_recursion,
    information_weight,
    initial_bound,
    posterior_crb,
    spread_information,
)
from pmsm.truth.scenarios import get_scenario

C = np.hstack([np.eye(2), np.zeros((2, 2))])
SEED_Q = DriveConfig().noise.Q_array
SEED_R = DriveConfig().noise.R_array


def random_spd(rng, n, scale=1.0):
    M = rng.normal(size=(n, n))
    return scale * (M @ M.T / n + 0.1 * np.eye(n))


def kalman_covariances(A, Q, R, P0):
    """The textbook Kalman covariance recursion: P- = A P A' + Q, P = P- - P- C' (C P- C' + R)^-1 C P-."""
    P = P0.copy()
    out = [P]
    for At in A:
        Pp = At @ P @ At.T + Q
        P = Pp - Pp @ C.T @ np.linalg.solve(C @ Pp @ C.T + R, C @ Pp)
        out.append(P)
    return np.array(out)


def information_form(A_bar, D11, Q, R, J0):
    """Tichavsky et al. (1998), eq. (21), with D12 = -A_bar' Q^-1 and D22 = Q^-1 + C' R^-1 C; returns J^-1."""
    Qi = np.linalg.inv(Q)
    D22 = Qi + C.T @ np.linalg.inv(R) @ C
    J = J0
    out = [np.linalg.inv(J)]
    for At, D in zip(A_bar, D11, strict=True):
        D12 = -At.T @ Qi
        J = D22 - D12.T @ np.linalg.solve(J + D, D12)
        out.append(np.linalg.inv(J))
    return np.array(out)


def test_linear_gaussian_bound_is_the_kalman_covariance():
    """With A deterministic (V = 0) the bound is the Kalman filter's error covariance, for the seed's
    near-singular Q and for a random full one."""
    rng = np.random.default_rng(0)
    A = np.eye(4) + 0.05 * rng.normal(size=(300, 4, 4))
    for Q in (SEED_Q, random_spd(rng, 4, 1e-3)):
        P0 = random_spd(rng, 4, 1e-2)
        B = crb_recursion(A, np.zeros_like(A), Q, SEED_R, P0)
        K = kalman_covariances(A, Q, SEED_R, P0)
        scale = np.abs(K).max(axis=(1, 2))[:, None, None]
        assert np.max(np.abs(B - K) / scale) < 1e-10


def test_covariance_form_equals_the_information_form_on_random_models():
    """A random V (rank 2, like a spread in two entries of A) and a well-conditioned random Q: both forms agree."""
    rng = np.random.default_rng(1)
    n = 200
    A_bar = np.eye(4) + 0.1 * rng.normal(size=(n, 4, 4))
    F = 3.0 * rng.normal(size=(n, 4, 2))
    V = F @ F.transpose(0, 2, 1)
    Q, R, P0 = random_spd(rng, 4, 1e-2), random_spd(rng, 2, 1e-2), random_spd(rng, 4, 1.0)
    B = crb_recursion(A_bar, V, Q, R, P0)
    D11 = A_bar.transpose(0, 2, 1) @ np.linalg.inv(Q) @ A_bar + V
    ref = information_form(A_bar, D11, Q, R, np.linalg.inv(P0))
    assert np.max(np.abs(B - ref) / np.abs(ref).max(axis=(1, 2))[:, None, None]) < 1e-9


def _independent_bound(scenario, config, runs, horizon_s):
    """The bound from scratch: each run's truth by ``simulate``, its Jacobians by ``jacobian_A``,
    D11 = mean(A' Q^-1 A) and D12 = -mean(A)' Q^-1 summed directly, the information recursion from
    J_0 = P0^-1 + C' R^-1 C (the prior and y_0). Also the loop EKF's per-step squared errors."""
    co = coeffs(config)
    Q, R = config.noise.Q_array, config.noise.R_array
    Qi = np.linalg.inv(Q)
    A_all, err = [], []
    for run in range(runs):
        tr = simulate(scenario, seed=0, run=run, horizon_s=horizon_s, config=config)
        x = np.column_stack([tr.data[c] for c in ("i_alpha", "i_beta", "omega", "theta")])
        xh = np.column_stack([tr.data[c] for c in ("i_alpha_hat", "i_beta_hat", "omega_hat", "theta_hat")])
        A_all.append([jacobian_A(co, xt) for xt in x[:-1]])
        e = xh - x
        e[:, 3] = (e[:, 3] + np.pi) % (2 * np.pi) - np.pi
        err.append(e**2)
    A_all = np.array(A_all)  # (runs, N, 4, 4)
    D11 = np.mean(A_all.transpose(0, 1, 3, 2) @ Qi @ A_all, axis=0)
    P0 = get_scenario(scenario).P0
    J0 = np.linalg.inv(P0) + C.T @ np.linalg.inv(R) @ C
    A_mean = A_all.mean(axis=0)
    entries = np.stack([A_all[:, :, r, c] for r, c in VARYING], axis=-1)  # (runs, N, 7)
    d = entries - entries.mean(axis=0)
    A_cov = np.einsum("rtp,rtq->tpq", d, d) / runs
    return information_form(A_mean, D11, Q, R, J0), np.mean(err, axis=0), A_mean, A_cov, D11


def test_bound_on_closed_loop_trajectories_matches_a_direct_information_form():
    """The Q(4,4) handling: with Q(4,4) = 1e-4 the information form is well conditioned, and the library's
    covariance form (Welford moments over 8 groups, V on the current and speed rows only) agrees with it."""
    config = DriveConfig(noise=NoiseModel(Q=[0.0013, 0.0013, 5e-6, 1e-4], R=[0.0006, 0.0006]))
    runs, horizon = 24, 0.02
    res = posterior_crb(EASY, runs=runs, horizon_s=horizon, config=config, threads=2)
    ref, mse, A_mean, A_cov, D11 = _independent_bound(EASY, config, runs, horizon)
    assert res.B.shape == ref.shape == (161, 4, 4)
    np.testing.assert_allclose(res.A_bar, A_mean, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(res.A_cov, A_cov, rtol=1e-9, atol=1e-12 * np.abs(A_cov).max())
    Qi = np.linalg.inv(config.noise.Q_array)
    D11_lib = res.A_bar.transpose(0, 2, 1) @ Qi @ res.A_bar + res.V
    assert np.max(np.abs(D11_lib - D11) / np.abs(D11).max(axis=(1, 2))[:, None, None]) < 1e-12
    rel = np.abs(res.B - ref) / np.abs(ref).max(axis=(1, 2))[:, None, None]
    assert rel.max() < 1e-8
    np.testing.assert_allclose(res.mse, mse, rtol=1e-10, atol=1e-16)


def test_a_singular_q_and_p0_and_the_seed_q_as_their_limit():
    """A singular Q (Q(4,4) = 0) and a singular P0 give a finite PSD bound; the seed's Q(4,4) = 1e-10 (where
    Q^-1 holds 1e10) lies above it by no more than the angle noise accumulated, t * 1e-10, and never below
    (more process noise, less information): the covariance form is continuous at the singular limit."""
    rng = np.random.default_rng(2)
    n = 400
    co = coeffs(DriveConfig())
    x = rng.normal(size=(n, 4)) * [0.3, 0.3, 1.0, 3.0]
    A_bar = np.array([jacobian_A(co, xt) for xt in x])
    F = 0.05 * rng.normal(size=(n, 4, 3))
    V = F @ F.transpose(0, 2, 1)
    Q0 = SEED_Q.copy()
    Q0[3, 3] = 0.0
    P0 = np.diag([0.01, 0.01, 0.01, 0.0])
    B_seed = crb_recursion(A_bar, V, SEED_Q, SEED_R, P0)
    B_zero = crb_recursion(A_bar, V, Q0, SEED_R, P0)
    assert np.all(np.isfinite(B_zero))
    assert min(np.linalg.eigvalsh(B).min() for B in B_zero) > -1e-15
    diff = B_seed - B_zero
    t = np.arange(n + 1)
    assert np.all(np.linalg.eigvalsh(diff) > -1e-15)
    assert np.all(np.abs(diff).max(axis=(1, 2)) <= 1.01 * t * SEED_Q[3, 3] + 1e-18)
    assert diff[-1, 3, 3] > 0.5 * n * SEED_Q[3, 3]  # and the angle noise does enter


def test_information_weight():
    np.testing.assert_allclose(information_weight(SEED_Q), np.diag(1 / np.diag(SEED_Q)[:3]), rtol=1e-14)
    rng = np.random.default_rng(3)
    Q = random_spd(rng, 4)
    np.testing.assert_allclose(information_weight(Q), np.linalg.inv(Q)[:3, :3], rtol=1e-10)
    Q0 = SEED_Q.copy()
    Q0[3, 3] = 0.0  # exact angle model: the limit of the Schur complement is Q_ss^-1
    np.testing.assert_allclose(information_weight(Q0), np.diag(1 / np.diag(SEED_Q)[:3]), rtol=1e-14)
    with pytest.raises(ValueError, match="process noise on the current and speed rows") as e:
        information_weight(np.diag([0.0013, 0.0, 5e-6, 1e-10]))
    assert "\n" not in str(e.value)


@given(st.lists(st.floats(-50, 50), min_size=4, max_size=4))
def test_only_the_listed_entries_of_a_vary(x):
    """V needs Q^-1 only where A varies: the entries outside VARYING are the constants, theta's row included."""
    co = coeffs(DriveConfig())
    A, A0 = jacobian_A(co, np.array(x)), jacobian_A(co, np.zeros(4))
    mask = np.ones((4, 4), dtype=bool)
    for r, c in VARYING:
        mask[r, c] = False
    np.testing.assert_array_equal(A[mask], A0[mask])
    np.testing.assert_array_equal(A[3], [0.0, 0.0, co.dt, 1.0])


def test_initial_bound_is_the_prior_updated_with_y0():
    P0 = get_scenario("seed-ptheta-10").P0
    J0 = np.linalg.inv(P0) + C.T @ np.linalg.inv(SEED_R) @ C
    np.testing.assert_allclose(initial_bound(P0, SEED_R), np.linalg.inv(J0), rtol=1e-12, atol=1e-18)


@pytest.fixture(scope="module")
def easy_bound():
    """PI + EKF, easy scenario: 300 runs of 0.25 s with seed 1, the bound and the study on the same runs."""
    kw = {"runs": 300, "horizon_s": 0.25, "seed": 1, "threads": 2}
    return posterior_crb(EASY, **kw), run_study(EASY, estimator="ekf", controller="pi", **kw)


def test_ekf_error_is_not_below_the_bound(easy_bound):
    """The EKF's time-averaged MSE (t = 1..N, from the engine's own per-run RMSE) is at least the bound's
    time-averaged variance, up to 3 standard errors of the runs' mean; the bound's own Monte Carlo error
    (jackknife) is far smaller and is added."""
    res, study = easy_bound
    for name, k in (("omega", 2), ("theta", 3)):
        per_run = study.per_run[f"rmse_{name}"] ** 2
        mse, sem = per_run.mean(), per_run.std(ddof=1) / math.sqrt(per_run.size)
        bound = res.figures[f"rmse_{name}_bound"] ** 2
        bound_se = 2 * res.figures[f"rmse_{name}_bound"] * res.figures_se[f"rmse_{name}_bound"]
        assert bound_se < 0.05 * sem
        assert mse >= bound - 3 * math.hypot(sem, bound_se), name
        # the bound's run loop is the engine's: the same runs give the same error, to rounding
        assert res.figures[f"rmse_{name}"] == pytest.approx(study.summary[f"rmse_{name}"], rel=1e-12)
        assert res.figures[f"rmse_{name}"] == pytest.approx(math.sqrt(np.mean(res.mse[1:, k])), rel=1e-14)


def test_the_ekf_reaches_the_kalman_covariance_along_the_truth(easy_bound):
    """The diagnostic that explains the gap to the bound: in the easy scenario the EKF's RMSE equals the root
    mean Kalman variance along each run's true trajectory within 2 standard errors, and the bound lies below
    both (Jensen: the bound averages the information over runs, not the covariance)."""
    res, _ = easy_bound
    f, se = res.figures, res.figures_se
    for name in ("omega", "theta"):
        assert abs(f[f"rmse_{name}"] - f[f"rmse_{name}_riccati"]) < 2 * se[f"rmse_{name}"], name
        assert f[f"rmse_{name}_bound"] <= f[f"rmse_{name}_riccati"], name


def test_bound_does_not_depend_on_threads():
    a = posterior_crb(EASY, runs=19, horizon_s=0.01, threads=1)
    b = posterior_crb(EASY, runs=19, horizon_s=0.01, threads=2)
    np.testing.assert_array_equal(a.B, b.B)
    np.testing.assert_array_equal(a.mse, b.mse)
    np.testing.assert_equal((a.figures, a.figures_se), (b.figures, b.figures_se))  # NaN == NaN here


def test_result_table_and_summary():
    res = posterior_crb("seed-ptheta-10", runs=9, horizon_s=0.3, threads=2)
    cols = res.columns()
    assert list(cols)[:3] == ["t", "rmse_omega_bound", "rmse_theta_bound"]
    assert {"var_omega_bound", "var_theta_bound", "rmse_omega_estimator", "rmse_theta_estimator"} <= set(cols)
    assert all(v.shape == (2401,) for v in cols.values())
    assert cols["var_theta_bound"][0] == pytest.approx(10.0)  # y_0 holds no angle information
    np.testing.assert_allclose(cols["rmse_theta_bound"] ** 2, cols["var_theta_bound"], rtol=1e-15)
    s = res.summary()
    assert s["runs"] == 9 and s["used_runs"] == 9 and s["diverged"] == 0 and s["model_is_truth"]
    assert math.isfinite(s["rmse_theta_bound_settled"]) and math.isfinite(s["rmse_theta_bound_settled_se"])
    assert not posterior_crb("load-step", runs=2, horizon_s=0.01).model_is_truth


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"runs": 0}, "runs must be a positive integer"),
        ({"threads": 0}, "threads must be a positive integer"),
        ({"controller": "nope"}, "unknown controller 'nope'"),
        ({"estimator": "nope"}, "unknown estimator 'nope'"),
        ({"horizon_s": -1.0}, "horizon must be a positive number"),
        ({"seed": -1}, "seed must be an integer"),
    ],
)
def test_bad_arguments_are_one_line_errors(kwargs, message):
    with pytest.raises(ValueError, match=message) as e:
        posterior_crb(EASY, **{"runs": 2, "horizon_s": 0.01, **kwargs})
    assert "\n" not in str(e.value)


def test_cli_bound_writes_the_table_and_reports(capsys, tmp_path):
    from pmsm.cli import main

    out = tmp_path / "bound.csv"
    with pytest.raises(SystemExit) as exc:
        main(["bound", "--scenario", EASY, "--runs", "5", "--horizon", "0.01", "--out", str(out), "--json"])
        raise SystemExit(0)
    assert exc.value.code in (0, None)
    import json

    summary = json.loads(capsys.readouterr().out)
    assert summary["runs"] == 5 and summary["scenario"] == EASY and summary["estimator"] == "ekf"
    header = out.read_text().splitlines()[0].split(",")
    assert header[:3] == ["t", "rmse_omega_bound", "rmse_theta_bound"]
    assert len(out.read_text().splitlines()) == 1 + 81
    ref = posterior_crb(EASY, runs=5, horizon_s=0.01)
    assert summary["rmse_theta_bound"] == ref.figures["rmse_theta_bound"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--out", "b.txt"], "--out b.txt: use a .csv, .parquet or .mat file name"),
        (["--runs", "0"], "--runs must be a positive integer"),
        (["--threads", "0"], "--threads must be a positive integer"),
        (["--scenario", "nope"], "unknown scenario 'nope'"),
        (["--estimator", "nope", "--horizon", "0.01"], "unknown estimator 'nope'"),
        (["--runs", "x"], "--runs takes a whole number, got 'x'"),
    ],
)
def test_cli_bound_errors_are_one_line_with_exit_2(capsys, argv, message):
    from pmsm.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["bound", "--runs", "2", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_spread_information_by_entries():
    """V from the entries' covariance: all entries give the result's V, none gives 0, and V is additive over
    entries whose spreads are uncorrelated (here: a diagonal covariance)."""
    rng = np.random.default_rng(4)
    W = information_weight(SEED_Q)
    G = rng.normal(size=(5, len(VARYING), len(VARYING)))
    A_cov = G @ G.transpose(0, 2, 1)
    V = spread_information(A_cov, W)
    # the definition, entry by entry: V_jk = sum_pq W[r_p, r_q] cov_pq [c_p == j] [c_q == k]
    ref = np.zeros_like(V)
    for p, (rp, cp) in enumerate(VARYING):
        for q, (rq, cq) in enumerate(VARYING):
            ref[:, cp, cq] += W[rp, rq] * A_cov[:, p, q]
    np.testing.assert_allclose(V, ref, rtol=1e-13)
    assert np.all(spread_information(A_cov, W, ()) == 0.0)
    D = np.einsum("tpp->tp", A_cov)[:, :, None] * np.eye(len(VARYING))
    parts = sum(spread_information(D, W, (e,)) for e in VARYING)
    np.testing.assert_allclose(parts, spread_information(D, W), rtol=1e-13)


def test_docs_tables_and_quoted_figures_follow_from_the_stored_results():
    """docs/bound.md's tables are rendered from docs/results/bound.json, and every figure its prose quotes is
    recomputed here from the stored results."""
    import json
    import re
    import runpy
    from pathlib import Path

    import pyarrow.parquet as pq

    root = Path(__file__).resolve().parents[2]
    study = runpy.run_path(str(root / "examples" / "bound_study.py"))  # the script's functions, not its main
    data = json.loads((root / "docs/results/bound.json").read_text())
    text = (root / "docs/bound.md").read_text()

    def block(name):
        return re.search(rf"<!-- {name}:begin -->\n(.*?)\n<!-- {name}:end -->", text, re.S).group(1)

    assert block("bound-table") == study["table"](data["records"])
    assert block("bound-singular-q") == study["singular_table"](data["singular_q"])
    assert data["runs"] == 2000 and all(r["used_runs"] == 2000 for r in data["records"])
    r = {(x["scenario"], x["estimator"]): x for x in data["records"]}
    easy, mid, hard = "seed-ptheta-0.01", "seed-ptheta-1", "seed-ptheta-10"
    good = [(easy, "ekf"), (easy, "gsf"), (mid, "gsf"), (hard, "gsf")]  # no wrong-direction run
    assert all(r[c]["wrong_direction"] == 0 for c in good)
    reading = block("bound-reading")
    eff = [r[c]["efficiency_omega"] for c in good]
    assert f"{min(eff):.2f} to {max(eff):.2f} in ω" in reading
    rm = [r[c]["rmse_omega"] for c in good]
    assert f"(RMSE {min(rm):.3f}-{max(rm):.3f}\nagainst a bound of {r[easy, 'ekf']['rmse_omega_bound']:.3f})" in reading
    e1, e10 = r[mid, "ekf"], r[hard, "ekf"]
    assert f"EKF's {e1['efficiency_omega']:.2g} and {e10['efficiency_omega']:.3g}" in reading
    assert f"({e1['wrong_direction']} and {e10['wrong_direction']} of the 2,000)" in reading

    def gap(c, sfx):
        return round(100 * (1 - r[c][f"rmse_theta_bound{sfx}"] / r[c][f"rmse_theta{sfx}"]))

    settled, whole = [gap(c, "_settled") for c in good], [gap(c, "") for c in good]
    assert f"{min(settled)}-{max(settled)}% below\nthose same filters" in reading
    assert f"({min(whole)}-{max(whole)}% over the whole horizon)" in reading
    assert f"(NEES {r[easy, 'ekf']['nees_mean']:.2f})" in reading
    for c in ((easy, "ekf"), (mid, "gsf"), (hard, "gsf")):
        pair = f"{r[c]['rmse_theta_settled']:.4f} against {r[c]['rmse_theta_riccati_settled']:.4f}"
        assert pair in " ".join(reading.split()), pair
    assert (
        f"is {e10['efficiency_theta_settled']:.2g} times the bound after 0.25 s ({e10['rmse_theta_settled']:.3f}"
        in (" ".join(reading.split()))
    )
    g1, g10 = r[mid, "gsf"]["efficiency_theta"], r[hard, "gsf"]["efficiency_theta"]
    assert f"efficiency ({g1:.3g}, {g10:.2g})" in reading
    flat = " ".join(text.split())
    e = r[easy, "ekf"]
    assert (
        f"EKF {e['rmse_theta_settled']:.4f}, diagnostic {e['rmse_theta_riccati_settled']:.4f}, "
        f"bound {e['rmse_theta_bound_settled']:.4f}" in flat
    )
    sp = data["spread"]
    assert f"(by {sp['i_d_spread_A']:.3f} A," in flat
    assert (
        f"is {sp['all']['rmse_theta']:.4f} with the spread of all seven varying entries, "
        f"{sp['only_A23']['rmse_theta']:.4f} with that of `A_23` alone, {sp['all_but_A23']['rmse_theta']:.4f} "
        f"with all but `A_23` and {sp['none']['rmse_theta']:.4f} with none" in flat
    )
    loops = [
        abs(r[sc, "gsf"][k] / r[sc, "ekf"][k] - 1)
        for sc in (easy, mid, hard)
        for k in ("rmse_omega_bound", "rmse_theta_bound", "rmse_theta_bound_settled")
    ]
    assert max(loops) < 0.01 and "agree to within 1%" in flat
    rel_se = max(x[f"{k}_se"] / x[k] for x in data["records"] for k in ("rmse_omega_bound", "rmse_theta_bound"))
    assert rel_se < 0.003 and "at most 0.3% of the bound" in flat
    walls = [x["wall_s"] for x in data["records"]]
    assert f"{min(walls):.0f}-{max(walls):.0f} s for 2,000 runs" in flat
    t = pq.read_table(root / "docs/results/bound_curves.parquet").to_pydict()
    th = [b for s_, e_, tt, b in zip(t["scenario"], t["estimator"], t["t"], t["rmse_theta_bound"], strict=True)
          if (s_, e_) == (hard, "ekf") and abs(tt - 0.01) < 1e-9]  # fmt: skip
    assert th[0] < 0.3 and "below 0.3 rad within 10 ms (80 samples)" in flat


@given(st.integers(0, 4), st.integers(0, 2**32 - 1))
def test_psd_factor_and_forward_substitution(rank, seed):
    """The two small kernels the recursion uses: F F' = S for PSD S of any rank 0..4 (F lower triangular), and
    L X = B solved by forward substitution."""
    from pmsm.numerics.linalg import lower_solve_into, psd_sqrt_into

    rng = np.random.default_rng(seed)
    G = rng.normal(size=(4, rank))
    S = G @ G.T
    F = np.full((4, 4), np.nan)
    psd_sqrt_into(S, F)
    np.testing.assert_array_equal(np.triu(F, 1), 0.0)
    np.testing.assert_allclose(F @ F.T, S, atol=1e-12 * max(1.0, np.abs(S).max()))
    L = np.tril(rng.normal(size=(4, 4))) + 3 * np.eye(4)
    B = rng.normal(size=(4, 3))
    X = np.empty((4, 3))
    lower_solve_into(L, B, X)
    np.testing.assert_allclose(X, np.linalg.solve(L, B), rtol=1e-12, atol=1e-12)
