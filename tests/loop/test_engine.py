"""The closed-loop Monte Carlo engine and its user layer: reproducibility, run indexing, metrics from a
recorded trajectory, divergence handling, tracking in the easy scenario and the wrong-direction flag."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from conftest import EASY, NEES_RUNS
from numba import njit

from pmsm.controllers.pi import make_params as pi_params
from pmsm.controllers.pi import pi_init, pi_law
from pmsm.loop.engine import METRICS, TRAJECTORY
from pmsm.loop.simulation import run_study, simulate
from pmsm.plugins.contracts import Controller
from pmsm.truth.scenarios import Scenario

H_SHORT = 0.05  # 400 steps
N_SHORT = 400
OMEGA_BAR = 1.0015


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@njit
def _nan_when_fast_step(p, ws, xh, Ph, x, ref, t, u):
    """The PI law on the estimate, but a NaN voltage whenever the true speed exceeds 1.1 rad/s."""
    pi_law(p, ws, xh[0], xh[1], xh[2], xh[3], ref[t], u)
    if x[2] > 1.1:
        u[0] = math.nan


NAN_WHEN_FAST = Controller(
    "nan-when-fast", "PI that writes NaN when omega > 1.1 (test only)", pi_init, _nan_when_fast_step, pi_params,
    lambda params: 3,
)  # fmt: skip


@pytest.fixture(scope="module")
def short_study():
    return run_study(EASY, runs=20, horizon_s=H_SHORT, seed=5, threads=2)


@pytest.fixture(scope="module")
def nan_study():
    return run_study(EASY, controller=NAN_WHEN_FAST, runs=20, horizon_s=H_SHORT, seed=5, threads=2)


def assert_same_rows(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


# --- reproducibility --------------------------------------------------------------------------------


def test_per_run_columns(short_study):
    pr = short_study.per_run
    assert set(pr) == {"run", *METRICS, "loss"}
    assert all(v.shape == (20,) for v in pr.values())
    np.testing.assert_array_equal(pr["run"], np.arange(20))
    np.testing.assert_array_equal(pr["steps"], N_SHORT)
    np.testing.assert_array_equal(pr["loss"], pr["speed_loss"] + 1e-4 * pr["input_energy"])
    assert short_study.horizon_s == pytest.approx(H_SHORT)


@pytest.mark.parametrize(("chunk_size", "threads"), [(7, 1), (7, 2), (512, 1), (3, 2)])
def test_results_do_not_depend_on_chunking_or_threads(short_study, chunk_size, threads):
    other = run_study(EASY, runs=20, horizon_s=H_SHORT, seed=5, chunk_size=chunk_size, threads=threads)
    assert_same_rows(other.per_run, short_study.per_run)


def test_first_run_offset_reproduces_the_rows(short_study):
    tail = run_study(EASY, runs=10, horizon_s=H_SHORT, seed=5, first_run=10, threads=2)
    np.testing.assert_array_equal(tail.per_run["run"], np.arange(10, 20))
    for k in METRICS:
        np.testing.assert_array_equal(tail.per_run[k], short_study.per_run[k][10:], err_msg=k)


def test_seed_changes_the_runs(short_study):
    other = run_study(EASY, runs=20, horizon_s=H_SHORT, seed=6, threads=2)
    assert not np.any(other.per_run["speed_loss"] == short_study.per_run["speed_loss"])


@pytest.mark.parametrize("run", [0, 7, 19])
def test_simulate_reproduces_the_study_row(short_study, run):
    tr = simulate(EASY, seed=5, run=run, horizon_s=H_SHORT)
    for k in (*METRICS, "loss"):
        assert tr.metrics[k] == short_study.per_run[k][run], k


def test_progress_and_sink_see_every_chunk(short_study):
    progress, chunks = [], []
    res = run_study(
        EASY,
        runs=20,
        horizon_s=H_SHORT,
        seed=5,
        chunk_size=7,
        threads=2,
        progress=lambda done, total: progress.append((done, total)),
        sink=chunks.append,
    )
    assert progress == [(7, 20), (14, 20), (20, 20)]
    assert [len(c["run"]) for c in chunks] == [7, 7, 6]
    for k in res.per_run:
        np.testing.assert_array_equal(np.concatenate([c[k] for c in chunks]), short_study.per_run[k], err_msg=k)


def _process_noise(d: dict) -> np.ndarray:
    """x_{t+1} - g(x_t, u_t) of a recorded run, model (3) written out with the test system's coefficients."""
    from pmsm.model.params import DriveConfig, coeffs

    co = coeffs(DriveConfig())
    ia, ib, w, th = (d[c] for c in ("i_alpha", "i_beta", "omega", "theta"))
    ua, ub = d["u_alpha"], d["u_beta"]
    g = np.column_stack([
        co.a * ia + co.b * w * np.sin(th) + co.c * ua,
        co.a * ib - co.b * w * np.cos(th) + co.c * ub,
        co.d * w + co.e * (ib * np.cos(th) - ia * np.sin(th)),
        th + co.dt * w,
    ])[:-1]  # fmt: skip
    x_next = np.column_stack([ia, ib, w, th])[1:]
    out = x_next - g
    out[:, 3] = wrap(out[:, 3])
    return out


