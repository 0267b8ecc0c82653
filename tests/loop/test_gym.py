"""pmsm.gym: the closed loop as a Gymnasium environment, against the engine's own runs (bit for bit) and against
gymnasium's reference vector environment and checker."""

from __future__ import annotations

import itertools
import subprocess
import sys
import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from gymnasium.vector import AutoresetMode, SyncVectorEnv  # noqa: E402

from pmsm.controllers.pi import make_params, pi_dq  # noqa: E402
from pmsm.gym import ENV_IDS, PMSMEnv, PMSMVectorEnv, observation_names  # noqa: E402
from pmsm.loop.engine import METRICS  # noqa: E402
from pmsm.loop.simulation import simulate  # noqa: E402
from pmsm.model.params import DriveConfig, MotorParams, VoltageLimit  # noqa: E402
from pmsm.numerics.jit import kernel  # noqa: E402

H = 0.3  # s: 2,400 samples, past the lost-lock window's start (0.25 s)
SHORT = 0.002  # s: 16 samples


@kernel
def _pi_voltages(p, xs, ref, out) -> None:
    """The PI cascade's d-q voltages (before the inverse Park transform and the limit) along recorded states."""
    S0 = S1 = S2 = 0.0
    for k in range(xs.shape[0]):
        c = np.cos(xs[k, 3])
        s = np.sin(xs[k, 3])
        S0, S1, S2, out[k, 0], out[k, 1] = pi_dq(p, S0, S1, S2, xs[k, 0], xs[k, 1], xs[k, 2], c, s, ref[k])


def pi_actions(tr, frame: str, scale: float) -> np.ndarray:
    n = len(tr.data["t"]) - 1
    cols = ("i_alpha", "i_beta", "omega", "theta")
    if frame == "belief":
        cols = tuple(c + "_hat" for c in cols)
    xs = np.column_stack([tr.data[c][:n] for c in cols])
    out = np.empty((n, 2))
    _pi_voltages(make_params(DriveConfig()), xs, np.ascontiguousarray(tr.omega_bar[:n]), out)
    return out / scale


def rollout(env, actions, seed, run):
    obs, info = env.reset(seed=seed, options={"run": run})
    states, obs_all, rewards, flags = [info["state"]], [obs], [], []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        states.append(info["state"])
        obs_all.append(obs)
        rewards.append(r)
        flags.append((term, trunc))
    return np.array(states), np.array(obs_all), np.array(rewards), flags, info


@pytest.mark.parametrize(
    ("scenario", "controller", "observe"),
    [("seed-ptheta-1", "pi", "belief"), ("inverter", "pi", "belief"), ("seed-ptheta-10", "oracle", "true")],
)
def test_pi_replayed_through_the_env_is_simulate_bit_for_bit(scenario, controller, observe):
    """PI's (or the oracle's) d-q voltages, replayed as actions, give simulate's run: truth, belief, metrics, and
    each step's reward. The action scale is a power of two (128 V) so that action * scale is PI's voltage exactly;
    ``inverter`` has the dead time and the sensor offsets, ``seed-ptheta-10`` the oracle's true frame."""
    seed, run, q = 3, 2, 1e-4
    tr = simulate(scenario, controller=controller, seed=seed, run=run, horizon_s=H, q=q)
    actions = pi_actions(tr, observe, 128.0)
    assert np.abs(actions).max() < 1.0  # inside the action space: nothing clipped
    env = PMSMEnv(scenario, "ekf", horizon_s=H, q=q, observe=observe, action_scale=128.0)
    states, obs, rewards, flags, info = rollout(env, actions, seed, run)
    d = tr.data
    truth = np.column_stack([d["i_alpha"], d["i_beta"], d["omega"], d["theta"]])
    np.testing.assert_array_equal(states, truth)
    if observe == "belief":
        omega_col, names = "omega_hat", observation_names("belief")
        np.testing.assert_array_equal(obs[:, names.index("var_theta")], d["var_theta"].astype(np.float32))
    else:
        omega_col, names = "omega", observation_names("true")
    np.testing.assert_array_equal(obs[:, names.index(omega_col)], d[omega_col].astype(np.float32))
    np.testing.assert_array_equal(obs[:, names.index("omega_bar")], d["omega_bar"].astype(np.float32))
    # the reward is the study's loss per step, exactly: -((omega_{t+1} - omega_bar_{t+1})^2 + q |u_t|^2)
    dw = d["omega"][1:] - d["omega_bar"][1:]
    expected = -(dw * dw + q * (d["u_alpha"][:-1] ** 2 + d["u_beta"][:-1] ** 2))
    np.testing.assert_array_equal(rewards, expected)
    assert -rewards.sum() == pytest.approx(tr.metrics["loss"], rel=1e-12)
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])
    got = np.array([info["metrics"][k] for k in (*METRICS, "loss")])
    np.testing.assert_array_equal(got, np.array([tr.metrics[k] for k in (*METRICS, "loss")]))
    assert info["wrong_direction"] == (tr.metrics["wrong_direction"] == 1.0)


