"""The current sensor: ``y = gain * i + offset + v``, ``v ~ N(0, R)``, rounded to the ADC step.

The noise model (4) (docs/model.md, 'The noise model (4)') has ``y = [i_alpha, i_beta] + v``; a real drive's sensors
add an offset and a
gain error per axis and quantize (the ADC). The scenario's truth sets them (:mod:`pmsm.truth.scenarios`); the
estimators keep model (4). The ideal sensor takes the seed's arithmetic exactly (no multiply by 1, no
added 0), so the seed's scenarios give the same numbers bit for bit.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pmsm.model.params import DriveConfig, psd_factor
from pmsm.numerics.jit import inline_kernel

__all__ = ["SensorParams", "ideal_reading", "measure", "measure_ideal", "reading", "sensor_params"]


class SensorParams(NamedTuple):
    F_R: np.ndarray  # (2, 2), F_R F_R' = R
    ideal: bool
    gain: np.ndarray  # (2,)
    offset: np.ndarray  # (2,)
    step: float  # ADC quantization step [A]; 0: none


def sensor_params(
    config: DriveConfig,
    gain: tuple[float, float] = (1.0, 1.0),
    offset: tuple[float, float] = (0.0, 0.0),
    step: float = 0.0,
) -> SensorParams:
    g = np.array(gain, dtype=float)
    o = np.array(offset, dtype=float)
    ideal = bool(np.all(g == 1.0) and np.all(o == 0.0) and step == 0.0)
    return SensorParams(psd_factor(config.noise.R_array), ideal, g, o, float(step))


@inline_kernel
def ideal_reading(sp: SensorParams, i_alpha: float, i_beta: float, z0: float, z1: float) -> tuple[float, float]:
    """Model (4)'s sensor on scalars: the reading of the currents with two standard normals ``z0, z1``."""
    F = sp.F_R
    return i_alpha + F[0, 0] * z0 + F[0, 1] * z1, i_beta + F[1, 0] * z0 + F[1, 1] * z1


@inline_kernel
def reading(sp: SensorParams, i_alpha: float, i_beta: float, z0: float, z1: float) -> tuple[float, float]:
    """The sensor with its gain, offset and quantization, on scalars."""
    F = sp.F_R
    y0 = sp.gain[0] * i_alpha + sp.offset[0] + F[0, 0] * z0 + F[0, 1] * z1
    y1 = sp.gain[1] * i_beta + sp.offset[1] + F[1, 0] * z0 + F[1, 1] * z1
    if sp.step > 0.0:
        y0 = sp.step * math.floor(y0 / sp.step + 0.5)
        y1 = sp.step * math.floor(y1 / sp.step + 0.5)
    return y0, y1


@inline_kernel
def measure_ideal(sp: SensorParams, x, z2, y) -> None:
    """Model (4)'s sensor: ``y`` from the true currents ``x[:2]`` and two standard normals ``z2``."""
    y[0], y[1] = ideal_reading(sp, x[0], x[1], z2[0], z2[1])


@inline_kernel
def measure(sp: SensorParams, x, z2, y) -> None:
    """The sensor with its gain, offset and quantization (the engine compiles :func:`measure_ideal` for an
    ideal sensor: the branch alone cost 10% of a closed-loop step)."""
    y[0], y[1] = reading(sp, x[0], x[1], z2[0], z2[1])