def test_controllers_share_the_noise():
    """Common random numbers: the same (seed, run) gives every controller the same initial truth, the same
    process noise and the same sensor noise at every step, whatever the trajectories do."""
    a = simulate(EASY, seed=5, run=3, horizon_s=H_SHORT)
    b = simulate(EASY, controller="oracle", seed=5, run=3, horizon_s=H_SHORT)
    for c in ("i_alpha", "i_beta", "omega", "theta"):
        assert a.data[c][0] == b.data[c][0]
    assert not np.allclose(a.data["omega"], b.data["omega"], atol=1e-3)  # the trajectories differ
    for d in (a.data, b.data):
        assert np.isfinite(d["y_alpha"]).all()
    v_a = np.column_stack([a.data["y_alpha"] - a.data["i_alpha"], a.data["y_beta"] - a.data["i_beta"]])
    v_b = np.column_stack([b.data["y_alpha"] - b.data["i_alpha"], b.data["y_beta"] - b.data["i_beta"]])
    assert v_a.shape == (N_SHORT + 1, 2) and v_a.std() > 0.01
    np.testing.assert_allclose(v_a, v_b, rtol=0, atol=1e-14)  # the same draw, up to the rounding of y - i
    w_a, w_b = _process_noise(a.data), _process_noise(b.data)
    assert w_a[:, 0].std() > 0.01
    np.testing.assert_allclose(w_a, w_b, rtol=0, atol=1e-13)


# --- metrics recomputed from a recorded trajectory -------------------------------------------------


