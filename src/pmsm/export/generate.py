"""The C generator of ``pmsm export``: an estimator and a controller as a portable C99 library.

Why generated, and from what. The library must do the compiled kernels' arithmetic, operation for operation,
so that its double build can be checked against them to rounding (tests/loop/test_export.py) and a drive engineer
need not write the filter again by hand. Each concept has one C template in ``templates/`` (package data),
written once after its numba kernel and named after it: ``ekf.c`` (model (3), its Jacobian, the time update
and the Joseph-form measurement update of any n-state filter whose first two states are the currents),
``ekf_load.c`` (the load's cross terms, with the load walk's variance as an argument), ``load_x5.c`` (the
belief and load estimate of a 5-state posterior), ``gsf.c`` (the Gaussian-sum bank over any component filter),
``imm.c`` (the interacting multiple models over load-aware EKFs), ``reduced_ekf.c``, ``pi.c``, and ``core.c``
(angle wrapping, the voltage limit, the 2x2 inverse). An exported
estimator is a list of these pieces plus a small glue file (``est_*.c``: ``est_init``, ``est_first``,
``est_update``); the generator adds the drive's constants, taken from the same parameter records
(``make_params``) that the engine's kernels get, printed with 17 significant digits so that the double build
sees the very same numbers.

The public API and the time convention (``step.c``, ``pmsm_drive.h``) are those of :mod:`pmsm.loop.engine`: at
sample ``k`` the library is given ``y_k``, updates the belief with it (predicting with the command it returned
at ``k - 1``; nothing at ``k = 0``), and returns the command ``u_k`` computed on ``x(k|k)``, within the voltage
limit, which the engine applies to every controller output (the controller's own limit and the engine's
``saturate`` are both kept, as in the engine).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from string import Template

import numpy as np

from pmsm import __version__
from pmsm.model.params import Coeffs, DriveConfig, coeffs

__all__ = ["CONTROLLER_EXPORTS", "ESTIMATOR_EXPORTS", "REALS", "c_number", "generate_library", "template"]

#: The scalar types a library can be exported with (``--real``).
REALS = ("float", "double")


@dataclass(frozen=True)
class EstimatorExport:
    """How one estimator is assembled from the concept templates."""

    pieces: tuple[str, ...]  # templates, in dependency order (core.c comes first for every estimator)
    fields: str  # its members of pmsm_state beyond the belief
    n: int  # states of its (component) filter
    gaussian_sum: bool = False
    load: bool = False
    imm: bool = False  # modes of load-aware EKFs (pmsm.estimators.imm), each with its own load walk
    extra_api: str = ""  # declarations it adds to the header


_LOAD_API = (
    "/* The load torque estimate [N m] and, where variance is not NULL, its variance [(N m)^2]. */\n"
    "pmsm_real pmsm_load_estimate(const pmsm_state *s, pmsm_real *variance);\n"
)
_BANK_FIELDS = (
    "    pmsm_real X[GSF_M * GSF_N];         /* component means */\n"
    "    pmsm_real P[GSF_M * GSF_N * GSF_N]; /* component covariances, row-major */\n"
    "    pmsm_real w[GSF_M];                 /* weights */\n"
    "    unsigned char alive[GSF_M];         /* pruned components are dead for good */\n"
    "    unsigned long count;                /* steps, for the merge period (wraps harmlessly) */\n"
)

ESTIMATOR_EXPORTS: dict[str, EstimatorExport] = {
    "ekf": EstimatorExport(("ekf.c", "ekf_predict.c", "est_ekf.c"), "", 4),
    "reduced-ekf": EstimatorExport(("reduced_ekf.c",), "", 2),
    "ekf-load": EstimatorExport(
        ("ekf.c", "ekf_load.c", "load_x5.c", "est_ekf_load.c"),
        "    pmsm_real x5[5];  /* the 5-state filter: [i_alpha, i_beta, omega, theta, T_L] */\n    pmsm_real P5[25];\n",
        5,
        load=True,
        extra_api=_LOAD_API,
    ),
    "gsf": EstimatorExport(("ekf.c", "ekf_predict.c", "gsf.c", "est_gsf.c"), _BANK_FIELDS, 4, gaussian_sum=True),
    "gsf-load": EstimatorExport(
        ("ekf.c", "ekf_load.c", "gsf.c", "est_gsf_load.c"),
        _BANK_FIELDS,
        5,
        gaussian_sum=True,
        load=True,
        extra_api=_LOAD_API,
    ),
    "ekf-imm": EstimatorExport(
        ("ekf.c", "ekf_load.c", "load_x5.c", "imm.c", "est_ekf_imm.c"),
        "    pmsm_real X[IMM_M * IMM_N];         /* each mode's mean: [i_alpha, i_beta, omega, theta, T_L] */\n"
        "    pmsm_real P[IMM_M * IMM_N * IMM_N]; /* each mode's covariance, row-major */\n"
        "    pmsm_real mu[IMM_M];                /* mode probabilities: slow, fast */\n"
        "    pmsm_real x5[5];                    /* the mixture of the modes' posteriors */\n"
        "    pmsm_real P5[25];\n",
        5,
        load=True,
        imm=True,
        extra_api=_LOAD_API,
    ),
}

#: Controllers: their template and state members. The LQ family is not exported: its receding-horizon Riccati
#: recursion per sample (pmsm.controllers.lq) is what a firmware would not run in 125 us (docs/export.md).
CONTROLLER_EXPORTS: dict[str, tuple[str, str]] = {
    "pi": ("pi.c", "    pmsm_real S[3]; /* the PI running sums: speed, d and q current */\n"),
}


def template(name: str) -> str:
    """The text of the template ``name`` (package data ``pmsm/export/templates``).

    Parameters
    ----------
    name : str
        The template's file name, e.g. ``"ekf.c"`` or ``"Makefile"``.

    Returns
    -------
    str
        Its text (UTF-8).
    """
    return resources.files("pmsm.export").joinpath("templates", name).read_text(encoding="utf-8")


def c_number(x: float) -> str:
    """``x`` as a C double literal that reads back as the same double.

    Python's shortest round-trip form (at most 17 significant digits), with ``.0`` appended where it would
    otherwise read as a C integer: the double build then sees the very numbers the kernels use.

    Parameters
    ----------
    x : float
        The constant, in whatever unit the C code takes it.

    Returns
    -------
    str
        The literal, e.g. ``"0.000125"`` or ``"1e-06"`` or ``"3.0"``.

    Raises
    ------
    ValueError
        Where ``x`` is not finite: C99 has no portable literal for it.
    """
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot export the non-finite constant {x}")
    text = repr(x)
    return text if any(c in text for c in ".en") else text + ".0"


def _matrix(name: str, M: np.ndarray) -> str:
    M = np.asarray(M, dtype=float)
    rows = ", ".join("{" + ", ".join(f"K({c_number(v)})" for v in row) + "}" for row in M)
    return f"static const pmsm_real {name}[{M.shape[0]}][{M.shape[1]}] = {{{rows}}};"


def _vector(name: str, v: np.ndarray) -> str:
    v = np.asarray(v, dtype=float)
    return f"static const pmsm_real {name}[{v.shape[0]}] = {{{', '.join(f'K({c_number(x)})' for x in v)}}};"


def _coefficients(co: Coeffs) -> list[str]:
    names = {"a": "CO_A", "b": "CO_B", "c": "CO_C", "d": "CO_D", "e": "CO_E", "dt": "CO_DT", "load": "CO_LOAD",
             "Lq": "CO_LQ", "Psi_pm": "CO_PSI_PM", "u_max": "U_MAX"}  # fmt: skip
    lines = [f"#define {c} K({c_number(getattr(co, f))}) /* {f} */" for f, c in names.items()]
    lines.append(f"#define LIMIT_BOX {1 if co.limit_box else 0}")
    return lines


def _estimator_constants(name: str, ep: tuple) -> list[str]:
    spec = ESTIMATOR_EXPORTS[name]
    lines: list[str] = []
    if name == "reduced-ekf":
        return [_matrix("EKF_R", ep.R), _matrix("RED_Q", ep.Q_red), _matrix("RED_RZ", ep.R_z)]
    if spec.imm:
        return _imm_constants(ep)
    comp = ep.comp if spec.gaussian_sum else ep
    lines += [f"#define EKF_NMAX {spec.n}", _matrix("EKF_Q", comp.Q), _matrix("EKF_R", comp.R)]
    if spec.load:
        lines += [f"#define LOAD_Q K({c_number(comp.q_load)})", f"#define LOAD_P0 K({c_number(comp.P0_load)})"]
    if spec.gaussian_sum:
        lines += [
            f"#define GSF_SPLIT_SIGMA K({c_number(ep.split_sigma)})",
            f"#define GSF_PRUNE K({c_number(ep.prune)})",
            f"#define GSF_MERGE_GATE K({c_number(ep.merge_gate)})",
            f"#define GSF_MERGE_EVERY {int(ep.merge_every)}",
            f"#define comp_predict {'ekf_load_predict' if spec.load else 'ekf_predict'}",
        ]
    return lines


def _imm_constants(ep: tuple) -> list[str]:
    """The IMM's modes share the EKF's noise model and the load's prior; each has its own load walk."""
    first = ep.models[0]
    for m in ep.models[1:]:  # one EKF_Q, EKF_R and LOAD_P0 for all modes: say so if a mode differs
        same = np.array_equal(m.Q, first.Q) and np.array_equal(m.R, first.R) and m.P0_load == first.P0_load
        if not same or m.co != first.co:
            raise ValueError("the IMM's modes differ beyond their load walks; the export takes one noise model")
    return [
        "#define EKF_NMAX 5",
        _matrix("EKF_Q", first.Q),
        _matrix("EKF_R", first.R),
        f"#define LOAD_P0 K({c_number(first.P0_load)})",
        _vector("IMM_Q", [m.q_load for m in ep.models]),
        _matrix("IMM_PI", ep.Pi),
        _vector("IMM_MU0", ep.mu0),
    ]