def test_at_the_default_scale_the_replay_agrees_to_rounding():
    """At the default scale (u_max = 100 V) a / 100 * 100 is not always a: the run agrees to rounding only."""
    tr = simulate("seed-ptheta-1", seed=3, run=2, horizon_s=H)
    env = PMSMEnv("seed-ptheta-1", "ekf", horizon_s=H)
    assert env.action_scale == 100.0
    states, *_, info = rollout(env, pi_actions(tr, "belief", 100.0), 3, 2)
    d = tr.data
    truth = np.column_stack([d["i_alpha"], d["i_beta"], d["omega"], d["theta"]])
    np.testing.assert_allclose(states, truth, rtol=0, atol=1e-9)
    assert info["metrics"]["loss"] == pytest.approx(tr.metrics["loss"], rel=1e-9)


def test_seeds_and_runs_are_the_studys():
    env = PMSMEnv("seed-ptheta-1", "ekf", horizon_s=SHORT)
    _, i0 = env.reset(seed=11)
    _, i1 = env.reset()
    _, i5 = env.reset(options={"run": 5})
    _, i6 = env.reset()
    assert [i["run"] for i in (i0, i1, i5, i6)] == [0, 1, 5, 6] and {i["seed"] for i in (i0, i1, i5, i6)} == {11}
    for info, run in ((i0, 0), (i1, 1), (i5, 5)):  # the true x_0 of each run is simulate's
        np.testing.assert_array_equal(info["state"], _x0(11, run))
    _, again = env.reset(seed=11)
    np.testing.assert_array_equal(again["state"], i0["state"])
    _, other = env.reset(seed=12)
    assert not np.array_equal(other["state"], i0["state"])


def _x0(seed, run):
    d = simulate("seed-ptheta-1", seed=seed, run=run, horizon_s=SHORT).data
    return np.array([d[c][0] for c in ("i_alpha", "i_beta", "omega", "theta")])


