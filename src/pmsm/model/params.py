"""Drive parameters: the physical motor, the Gaussian noise model (4) and the voltage limit.

The user-facing layer is a set of validated pydantic models. The compiled kernels never see them: they
get :class:`Coeffs`, a flat ``NamedTuple`` of floats (numba passes it by value), derived by
:func:`coeffs`. The discrete coefficients ``a``..``e`` of model (3) are always computed from the physical
parameters, never typed in (docs/model.md, 'The coefficients a to e').
"""

from __future__ import annotations

import difflib
import json
import os
import tomllib
from pathlib import Path
from typing import Literal, NamedTuple

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from pmsm.model.bounds import STATE_KINDS, check_diagonal
from pmsm.model.bounds import check as check_bound

__all__ = [
    "Coeffs",
    "DriveConfig",
    "MotorParams",
    "NoiseModel",
    "VoltageLimit",
    "coeffs",
    "config_from_data",
    "config_from_json",
    "default_drive",
    "load_config",
    "mechanical_rpm",
    "psd_factor",
    "rpm",
    "validation_message",
]


class MotorParams(BaseModel):
    """Physical parameters of the PMSM (docs/model.md, 'The continuous model (1)'; by default docs/model.md, 'The test
    system').

    ``Ls`` is the inductance the surface-magnet model (1)/(3) uses. ``Ld`` and ``Lq`` (default ``Ls``)
    are used by the salient d-q plant only, so a salient truth can be simulated against a surface-model
    estimator.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    Rs: float = Field(0.28, description="stator resistance [ohm]")
    Ls: float = Field(0.003465, description="stator inductance [H]")
    Ld: float | None = Field(None, description="d-axis inductance [H] (salient plant), default Ls")
    Lq: float | None = Field(None, description="q-axis inductance [H] (salient plant), default Ls")
    Psi_pm: float = Field(0.1989, description="permanent-magnet flux [Wb]")
    kp: float = Field(1.5, description="Park constant [-]")
    p: float = Field(4.0, description="number of pole pairs [-] (a whole number, kept as a float for the kernels)")
    J: float = Field(0.04, description="moment of inertia [kg m^2]")
    B: float = Field(0.0, description="viscous friction [N m s]")
    dt: float = Field(125e-6, description="sampling period [s]")

    @field_validator("*")
    @classmethod
    def _in_range(cls, v: float | None, info: ValidationInfo) -> float | None:
        """Every parameter within its physical range (:mod:`pmsm.model.bounds`); ``None`` (Ld, Lq) means Ls."""
        return v if v is None else check_bound(f"motor.{info.field_name}", v)

    @property
    def L_d(self) -> float:
        """The d-axis inductance [H] the salient plant uses: ``Ld``, or ``Ls`` where it is not given."""
        return self.Ls if self.Ld is None else self.Ld

    @property
    def L_q(self) -> float:
        """The q-axis inductance [H] the salient plant uses: ``Lq``, or ``Ls`` where it is not given."""
        return self.Ls if self.Lq is None else self.Lq


def rpm(omega: float | np.ndarray, p: float) -> float | np.ndarray:
    """Electrical speed ``omega`` as the shaft's speed in revolutions per minute: ``omega / p * 60 / (2 pi)``.

    A person reads a drive's speed in rpm; 1 rad/s electrical is 2.39 rpm on the test system's 4 pole pairs.

    Parameters
    ----------
    omega : float or ndarray
        Electrical speed [rad/s] (the state's, everywhere in pmsm).
    p : float
        Number of pole pairs [-].

    Returns
    -------
    float or ndarray
        The shaft's speed [rpm].
    """
    return omega / p * (60.0 / (2.0 * np.pi))


def _is_number(x: object) -> bool:
    return isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool | np.bool_)


def _as_square(value: object, n: int, name: str) -> np.ndarray:
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf":
            raise ValueError(f"{name} must hold numbers, got an array of {value.dtype}")
    else:
        rows = value if isinstance(value, list | tuple) else [value]
        cells = [c for r in rows for c in (r if isinstance(r, list | tuple) else [r])]
        bad = next((c for c in cells if not _is_number(c)), None)
        if bad is not None or not cells:
            what = f"{type(bad).__name__} {bad!r}" if cells else "nothing"
            raise ValueError(f"{name} must be a {n}x{n} matrix or its {n} diagonal entries as numbers, got {what}")
        if any(isinstance(r, list | tuple) for r in rows) and not all(
            isinstance(r, list | tuple) and len(r) == n for r in rows
        ):
            raise ValueError(f"{name} must be a {n}x{n} matrix (rows of {n} numbers) or its {n} diagonal entries")
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1:
        if arr.shape != (n,):
            raise ValueError(f"{name} must be a {n}x{n} matrix or its {n} diagonal entries, got shape {arr.shape}")
        arr = np.diag(arr)
    if arr.shape != (n, n):
        raise ValueError(f"{name} must be a {n}x{n} matrix or its {n} diagonal entries, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite entries")
    if not np.allclose(arr, arr.T, rtol=1e-10, atol=1e-14):
        raise ValueError(f"{name} must be symmetric")
    return arr


def check_covariance(value: object, n: int, name: str, definite: bool) -> np.ndarray:
    """Return ``value`` as an ``n x n`` symmetric PSD (or PD) array or raise ``ValueError`` saying why."""
    arr = _as_square(value, n, name)
    eig = np.linalg.eigvalsh(arr)
    scale = max(float(np.max(np.abs(eig))), 1e-300)
    if definite and eig[0] <= 1e-12 * scale:
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue {eig[0]:.3g})")
    if not definite and eig[0] < -1e-12 * scale:
        raise ValueError(f"{name} must be positive semi-definite (smallest eigenvalue {eig[0]:.3g})")
    return arr


class NoiseModel(BaseModel):
    """Gaussian model (4): process noise Q on x = [i_alpha, i_beta, omega, theta], sensor noise R on y."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    Q: list[list[float]] = Field(
        default_factory=lambda: np.diag([0.0013, 0.0013, 5e-6, 1e-10]).tolist(),
        description="4x4 process-noise covariance (PSD); a list of 4 numbers means a diagonal",
    )
    R: list[list[float]] = Field(
        default_factory=lambda: np.diag([0.0006, 0.0006]).tolist(),
        description="2x2 measurement-noise covariance (PD); a list of 2 numbers means a diagonal",
    )

    @field_validator("Q", mode="before")
    @classmethod
    def _check_Q(cls, v: object) -> list[list[float]]:
        Q = check_covariance(v, 4, "Q", definite=False)
        check_diagonal(Q, [f"noise.Q.{kind}" for kind in STATE_KINDS])
        return Q.tolist()

    @field_validator("R", mode="before")
    @classmethod
    def _check_R(cls, v: object) -> list[list[float]]:
        R = check_covariance(v, 2, "R", definite=True)
        check_diagonal(R, ["noise.R", "noise.R"])
        return R.tolist()

    @property
    def Q_array(self) -> np.ndarray:
        """``Q`` as a 4x4 float array [A^2, A^2, (rad/s)^2, rad^2 on the diagonal]."""
        return np.array(self.Q, dtype=float)

    @property
    def R_array(self) -> np.ndarray:
        """``R`` as a 2x2 float array [A^2]."""
        return np.array(self.R, dtype=float)


