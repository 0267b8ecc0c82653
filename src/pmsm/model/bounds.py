"""The physical range of every value that describes a drive, its noise, a prior, a load or a request.

A value no drive has (a prior speed of 1e308 rad/s, a 1e300 N m load, ``J = 1e-12`` kg m^2, 4.5 pole pairs)
passes every type and sign check, and then every run of the study diverges: the table reads ``nan ± nan``
and the command exits 0, so the mistake looks like a result. :data:`BOUNDS` is the one table of the ranges;
the drive configuration (:mod:`pmsm.model.params`: ``--config``, a study's ``config``), the scenario files
(:mod:`pmsm.truth.scenarios`: prior, request, load, truth) and the command line read it through :func:`check` and
:func:`problem`, and docs/bounds.md renders it (:func:`markdown_table`, checked by a test).

The ranges are deliberately generous: they refuse what no motor, sensor or inverter has, not what is merely
unusual. A value inside its range may still make the closed loop diverge; such runs are counted as diverged,
as before. The messages leave out the key: the caller names it (pydantic's location, or the option).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["BOUNDS", "STATE_KINDS", "Bound", "check", "check_diagonal", "markdown_table", "problem"]


@dataclass(frozen=True)
class Bound:
    """A closed range ``[low, high]`` (``(low, high]`` when ``low_open``), its unit and why it is so.

    Parameters
    ----------
    low, high : float
        The smallest and largest value, in ``unit``.
    unit : str
        The unit the value is given in (empty for a pure number).
    why : str
        What the range stands for (shown in the docs and in each refusal).
    integer : bool
        Whether the value must be a whole number (pole pairs).
    low_open : bool
        Whether ``low`` itself is excluded (a value that must be > ``low``).
    """

    low: float
    high: float
    unit: str
    why: str
    integer: bool = False
    low_open: bool = False

    def range_text(self) -> str:
        """The range as the docs and the messages write it, e.g. ``[0.0001, 1000] ohm``.

        Returns
        -------
        str
            The interval and its unit.
        """
        unit = f" {self.unit}" if self.unit else ""
        return f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}]{unit}"


_CURRENT = "phase currents of a drive stay within about ±10 kA"
_SPEED = "electrical speeds stay within ±1e5 rad/s, 240,000 rpm at 4 pole pairs"

#: key -> its range. Keys are the configuration's field paths (``motor.Rs``); a covariance's diagonal is
#: split by what the state is (``noise.Q.omega`` bounds ``Q[2, 2]``): the off-diagonal entries are then bounded
#: by positive semi-definiteness, ``|Q_ij| <= sqrt(Q_ii Q_jj)``.
BOUNDS: dict[str, Bound] = {
    "motor.Rs": Bound(1e-4, 1e3, "ohm", "stator resistances run from a fraction of a milliohm to tens of ohms"),
    "motor.Ls": Bound(1e-6, 10.0, "H", "stator inductances run from microhenries to a few henries"),
    "motor.Ld": Bound(1e-6, 10.0, "H", "as Ls"),
    "motor.Lq": Bound(1e-6, 10.0, "H", "as Ls"),
    "motor.Psi_pm": Bound(
        0.0,
        10.0,
        "Wb",
        "magnet flux linkages stay below a few webers; a vanishing flux is the unobservable limit",
        low_open=True,
    ),
    "motor.kp": Bound(0.1, 10.0, "", "the Park constant: 3/2 (amplitude-invariant) or 1 (power-invariant)"),
    "motor.p": Bound(1.0, 100.0, "", "pole pairs come whole; motors have 1 to a few dozen", integer=True),
    "motor.J": Bound(1e-7, 1e4, "kg m^2", "rotor inertias run from a hobby motor's to a large machine's"),
    "motor.B": Bound(0.0, 1e3, "N m s", "viscous friction, 0 for none"),
    "motor.dt": Bound(1e-7, 0.1, "s", "sampling periods run from 0.1 us to 100 ms (10 Hz)"),
    "noise.Q.current": Bound(0.0, 1e4, "A^2", f"process-noise variance of a current per sample; {_CURRENT}"),
    "noise.Q.omega": Bound(0.0, 1e4, "(rad/s)^2", "process-noise variance of the speed per sample"),
    "noise.Q.theta": Bound(0.0, 1e2, "rad^2", "process-noise variance of the angle per sample"),
    "noise.R": Bound(1e-12, 1e4, "A^2", "current-sensor noise variance: a standard deviation of 1 uA to 100 A"),
    "limit.u_max": Bound(0.01, 1e5, "V", "the inverter's voltage limit"),
    "T_L": Bound(-1e5, 1e5, "N m", "the drive's T_L and a scenario's [load] points; the largest motors give 1e5"),
    "reference": Bound(-30.0, 30.0, "rad/s", "[reference] points: docs/model.md, 'The PI cascade'"),
    "prior.x0.current": Bound(-1e4, 1e4, "A", _CURRENT),
    "prior.x0.omega": Bound(-1e5, 1e5, "rad/s", _SPEED),
    "prior.x0.theta": Bound(-1e3, 1e3, "rad", "an angle; it is wrapped, and 1000 rad is some 160 turns"),
    "prior.P0.current": Bound(0.0, 1e6, "A^2", "variance of a prior current: a standard deviation up to 1 kA"),
    "prior.P0.omega": Bound(0.0, 1e8, "(rad/s)^2", "variance of the prior speed: a standard deviation up to 1e4 rad/s"),
    "prior.P0.theta": Bound(0.0, 1e3, "rad^2", "variance of the prior angle; pi^2/3 = 3.29 is already uniform"),
    "truth.inverter.dead_time_voltage": Bound(0.0, 50.0, "V", "the dead-time voltage error U_dt"),
    "truth.sensor.offset": Bound(-10.0, 10.0, "A", "current-sensor offsets"),
    "truth.sensor.gain": Bound(0.1, 10.0, "", "current-sensor gains, 1 for an exact sensor"),
    "truth.sensor.quantization": Bound(0.0, 1.0, "A", "the ADC step, 0 for none"),
    "estimator.q_load": Bound(
        0.0, 1e10, "(N m)^2", "the load-aware filters' random-walk variance of T_L per sample (--eopt q_load)"
    ),
    "estimator.P0_load": Bound(
        0.0, 1e10, "(N m)^2", "their prior variance of T_L (--eopt P0_load); the load stays within ±1e5", low_open=True
    ),
}

#: The kind of each state of ``x = [i_alpha, i_beta, omega, theta]``, for the keys of a vector or covariance.
STATE_KINDS = ("current", "current", "omega", "theta")


def problem(key: str, value: float) -> str | None:
    """What is wrong with ``value`` for ``key``, or ``None`` when it lies in the range.

    Parameters
    ----------
    key : str
        A key of :data:`BOUNDS`.
    value : float
        The value, in the key's unit.

    Returns
    -------
    str or None
        One line, without the key (the caller names it): the value, the range and why.
    """
    b = BOUNDS[key]
    unit = f" {b.unit}" if b.unit else ""
    v = float(value)
    if not math.isfinite(v):
        return f"{value!r} is not a finite number; give a value in {b.range_text()} ({b.why})"
    below = v <= b.low if b.low_open else v < b.low
    if below or v > b.high:
        return f"{v:.15g}{unit} is outside {b.range_text()} ({b.why})"
    if b.integer and not v.is_integer():
        return f"{v:.15g} is not a whole number; give one in {b.range_text()} ({b.why})"
    return None


def check(key: str, value: float) -> float:
    """``value`` if it lies in the range of ``key``, else ``ValueError`` with :func:`problem`'s line.

    Parameters
    ----------
    key : str
        A key of :data:`BOUNDS`.
    value : float
        The value, in the key's unit.

    Returns
    -------
    float
        ``value``, unchanged (so that validators can return it).
    """
    msg = problem(key, value)
    if msg is not None:
        raise ValueError(msg)
    return value


def check_diagonal(matrix: Sequence[Sequence[float]], keys: Sequence[str]) -> None:
    """``ValueError`` naming the first diagonal entry of ``matrix`` outside its range (entry ``k`` has ``keys[k]``).

    A covariance's off-diagonal entries need no range of their own: positive semi-definiteness bounds them by
    the diagonal's, ``|S_ij| <= sqrt(S_ii S_jj)``.

    Parameters
    ----------
    matrix : sequence of sequences of float
        A square matrix (a covariance), in the keys' units.
    keys : sequence of str
        The key of :data:`BOUNDS` for each diagonal entry.
    """
    for k, key in enumerate(keys):
        msg = problem(key, matrix[k][k])
        if msg is not None:
            kind = f" ({key.rsplit('.', 1)[1]})" if key.count(".") > 1 else ""  # noise.Q.omega: the state
            raise ValueError(f"diagonal entry [{k}, {k}]{kind}: {msg}")


def markdown_table() -> str:
    """:data:`BOUNDS` as the Markdown table of docs/bounds.md (a test keeps the two equal).

    Returns
    -------
    str
        The table, one line per key.
    """
    lines = ["| key | range | why |", "|---|---|---|"]
    for key, b in BOUNDS.items():
        whole = " (whole numbers)" if b.integer else ""
        lines.append(f"| `{key}` | {b.range_text()}{whole} | {b.why} |")
    return "\n".join(lines)
