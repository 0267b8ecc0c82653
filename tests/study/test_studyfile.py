"""Study files: the grid they resolve to, and one-line errors (exit 2, nothing written) for bad ones."""

from __future__ import annotations

import pytest

from pmsm.cli import main
from pmsm.studies.studyfile import load_study, parse_study, study_from_grid

FLAT = """
name = "small"
scenarios = ["seed-ptheta-1", "seed-ptheta-10"]   # names or paths of scenario files
estimators = ["ekf", "gsf"]
controllers = ["pi"]
runs = 3000
horizon_s = 1.0
seed = 77
"""


def test_the_flat_file_of_the_issue_works_as_written(tmp_path):
    p = tmp_path / "small.toml"
    p.write_text(FLAT)
    s = load_study(p)
    assert (s.name, s.seed, s.horizon_s, s.q, s.chunk_runs) == ("small", 77, 1.0, 1e-4, 256)
    assert [c.id for c in s.cells] == [
        "seed-ptheta-1__pi__ekf", "seed-ptheta-1__pi__gsf", "seed-ptheta-10__pi__ekf", "seed-ptheta-10__pi__gsf",
    ]  # fmt: skip
    assert all(c.runs == 3000 and c.option == "default" and c.plant is None for c in s.cells)
    chunks = s.chunks(s.cells[0])
    assert chunks[0] == (0, 256) and chunks[-1] == (2816, 3000) and len(chunks) == 12
    assert sum(hi - lo for lo, hi in chunks) == 3000
    assert s.file_text == FLAT and s.total_runs == 12000


def test_hash_ignores_comments_but_not_the_numbers():
    a = parse_study(FLAT)
    assert parse_study(FLAT.replace("# names or paths of scenario files", "")).sha256 == a.sha256
    assert parse_study(FLAT.replace("runs = 3000", "runs = 3001")).sha256 != a.sha256
    assert parse_study(FLAT.replace("seed = 77", "seed = 78")).sha256 != a.sha256


def test_options_sweep_runs_per_scenario_order_exclude_and_plants():
    s = parse_study(
        """
scenarios = ["seed-ptheta-0.01", {scenario = "seed-ptheta-10", runs = 50}]
estimators = ["ekf", "gsf"]
controllers = ["pi", {controller = "dual", v = [1e-5, 1e-4], h = 20}]
plants = ["euler-ab", "salient-dq"]
order = ["controller", "estimator"]
exclude = ["dual/gsf"]
runs = 10
"""
    )
    first = [(c.controller, c.estimator, c.option, c.plant) for c in s.cells if c.scenario == "seed-ptheta-0.01"]
    assert first[:6] == [
        ("pi", "ekf", "default", "euler-ab"), ("pi", "ekf", "default", "salient-dq"),
        ("pi", "gsf", "default", "euler-ab"), ("pi", "gsf", "default", "salient-dq"),
        ("dual", "ekf", "v=1e-05,h=20", "euler-ab"), ("dual", "ekf", "v=1e-05,h=20", "salient-dq"),
    ]  # fmt: skip
    assert [(c, o) for c, e, o, p in first if c == "dual" and p == "euler-ab"] == [
        ("dual", "v=1e-05,h=20"), ("dual", "v=0.0001,h=20"),
    ]  # fmt: skip
    assert len(first) == (2 + 2) * 2  # pi on 2 estimators, dual (2 values of v) on the EKF only, 2 plants
    assert {c.runs for c in s.cells if c.scenario == "seed-ptheta-10"} == {50}
    assert {c.runs for c in s.cells if c.scenario == "seed-ptheta-0.01"} == {10}
    dual = next(c for c in s.cells if c.controller == "dual")
    assert dual.controller_options == {"v": 1e-5, "h": 20} and dual.id.endswith("__v=1e-05,h=20__euler-ab")
    assert len({c.id for c in s.cells}) == len(s.cells)


def test_paired_rules_resolve_like_the_controller_study():
    s = parse_study(
        """
scenarios = ["seed-ptheta-1"]
estimators = ["ekf", "gsf"]
controllers = ["pi", "lqg", "cautious"]
runs = 4
[[paired]]
reference = "pi/ekf"
cells = ["pi/gsf", "cautious/gsf"]
[[paired]]
reference = "pi/*"
"""
    )
    names = {c.id: f"{c.controller}/{c.estimator}" for c in s.cells}
    assert [(names[a], names[b]) for a, b in s.paired] == [
        ("lqg/ekf", "pi/ekf"), ("cautious/ekf", "pi/ekf"), ("pi/gsf", "pi/ekf"), ("lqg/gsf", "pi/gsf"),
        ("cautious/gsf", "pi/ekf"), ("cautious/gsf", "pi/gsf"),
    ]  # fmt: skip


