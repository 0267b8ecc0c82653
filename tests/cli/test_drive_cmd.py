"""``pmsm drive``: the drive shown with units and rpm; ``--template`` writes a drive.json that --config reads back."""

from __future__ import annotations

import json
import math

import pytest

from pmsm.cli import main
from pmsm.controllers.pi import make_params as pi_params
from pmsm.model.bounds import BOUNDS
from pmsm.model.params import DriveConfig, MotorParams, load_config, mechanical_rpm
from pmsm.truth.scenarios import SCENARIOS

CUSTOM = {
    "motor": {"Ld": 0.003, "Lq": 0.0045, "p": 3, "J": 0.05},
    "noise": {"Q": [[0.0013, 0.0001, 0, 0], [0.0001, 0.0013, 0, 0], [0, 0, 5e-6, 0], [0, 0, 0, 1e-10]]},
    "limit": {"kind": "box", "u_max": 40.0},
    "T_L": 0.5,
}


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        main(list(argv))
        code = 0
    except SystemExit as e:
        code = int(e.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def test_mechanical_rpm_is_the_shaft_speed():
    """One electrical turn per second is 1/p of a shaft turn: 60/p rpm."""
    assert mechanical_rpm(2 * math.pi, 4.0) == pytest.approx(15.0, rel=1e-15)
    assert mechanical_rpm(-2 * math.pi * 3, 3.0) == pytest.approx(-60.0, rel=1e-15)


def test_drive_shows_every_parameter_with_its_unit_and_speeds_in_rpm(capsys):
    code, out, err = _run(capsys, "drive")
    assert code == 0 and err == "", err
    d = DriveConfig()
    lines = out.splitlines()
    assert lines[0] == "drive: the nominal drive (docs/model.md, 'The test system')"
    for name in MotorParams.model_fields:
        value = getattr(d.motor, name)
        unit = BOUNDS[f"motor.{name}"].unit
        want = f"= Ls ({d.motor.Ls:.6g} {unit})" if value is None else f"{value:.6g} {unit}".rstrip()
        assert any(line.split()[:1] == [name] and want in line for line in lines), (name, want)
    q = d.noise.Q
    assert f"Q = diag({q[0][0]:.6g} A^2, {q[1][1]:.6g} A^2, {q[2][2]:.6g} (rad/s)^2, {q[3][3]:.6g} rad^2)" in out
    assert f"R = diag({d.noise.R[0][0]:.6g} A^2, {d.noise.R[1][1]:.6g} A^2)" in out
    assert f"u_max = {d.limit.value:.6g} V" in out and f"{1 / d.motor.dt:.6g} samples per second" in out
    p = pi_params(d)
    assert f"Pi={p.Pi:.6g} Ii={p.Ii:.6g} Pu={p.Pu:.6g} Iu={p.Iu:.6g}" in out
    w = SCENARIOS["seed-ptheta-1"].omega_bar
    assert f"{w:.6g} rad/s ({mechanical_rpm(w, d.motor.p):.6g} rpm)" in out
    top = BOUNDS["reference"].high
    assert f"±{top:.6g} rad/s ({mechanical_rpm(top, d.motor.p):.6g} rpm)" in out
    base = d.limit.value / d.motor.Psi_pm
    assert f"{base:.6g} rad/s ({mechanical_rpm(base, d.motor.p):.6g} rpm)" in out


def test_drive_config_shows_that_config(capsys, tmp_path):
    cfg = tmp_path / "drive.json"
    cfg.write_text(json.dumps(CUSTOM))
    code, out, _ = _run(capsys, "drive", "--config", str(cfg))
    assert code == 0 and out.splitlines()[0] == f"drive: {cfg}"
    assert "0.0045 H" in out and "|u_alpha|, |u_beta| <= u_max (box), u_max = 40 V" in out
    assert "T_L = 0.5 N m" in out and "  Q = [0.0013, 0.0001, 0, 0]" in out
    assert f"({mechanical_rpm(30.0, 3.0):.6g} rpm)" in out  # p = 3 here
    bad = tmp_path / "bad.json"
    bad.write_text('{"motor": {"p": 4.5}}')
    code, out, err = _run(capsys, "drive", "--config", str(bad))
    assert code == 2 and out == "" and err.count("\n") == 1 and "motor.p: 4.5 is not a whole number" in err


def test_the_template_loads_back_to_the_identical_drive(capsys, tmp_path):
    out = tmp_path / "drive.json"
    code, text, err = _run(capsys, "drive", "--template", str(out))
    assert code == 0 and text == f"wrote {out} (edit it, then pass it as --config {out})\n", err
    assert load_config(out) == DriveConfig()
    assert set(json.loads(out.read_text())["motor"]) == set(MotorParams.model_fields)  # every field, to edit
    cfg = tmp_path / "custom.json"
    cfg.write_text(json.dumps(CUSTOM))
    again = tmp_path / "again.json"
    assert _run(capsys, "drive", "--config", str(cfg), "--template", str(again))[0] == 0
    assert load_config(again) == load_config(cfg) != DriveConfig()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.json", "custom.json", "drive.json"]  # no temporaries


def test_the_template_refuses_to_overwrite_unless_forced(capsys, tmp_path):
    out = tmp_path / "drive.json"
    out.write_text("mine\n")
    code, text, err = _run(capsys, "drive", "--template", str(out))
    assert code == 2 and text == ""
    assert err == f"error: --template {out} exists; pass --force to replace it, or choose another name\n"
    assert out.read_text() == "mine\n"
    assert _run(capsys, "drive", "--template", str(out), "--force")[0] == 0
    assert load_config(out) == DriveConfig()


def test_a_failed_template_write_leaves_the_old_file(capsys, tmp_path, monkeypatch):
    """The file is written beside its name and renamed: a write that fails leaves the old file, no part."""
    out = tmp_path / "drive.json"
    out.write_text("mine\n")

    def broken(config):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("pmsm.cli.drive.template_text", broken)
    code, _, err = _run(capsys, "drive", "--template", str(out), "--force")
    assert code == 2 and "No space left on device" in err and err.count("\n") == 1
    assert out.read_text() == "mine\n" and [p.name for p in tmp_path.iterdir()] == ["drive.json"]


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--template", "drive.txt"], "--template drive.txt: use a .json file name"),
        (["--template", "nofolder/drive.json"], "folder nofolder does not exist"),
        (["--template", "adir.json"], "--template adir.json is a directory"),
        (["--template", "/proc/x/drive.json"], "folder /proc/x does not exist"),
        (["--config", "c.json", "--template", "c.json", "--force"], "--template c.json is the input c.json"),
        (["--config", "none.json"], "cannot read configuration none.json"),
    ],
)
def test_bad_paths_are_one_line_exit_2(capsys, tmp_path, monkeypatch, argv, needle):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "adir.json").mkdir()
    (tmp_path / "c.json").write_text("{}")
    code, out, err = _run(capsys, "drive", *argv)
    assert code == 2 and out == "" and err.startswith("error: ") and err.count("\n") == 1, err
    assert needle in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir.json", "c.json"]
    assert (tmp_path / "c.json").read_text() == "{}"