def test_metrics_match_the_recorded_trajectory():
    tr = simulate(EASY, seed=5, run=2, horizon_s=H_SHORT)
    d, m, n = tr.data, tr.metrics, N_SHORT
    assert set(d) == set(TRAJECTORY) and all(v.shape == (n + 1,) for v in d.values())
    np.testing.assert_allclose(d["t"], np.arange(n + 1) * 125e-6, rtol=1e-15)
    assert np.all((d["theta"] > -np.pi) & (d["theta"] <= np.pi))
    assert np.isnan(d["u_alpha"][n]) and np.isnan(d["nis"][0])
    w = d["omega"]
    assert m["speed_loss"] == pytest.approx(np.sum((w[1:] - OMEGA_BAR) ** 2), rel=1e-12)
    u2 = d["u_alpha"][:n] ** 2 + d["u_beta"][:n] ** 2
    assert m["input_energy"] == pytest.approx(np.sum(u2), rel=1e-12)
    assert np.all(np.sqrt(u2) <= 100.0 + 1e-9)  # the circle limit is applied
    assert m["rmse_omega"] == pytest.approx(np.sqrt(np.mean((d["omega_hat"][1:] - w[1:]) ** 2)), rel=1e-12)
    assert m["rmse_theta"] == pytest.approx(np.sqrt(np.mean(wrap(d["theta_hat"][1:] - d["theta"][1:]) ** 2)),
                                            rel=1e-12)  # fmt: skip
    assert m["nis_mean"] == pytest.approx(np.mean(d["nis"][1:]), rel=1e-12)
    # the tail is t = n - n//4 .. n (n//4 + 1 samples)
    assert m["omega_tail_mean"] == pytest.approx(np.mean(w[n - n // 4 :]), rel=1e-12)
    assert m["loss"] == pytest.approx(m["speed_loss"] + 1e-4 * m["input_energy"], rel=1e-15)
    assert m["diverged"] == 0.0 and m["steps"] == n


def test_true_initial_states_follow_the_prior():
    """x_0 ~ N(x0, P0): the sample mean and covariance of 2000 initial truths against x0 and P0, entry by entry
    within 4.5 of their CLT standard deviations (var(S_ij) = (P_ii P_jj + P_ij^2) / n): a doubled variance is
    30 of them away."""
    n = 2000
    x0 = np.array([[simulate(EASY, seed=9, run=r, horizon_s=4 * 125e-6).data[c][0]
                    for c in ("i_alpha", "i_beta", "omega", "theta")] for r in range(n)])  # fmt: skip
    sc_x0, P0 = np.array([0.0, 0.0, 1.0, np.pi / 2]), np.diag([0.01] * 4)
    err = x0 - sc_x0
    assert np.all(np.abs(err.mean(axis=0)) < 4.5 * np.sqrt(np.diag(P0) / n))
    S = err.T @ err / n
    sd = np.sqrt((np.outer(np.diag(P0), np.diag(P0)) + P0**2) / n)
    assert np.max(np.abs(S - P0) / sd) < 4.5, S


# --- divergence --------------------------------------------------------------------------------------


def test_isfinite_of_a_sum_survives_the_project_fastmath_flags():
    from pmsm.numerics.jit import kernel

    @kernel(cache=False)
    def nonfinite(x):
        chk = x[0] + x[1] + x[2]
        return not math.isfinite(chk + x[3])

    assert not nonfinite(np.array([1.0, 2.0, 3.0, 4.0]))
    assert nonfinite(np.array([1.0, math.nan, 3.0, 4.0]))
    assert nonfinite(np.array([1.0, math.inf, 3.0, 4.0]))


def test_runs_hit_by_nan_do_not_affect_the_others(nan_study, short_study):
    pr = nan_study.per_run
    hit = ~np.isfinite(pr["input_energy"])  # the NaN voltage was applied in these runs
    assert 0 < hit.sum() < 20
    # the other runs are untouched: bit-identical to the plain PI study with the same seed
    for k in pr:
        np.testing.assert_array_equal(pr[k][~hit], short_study.per_run[k][~hit], err_msg=k)


def test_diverged_runs_are_flagged_and_counted(nan_study, short_study):
    pr = nan_study.per_run
    div = pr["diverged"] == 1.0
    np.testing.assert_array_equal(div, ~np.isfinite(pr["input_energy"]))
    assert 0 < div.sum() < 20
    assert nan_study.summary["diverged"] == int(div.sum())
    assert nan_study.summary["runs"] == 20
    assert np.all(pr["steps"][div] <= N_SHORT) and np.all(pr["steps"][~div] == N_SHORT)
    assert np.any(pr["steps"][div] < N_SHORT)
    assert np.all(pr["wrong_direction"][div] == 0.0)
    for k in pr:
        np.testing.assert_array_equal(pr[k][~div], short_study.per_run[k][~div], err_msg=k)
    # the summary is taken over the runs that did not diverge
    assert nan_study.summary["loss_mean"] == pytest.approx(pr["loss"][~div].mean(), rel=1e-12)
    assert math.isfinite(nan_study.summary["loss_mean"])


def test_a_run_diverging_midway_stops_there():
    tr = simulate(EASY, controller=NAN_WHEN_FAST, seed=5, run=16, horizon_s=H_SHORT)
    t = int(tr.metrics["steps"])
    assert tr.metrics["diverged"] == 1.0 and 10 < t < N_SHORT
    assert np.isfinite(tr.data["omega"][:t]).all()
    assert not np.isfinite(tr.data["i_alpha"][t])
    assert np.isnan(tr.data["omega"][t + 1 :]).all()  # nothing recorded after the stop
    assert tr.data["omega"][t - 1] > 1.1  # the NaN came from the controller at that step


def test_diverged_run_metrics_average_over_the_finite_steps():
    tr = simulate(EASY, controller=NAN_WHEN_FAST, seed=5, run=16, horizon_s=H_SHORT)
    t = int(tr.metrics["steps"])
    assert tr.metrics["diverged"] == 1.0 and t < N_SHORT
    d = tr.data
    e_w = d["omega_hat"][1:t] - d["omega"][1:t]
    assert tr.metrics["rmse_omega"] == pytest.approx(np.sqrt(np.mean(e_w**2)), rel=1e-12)
    assert tr.metrics["nis_mean"] == pytest.approx(np.mean(d["nis"][1:t]), rel=1e-12)


# --- closed-loop behaviour in the easy scenario -----------------------------------------------------


def test_oracle_reaches_the_requested_speed():
    res = run_study(EASY, controller="oracle", runs=50, horizon_s=0.25, seed=1, threads=2)
    err = res.per_run["omega_tail_mean"] - OMEGA_BAR
    assert res.summary["diverged"] == 0 and res.summary["wrong_direction"] == 0
    assert np.all(np.abs(err) < 0.01)


def test_pi_on_the_ekf_estimate_tracks_up_to_the_estimation_error(ekf_study):
    """PI on the EKF tracks the *estimate*; the true speed is off by the filter's omega error (sd ~0.1 rad/s at
    this speed, where the back-EMF is 7 mA per step under 25 mA sensor noise), unbiased."""
    pr = ekf_study.per_run
    err = pr["omega_tail_mean"] - OMEGA_BAR
    assert ekf_study.summary["diverged"] == 0 and ekf_study.summary["wrong_direction"] == 0
    sem = err.std(ddof=1) / math.sqrt(NEES_RUNS)
    assert abs(err.mean()) < 3 * sem  # no bias
    assert np.mean(np.abs(err) < 0.25) >= 0.95
    assert np.mean(np.abs(err) < 0.05) >= 0.25
    # the spread of the tail error is the filter's omega RMSE (the controller follows the estimate)
    rmse = math.sqrt(np.mean(pr["rmse_omega"] ** 2))
    assert 0.6 < err.std() / rmse < 1.4
    np.testing.assert_array_equal(pr["wrong_direction"], (pr["omega_tail_mean"] * OMEGA_BAR < 0).astype(float))


def _tiny_prior(omega_bar: float) -> Scenario:
    return Scenario.simple("wd-test", "tiny prior", x0=np.array([0.0, 0.0, 1.0, np.pi / 2]),
                    P0=np.diag([1e-8, 1e-8, 1e-8, 1e-8]), omega_bar=omega_bar)  # fmt: skip


def test_wrong_direction_on_a_hand_made_case():
    # truth starts at +1 rad/s; asked for -1 rad/s, 8 steps are too few to reverse: the tail is positive,
    # of the opposite sign to omega_bar -> wrong direction. Asked for +1.0015 -> not.
    horizon = 8 * 125e-6
    back = run_study(_tiny_prior(-1.0), controller="oracle", runs=4, horizon_s=horizon, seed=0, threads=1)
    assert np.all(back.per_run["omega_tail_mean"] > 0.5)
    np.testing.assert_array_equal(back.per_run["wrong_direction"], 1.0)
    assert back.summary["wrong_direction"] == 4 and back.summary["wrong_direction_rate"] == 1.0
    assert back.summary["wrong_direction_ci95"][0] > 0.3
    fwd = run_study(_tiny_prior(OMEGA_BAR), controller="oracle", runs=4, horizon_s=horizon, seed=0, threads=1)
    np.testing.assert_array_equal(fwd.per_run["wrong_direction"], 0.0)
    assert fwd.summary["wrong_direction"] == 0


# --- input validation ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"runs": 0}, "runs must be a positive integer"),
        ({"q": -1.0}, "q must be a finite number"),
        ({"chunk_size": 0}, "chunk_size must be a positive integer"),
        ({"seed": -1}, "seed must be an integer"),
        ({"horizon_s": 1e-4}, "shorter than 4 samples"),
        ({"horizon_s": -1.0}, "horizon must be a positive number"),
        ({"controller": "lqr"}, "unknown controller"),
        ({"estimator": "kf9"}, "unknown estimator"),
        ({"plant": "ideal"}, "unknown plant"),
        ({"controller_options": {"Kp": 1.0}}, "has no option 'Kp'"),
        ({"controller_options": {"Pi": -1.0}}, "PI gain Pi must be"),
    ],
)
def test_run_study_rejects_bad_arguments(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        run_study(EASY, **{"runs": 2, "horizon_s": H_SHORT, **kwargs})


# --- compiled loops on disk ----------------------------------------------------------------------------------------


def test_closed_loop_kernels_have_the_same_identity_in_every_process():
    """numba caches a closure under a hash of its cells; pmsm.numerics.jit gives the plug-ins' kernels
    process-independent identities so that the closed loop is cached on disk (a new process loads it instead
    of compiling it)."""
    import subprocess
    import sys

    code = (
        "from pmsm.loop.engine import LoopSpec, kernels\n"
        "from pmsm.plugins.registry import PLANTS\n"
        "from pmsm.estimators import ESTIMATORS\n"
        "from pmsm.controllers import CONTROLLERS\n"
        "k = kernels(LoopSpec(PLANTS['euler-ab'], ESTIMATORS['ekf'], CONTROLLERS['pi']))\n"
        "print(k.run_one._uuid, k.run_batch._uuid, k.run_one._cache.__class__.__name__)\n"
    )
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120) for _ in range(2)]
    out = [r.stdout.split() for r in runs]
    assert all(r.returncode == 0 for r in runs), runs[0].stderr
    assert out[0] == out[1] and out[0][0].startswith("pmsm:pmsm.loop.engine:_compile.<locals>.run_one:")
    assert out[0][2] == "FunctionCache"  # cached on disk, not NullCache


