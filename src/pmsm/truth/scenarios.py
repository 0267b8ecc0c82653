"""Scenarios: a prior, a request profile, a load profile and a truth, read from TOML files.

A scenario says what a Monte Carlo run faces. The *prior* ``x(0|0) = x0, P0`` is what every estimator
starts from, and the true initial state of each run is drawn from it (theta wrapped), so the prior is right
on average and consistency (NEES) can be checked. The *request* ``omega_bar(t)`` and the *load* ``T_L(t)``
are piecewise linear through ``[t, value]`` points, held before the first and after the last point; a
repeated ``t`` is a jump (the later value holds from that instant on). The *truth* is the plant: its
dynamics (``euler-ab``, ``salient-dq``, ``continuous``), its own motor parameters where they differ from the
nominal drive that the estimators and controllers use (``--config``), and the non-idealities of a real
drive (inverter dead time, current-sensor offset, gain and quantization, a one-sample computation delay).
Everything not given is ideal: the seed's three scenarios are the filter's own model.

The package ships a library (``pmsm/truth/scenario_library/*.toml``); :func:`get_scenario` takes a library name or a
path to a user's file. Every key is validated; an error names the file, the key and the problem in one line.
:data:`FORMAT` is the format, every key with what it means (``pmsm scenarios --format`` prints it;
docs/scenarios.md, "Scenario files", shows the same text).
"""

from __future__ import annotations

import tomllib
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator

from pmsm.model.bounds import STATE_KINDS, check_diagonal, problem
from pmsm.model.bounds import check as check_bound
from pmsm.model.params import DriveConfig, MotorParams, check_covariance

__all__ = [
    "FORMAT",
    "SCENARIOS",
    "Compensation",
    "Inverter",
    "Prior",
    "Profile",
    "Scenario",
    "Sensor",
    "Truth",
    "get_scenario",
    "load_scenario",
    "parse_scenario",
    "scenario_names",
]

#: A scenario file, every key with what it means (every key but ``name`` and ``[prior]`` optional): what
#: ``pmsm scenarios --format`` prints and an unknown key's error points at; docs/scenarios.md shows this text
#: (a test checks).
FORMAT = """\
name = "load-step"
description = "0.5 N m load step at t = 1 s after a locked start"
horizon_s = 3.0
[prior]                        # x(0|0) and P0: 4 numbers (diagonal) or a 4x4 matrix
x0 = [0.0, 0.0, 1.0, 1.5707963267948966]
P0 = [0.01, 0.01, 0.01, 0.01]
[reference]                    # omega_bar(t), piecewise linear through [t, value] points, held after the last;
points = [[0.0, 1.0015]]       # a repeated t is a jump
[load]                         # T_L(t) on the plant, same form; default none
points = [[0.0, 0.0], [1.0, 0.0], [1.0, 0.5]]
[truth]                        # the plant; estimators and controllers keep the nominal drive (--config)
plant = "euler-ab"             # euler-ab | salient-dq | continuous (n_sub = 10 RK4 substeps per sample)
motor = { Psi_pm = 0.1989 }    # any motor parameter but dt, for the plant only
delay_samples = 0              # 1: the voltage computed at t is applied from t + 1
[truth.inverter]
dead_time_voltage = 0.0        # U_dt [V]: the phase voltage error -U_dt sign(i_phase)
[truth.sensor]
offset = [0.0, 0.0]            # [A], per axis
gain = [1.0, 1.0]
quantization = 0.0             # ADC step [A]
# [truth.stages.NAME]          # a plug-in stage's parameters (pmsm.plugins.contracts.Stage.options); none built in
[compensation]                 # the drive's side: its dead-time compensation; default none
dead_time_voltage = 0.0        # nominal U_dt [V] the drive corrects (the truth's may differ)
current_band = 0.05            # [A]: the phase current's sign, smoothed linearly over +-current_band
precompensate = true           # subtract the estimated error from the command too
"""

