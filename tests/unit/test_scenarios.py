"""Scenario files: the library, the profiles (holds, ramps, jumps) and every way a file can be wrong."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pmsm.cli import main
from pmsm.truth.scenarios import SCENARIOS, Profile, ScenarioError, get_scenario, load_scenario, scenario_names

DT = 125e-6
LIBRARY = (
    "seed-ptheta-0.01", "seed-ptheta-1", "seed-ptheta-10", "load-constant", "load-step", "load-step-2", "reversal",
    "staircase", "mismatch-psi", "mismatch-rs", "continuous", "salient", "inverter",
    "inverter-compensated", "duty-cycle", "load-ramp", "inertia", "standstill",
)  # fmt: skip


def test_the_library_holds_the_issue_names_with_descriptions():
    assert set(SCENARIOS) == set(LIBRARY)
    assert list(SCENARIOS)[:3] == ["seed-ptheta-0.01", "seed-ptheta-1", "seed-ptheta-10"]
    assert scenario_names("seed") == ["seed-ptheta-0.01", "seed-ptheta-1", "seed-ptheta-10"]
    for sc in SCENARIOS.values():
        assert sc.description and "\n" not in sc.description
        assert -30.0 <= min(v for _, v in sc.reference.points) <= max(v for _, v in sc.reference.points) <= 30.0


@pytest.mark.parametrize("p_theta", [0.01, 1.0, 10.0])
def test_seed_scenarios_keep_their_numbers(p_theta):
    sc = SCENARIOS[f"seed-ptheta-{p_theta:g}"]
    np.testing.assert_array_equal(sc.x0, [0.0, 0.0, 1.0, math.pi / 2])
    np.testing.assert_array_equal(sc.P0, np.diag([0.01, 0.01, 0.01, p_theta]))
    assert sc.omega_bar == 1.0015 and sc.reference.is_constant and sc.horizon_s == 2.0
    np.testing.assert_array_equal(sc.load.sample(100, DT), 0.0)
    assert sc.truth.ideal


def test_library_scenarios_say_what_they_change():
    assert SCENARIOS["load-constant"].load.sample(3, DT).tolist() == [0.5] * 3
    assert SCENARIOS["load-constant"].P0[3, 3] == 10.0
    step2 = SCENARIOS["load-step-2"].load.sample(24000, DT)
    assert step2[7999] == 0.0 and step2[8000] == 2.0 and step2[-1] == 2.0
    assert SCENARIOS["mismatch-psi"].truth.motor == {"Psi_pm": pytest.approx(0.9 * 0.1989)}
    assert SCENARIOS["mismatch-rs"].truth.motor == {"Rs": pytest.approx(1.3 * 0.28)}
    assert SCENARIOS["salient"].truth.motor["Lq"] == pytest.approx(1.5 * SCENARIOS["salient"].truth.motor["Ld"])
    assert SCENARIOS["continuous"].truth.plant == "continuous" and SCENARIOS["continuous"].P0[3, 3] == 10.0
    inv = SCENARIOS["inverter"].truth
    assert inv.inverter.dead_time_voltage == 1.0 and max(abs(o) for o in inv.sensor.offset) == 0.001
    rev = SCENARIOS["reversal"].reference.sample(32001, DT)
    assert rev[8000] == 1.0 and rev[12000] == pytest.approx(0.0, abs=1e-12) and rev[16000] == -1.0
    assert rev[-1] == -1.0 and SCENARIOS["reversal"].horizon_s == 4.0
    stair = SCENARIOS["staircase"].reference.sample(32001, DT)
    assert stair.max() == 30.0 and stair.min() == -30.0 and SCENARIOS["staircase"].horizon_s == 4.0


def test_profile_holds_interpolates_and_jumps():
    p = Profile(points=[[0.5, 1.0], [1.0, 3.0], [1.0, -2.0], [2.0, -2.0], [3.0, 0.0]])
    t = np.array([0.0, 0.25, 0.5, 0.75, 0.999, 1.0, 1.5, 2.5, 3.0, 10.0])
    v = p.sample(int(10.0 / 0.001) + 1, 0.001)[np.round(t / 0.001).astype(int)]
    expected = [1.0, 1.0, 1.0, 2.0, 1.0 + 2.0 * 0.499 / 0.5, -2.0, -2.0, -1.0, 0.0, 0.0]
    np.testing.assert_allclose(v, expected, rtol=0, atol=1e-12)
    assert Profile.constant(0.7).sample(5, DT).tolist() == [0.7] * 5
    assert Profile(points=[[0.0, 0.0], [0.0, 5.0]]).sample(2, DT).tolist() == [5.0, 5.0]


SEED = """
name = "mine"
horizon_s = 0.05
[prior]
x0 = [0.0, 0.0, 1.0, 1.5707963267948966]
P0 = [0.01, 0.01, 0.01, 0.01]
"""


def test_a_users_file_runs_from_the_cli(tmp_path, capsys):
    f = tmp_path / "mine.toml"
    f.write_text(SEED + "[load]\npoints = [[0.0, 0.1]]\n[truth]\nplant = 'continuous'\nn_sub = 4\n")
    sc = load_scenario(f)
    assert sc.name == "mine" and sc.truth.n_sub == 4 and get_scenario(str(f)) == sc
    main(["compare", "--scenario", str(f), "--runs", "3", "--estimator", "ekf", "--json"])
    import json

    rec = json.loads(capsys.readouterr().out)[0]
    assert rec["scenario"] == "mine" and rec["plant"] == "continuous" and rec["runs"] == 3
    assert rec["horizon_s"] == pytest.approx(0.05)  # the scenario's own horizon


BAD = [
    ("bogus = 1\n", "bogus: unknown key"),
    ("[truth]\nplnat = 'euler-ab'\n", "truth.plnat: unknown key"),
    ("[truth]\nplant = 'rk45'\n", "truth.plant"),
    ("[truth]\nmotor = { Rss = 0.3 }\n", "unknown motor parameter 'Rss'"),
    ("[truth]\nmotor = { dt = 1e-4 }\n", "dt is the drive's sampling period"),
    ("[truth]\nmotor = { Rs = '0.3' }\n", "motor.Rs takes a number"),
    ("[truth]\nmotor = { Rs = -0.3 }\n", "Rs"),
    ("[truth]\nn_sub = 0\n", "truth.n_sub"),
    ("[truth]\nn_sub = 2.5\n", "truth.n_sub"),
    ("[truth]\ndelay_samples = 2\n", "truth.delay_samples"),
    ("[truth.inverter]\ndead_time_voltage = -1.0\n", "truth.inverter.dead_time_voltage"),
    ("[truth.inverter]\ndead_time = 1.0\n", "truth.inverter.dead_time: unknown key"),
    ("[truth.sensor]\ngain = [1.0, 0.0]\n", "truth.sensor.gain: entry 1 (i_beta): 0 is outside [0.1, 10]"),
    ("[truth.sensor]\noffset = [0.001]\n", "truth.sensor.offset"),
    ("[truth.sensor]\noffset = ['a', 0.0]\n", "truth.sensor.offset"),
    ("[truth.sensor]\nquantization = -0.01\n", "truth.sensor.quantization"),
    ("[reference]\npoints = [[0.0, 31.0]]\n", "outside [-30, 30]"),
    ("[reference]\npoints = [[1.0, 1.0], [0.5, 1.0]]\n", "times must not decrease"),
    ("[reference]\npoints = [[1.0, 1.0], [1.0, 2.0], [1.0, 3.0]]\n", "at most two points"),
    ("[reference]\npoints = [[-1.0, 1.0]]\n", "times must be >= 0"),
    ("[reference]\npoints = []\n", "reference.points"),
    ("[reference]\npoints = [[0.0, 1.0, 2.0]]\n", "must be [t, value]"),
    ("[load]\npoints = [[0.0, 'x']]\n", "load.points"),
    ("[load]\nvalues = [1.0]\n", "load.values: unknown key"),
]


@pytest.mark.parametrize(("extra", "message"), BAD)
def test_bad_scenario_files_get_one_line_naming_the_key(tmp_path, capsys, extra, message):
    f = tmp_path / "bad.toml"
    f.write_text(SEED + extra)
    with pytest.raises(ScenarioError) as e:
        load_scenario(f)
    assert message in str(e.value) and str(f) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(SystemExit) as ex:
        main(["compare", "--scenario", str(f), "--runs", "2"])
    assert ex.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("name = 'x'\n", "prior: required key is missing"),
        (SEED.replace("P0 = [0.01, 0.01, 0.01, 0.01]", "P0 = [0.01, 0.01, -0.01, 0.01]"), "positive semi-definite"),
        (SEED.replace("x0 = [0.0, 0.0, 1.0, 1.5707963267948966]", "x0 = [0.0, 1.0]"), "prior.x0"),
        (SEED.replace("x0 = [0.0, 0.0, 1.0, 1.5707963267948966]", "x0 = [0.0, 0.0, 'a', 0.0]"), "x0 takes numbers"),
        (SEED.replace("horizon_s = 0.05", "horizon_s = 'long'"), "horizon_s"),
        (SEED.replace("horizon_s = 0.05", "horizon_s = -1.0"), "horizon_s"),
        (SEED.replace('name = "mine"', 'name = "a b"'), "name"),
        ("name = [unclosed\n", "not valid TOML"),
    ],
)
def test_bad_scenario_files_whole(tmp_path, text, message):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError, match=r"bad\.toml") as e:
        load_scenario(f)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_unknown_names_and_missing_files(tmp_path):
    with pytest.raises(ValueError, match=r"unknown scenario 'nope'; choose one of seed-ptheta-0\.01"):
        get_scenario("nope")
    with pytest.raises(ScenarioError, match="cannot read scenario file"):
        get_scenario(str(tmp_path / "missing.toml"))


def test_a_truth_unstable_over_the_drive_is_one_line_naming_the_parameter(tmp_path, capsys):
    """``Lq`` is valid alone but makes the plant's Euler step unstable with the drive's ``Rs`` and ``dt``: one
    line naming the scenario, ``truth.motor`` and both mends (it was pydantic's whole dump, saying only
    "reduce dt")."""
    f = tmp_path / "sal.toml"
    f.write_text('name = "sal"\n[prior]\nx0 = [0, 0, 1, 1.5707963267948966]\nP0 = [0.01, 0.01, 0.01, 0.01]\n'
                 '[truth]\nplant = "salient-dq"\nmotor = {Lq = 1e-5}\n')  # fmt: skip
    with pytest.raises(SystemExit) as exc:
        main(["compare", "--scenario", str(f), "--runs", "2", "--horizon", "0.01", "--estimator", "ekf"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1
    assert err.startswith("error: scenario 'sal': truth.motor over the drive: Rs*dt/Lq = 3.5 >= 2")
    assert err.endswith("unstable; raise Lq or reduce dt\n")
