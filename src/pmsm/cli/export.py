"""``pmsm export``: write the chosen estimator and controller as a portable C99 library (:mod:`pmsm.export`).

User errors are ``ValueError``s or :class:`pmsm.cli.app.UserError`s with one line, which :func:`pmsm.cli.app.main`
prints with exit code 2; every check runs before the recorded run is simulated or a file is written.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

__all__ = ["export_cmd"]


def export_cmd(
    estimator: Annotated[
        str, typer.Option(help="estimator: ekf, reduced-ekf, ekf-load, gsf, gsf-load or ekf-imm")
    ] = "ekf",
    controller: Annotated[str, typer.Option(help="controller: pi")] = "pi",
    config: Annotated[
        Path | None, typer.Option("--config", help="drive configuration JSON (motor, noise, limit)")
    ] = None,
    real: Annotated[str, typer.Option("--real", help="default scalar type of the build: float or double")] = "double",
    scenario: Annotated[
        str | None,
        typer.Option(
            help="scenario whose prior the example uses and whose run 0 is bundled as input (default: "
            "load-step for ekf-load, gsf-load and ekf-imm, else seed-ptheta-10)"
        ),
    ] = None,
    # text, not Path: Path("") is ".", and an empty --out must not make the current folder the library
    out: Annotated[str, typer.Option("--out", help="output folder (created; its parent must exist)")] = "",
) -> None:
    """Write ESTIMATOR + CONTROLLER as a C99 library (header, source, Makefile, example, recorded run)."""
    from pmsm.cli.app import fail
    from pmsm.cli.options import _config, parse_names
    from pmsm.export import CONTROLLER_EXPORTS, ESTIMATOR_EXPORTS, REALS, export_library
    from pmsm.io.paths import check_output_dir

    parse_names(estimator, "estimator", flag="--estimator", many=False)
    parse_names(controller, "controller", flag="--controller", many=False)
    if estimator not in ESTIMATOR_EXPORTS:
        fail(f"--estimator {estimator}: not exported to C; choose from {', '.join(ESTIMATOR_EXPORTS)}")
    if controller not in CONTROLLER_EXPORTS:
        fail(f"--controller {controller}: not exported to C; choose from {', '.join(CONTROLLER_EXPORTS)}")
    if real not in REALS:
        fail(f"--real takes float or double, got {real!r}")
    if scenario is not None:
        parse_names(scenario, "scenario", flag="--scenario", many=False)
    if not out.strip():
        fail("--out takes the folder to write the library into, e.g. --out ekf_pi/")
    cfg = _config(config)
    check_output_dir(out, flag="--out", inputs=[config] if config else [])
    files = export_library(estimator, controller, out, config=cfg, real=real, scenario=scenario)
    typer.echo(f"wrote {len(files)} files to {out}: {', '.join(p.name for p in files)}")
    typer.echo(f"build and check: make -C {out} check  (make arm, make qemu for the Cortex-M4F image)")