def test_compare_grid_is_a_study():
    s = study_from_grid(["seed-ptheta-1"], ["ekf"], [("pi", {}), ("lqg", {"v": 1e-4})], runs=5, horizon_s=0.1,
                        seed=3, q=1e-4, plant="euler-ab")  # fmt: skip
    assert [c.id for c in s.cells] == ["seed-ptheta-1__pi__ekf", "seed-ptheta-1__lqg__ekf__v=0.0001"]
    assert {c.plant for c in s.cells} == {"euler-ab"}


BAD = [
    ("bogus = 1", "unknown key 'bogus'"),
    ('runs = "3000"', "runs: input should be a valid integer"),
    ("runs = 0", "runs: input should be greater than 0"),
    ("seed = -1", "seed: input should be greater than or equal to 0"),
    ("horizon_s = -1.0", "horizon_s: input should be greater than 0"),
    ('scenarios = ["nope"]', "scenarios[0]: unknown scenario 'nope'"),
    ('scenarios = ["missing/file.toml"]', "scenarios[0]: scenario file 'missing/file.toml' not found"),
    ("scenarios = [{scenario = 'seed-ptheta-1', runz = 3}]", "unknown key 'scenarios[0].runz'"),
    ("scenarios = []", "scenarios: list should have at least 1 item"),
    ('estimators = ["ukf9"]', "estimators[0]: unknown estimator 'ukf9'"),
    ("estimators = [{estimator = 'ekf', M = 3}]", "estimator 'ekf' has no option 'M'"),
    ('controllers = ["pid"]', "controllers[0]: unknown controller 'pid'"),
    ("controllers = [{controller = 'pi', v = 1.0}]", "controller 'pi' has no option 'v'"),
    ("controllers = [{controller = 'lqg', v = -1.0}]", "v (input weight"),
    ("controllers = [{controller = 'lqg', v = []}]", "controllers[0].v: an option value is a number"),
    ('plants = ["nope"]', "plants[0]: unknown plant 'nope'"),
    ('exclude = ["pi/ekf"]', "the grid is empty"),
    ('[[paired]]\nreference = "lqg/ekf"', "paired[0].reference: controller 'lqg' is not among"),
    ('[[paired]]\nreference = "pi"', "write a cell as 'controller/estimator'"),
    ('[[analysis]]\nkind = "nope"', "analysis[0].kind: unknown analysis 'nope'"),
    ('[[analysis]]\nkind = "hyperstate-decisions"\ntrajectoriez = 3', "unknown key 'analysis[0].trajectoriez'"),
    # checked with the file, not after the whole grid has run (a correction makes it another study)
    ('[[analysis]]\nkind = "hyperstate-decisions"\nhorizon_s = 0.0001', "analysis[0].horizon_s: 0.0001 s is shorter"),
    ('[[analysis]]\nkind = "hyperstate-decisions"\nhorizon_s = 1e12', "analysis[0].horizon_s = 1e+12 needs about"),
    ('[[analysis]]\nkind = "hyperstate-decisions"\ntrajectories = 100000000', "analysis[0].trajectories: input sh"),
    ("config = {motor = {Rs = -1.0}}", "config: motor.Rs: -1 ohm is outside [0.0001, 1000] ohm"),
    ("config = {motr = {}}", "config: motr: unknown field; did you mean 'motor'?"),
    # read as strictly as --config: a TOML true or a quoted number is not a number (it ran with Rs = 1.0)
    ("config = {motor = {Rs = true}}", "config: motor.Rs: Input should be a valid number, got True"),
    ('config = {motor = {Rs = "0.28"}}', "config: motor.Rs: Input should be a valid number, got the string '0.28'"),
    ('config = {limit = {u_max = "50"}}', "config: limit.u_max: Input should be a valid number, got the string '50'"),
    ('config = {T_L = "1"}', "config: T_L: Input should be a valid number, got the string '1'"),
    ('config = {noise = {Q = [1, 1, "1", 1]}}', "config: noise.Q: Q must be a 4x4 matrix or its 4 diagonal entries"),
    ("config = {limit = {kind = 1}}", "config: limit.kind"),
    # and within the physical ranges of pmsm.model.bounds
    ("config = {motor = {J = 1e-12}}", "config: motor.J: 1e-12 kg m^2 is outside [1e-07, 10000] kg m^2"),
    ("config = {motor = {p = 4.5}}", "config: motor.p: 4.5 is not a whole number; give one in [1, 100]"),
    ("config = {T_L = 1e300}", "config: T_L: 1e+300 N m is outside [-100000, 100000] N m"),
    ("runs = [", "not valid TOML"),
]