PLANT_NAMES = ("euler-ab", "salient-dq", "continuous")
_STRICT = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False, strict=True)


class Profile(BaseModel):
    """A signal piecewise linear through ``[t, value]`` points: held before the first and after the last.

    Two points with the same ``t`` make a jump (the second value holds from ``t`` on).

    Attributes
    ----------
    points : list of [float, float]
        ``[t, value]`` pairs, ``t`` [s] not decreasing; the value in the signal's unit (the request [rad/s],
        the load [N m]).
    """

    model_config = _STRICT

    points: list[list[float]] = Field(min_length=1)

    @field_validator("points")
    @classmethod
    def _check_times(cls, pts: list[list[float]]) -> list[list[float]]:
        for k, p in enumerate(pts):
            if len(p) != 2:
                raise ValueError(f"point {k} must be [t, value], got {p}")
        ts = [t for t, _ in pts]
        if ts[0] < 0.0:
            raise ValueError(f"times must be >= 0 s, got {ts[0]}")
        for k in range(1, len(ts)):
            if ts[k] < ts[k - 1]:
                raise ValueError(f"times must not decrease: point {k} has t = {ts[k]} after t = {ts[k - 1]}")
            if k >= 2 and ts[k] == ts[k - 1] == ts[k - 2]:
                raise ValueError(f"at most two points may share a time (a jump); t = {ts[k]} appears three times")
        return pts

    @classmethod
    def constant(cls, value: float) -> Profile:
        """The profile that holds ``value`` from t = 0.

        Parameters
        ----------
        value : float
            The value, in the signal's unit.

        Returns
        -------
        Profile
            One point, ``[0, value]``.
        """
        return cls(points=[[0.0, float(value)]])

    def sample(self, n: int, dt: float) -> np.ndarray:
        """The values at ``t_k = k dt`` for ``k = 0 .. n-1`` (a jump at ``t_k`` takes the later value).

        Parameters
        ----------
        n : int
            Samples.
        dt : float
            Sampling period [s].

        Returns
        -------
        ndarray
            The values, shape (n,).
        """
        ts = np.array([p[0] for p in self.points])
        vs = np.array([p[1] for p in self.points])
        tk = np.arange(n) * dt
        out = np.full(n, vs[0])
        i = np.searchsorted(ts, tk, side="right") - 1  # the last point at or before t_k
        after = i >= len(ts) - 1
        out[after] = vs[-1]
        mid = (i >= 0) & ~after
        j = i[mid]
        frac = (tk[mid] - ts[j]) / (ts[j + 1] - ts[j])  # ts[j] < ts[j+1]: side="right" skips a jump's first point
        out[mid] = vs[j] + (vs[j + 1] - vs[j]) * frac
        return out

    @property
    def is_constant(self) -> bool:
        """Whether every point has the same value (a constant signal)."""
        return all(v == self.points[0][1] for _, v in self.points)


