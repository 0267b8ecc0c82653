"""``pmsm drive``: the drive a command runs on, as a person reads it, and a drive.json to start one's own from.

Every command runs the nominal drive (docs/model.md, 'The test system') unless ``--config drive.json`` gives another;
neither was visible anywhere but in the source. ``pmsm drive`` prints it: each motor parameter with its unit
(the units of :data:`pmsm.model.bounds.BOUNDS`), the noise model (4), the voltage limit, the load, the sampling
period and the PI gains, and the speeds that matter (the request's range, the no-load speed at the voltage
limit, the speed noise) also in mechanical rpm. ``--template FILE`` writes the same drive as a JSON file that
``--config`` reads back to the identical :class:`~pmsm.model.params.DriveConfig`.

Registered on the app in :mod:`pmsm.cli.app`; user errors are one line with exit code 2 (:func:`pmsm.cli.app.main`).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Annotated, Any

import typer

from pmsm.cli.app import fail
from pmsm.cli.options import ConfigOpt, _config

__all__ = ["drive_cmd", "drive_lines", "template_text"]

_STATES = ("i_alpha", "i_beta", "omega", "theta")


def _g(x: float) -> str:
    return f"{x:.6g}"


def _speed(omega: float, p: float) -> str:
    """An electrical speed [rad/s] with the mechanical speed it means, in rpm."""
    from pmsm.model.params import mechanical_rpm

    return f"{_g(omega)} rad/s ({_g(mechanical_rpm(omega, p))} rpm)"


def _matrix(name: str, m: list[list[float]], units: list[str]) -> list[str]:
    """A covariance: its diagonal when it is diagonal, else its rows; the unit of each diagonal entry."""
    n = len(m)
    diagonal = all(m[i][j] == 0.0 for i in range(n) for j in range(n) if i != j)
    head = f"  {name} = "
    if diagonal:
        return [head + "diag(" + ", ".join(f"{_g(m[i][i])} {units[i]}" for i in range(n)) + ")"]
    rows = [head + "[" + ", ".join(_g(x) for x in m[0]) + "]"]
    rows += [" " * len(head) + "[" + ", ".join(_g(x) for x in r) + "]" for r in m[1:]]
    return [*rows, " " * len(head) + "units of the diagonal: " + ", ".join(units)]


def drive_lines(config: Any, source: str) -> list[str]:
    """The drive ``config`` as lines of text (``source`` says where it came from).

    Parameters
    ----------
    config : DriveConfig
        The drive to show.
    source : str
        Its origin, for the first line (``the nominal drive``, a file name).

    Returns
    -------
    list of str
        The lines ``pmsm drive`` prints.
    """
    from pmsm.controllers import CONTROLLERS
    from pmsm.model.bounds import BOUNDS
    from pmsm.model.params import MotorParams
    from pmsm.truth.scenarios import SCENARIOS

    m = config.motor
    out = [f"drive: {source}", "motor (model (1): the estimators' and controllers'; a scenario's truth may differ)"]
    for name, field in MotorParams.model_fields.items():
        value = getattr(m, name)
        unit = BOUNDS[f"motor.{name}"].unit
        what = re.sub(r"\s*\[[^\]]*\]", "", field.description or "").split(" (")[0]
        if value is None:
            shown = f"= Ls ({_g(m.Ls)} {unit})"
        else:
            shown = f"{_g(value)} {unit}".rstrip()
        extra = f", {_g(1.0 / m.dt)} samples per second" if name == "dt" else ""
        out.append(f"  {name:<7} {shown:<22} {what}{extra}")
    q, r = config.noise.Q, config.noise.R
    units = [BOUNDS[f"noise.Q.{k}"].unit for k in ("current", "current", "omega", "theta")]
    out.append("noise (model (4), per sample): process noise Q on x = [i_alpha, i_beta, omega, theta], sensor noise R")
    out += _matrix("Q", q, units)
    out += _matrix("R", r, [BOUNDS["noise.R"].unit] * 2)
    out.append(f"  speed noise per sample: standard deviation {_speed(math.sqrt(q[2][2]), m.p)}")
    lim = config.limit
    shape = "|u| <= u_max (circle)" if lim.kind == "circle" else "|u_alpha|, |u_beta| <= u_max (box)"
    default = "" if lim.u_max is not None else f" (the {lim.kind}'s default)"
    out.append(f"voltage limit: {shape}, u_max = {_g(lim.value)} V{default}")
    out.append(f"load torque on the plant: T_L = {_g(config.T_L)} N m (the estimators assume 0)")
    pi = CONTROLLERS["pi"]
    params = pi.make_params(config)
    gains = " ".join(f"{k}={_g(getattr(params, k))}" for k in pi.options)
    out.append(f"PI gains (pi and oracle, docs/model.md, 'The PI cascade'; --copt NAME=VALUE): {gains}")
    torque = m.kp * m.p * m.Psi_pm
    request = BOUNDS["reference"].high
    out.append("speeds (electrical; mechanical = electrical / p, in rpm)")
    out.append(f"  requests allowed: ±{_speed(request, m.p)}")
    out.append(f"  the seed scenarios' request omega_bar: {_speed(SCENARIOS['seed-ptheta-1'].omega_bar, m.p)}")
    out.append(f"  no-load speed at the voltage limit, u_max / Psi_pm: {_speed(lim.value / m.Psi_pm, m.p)}")
    out.append(f"torque constant kp p Psi_pm: {_g(torque)} N m per A of i_q")
    return out


def template_text(config: Any) -> str:
    """``config`` as the JSON text of a drive.json (every field, ``null`` where the default follows another).

    Parameters
    ----------
    config : DriveConfig
        The drive.

    Returns
    -------
    str
        JSON that :func:`pmsm.model.params.config_from_json` reads back to a drive equal to ``config``.
    """
    text = json.dumps(config.model_dump(mode="json"), indent=2)
    # a matrix row (a list of numbers) on one line, as a person writes it
    return (
        re.sub(r"\[\s+([^\[\]{}]*?)\s+\]", lambda m: "[" + ", ".join(re.split(r",\s*", m.group(1))) + "]", text) + "\n"
    )


def drive_cmd(
    config: ConfigOpt = None,
    template: Annotated[
        Path | None, typer.Option("--template", help="write the drive as a drive.json to start your own from")
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="replace an existing --template file")] = False,
) -> None:
    """Show the drive: every motor parameter with its unit, Q, R, the voltage limit, the sampling period and
    the PI gains (the nominal drive, or --config's); --template FILE writes it as a JSON file for --config."""
    from pmsm.io.paths import check_output_file

    cfg = _config(config)
    if template is not None:
        check_output_file(template, flag="--template", suffixes=(".json",), inputs=(config,) if config else ())
        if template.exists() and not force:
            fail(f"--template {template} exists; pass --force to replace it, or choose another name")
        from pmsm.io.files import atomic_path

        with atomic_path(template) as tmp:
            tmp.write_text(template_text(cfg), encoding="utf-8")
        typer.echo(f"wrote {template} (edit it, then pass it as --config {template})")
        return
    title = "the nominal drive (docs/model.md, 'The test system')" if config is None else str(config)
    for line in drive_lines(cfg, title):
        typer.echo(line)