@pytest.mark.parametrize(("line", "needle"), BAD)
def test_bad_study_files_give_one_line_exit_2_and_write_nothing(tmp_path, capsys, line, needle):
    base = {
        "scenarios": 'scenarios = ["seed-ptheta-1"]', "estimators": 'estimators = ["ekf"]',
        "controllers": 'controllers = ["pi"]', "runs": "runs = 4",
    }  # fmt: skip
    key = line.split("=")[0].strip()
    lines = [v for k, v in base.items() if k != key]
    text = "\n".join(lines if line.startswith("[[") else [line, *lines])
    if line.startswith("[["):
        text += "\n" + line
    p = tmp_path / "bad.toml"
    p.write_text(text)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        main(["study", "run", str(p), "--out", str(out)])
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert needle in err and str(p) in err, err
    assert not out.exists()


def test_missing_file_and_missing_key(tmp_path, capsys):
    for argv, needle in (
        (["study", "run", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o")], "study file not found"),
        (["study", "status", str(tmp_path)], "holds no study"),
    ):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2 and needle in capsys.readouterr().err
    p = tmp_path / "x.toml"
    p.write_text('scenarios = ["seed-ptheta-1"]\nestimators = ["ekf"]\ncontrollers = ["pi"]\n')
    with pytest.raises(ValueError, match="missing key 'runs'"):
        load_study(p)


def test_a_config_file_is_read_as_strictly_as_config(tmp_path):
    """A study's ``config = "drive.json"`` refuses a field given twice, as ``--config`` does (it ran with the
    last value), and accepts a byte-order mark, as ``--config`` does."""
    head = 'name = "c"\nscenarios = ["seed-ptheta-1"]\nestimators = ["ekf"]\ncontrollers = ["pi"]\nruns = 2\n'
    (tmp_path / "dup.json").write_text('{"limit": {"kind": "box", "kind": "circle"}}')
    (tmp_path / "bom.json").write_text('\ufeff{"limit": {"kind": "box", "u_max": 50}}', encoding="utf-8")
    f = tmp_path / "s.toml"
    f.write_text(head + 'config = "dup.json"\n')
    with pytest.raises(ValueError, match=r"config: 'dup.json': field 'kind' is given twice in one object"):
        load_study(f)
    f.write_text(head + 'config = "bom.json"\n')
    assert load_study(f).config.limit.kind == "box"


@pytest.mark.parametrize(
    ("name", "text", "needle"),
    [
        ("s.json", '{"motor": {"Rs": "0.28"}}', "motor.Rs: Input should be a valid number, got the string '0.28'"),
        ("b.json", '{"motor": {"Rs": true}}', "motor.Rs: Input should be a valid number, got True"),
        ("u.json", '{"limit": {"u_max": "50"}}', "limit.u_max: Input should be a valid number, got the string '50'"),
        ("big.json", '{"motor": {"J": 1e-12}}', "motor.J: 1e-12 kg m^2 is outside [1e-07, 10000] kg m^2"),
        ("t.toml", "T_L = true\n", "T_L: Input should be a valid number, got True"),
        ("r.toml", '[motor]\nRs = "0.28"\n', "motor.Rs: Input should be a valid number, got the string '0.28'"),
    ],
)
def test_a_config_file_gives_the_line_that_config_gives(tmp_path, capsys, name, text, needle):
    """``config = "s.json"`` in a study goes through the reader of ``--config`` (pmsm.model.params.load_config): the
    same refusal, naming the file as the study writes it; it ran with the string read as a number."""
    (tmp_path / name).write_text(text)
    f = tmp_path / "s.toml"
    f.write_text('scenarios = ["seed-ptheta-1"]\nestimators = ["ekf"]\ncontrollers = ["pi"]\nruns = 2\n'
                 f'config = "{name}"\n')  # fmt: skip
    lines = []
    for argv in (["study", "run", str(f), "--out", str(tmp_path / "out")],
                 ["compare", "--config", str(tmp_path / name), "--runs", "2", "--estimator", "ekf"]):  # fmt: skip
        with pytest.raises(SystemExit) as exc:
            main(argv)
        err = capsys.readouterr().err
        assert exc.value.code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
        assert needle in err, err
        lines.append(err)
    assert f"{f}: config: {name!r}: {needle}" in lines[0]
    assert lines[0].split(needle)[1] == lines[1].split(needle)[1]  # the same words after the key
    assert not (tmp_path / "out").exists()