class Prior(BaseModel):
    """``x(0|0)``: the mean ``x0 = [i_alpha, i_beta, omega, theta]`` and covariance ``P0`` (PSD).

    Attributes
    ----------
    x0 : list of float
        The prior mean [A, A, rad/s, rad].
    P0 : list of list of float
        The prior covariance, 4x4 (4 numbers: a diagonal) [A^2, A^2, (rad/s)^2, rad^2 on the diagonal].
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    x0: list[float] = Field(min_length=4, max_length=4)
    P0: list[list[float]]

    @field_validator("x0", mode="before")
    @classmethod
    def _check_x0(cls, v: object) -> object:
        _numbers(v, "x0")
        return v

    @field_validator("x0")
    @classmethod
    def _x0_in_range(cls, v: list[float]) -> list[float]:
        for k, (x, kind) in enumerate(zip(v, STATE_KINDS, strict=True)):
            msg = problem(f"prior.x0.{kind}", x)
            if msg is not None:
                raise ValueError(f"entry {k} ({kind}): {msg}")
        return v

    @field_validator("P0", mode="before")
    @classmethod
    def _check_P0(cls, v: object) -> list[list[float]]:
        if isinstance(v, list):
            for row in v:
                _numbers(row if isinstance(row, list) else [row], "P0")
        P0 = check_covariance(v, 4, "P0", definite=False)
        check_diagonal(P0, [f"prior.P0.{kind}" for kind in STATE_KINDS])
        return P0.tolist()


def _numbers(v: object, name: str) -> None:
    if isinstance(v, list | tuple):
        for x in v:
            if isinstance(x, bool) or not isinstance(x, int | float):
                raise ValueError(f"{name} takes numbers, got {x!r}")


class Inverter(BaseModel):
    """Inverter non-idealities on the plant: the dead-time voltage error ``-U_dt sign(i)`` per phase."""

    model_config = _STRICT

    dead_time_voltage: float = Field(0.0, description="U_dt [V]")

    @field_validator("dead_time_voltage")
    @classmethod
    def _in_range(cls, v: float) -> float:
        return check_bound("truth.inverter.dead_time_voltage", v)


class Compensation(BaseModel):
    """The drive's dead-time compensation: what the controller side knows of the inverter (not the truth).

    With a nominal ``dead_time_voltage`` ``U_c > 0`` the drive estimates the inverter's error from the measured
    currents, ``e_hat = -U_c s(i_phase)`` per phase with the sign smoothed linearly over ``+-current_band``
    (near zero current the true sign is unknown within the noise), pre-compensates the command with it
    (``precompensate``) and gives the estimator the voltage it expects to reach the motor, the command plus
    ``e_hat`` (:func:`pmsm.truth.inverter.compensate`). The truth's own dead time (``truth.inverter``) may differ.

    Attributes
    ----------
    precompensate : bool
        Subtract the estimated error from the command (else the estimator is only told of it).
    """

    model_config = _STRICT

    dead_time_voltage: float = Field(0.0, ge=0.0, le=50.0, description="nominal U_dt [V] the drive corrects; 0: none")
    current_band: float = Field(0.05, gt=0.0, le=10.0, description="[A]: the sign is linear within +-current_band")
    precompensate: bool = True


class Sensor(BaseModel):
    """Current-sensor non-idealities: ``y = gain * i + offset + v``, then rounded to the ADC step.

    Attributes
    ----------
    gain : list of float
        Gain on i_alpha, i_beta [-].
    """

    model_config = _STRICT

    offset: list[float] = Field([0.0, 0.0], min_length=2, max_length=2, description="[A] on i_alpha, i_beta")
    gain: list[float] = Field([1.0, 1.0], min_length=2, max_length=2)
    quantization: float = Field(0.0, description="ADC step [A]")

    @field_validator("offset", "gain", "quantization")
    @classmethod
    def _in_range(cls, v: float | list[float], info: ValidationInfo) -> float | list[float]:
        key = f"truth.sensor.{info.field_name}"
        if isinstance(v, list):
            for k, x in enumerate(v):
                msg = problem(key, x)
                if msg is not None:
                    raise ValueError(f"entry {k} ({('i_alpha', 'i_beta')[k]}): {msg}")
            return v
        return check_bound(key, v)

    @property
    def ideal(self) -> bool:
        """Whether the sensor adds nothing to the seed's ``y = i + v``."""
        return self.offset == [0.0, 0.0] and self.gain == [1.0, 1.0] and self.quantization == 0.0


