"""Physical ranges (pmsm.model.bounds): one table, rendered in docs/bounds.md, read by the drive configuration, the
scenario files and the command line; a value no drive has is one line naming the key, the value and the range."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from pydantic import ValidationError

from pmsm.cli import main
from pmsm.model.bounds import BOUNDS, STATE_KINDS, Bound, check, markdown_table, problem
from pmsm.model.params import DriveConfig, MotorParams, NoiseModel
from pmsm.studies.studyfile import load_study
from pmsm.truth.scenarios import SCENARIOS
from pmsm.truth.scenarios import parse_scenario as _parse

ROOT = Path(__file__).resolve().parents[2]
PRIOR = "[prior]\nx0 = [0.0, 0.0, 1.0, 1.5707963267948966]\nP0 = [0.01, 0.01, 0.01, 0.01]\n"
SCENARIO = 'name = "mine"\nhorizon_s = 0.01\n' + PRIOR


def test_the_docs_table_is_the_code_table():
    text = (ROOT / "docs/bounds.md").read_text()
    m = re.search(r"<!-- bounds:begin -->\n(.*?)\n<!-- bounds:end -->", text, re.S)
    assert m, "docs/bounds.md has no bounds block"
    assert m.group(1) == markdown_table(), "re-render it: replace_block('docs/bounds.md', 'bounds', markdown_table())"
    assert len(m.group(1).splitlines()) == len(BOUNDS) + 2


def test_problem_at_the_edges():
    b = Bound(1.0, 2.0, "V", "why")
    BOUNDS["_t"] = b
    BOUNDS["_open"] = Bound(0.0, 2.0, "", "why", low_open=True)
    BOUNDS["_int"] = Bound(1.0, 9.0, "", "why", integer=True)
    try:
        assert problem("_t", 1.0) is None and problem("_t", 2.0) is None  # closed ends
        assert problem("_t", 0.9999999) == "0.9999999 V is outside [1, 2] V (why)"  # never rounded into the range
        assert problem("_t", 2.5) == "2.5 V is outside [1, 2] V (why)"
        assert problem("_t", float("nan")).startswith("nan is not a finite number; give a value in [1, 2] V")
        assert problem("_open", 0.0) == "0 is outside (0, 2] (why)" and problem("_open", 1e-300) is None
        assert problem("_int", 4.0) is None and problem("_int", 4.5).startswith("4.5 is not a whole number")
        assert check("_t", 1.5) == 1.5
        with pytest.raises(ValueError, match=r"^3 V is outside \[1, 2\] V \(why\)$"):
            check("_t", 3)
    finally:
        for k in ("_t", "_open", "_int"):
            del BOUNDS[k]


def test_the_defaults_the_library_and_the_studies_lie_inside():
    DriveConfig.model_validate(DriveConfig().model_dump())
    assert len(SCENARIOS) >= 13
    for f in sorted((ROOT / "studies").glob("*.toml")):
        load_study(f)


def _outside(key: str) -> tuple[type[Exception], object]:
    """A constructor given a value just above the range of ``key``: every key of the table is read somewhere."""
    b = BOUNDS[key]
    x = b.high * 1.01 if b.high > 0 else b.high + 1.0
    part, _, name = key.partition(".")
    if part == "motor":
        return lambda: MotorParams(**{name: x})
    if part == "noise":
        matrix, _, kind = name.partition(".")
        diag = [0.0013, 0.0013, 5e-6, 1e-10] if matrix == "Q" else [6e-4, 6e-4]
        diag[STATE_KINDS.index(kind) if kind else 0] = x
        return lambda: NoiseModel(**{matrix: diag})
    if key == "limit.u_max":
        return lambda: DriveConfig(limit={"u_max": x})
    if key == "T_L":
        return lambda: DriveConfig(T_L=x)
    if key == "reference":
        return lambda: _parse(SCENARIO + f"[reference]\npoints = [[0.0, {x!r}]]\n", "s")
    if part == "prior":
        vec, _, kind = name.partition(".")
        values = [0.0, 0.0, 1.0, 1.0] if vec == "x0" else [0.01] * 4
        values[STATE_KINDS.index(kind)] = x
        return lambda: _parse(SCENARIO.replace(f"{vec} = [", f"{vec} = {values!r} #["), "s")
    if part == "truth":
        section, _, field = name.partition(".")
        value = [1.0, x] if field in ("gain", "offset") else x
        return lambda: _parse(SCENARIO + f"[truth.{section}]\n{field} = {value!r}\n", "s")
    if part == "estimator":
        from pmsm.estimators.ekf_load import make_params

        return lambda: make_params(DriveConfig(), **{name: x})
    raise AssertionError(f"no test input for {key}")


@pytest.mark.parametrize("key", list(BOUNDS))
def test_every_key_is_checked_where_it_is_given(key):
    with pytest.raises((ValueError, ValidationError)) as e:
        _outside(key)()
    assert f"is outside {BOUNDS[key].range_text()}" in str(e.value)


def _refused(capsys, argv: list[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    out, err = capsys.readouterr()
    assert exc.value.code == 2 and out == "" and "Traceback" not in err, err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err


CONFIGS = [
    ('{"motor": {"J": 1e-12}}', "motor.J: 1e-12 kg m^2 is outside [1e-07, 10000] kg m^2"),
    ('{"motor": {"Rs": 1e-300}}', "motor.Rs: 1e-300 ohm is outside [0.0001, 1000] ohm"),
    ('{"noise": {"R": [1e-300, 1e-300]}}', "noise.R: diagonal entry [0, 0]: 1e-300 A^2 is outside [1e-12, 10000] A^2"),
    ('{"noise": {"Q": [0.0013, 0.0013, 1e300, 0]}}', "noise.Q: diagonal entry [2, 2] (omega): 1e+300 (rad/s)^2 is"),
    ('{"motor": {"p": 4.5}}', "motor.p: 4.5 is not a whole number; give one in [1, 100]"),
    ('{"motor": {"p": 0}}', "motor.p: 0 is outside [1, 100]"),
    ('{"T_L": 1e300}', "T_L: 1e+300 N m is outside [-100000, 100000] N m"),
    ('{"limit": {"u_max": 1e300}}', "limit.u_max: 1e+300 V is outside [0.01, 100000] V"),
]


@pytest.mark.parametrize(("text", "needle"), CONFIGS)
def test_a_drive_no_motor_has_is_refused_by_config(tmp_path, capsys, text, needle):
    """Each of these ran every run into NaN and printed ``nan ± nan`` with exit code 0."""
    cfg = tmp_path / "drive.json"
    cfg.write_text(text)
    err = _refused(capsys, ["compare", "--config", str(cfg), "--runs", "2", "--horizon", "0.01", "--estimator", "ekf"])
    assert f"error: {cfg}: {needle}" in err


SCENARIOS_BAD = [
    (PRIOR.replace("1.0, 1.57", "1e308, 1.57"), "prior.x0: entry 2 (omega): 1e+308 rad/s is outside [-100000, 100000]"),
    (PRIOR.replace("0.01, 0.01]", "0.01, 1e300]"), "prior.P0: diagonal entry [3, 3] (theta): 1e+300 rad^2 is outside"),
    (PRIOR + "[load]\npoints = [[0.0, 1e300]]\n", "load: points[0]: T_L at t = 0 s: 1e+300 N m is outside [-100000,"),
    (PRIOR + "[truth]\nmotor = {J = 1e-12}\n", "truth.motor: motor.J: 1e-12 kg m^2 is outside [1e-07, 10000] kg m^2"),
    (PRIOR + "[truth]\nmotor = {p = 4.5}\n", "truth.motor: motor.p: 4.5 is not a whole number"),
    (PRIOR + "[truth.sensor]\ngain = [1.0, 1e300]\n", "truth.sensor.gain: entry 1 (i_beta): 1e+300 is outside"),
]


@pytest.mark.parametrize(("body", "needle"), SCENARIOS_BAD)
def test_a_scenario_no_drive_has_is_refused(tmp_path, capsys, body, needle):
    f = tmp_path / "mine.toml"
    f.write_text('name = "mine"\nhorizon_s = 0.01\n' + body)
    err = _refused(capsys, ["compare", "--scenario", str(f), "--runs", "2", "--estimator", "ekf"])
    assert needle in err and str(f) in err, err


@pytest.mark.parametrize(
    ("line", "needle"),
    [
        ("x0 = [0.0, 0.0, true, 1.0]", "prior.x0: x0 takes numbers, got True"),
        ('P0 = [0.01, 0.01, "0.01", 0.01]', "prior.P0: P0 takes numbers, got '0.01'"),
        ("horizon_s = true", "horizon_s: horizon_s takes a number of seconds, got True"),
        ("[truth.sensor]\nquantization = '0.1'", "truth.sensor.quantization: Input should be a valid number"),
        ("[truth.inverter]\ndead_time_voltage = true", "truth.inverter.dead_time_voltage: Input should be a valid"),
        ("[truth]\nmotor = {Rs = true}", "truth.motor: motor.Rs takes a number, got True"),
        ("[load]\npoints = [[0.0, true]]", "load.points.0.1: Input should be a valid number"),
    ],
)
def test_scenario_truth_values_are_strict(tmp_path, line, needle):
    """A scenario file's truth values are read strictly too: a bool or a string is not a number."""
    if line.startswith(("x0", "P0")):
        text = SCENARIO.replace(line.split(" =")[0] + " = [", line + " #[")
    elif line.startswith("horizon_s"):
        text = SCENARIO.replace("horizon_s = 0.01", line)
    else:
        text = SCENARIO + line + "\n"
    with pytest.raises(ValueError) as e:
        _parse(text, "s.toml")
    assert needle in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_a_drive_inside_the_ranges_that_diverges_is_still_counted_as_diverged(tmp_path, capsys):
    """The ranges refuse what no drive has, nothing more: the lightest rotor the table allows makes the PI loop
    blow up, and the runs are counted in ``diverged`` (exit 0), as before."""
    cfg = tmp_path / "drive.json"
    cfg.write_text(f'{{"motor": {{"J": {BOUNDS["motor.J"].low!r}}}}}')
    main(["compare", "--config", str(cfg), "--scenario", "seed-ptheta-1", "--estimator", "ekf", "--runs", "3",
          "--horizon", "0.05", "--json"])  # fmt: skip
    (rec,) = json.loads(capsys.readouterr().out)
    assert rec["runs"] == 3 and rec["diverged"] == 3 and rec["loss_mean"] is None