def test_vector_env_steps_the_studys_runs():
    """``reset(seed=s)``: sub-environment i runs run i of seed s, then run i + N (next-step auto-reset); each is
    the single environment's run, bit for bit, and threads change nothing."""
    n, seed = 3, 4
    rng = np.random.default_rng(0)
    steps = 2 * 16 + 2
    acts = rng.uniform(-1, 1, size=(steps, n, 2)).astype(np.float32)
    venvs = [PMSMVectorEnv(n, "seed-ptheta-1", "ekf", horizon_s=SHORT, threads=t) for t in (1, 2)]
    outs = []
    for venv in venvs:
        assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        obs, _ = venv.reset(seed=seed)
        rec = [(obs, np.zeros(n), np.zeros(n, bool), np.zeros(n, bool))]
        for a in acts:
            o, r, te, tr, _ = venv.step(a)
            rec.append((o, r, te, tr))
        outs.append(rec)
    for a, b in zip(outs[0], outs[1], strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
    single = PMSMEnv("seed-ptheta-1", "ekf", horizon_s=SHORT)
    for i in range(n):
        # episode 1: run i, steps 0..15; step 16 is the reset to run i + n (action ignored), then its steps
        obs, _ = single.reset(seed=seed, options={"run": i})
        np.testing.assert_array_equal(outs[0][0][0][i], obs)
        for k in range(16):
            o, r, te, tr, _ = single.step(acts[k, i])
            np.testing.assert_array_equal(outs[0][k + 1][0][i], o)
            assert outs[0][k + 1][1][i] == r and outs[0][k + 1][3][i] == tr
        obs, _ = single.reset(seed=seed, options={"run": i + n})
        np.testing.assert_array_equal(outs[0][17][0][i], obs)
        assert outs[0][17][1][i] == 0.0 and not outs[0][17][3][i]
        o, r, *_ = single.step(acts[17, i])
        np.testing.assert_array_equal(outs[0][18][0][i], o)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_vector_env_is_gymnasiums_sync_vector_env(mode):
    """With per-environment seeds the vector env is gymnasium's reference SyncVectorEnv over single environments,
    step for step, in each auto-reset mode."""
    n, kw = 3, {"horizon_s": SHORT, "preview": 2}
    ref = SyncVectorEnv([lambda: PMSMEnv("inverter", "ekf", **kw) for _ in range(n)], autoreset_mode=mode)
    ours = PMSMVectorEnv(n, "inverter", "ekf", autoreset_mode=mode, **kw)
    assert ours.metadata["autoreset_mode"] == mode
    assert ours.single_observation_space == ref.single_observation_space
    assert ours.single_action_space == ref.single_action_space
    seeds = [7, 8, 9]
    o1, i1 = ref.reset(seed=seeds)
    o2, i2 = ours.reset(seed=seeds)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(i1["state"], i2["state"])
    rng = np.random.default_rng(1)
    for k in range(40):
        a = rng.uniform(-1.2, 1.2, size=(n, 2)).astype(np.float32)
        if mode == AutoresetMode.DISABLED and k in (16, 32):  # every episode ended at the step before
            mask = np.ones(n, dtype=bool)
            o1, i1 = ref.reset(options={"reset_mask": mask})
            o2, i2 = ours.reset(options={"reset_mask": mask})
            np.testing.assert_array_equal(o1, o2)
        r1 = ref.step(a)
        r2 = ours.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        i1, i2 = r1[4], r2[4]
        if mode == AutoresetMode.SAME_STEP and "final_obs" in i1:
            m = i1["_final_obs"]
            np.testing.assert_array_equal(m, i2["_final_obs"])
            np.testing.assert_array_equal(np.stack(i1["final_obs"][m]), i2["final_obs"][m])
            f1, f2 = i1["final_info"], i2["final_info"]
            np.testing.assert_array_equal(f1["loss"][m], f2["loss"][m])
            np.testing.assert_array_equal(f1["state"][m], f2["state"][m])
        elif "loss" in i1:
            m = i1["_loss"]
            np.testing.assert_array_equal(m, i2["_loss"])
            np.testing.assert_array_equal(i1["loss"][m], i2["loss"][m])
            np.testing.assert_array_equal(i1["wrong_direction"][m], i2["wrong_direction"][m])
        m = i1["_state"]
        np.testing.assert_array_equal(i1["state"][m], i2["state"][m])
        if mode == AutoresetMode.DISABLED and k in (15, 31):
            assert r2[3].all()


@pytest.mark.parametrize(("observe", "preview"), [("belief", 0), ("true", 3)])
def test_gymnasiums_check_env_passes_without_a_warning(observe, preview):
    env_id = {v: k for k, v in ENV_IDS.items()}[observe]
    env = gymnasium.make(env_id, estimator="gsf", horizon_s=SHORT, preview=preview).unwrapped
    assert isinstance(env, PMSMEnv) and env.spec.id == env_id
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)
    assert env.observation_names == observation_names(observe, preview)
    assert env.observation_space.shape == (len(env.observation_names),)
    assert env.observation_space.dtype == np.float32 and env.action_space.dtype == np.float32


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_vector_env_passes_the_checks_gymnasium_makes_of_an_env(mode):
    """gymnasium (1.4) has no checker for vector environments; these are check_env's checks, batched: the spaces
    are the single ones batched, reset and step return the documented types, shapes and dtypes inside the
    spaces, the same seed gives the same data, returned arrays are not reused, and the declared auto-reset mode is
    the one honoured (40 envs: a block of 32 and a padded one)."""
    from gymnasium.vector.utils import batch_space

    n = 40
    venv = PMSMVectorEnv(n, "seed-ptheta-1", "ekf", horizon_s=SHORT, autoreset_mode=mode)
    assert venv.metadata["autoreset_mode"] == mode and venv.num_envs == n
    assert venv.observation_space == batch_space(venv.single_observation_space, n)
    assert venv.action_space == batch_space(venv.single_action_space, n)
    runs = []
    for _ in range(2):
        obs, info = venv.reset(seed=5)
        assert obs.dtype == np.float32 and obs.shape == (n, 9) and obs in venv.observation_space
        assert isinstance(info, dict) and info["state"].shape == (n, 4) and info["_state"].all()
        rec = [obs]
        venv.action_space.seed(2)
        ends = (15, 32) if mode == AutoresetMode.NEXT_STEP else (15, 31)  # next-step: one step to restart
        for k in range(ends[1] + 1):
            if mode == AutoresetMode.DISABLED and k == 16:
                venv.reset(options={"reset_mask": np.ones(n, dtype=bool)})
            obs, rew, term, trunc, info = venv.step(venv.action_space.sample())
            assert obs.dtype == np.float32 and obs.shape == (n, 9) and obs in venv.observation_space
            assert rew.shape == (n,) and np.isfinite(rew).all() and rew.dtype == np.float64
            assert term.dtype == np.bool_ and trunc.dtype == np.bool_ and term.shape == trunc.shape == (n,)
            assert not term.any() and trunc.all() == (k in ends) and (trunc.any() == trunc.all())
            if k == 16 and mode == AutoresetMode.NEXT_STEP:  # the step after the end: every run restarts
                assert (rew == 0.0).all() and not trunc.any()
            if k == 15 and mode == AutoresetMode.SAME_STEP:  # restarted at once, the ended runs' data aside
                assert info["_final_obs"].all() and info["final_obs"].shape == (n, 9)
            rec.append(obs)
        assert all(a is not b for a, b in itertools.pairwise(rec))  # fresh arrays, never the env's own
        runs.append(np.array(rec))
    np.testing.assert_array_equal(runs[0], runs[1])  # reset(seed) is deterministic
    venv.close()


