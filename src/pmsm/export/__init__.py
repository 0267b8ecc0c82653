"""``pmsm export``: the chosen estimator and controller as a portable C99 library, with its checks.

:func:`export_library` writes the folder (:mod:`pmsm.export.generate` makes the library itself): the header
and source, an example ``main.c``, a recorded run of the pair (``input.csv``: the measured currents and the
request; ``reference.csv``: the compiled kernels' commands and beliefs along it, so ``make check`` compares the
double build with pmsm from a shell), the Cortex-M4F image's sources and a Makefile. :mod:`pmsm.export.host`
builds the library on the host and closes it around the project's plant.
"""

from __future__ import annotations

import os
from pathlib import Path
from string import Template

import numpy as np

from pmsm import __version__
from pmsm.export.generate import CONTROLLER_EXPORTS, ESTIMATOR_EXPORTS, REALS, generate_library, template
from pmsm.model.params import DriveConfig

__all__ = [
    "ARM_TOLERANCE",
    "CONTROLLER_EXPORTS",
    "DEFAULT_SCENARIO",
    "ESTIMATOR_EXPORTS",
    "REALS",
    "RECORDED_ROWS",
    "default_scenario",
    "export_library",
    "recorded_run",
]

#: Samples of the bundled recorded run (0.25 s at 125 us): long enough for the Gaussian sum to resolve the
#: angle, short enough for the emulator to take a second.
RECORDED_ROWS = 2000
#: ``make qemu``'s tolerance: the Cortex-M4F float32 outputs against the host float32 build, relative to each
#: column's largest magnitude. Both do the same IEEE single-precision operations in the same order
#: (``-ffp-contract=off``); the math libraries differ (newlib's sinf, cosf, expf, logf against glibc's, an ulp
#: or so apart), and the filters carry such differences on: measured up to 1.2e-4 (reduced-ekf), the size of
#: the float32 build's own distance from the double build on the same input (2.3e-4 there).
ARM_TOLERANCE = 1e-3

#: The scenario whose prior the example takes and whose run is bundled, per estimator (others: seed-ptheta-10,
#: the unknown start angle that the Gaussian sums are for). The load-aware filters take load-step, where their
#: load state matters. (From seed-ptheta-10's ambiguous start, a float32 replay of a recorded double run can
#: leave that run's branch: at 1 rad/s the angle is barely observable and rounding picks the branch; the
#: closed-loop studies of docs/export.md are the measure of what float32 does there.)
DEFAULT_SCENARIO = {"ekf-load": "load-step", "gsf-load": "load-step", "ekf-imm": "load-step"}


def default_scenario(estimator: str) -> str:
    """The scenario :func:`export_library` bundles for ``estimator`` when none is given.

    The load-aware filters take ``load-step``, where their load state matters; the others the unknown start
    angle ``seed-ptheta-10`` that the Gaussian sums are for (:data:`DEFAULT_SCENARIO`).

    Parameters
    ----------
    estimator : str
        The estimator's name.

    Returns
    -------
    str
        The scenario's name.
    """
    return DEFAULT_SCENARIO.get(estimator, "seed-ptheta-10")


_COPIED = ("main.c", "compare.c", "arm_main.c", "startup.c", "arm.ld")


def recorded_run(
    estimator: str, controller: str, config: DriveConfig, scenario: str, rows: int, seed: int = 0, run: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """A closed-loop run of the compiled kernels, as the exported library's input and expected output.

    Parameters
    ----------
    estimator, controller
        The pair's names.
    config
        The nominal drive.
    scenario
        The scenario (prior, request, truth) of the run.
    rows
        Samples ``k = 0 .. rows - 1`` (each 125 us at the default sampling period).
    seed, run
        Which run of which study (the same noise as ``pmsm simulate --seed --run``).

    Returns
    -------
    inputs : ndarray (rows, 3)
        ``y_alpha, y_beta`` [A] and ``omega_ref`` [rad/s] per sample.
    outputs : ndarray (rows, 4)
        ``u_alpha, u_beta`` [V], ``omega_hat`` [rad/s], ``theta_hat`` [rad]: the command after the update
        with ``y_k``, as :func:`pmsm.loop.simulation.simulate` records it.
    """
    from pmsm.loop.simulation import simulate

    tr = simulate(
        scenario, estimator=estimator, controller=controller, horizon_s=rows * config.motor.dt, seed=seed, run=run,
        config=config,
    )  # fmt: skip
    d = tr.data
    inputs = np.column_stack([d["y_alpha"], d["y_beta"], d["omega_bar"]])[:rows]
    outputs = np.column_stack([d["u_alpha"], d["u_beta"], d["omega_hat"], d["theta_hat"]])[:rows]
    return inputs, outputs


def _csv(header: str, rows: np.ndarray) -> str:
    return header + "\n" + "".join(",".join(f"{v:.17g}" for v in r) + "\n" for r in rows)


def export_library(
    estimator: str,
    controller: str,
    out: str | os.PathLike[str],
    *,
    config: DriveConfig | None = None,
    real: str = "double",
    scenario: str | None = None,
    rows: int = RECORDED_ROWS,
) -> list[Path]:
    """Write the exported library of ``estimator`` + ``controller`` and its checks into the folder ``out``.

    Parameters
    ----------
    estimator, controller
        Names in :data:`ESTIMATOR_EXPORTS` and :data:`CONTROLLER_EXPORTS`.
    out
        The folder (created if missing; its parent must exist). Files of an earlier export are replaced.
    config
        The nominal drive (default :class:`pmsm.model.params.DriveConfig`).
    real
        The default scalar type of the build, ``"float"`` or ``"double"``.
    scenario
        The scenario whose prior the example uses and whose run 0 (seed 0) is bundled as the recorded input
        (default :func:`default_scenario`).
    rows
        Samples of the bundled run.

    Returns
    -------
    list of Path
        The files written.
    """
    from pmsm.truth.scenarios import get_scenario

    config = config or DriveConfig()
    scenario = scenario or default_scenario(estimator)
    sc = get_scenario(scenario)
    files = generate_library(estimator, controller, config, real, sc.x0, sc.P0, sc.name)
    inputs, outputs = recorded_run(estimator, controller, config, scenario, rows)
    values = {"estimator": estimator, "controller": controller, "real_default": real,
              "arm_tolerance": f"{ARM_TOLERANCE:g}", "version": __version__,
              "limit": f"{config.limit.kind} {config.limit.value:g} V", "dt_us": f"{config.motor.dt * 1e6:g}",
              "scenario": sc.name, "rows": str(rows)}  # fmt: skip
    files["Makefile"] = Template(template("Makefile")).substitute(values)
    files["README.md"] = Template(template("README.md")).substitute(values)
    for name in _COPIED:
        files[name] = template(name)
    files["input.csv"] = _csv("y_alpha,y_beta,omega_ref", inputs)
    files["reference.csv"] = _csv("u_alpha,u_beta,omega_hat,theta_hat", outputs)
    cells = ",\n".join("    {" + ", ".join(f"(pmsm_real){v:.17g}" for v in r) + "}" for r in inputs)
    files["recorded_input.h"] = (
        f"/* The bundled recorded input ({sc.name}, seed 0, run 0): y_alpha, y_beta [A], omega_ref [rad/s]. */\n"
        f"#define RECORDED_ROWS {rows}u\nstatic const pmsm_real recorded_input[{rows}][3] = {{\n{cells}\n}};\n"
    )
    folder = Path(out)
    folder.mkdir(exist_ok=True)
    written = []
    for name, text in files.items():
        path = folder / name
        tmp = folder / f".{name}.tmp"
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
        written.append(path)
    return written