def test_a_closure_over_a_plain_numba_function_is_not_cached():
    """Its cells would hash differently in every process: caching it would only grow the cache."""
    from pmsm.numerics.jit import kernel

    plain = njit(lambda x: x + 1.0)

    def make(f):
        @kernel
        def outer(x):
            return f(x) * 2.0

        return outer

    k = make(plain)
    assert k(1.0) == 4.0
    assert type(k._cache).__name__ == "NullCache"
    stable = make(kernel(lambda x: x + 1.0))
    assert stable(1.0) == 4.0 and type(stable._cache).__name__ == "FunctionCache"


def test_concurrent_cache_saves_never_send_a_key_to_another_entrys_code(tmp_path):
    """Two processes save two entries of one function at once (two closed loops compiling together), each
    from an index without the other's entry, and their four writes interleave as index A, index B, data B,
    data A. numba numbers data files by the index it read, so both take file 1 and key B ends up on A's code;
    the project's files are named by their key."""
    from pmsm.numerics.jit import _KeyedDataFile

    def interleaved(name_of) -> tuple:
        f = _KeyedDataFile(str(tmp_path), name_of.__name__, "stamp")
        name_a, name_b = name_of(f, "key-a"), name_of(f, "key-b")  # chosen from the same (stale, empty) index
        f._save_index({"key-a": name_a})
        f._save_index({"key-b": name_b})  # b read the index before a's entry was there
        f._save_data(name_b, "code of b")
        f._save_data(name_a, "code of a")
        return f.load("key-a"), f.load("key-b")

    def numbered(f, key):  # numba's IndexDataCacheFile.save: the first number the index does not use
        return f._data_name(1)

    def keyed(f, key):  # _KeyedDataFile.save
        import hashlib

        return f._data_name(int(hashlib.sha256(f._dump(key)).hexdigest()[:15], 16))

    assert interleaved(numbered)[1] == "code of a"  # the hazard: key b loads a's code
    got_a, got_b = interleaved(keyed)
    assert got_b == "code of b" and got_a in ("code of a", None)  # lost at worst (a recompilation), never wrong
    f = _KeyedDataFile(str(tmp_path), "real", "stamp")
    f.save("key-a", "code of a")
    f.save("key-b", "code of b")
    assert (f.load("key-a"), f.load("key-b")) == ("code of a", "code of b")