def test_registered_ids_make_both_environments():
    assert set(ENV_IDS) == {"pmsm/Sensorless-v0", "pmsm/Oracle-v0"}
    env = gymnasium.make("pmsm/Oracle-v0", horizon_s=SHORT)
    assert env.unwrapped.observation_names == observation_names("true")
    obs, _ = env.reset(seed=0)
    assert obs in env.observation_space
    venv = gymnasium.make_vec(
        "pmsm/Sensorless-v0", num_envs=5, vectorization_mode="vector_entry_point", horizon_s=SHORT
    )
    assert isinstance(venv, PMSMVectorEnv) and venv.num_envs == 5
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (5, 9) and obs.dtype == np.float32 and obs in venv.observation_space


def test_divergence_terminates_with_finite_returns():
    """A drive that diverges within the physical ranges (pmsm.model.bounds: the lightest rotor, J = 1e-7 kg m^2, and
    the highest voltage limit, 1e5 V): the run stops where the engine would, the observation stays finite and
    inside its space, the reward finite, and info says why."""
    cfg = DriveConfig(motor=MotorParams(J=1e-7), limit=VoltageLimit(u_max=1e5))
    env = PMSMEnv("seed-ptheta-1", "ekf", config=cfg, horizon_s=0.1)
    env.reset(seed=0)
    t = 0
    while t < 800:
        obs, r, term, trunc, info = env.step(np.array([1.0, 1.0]))
        t += 1
        if term:
            break
    assert term and not trunc and info["diverged"] and info["metrics"]["steps"] == t < 800
    assert np.isfinite(r) and np.isfinite(obs).all() and obs in env.observation_space
    with pytest.raises(ValueError, match=r"^the episode has ended \(autoreset is disabled\); call reset\(\)"):
        env.step(np.zeros(2))