class Truth(BaseModel):
    """The plant a scenario runs on; the estimators and controllers keep the nominal drive.

    Attributes
    ----------
    plant : {"euler-ab", "salient-dq", "continuous"}
        The plant's model (:data:`pmsm.plugins.registry.PLANTS`).
    motor : dict of str to float
        Motor parameters that differ from the nominal drive's, by :class:`pmsm.model.params.MotorParams` name, in
        its units (``Rs`` [ohm], ...); ``dt`` cannot differ.
    inverter : Inverter
        The inverter's dead time.
    sensor : Sensor
        The current sensor's non-idealities.
    stages : dict of str to dict
        The parameters of truth stages that take theirs here (a plug-in's, ``[truth.stages.<name>]``), by stage
        name, each validated by its stage's ``options`` model (:class:`pmsm.plugins.contracts.Stage`).
    """

    model_config = _STRICT

    plant: Literal["euler-ab", "salient-dq", "continuous"] = "euler-ab"
    motor: dict[str, float] = Field(default_factory=dict)
    n_sub: int = Field(10, ge=1, le=1000, description="RK4 substeps per sample (continuous plant)")
    delay_samples: int = Field(0, ge=0, le=1, description="computation delay: u_t applied from t+1")
    inverter: Inverter = Field(default_factory=Inverter)
    sensor: Sensor = Field(default_factory=Sensor)
    stages: dict[str, dict] = Field(default_factory=dict)

    @field_validator("stages", mode="before")
    @classmethod
    def _check_stages(cls, v: object) -> object:
        if not isinstance(v, dict):
            return v
        from pmsm.plugins.registry import STAGES, unknown_name  # its records import this module's neighbours

        out = {}
        for name, opts in v.items():
            if name not in STAGES:
                raise ValueError(unknown_name("truth stage", name, list(STAGES)))
            model = STAGES[name].options
            if model is None:
                raise ValueError(
                    f"stage {name!r} takes no [truth.stages.{name}] table: its parameters have keys of their own"
                )
            if not isinstance(opts, dict):
                raise ValueError(f"{name} must be a table of its parameters, got {opts!r}")
            try:
                out[name] = model.model_validate(opts).model_dump()
            except ValidationError as e:
                err = e.errors()[0]
                where = ".".join(str(x) for x in err["loc"])
                raise ValueError(f"{name}.{where}: {err['msg'].removeprefix('Value error, ')}") from None
        return out

    @field_validator("motor", mode="before")
    @classmethod
    def _check_motor(cls, m: object) -> object:
        if not isinstance(m, dict):
            return m
        fields = set(MotorParams.model_fields) - {"dt"}
        out = {}
        for k, v in m.items():
            if k == "dt":
                raise ValueError("dt is the drive's sampling period and cannot differ on the plant")
            if k not in fields:
                raise ValueError(f"unknown motor parameter {k!r}; use one of {', '.join(sorted(fields))}")
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"motor.{k} takes a number, got {v!r}")
            out[k] = float(v)
        try:
            MotorParams(**out)
        except ValidationError as e:
            err = e.errors()[0]
            raise ValueError(f"motor.{err['loc'][0]}: {err['msg'].removeprefix('Value error, ')}") from None
        return out

    @property
    def ideal(self) -> bool:
        """Whether the truth is the seed's: model (3), nominal parameters, no delay, dead time or sensor error."""
        return (
            self.plant == "euler-ab"
            and not self.motor
            and self.delay_samples == 0
            and self.inverter.dead_time_voltage == 0.0
            and self.sensor.ideal
            and not self.stages
        )

    def stage_options(self, name: str) -> dict | None:
        """The validated parameters that stage ``name`` has in ``[truth.stages.<name>]``, or None.

        Parameters
        ----------
        name : str
            The stage's registry name.

        Returns
        -------
        dict or None
            Its parameters (its ``options`` model dumped), None where the scenario gives it none.
        """
        return self.stages.get(name)

    def plant_config(self, nominal: DriveConfig) -> DriveConfig:
        """The nominal drive with this truth's motor parameters (validated as a whole).

        Parameters
        ----------
        nominal : DriveConfig
            The drive the estimators and controllers use.

        Returns
        -------
        DriveConfig
            The plant's drive (``nominal`` itself when the truth changes no motor parameter).
        """
        if not self.motor:
            return nominal
        try:
            motor = MotorParams(**{**nominal.motor.model_dump(), **self.motor})
            return DriveConfig(motor=motor, noise=nominal.noise, limit=nominal.limit, T_L=nominal.T_L)
        except ValidationError as e:  # the truth's parameters are valid alone but not with this drive's
            raise ValueError(
                f"truth.motor over the drive: {e.errors()[0]['msg'].removeprefix('Value error, ')}"
            ) from None