def test_an_index_entry_from_a_module_that_is_gone_is_a_cache_miss_not_an_error(tmp_path):
    """A plug-in's parameter type from a user's script ends up in the engine's shared cache index; run from
    elsewhere, that script is not importable and the index cannot be unpickled. numba raises then (every
    closed loop of the engine failed that way here); the project's index reads it as empty and rewrites it."""
    import sys
    import types

    from numba.core.caching import IndexDataCacheFile

    from pmsm.numerics.jit import _KeyedDataFile

    gone = types.ModuleType("pmsm_test_gone_module")
    exec("class Params:\n    pass", gone.__dict__)
    sys.modules[gone.__name__] = gone
    try:
        f = _KeyedDataFile(str(tmp_path), "loop", "stamp")
        f.save(("sig", gone.Params), "code of the script's loop")
    finally:
        del sys.modules[gone.__name__]
    with pytest.raises(ModuleNotFoundError):
        IndexDataCacheFile(str(tmp_path), "loop", "stamp")._load_index()
    assert f._load_index() == {}
    f.save("key", "code of the library's loop")
    assert f.load("key") == "code of the library's loop"
    assert list(IndexDataCacheFile(str(tmp_path), "loop", "stamp")._load_index()) == ["key"]  # readable again


def test_each_closed_loop_runs_its_own_code_when_two_processes_cached_them(tmp_path):
    """PI and the oracle (one factory's closures, equal argument types: both take ``PIParams``), each compiled
    and cached by its own process from an empty cache, then loaded together by a third: each must run its own
    code. numba names a symbol after the qualified name, the argument types and a per-process counter, so
    without the identity's digest in the name (:func:`pmsm.numerics.jit._qualify`) both loops got one symbol and the
    third process ran PI's loop for the oracle (``pmsm compare --controller pi,oracle``: PI's loss twice)."""
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "NUMBA_NUM_THREADS": "1"}
    code = (
        "import sys\nfrom pmsm.loop.simulation import run_study\nfor c in sys.argv[1:]:\n"
        f"    r = run_study({EASY!r}, controller=c, runs=4, horizon_s={H_SHORT}, seed=5, threads=1)\n"
        "    print(r.per_run['speed_loss'].sum().hex())\n"
    )

    def losses(*controllers: str) -> list[str]:
        r = subprocess.run([sys.executable, "-c", code, *controllers], env=env, capture_output=True, text=True,
                           timeout=600)  # fmt: skip
        assert r.returncode == 0, r.stderr
        return r.stdout.split()

    pi, oracle = losses("pi"), losses("oracle")
    assert float.fromhex(oracle[0]) < 0.2 * float.fromhex(pi[0])  # the oracle knows the state
    assert losses("pi", "oracle") == pi + oracle