def _controller_constants(name: str, cp: tuple) -> list[str]:
    return [
        f"#define PI_P_SPEED K({c_number(cp.Pi)})",
        f"#define PI_I_SPEED K({c_number(cp.Ii)})",
        f"#define PI_P_CURRENT K({c_number(cp.Pu)})",
        f"#define PI_I_CURRENT K({c_number(cp.Iu)})",
    ]


def generate_library(
    estimator: str,
    controller: str,
    config: DriveConfig,
    real: str,
    x0: np.ndarray,
    P0: np.ndarray,
    scenario: str,
) -> dict[str, str]:
    """The library's header and source for one pair.

    Parameters
    ----------
    estimator, controller
        Names in :data:`ESTIMATOR_EXPORTS` and :data:`CONTROLLER_EXPORTS`.
    config
        The nominal drive whose parameters are compiled in (motor, noise model, voltage limit).
    real
        The default scalar type, ``"float"`` or ``"double"`` (a build can choose the other).
    x0, P0
        The prior baked into the header for the example ([A, A, rad/s, rad], (4,) and (4, 4)); the library's
        ``pmsm_init`` takes any prior.
    scenario
        The name of the scenario the prior comes from (stated in the header).

    Returns
    -------
    dict
        File name -> text: ``pmsm_drive.h`` and ``pmsm_drive.c``.
    """
    from pmsm.controllers import CONTROLLERS
    from pmsm.estimators import ESTIMATORS

    if estimator not in ESTIMATOR_EXPORTS:
        raise ValueError(f"estimator {estimator!r} cannot be exported; choose from {', '.join(ESTIMATOR_EXPORTS)}")
    if controller not in CONTROLLER_EXPORTS:
        raise ValueError(f"controller {controller!r} cannot be exported; choose from {', '.join(CONTROLLER_EXPORTS)}")
    if real not in REALS:
        raise ValueError(f"real type {real!r}: choose float or double")
    spec = ESTIMATOR_EXPORTS[estimator]
    ep = ESTIMATORS[estimator].make_params(config)
    cp = CONTROLLERS[controller].make_params(config)
    co = coeffs(config)
    ctrl_piece, ctrl_fields = CONTROLLER_EXPORTS[controller]
    fields = spec.fields + ctrl_fields
    header_defs = ""
    if spec.gaussian_sum:
        header_defs = f"#define GSF_M {int(ep.M)} /* components */\n#define GSF_N {spec.n} /* states of each */\n"
    if spec.imm:
        header_defs = f"#define IMM_M {len(ep.models)} /* modes */\n#define IMM_N {spec.n} /* states of each */\n"
    m = config.motor
    values = {
        "estimator": estimator,
        "controller": controller,
        "version": __version__,
        "real_default": real,
        "REAL_DEFAULT": real.upper(),
        "dt": c_number(m.dt),
        "dt_us": f"{m.dt * 1e6:g}",
        "scenario": scenario,
        "x0": ", ".join(c_number(v) for v in np.asarray(x0, dtype=float)),
        "P0": ", ".join(c_number(v) for v in np.asarray(P0, dtype=float).ravel()),
        "fields": fields,
        "extra_api": spec.extra_api,
        "drive": config.model_dump_json(),
    }
    header = Template(template("pmsm_drive.h")).substitute(values)
    header = header.replace("typedef struct {", header_defs + "typedef struct {", 1)
    constants = _coefficients(co) + _estimator_constants(estimator, ep) + _controller_constants(controller, cp)
    body = "\n".join(template(p) for p in ("core.c", *spec.pieces, ctrl_piece, "step.c"))
    source = Template(template("pmsm_drive.c")).substitute(values, constants="\n".join(constants), body=body)
    return {"pmsm_drive.h": header, "pmsm_drive.c": source}