class Scenario(BaseModel):
    """A test scenario (module docstring). ``x0`` and ``P0`` are available as arrays.

    Attributes
    ----------
    name : str
        The scenario's name (letters, digits, ``_.+-``).
    description : str
        One line for the listings.
    horizon_s : float
        Horizon of each run [s].
    prior : Prior
        The estimators' prior; the true initial state is drawn from it.
    reference : Profile
        The speed request ``omega_bar`` [rad/s] over time.
    load : Profile
        The load torque ``T_L`` [N m] on the plant over time.
    truth : Truth
        The plant and its non-idealities.
    compensation : Compensation
        The drive's dead-time compensation.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    name: str = Field(min_length=1, max_length=80, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
    description: str = ""
    horizon_s: float = Field(2.0, gt=0.0)
    prior: Prior
    reference: Profile = Field(default_factory=lambda: Profile.constant(1.0015))
    load: Profile = Field(default_factory=lambda: Profile.constant(0.0))
    truth: Truth = Field(default_factory=Truth)
    compensation: Compensation = Field(default_factory=Compensation)

    @field_validator("horizon_s", mode="before")
    @classmethod
    def _horizon_number(cls, v: object) -> object:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ValueError(f"horizon_s takes a number of seconds, got {v!r}")
        return v

    @field_validator("reference", "load")
    @classmethod
    def _in_range(cls, v: Profile, info: ValidationInfo) -> Profile:
        """The request's speeds and the load's torques within their physical ranges (:mod:`pmsm.model.bounds`)."""
        key = "reference" if info.field_name == "reference" else "T_L"
        for k, (t, x) in enumerate(v.points):
            msg = problem(key, x)
            if msg is not None:
                what = "omega_bar" if key == "reference" else "T_L"
                raise ValueError(f"points[{k}]: {what} at t = {t:g} s: {msg}")
        return v

    @property
    def x0(self) -> np.ndarray:
        """The prior mean as an array [A, A, rad/s, rad], shape (4,)."""
        return np.array(self.prior.x0, dtype=float)

    @property
    def P0(self) -> np.ndarray:
        """The prior covariance as an array, shape (4, 4)."""
        return np.array(self.prior.P0, dtype=float)

    @property
    def omega_bar(self) -> float:
        """The request at t = 0 (the whole request for a constant profile)."""
        return self.reference.points[0][1]

    @classmethod
    def simple(
        cls,
        name: str,
        description: str,
        x0: object,
        P0: object,
        omega_bar: float = 1.0015,
        horizon_s: float = 2.0,
    ) -> Scenario:
        """A scenario with a constant request, no load and the ideal truth (the seed's kind).

        Parameters
        ----------
        name, description : str
            As for :class:`Scenario`.
        x0 : array_like
            The prior mean [A, A, rad/s, rad].
        P0 : array_like
            The prior covariance (4x4, or its diagonal).
        omega_bar : float
            The constant speed request [rad/s].
        horizon_s : float
            Horizon [s].

        Returns
        -------
        Scenario
            The validated scenario.
        """
        return cls(
            name=name,
            description=description,
            horizon_s=horizon_s,
            prior=Prior(x0=np.asarray(x0, dtype=float).tolist(), P0=np.asarray(P0, dtype=float).tolist()),
            reference=Profile.constant(omega_bar),
        )


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message is one line naming the file, the key and the fix."""


def _first_error(e: ValidationError) -> str:
    errs = e.errors()
    # a misspelt key also makes the right one "missing": name the misspelling
    err = next((x for x in errs if x["type"] == "extra_forbidden"), errs[0])
    loc = ".".join(str(x) for x in err["loc"]) or "file"
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        msg = "unknown key (check its spelling against the format that `pmsm scenarios --format` prints)"
    elif err["type"] == "missing":
        msg = "required key is missing"
    return f"{loc}: {msg}"


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate one scenario file; raises :class:`ScenarioError` with a one-line message.

    Parameters
    ----------
    path : str or Path
        The TOML file.

    Returns
    -------
    Scenario
        The scenario.
    """
    from pmsm.io.paths import not_utf8

    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8")
    except OSError as e:
        raise ScenarioError(f"cannot read scenario file {p}: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise ScenarioError(not_utf8(p, e, "scenario file")) from None
    return parse_scenario(text, str(p))


#: Keys of a study file (:mod:`pmsm.studies.studyfile`) that no scenario has.
_STUDY_KEYS = {"scenarios", "estimators", "controllers", "plants", "runs", "paired", "analysis"}


def parse_scenario(text: str, where: str = "scenario") -> Scenario:
    """The scenario in TOML ``text`` (``where`` names it in errors: a file, or a study store's copy of one).

    Parameters
    ----------
    text : str
        The TOML text.
    where : str
        Its name in the messages.

    Returns
    -------
    Scenario
        The scenario.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{where}: not valid TOML ({e})") from None
    if _STUDY_KEYS & set(data) and "prior" not in data:  # "unknown key 'scenarios'" would send one to the format
        import shlex

        raise ScenarioError(
            f"{where} is a study file (it has {', '.join(sorted(_STUDY_KEYS & set(data)))}), not a scenario; "
            f"run it with `pmsm study run {shlex.quote(where)} --out DIR`"
        )
    try:
        return Scenario.model_validate(data)
    except ValidationError as e:
        raise ScenarioError(f"{where}: {_first_error(e)}") from None


@cache
def _library() -> dict[str, Scenario]:
    root = resources.files("pmsm.truth") / "scenario_library"
    found: dict[str, Scenario] = {}
    for entry in sorted(root.iterdir(), key=lambda f: f.name):
        if entry.name.endswith(".toml"):
            sc = parse_scenario(entry.read_text(encoding="utf-8"), f"scenario library file {entry.name}")
            if sc.name != entry.name.removesuffix(".toml"):
                raise ScenarioError(f"scenario library file {entry.name} is named {sc.name!r}")
            found[sc.name] = sc
    seeds = sorted((n for n in found if n.startswith("seed-")), key=lambda n: found[n].P0[3, 3])
    return {n: found[n] for n in (*seeds, *(n for n in found if not n.startswith("seed-")))}


def scenario_names(group: str = "all") -> list[str]:
    """Library names: ``all``, or ``seed`` (the seed's three scenarios, docs/model.md, 'Seed scenarios').

    Parameters
    ----------
    group : {"all", "seed"}
        Which names.

    Returns
    -------
    list of str
        The names, in library order.
    """
    names = list(_library())
    if group == "seed":
        return [n for n in names if n.startswith("seed-")]
    if group != "all":
        raise ValueError(f"unknown scenario group {group!r}; use 'all' or 'seed'")
    return names


def get_scenario(name_or_path: str | Path | Scenario) -> Scenario:
    """A library scenario by name, or the scenario in a TOML file (a path ending in ``.toml``).

    Parameters
    ----------
    name_or_path : str, Path or Scenario
        The name, the file, or a scenario (returned as it is).

    Returns
    -------
    Scenario
        The scenario; :class:`ScenarioError` with one line for an unknown name or a bad file.
    """
    if isinstance(name_or_path, Scenario):
        return name_or_path
    text = str(name_or_path)
    lib = _library()
    if text in lib:
        return lib[text]
    if text.endswith(".toml") or Path(text).is_file():
        return load_scenario(text)
    raise ValueError(f"unknown scenario {text!r}; choose one of {', '.join(lib)}, or give a .toml file path")


#: The library, by name: the seed's three scenarios first (by P_theta), then the others alphabetically.
SCENARIOS: dict[str, Scenario] = _library()