class VoltageLimit(BaseModel):
    """The inverter limit: the circle |u| <= u_max (default 100 V) or the box |u_alpha|, |u_beta| <= u_max.

    Attributes
    ----------
    kind : {"circle", "box"}
        The limit's shape: a space-vector inverter's circle, or each phase voltage clipped on its own.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    kind: Literal["circle", "box"] = "circle"
    u_max: float | None = Field(None, description="radius (circle) or half-width (box) [V]")

    @field_validator("u_max")
    @classmethod
    def _in_range(cls, v: float | None) -> float | None:
        return v if v is None else check_bound("limit.u_max", v)

    @property
    def value(self) -> float:
        """The limit in force [V]: ``u_max``, or the shape's default (100 V circle, 50 V box)."""
        if self.u_max is not None:
            return self.u_max
        return 100.0 if self.kind == "circle" else 50.0


class DriveConfig(BaseModel):
    """Everything that defines the drive: motor, noise, voltage limit and load torque.

    Attributes
    ----------
    motor : MotorParams
        The physical motor of model (1).
    noise : NoiseModel
        The Gaussian process and sensor noise of model (4).
    limit : VoltageLimit
        The inverter's voltage limit.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    motor: MotorParams = Field(default_factory=MotorParams)
    noise: NoiseModel = Field(default_factory=NoiseModel)
    limit: VoltageLimit = Field(default_factory=VoltageLimit)
    T_L: float = Field(0.0, description="load torque [N m] applied to the plant (the estimators assume 0)")

    @field_validator("T_L")
    @classmethod
    def _in_range(cls, v: float) -> float:
        return check_bound("T_L", v)

    @model_validator(mode="after")
    def _check_stable_discretisation(self) -> DriveConfig:
        m = self.motor
        for L, name in ((m.Ls, "Ls"), (m.L_d, "Ld"), (m.L_q, "Lq")):
            if m.Rs * m.dt / L >= 2.0:
                raise ValueError(
                    f"Rs*dt/{name} = {m.Rs * m.dt / L:.3g} >= 2: the Euler discretisation is unstable; raise {name} or "
                    "reduce dt"
                )
        return self


class Coeffs(NamedTuple):
    """Flat, numba-friendly coefficients of the discrete models (names as in docs/model.md).

    Derived by :func:`coeffs`, never typed in. Units below make ``x_{t+1} = g(x_t, u_t)`` of model (3) come
    out in [A] and [rad/s].

    Attributes
    ----------
    a : float
        ``1 - Rs dt / Ls`` [-].
    b : float
        ``Psi_pm dt / Ls`` [A s] (times the speed [rad/s], a current).
    c : float
        ``dt / Ls`` [A/V].
    d : float
        ``1 - B dt / J`` [-].
    e : float
        ``dt kp p^2 Psi_pm / J`` [1/(A s)].
    dt : float
        Sampling period [s].
    Rs : float
        Stator resistance [ohm].
    Ls : float
        Stator inductance of the surface-magnet model [H].
    Ld, Lq : float
        d- and q-axis inductances [H] of the salient plant (``Ls`` unless given).
    Psi_pm : float
        Permanent-magnet flux [Wb].
    kp : float
        Park constant [-].
    p : float
        Number of pole pairs [-].
    J : float
        Moment of inertia [kg m^2].
    B : float
        Viscous friction [N m s].
    load : float
        ``p dt / J`` [1/(N m s)]: coefficient of ``T_L`` in the omega equation.
    u_max : float
        The voltage limit in force [V].
    limit_box : float
        1.0 for the box limit, 0.0 for the circle [-].
    """

    a: float
    b: float
    c: float
    d: float
    e: float
    dt: float
    Rs: float
    Ls: float
    Ld: float
    Lq: float
    Psi_pm: float
    kp: float
    p: float
    J: float
    B: float
    load: float
    u_max: float
    limit_box: float


def coeffs(config: DriveConfig) -> Coeffs:
    """Derive the discrete coefficients a..e (and the rest) from the physical parameters.

    Parameters
    ----------
    config : DriveConfig
        The drive.

    Returns
    -------
    Coeffs
        What the compiled kernels take in place of ``config``.
    """
    m = config.motor
    return Coeffs(
        a=1.0 - m.Rs * m.dt / m.Ls,
        b=m.Psi_pm * m.dt / m.Ls,
        c=m.dt / m.Ls,
        d=1.0 - m.B * m.dt / m.J,
        e=m.dt * m.kp * m.p**2 * m.Psi_pm / m.J,
        dt=m.dt,
        Rs=m.Rs,
        Ls=m.Ls,
        Ld=m.L_d,
        Lq=m.L_q,
        Psi_pm=m.Psi_pm,
        kp=m.kp,
        p=m.p,
        J=m.J,
        B=m.B,
        load=m.p * m.dt / m.J,
        u_max=config.limit.value,
        limit_box=1.0 if config.limit.kind == "box" else 0.0,
    )


def validation_message(error: ValidationError, source: str) -> str:
    """One line for the first problem pydantic found in a configuration read from ``source``.

    A user sees one actionable line (the field, what was wrong, a close field name for a typo) instead of
    pydantic's multi-line report.

    Parameters
    ----------
    error : pydantic.ValidationError
        What validating the configuration raised.
    source : str
        Where the configuration came from (a file name), the head of the line.

    Returns
    -------
    str
        The message.
    """
    first = error.errors()[0]
    loc = tuple(first["loc"])
    where = ".".join(str(x) for x in loc) or "top level"
    kind, msg = first["type"], first["msg"].removeprefix("Value error, ")
    if kind == "json_invalid":
        return f"{source}: not valid JSON ({first.get('ctx', {}).get('error', msg)}); check the brackets and commas"
    if kind == "extra_forbidden":
        model: type[BaseModel] = DriveConfig
        for part in loc[:-1]:
            field = model.model_fields.get(str(part))
            ann = getattr(field, "annotation", None)
            if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
                break
            model = ann
        fields = list(model.model_fields)
        near = difflib.get_close_matches(str(loc[-1]), fields, n=1, cutoff=0.6)
        hint = f"did you mean {near[0]!r}? " if near else ""
        return f"{source}: {where}: unknown field; {hint}the fields here are {', '.join(fields)}"
    got = first.get("input")
    if isinstance(got, str) and kind in ("float_type", "int_type", "model_type", "list_type"):
        msg += f", got the string {got!r} (write numbers without quotes)"
    elif kind.endswith("_type") and not isinstance(got, dict | list):
        msg += f", got {got!r}"
    return f"{source}: {where}: {msg}"


def refuse_duplicate_keys(text: str | bytes, source: str) -> None:
    """A one-line ``ValueError`` if a JSON object in ``text`` gives a key twice.

    JSON readers keep the last one silently; text that is not JSON passes, for the caller's parser to say
    where it breaks.

    Parameters
    ----------
    text : str or bytes
        The JSON text.
    source : str
        Where it came from, the head of the message.
    """

    def pairs(items: list[tuple[str, object]]) -> dict:
        seen: set[str] = set()
        for k, _ in items:
            if k in seen:
                raise ValueError(f"{source}: field {k!r} is given twice in one object; give each field once")
            seen.add(k)
        return dict(items)

    try:
        json.loads(text, object_pairs_hook=pairs)
    except json.JSONDecodeError:
        pass  # not JSON: the validation below says where


def config_from_json(text: str | bytes, source: str = "configuration") -> DriveConfig:
    """A :class:`DriveConfig` from JSON, strictly.

    A number must be a JSON number (``"0.28"`` is refused), unknown fields are refused, and so is a field
    given twice (JSON readers keep the last one silently).

    Parameters
    ----------
    text : str or bytes
        The JSON text.
    source : str
        Where it came from, the head of every message.

    Returns
    -------
    DriveConfig
        The validated drive; ``ValueError`` with one line naming the field otherwise.
    """
    refuse_duplicate_keys(text, source)
    try:
        return DriveConfig.model_validate_json(text, strict=True)
    except ValidationError as e:
        raise ValueError(validation_message(e, source)) from None


def config_from_data(data: object, source: str = "configuration") -> DriveConfig:
    """A :class:`DriveConfig` from parsed data (a TOML table: a study's inline ``config``), as strictly as
    :func:`config_from_json` reads JSON.

    Pydantic's default (lax) mode would read ``Rs = true`` as 1.0 ohm and ``Rs = "0.28"`` as a number, so a
    study's configuration ran with values nobody meant while the same values through ``--config`` were refused.

    Parameters
    ----------
    data : object
        The configuration as nested dictionaries, lists, numbers and strings.
    source : str
        Where it came from, the head of every message (a file name, ``config``).

    Returns
    -------
    DriveConfig
        The validated drive; ``ValueError`` with one line naming the field otherwise.
    """
    try:
        return DriveConfig.model_validate(data, strict=True)
    except ValidationError as e:
        raise ValueError(validation_message(e, source)) from None


def load_config(path: str | os.PathLike[str], name: str | None = None) -> DriveConfig:
    """Read a drive configuration file: JSON (:func:`config_from_json`), or TOML when its name ends in
    ``.toml`` (:func:`config_from_data`); one-line ``ValueError`` on any problem.

    Parameters
    ----------
    path : path-like
        The file.
    name : str, optional
        How the messages show the file (default: the path); a study file gives the name as written in it.

    Returns
    -------
    DriveConfig
        The validated drive.
    """
    p = Path(path)
    shown = str(p) if name is None else name
    if p.is_dir():
        raise ValueError(f"configuration {shown} is a directory; give the JSON file itself")
    try:
        data = p.read_bytes()
    except OSError as e:
        raise ValueError(f"cannot read configuration {shown}: {e.strerror or e}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise ValueError(f"configuration {shown} is not UTF-8 text; save it as a UTF-8 JSON file") from None
    if not text.strip():
        raise ValueError(f'configuration {shown} is empty; write a JSON object such as {{"motor": {{"Rs": 0.28}}}}')
    if p.suffix.lower() == ".toml":
        try:
            table = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"{shown}: not valid TOML ({e})") from None
        return config_from_data(table, shown)
    return config_from_json(text, shown)


def psd_factor(S: np.ndarray) -> np.ndarray:
    """A factor F with F F' = S for a symmetric PSD S (eigen-decomposition, so singular S works).

    Parameters
    ----------
    S : array_like
        Symmetric positive semi-definite matrix, shape (n, n).

    Returns
    -------
    ndarray
        ``F``, shape (n, n), C-contiguous.
    """
    w, V = np.linalg.eigh(np.asarray(S, dtype=float))
    return np.ascontiguousarray(V * np.sqrt(np.clip(w, 0.0, None)))


def mechanical_rpm(omega: float, pole_pairs: float) -> float:
    """The mechanical speed in revolutions per minute that an electrical speed means.

    The project's speeds are electrical (omega, the rate of the electrical angle theta); a person reads a
    motor's speed as its shaft's, in rpm: ``omega / p`` rad/s, times ``60 / (2 pi)``.

    Parameters
    ----------
    omega : float
        Electrical speed [rad/s].
    pole_pairs : float
        Number of pole pairs ``p`` [-].

    Returns
    -------
    float
        The shaft's speed [rpm].
    """
    return omega / pole_pairs * 60.0 / (2.0 * np.pi)


def default_drive() -> DriveConfig:
    """The test system (docs/model.md, 'The test system') with the circle limit |u| <= 100 V.

    Returns
    -------
    DriveConfig
        ``DriveConfig()``.
    """
    return DriveConfig()