def test_actions_are_clipped_to_the_box_and_the_voltage_to_the_limit():
    env = PMSMEnv("seed-ptheta-1", "ekf", horizon_s=SHORT, observe="true", q=1.0)
    env.reset(seed=1)
    _, r_big, *_ = env.step(np.array([0.0, 5.0]))
    env.reset(seed=1)
    _, r_one, *_, info = env.step(np.array([0.0, 1.0]))
    assert r_big == r_one  # 5 is clipped to 1
    env.reset(seed=1)
    _, r_diag, *_ = env.step(np.array([1.0, 1.0]))  # |u| = sqrt(2) u_max, limited to u_max
    dw = info["state"][2] - 1.0015
    assert r_one == pytest.approx(-(dw**2 + 100.0**2), rel=1e-12)
    assert -r_diag == pytest.approx(100.0**2, rel=1e-3)  # the speed error is tiny against 1e4 V^2


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"observe": "truth"}, r"^observe must be one of 'belief', 'true', got 'truth'$"),
        ({"preview": -1}, r"^preview must be an integer in \[0, 10000\], got -1$"),
        ({"q": -1.0}, r"^q must be a finite number >= 0, got -1.0$"),
        ({"action_scale": 0.0}, r"^action_scale must be a finite number > 0, got 0.0$"),
        ({"estimator": "ekff"}, r"^unknown estimator 'ekff'; did you mean 'ekf'\?"),
        ({"scenario": "nowhere"}, r"^unknown scenario 'nowhere'; choose one of "),
        ({"horizon_s": -1.0}, r"^horizon must be a positive number of seconds, got -1.0$"),
        ({"estimator_options": {"particles": 4}}, r"^estimator 'ekf' has no option 'particles'; its options are none$"),
        ({"render_mode": "human"}, r"^render_mode must be None"),
    ],
)
def test_bad_arguments_are_one_line(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PMSMEnv(**kwargs)


def test_bad_vector_arguments_and_actions_are_one_line():
    with pytest.raises(ValueError, match=r"^num_envs must be an integer in \[1, 1048576\], got 0$"):
        PMSMVectorEnv(0)
    with pytest.raises(ValueError, match=r"^autoreset_mode must be one of 'NextStep', 'SameStep', 'Disabled'"):
        PMSMVectorEnv(2, autoreset_mode="sometimes")
    venv = PMSMVectorEnv(2, horizon_s=SHORT)
    with pytest.raises(ValueError, match=r"^call reset\(\) before step\(\)$"):
        venv.step(np.zeros((2, 2)))
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"^action must have shape \(2, 2\) \(u_d, u_q per run\), got \(3,\)$"):
        venv.step(np.zeros(3))
    bad = np.zeros((2, 2))
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"^action\[1\] must be finite, got \[nan, 0.0\]; pass voltages in"):
        venv.step(bad)
    with pytest.raises(ValueError, match=r"^seed must be an integer or a list of 2, one per sub-environment; got 3$"):
        venv.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match=r"^seed must be an integer in \[0, 2\^63\), got -1$"):
        venv.reset(seed=-1)
    env = PMSMEnv(horizon_s=SHORT)
    with pytest.raises(ValueError, match=r"^call reset\(\) before step\(\)$"):
        env.step(np.zeros(2))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"^action must be finite, got \[inf, 0.0\]; pass voltages in \[-1, 1\]$"):
        env.step(np.array([np.inf, 0.0]))
    with pytest.raises(ValueError, match=r"^reset options may hold only 'run', got 'runs'$"):
        env.reset(options={"runs": 3})


def test_importing_pmsm_does_not_import_gymnasium():
    code = "import sys, pmsm, pmsm.loop.simulation, pmsm.loop.engine; print('gymnasium' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "False"


# --- the learned policy as a controller (pmsm.controllers.linear) ---------------------------------------------


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory):
    from pmsm.controllers.linear import save_policy

    rng = np.random.default_rng(3)
    W = rng.normal(0.0, 0.05, size=(2, 9))
    W[1, 8] = 0.6  # u_q follows the request, against the speed estimate and i_q: a crude P controller
    W[1, 2] = -0.6
    W[1, 1] = -0.2
    W[0, 0] = -0.2
    path = tmp_path_factory.mktemp("policy") / "policy.json"
    save_policy(path, W, np.array([0.0, 0.001]), action_scale=100.0, trained={"by": "tests/loop/test_gym.py"})
    return path


def test_the_linear_controllers_runs_are_the_policys_episodes_bit_for_bit(policy_file):
    """``linear`` in the engine and the same policy acting on the environment's float32 observations: the same
    run, truth and metrics bit for bit."""
    from pmsm.controllers.linear import linear_action, load_policy

    pol = load_policy(policy_file)
    tr = simulate("inverter", controller="linear", controller_options={"weights": str(policy_file)}, seed=2, run=7,
                  horizon_s=H)  # fmt: skip
    env = PMSMEnv("inverter", "ekf", horizon_s=H, action_scale=pol["action_scale"])
    obs, info = env.reset(seed=2, options={"run": 7})
    states, a, done = [info["state"]], np.empty(2), False
    while not done:
        linear_action(pol["W"], pol["b"], obs.astype(np.float64), a)
        obs, _, term, trunc, info = env.step(a)
        states.append(info["state"])
        done = term or trunc
    d = tr.data
    np.testing.assert_array_equal(np.array(states), np.column_stack([d[c] for c in ("i_alpha", "i_beta", "omega",
                                                                                      "theta")]))  # fmt: skip
    np.testing.assert_array_equal([info["metrics"][k] for k in METRICS], [tr.metrics[k] for k in METRICS])
    assert np.abs(d["u_alpha"][:-1]).max() > 1.0  # the policy acts


def test_the_linear_controller_runs_in_a_study_with_its_default_weights():
    from pmsm.controllers.linear import DEFAULT_WEIGHTS, load_policy
    from pmsm.loop.simulation import run_study

    pol = load_policy(DEFAULT_WEIGHTS)
    assert pol["trained"]["by"].startswith("examples/gym_policy.py") and pol["observe"] == "belief"
    res = run_study("seed-ptheta-1", controller="linear", runs=4, horizon_s=0.05, seed=0)
    same = run_study(
        "seed-ptheta-1", controller="linear", controller_options={"weights": str(DEFAULT_WEIGHTS)}, runs=4,
        horizon_s=0.05, seed=0,
    )  # fmt: skip
    np.testing.assert_array_equal(res.per_run["loss"], same.per_run["loss"])
    assert np.isfinite(res.per_run["loss"]).all() and res.summary["diverged"] == 0


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{", r" is not JSON \(Expecting property name enclosed in double quotes at line 1\); write it with "),
        ('{"format": "other"}', r" is not a pmsm-linear-policy file of version 1; write it with save_policy$"),
        (None, r": W must be 2 x 9 and b 2 numbers, got \(2, 3\) and \(2,\)$"),
        ("features", r": features must be \['i_d_hat', .*\] for observe='belief', preview=0$"),
    ],
)
def test_a_bad_policy_file_is_one_line(tmp_path, policy_file, content, message):
    import json
    import re

    from pmsm.controllers.linear import make_params

    path = tmp_path / "bad.json"
    data = json.loads(policy_file.read_text())
    if content is None:
        data["W"] = [[0.0] * 3] * 2
        content = json.dumps(data)
    elif content == "features":
        data["features"] = data["features"][::-1]
        content = json.dumps(data)
    path.write_text(content)
    with pytest.raises(ValueError, match=rf"^linear policy file {re.escape(str(path))}{message}"):
        make_params(DriveConfig(), weights=path)
    with pytest.raises(ValueError, match=r"^cannot read linear policy file nowhere.json: No such file"):
        make_params(DriveConfig(), weights="nowhere.json")


def test_docs_figures_are_the_stored_measurements():
    """docs/gym.md's speed table and the example's comparison are rendered from docs/results, and the shipped
    weights are the ones the stored comparison evaluated."""
    import importlib.util
    import json
    import re
    from pathlib import Path

    from pmsm.controllers.linear import DEFAULT_WEIGHTS, load_policy

    root = Path(__file__).resolve().parents[2]

    def module(path):
        spec = importlib.util.spec_from_file_location(path.stem, path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    def block(name):
        m = re.search(rf"<!-- {name}:begin -->\n(.*?)\n<!-- {name}:end -->", (root / "docs/gym.md").read_text(), re.S)
        return m.group(1)

    steps = json.loads((root / "docs/results/gym_steps.json").read_text())
    assert block("gym-speed") == module(root / "benchmarks/gym_steps.py").render(steps)
    policy = json.loads((root / "docs/results/gym_policy.json").read_text())
    assert block("gym-policy") == module(root / "examples/gym_policy.py").table(policy)
    assert load_policy(DEFAULT_WEIGHTS)["trained"] == policy["trained"]
    assert policy["eval"]["runs"] >= 500 and policy["controllers"]["linear"]["runs"] == policy["eval"]["runs"]
