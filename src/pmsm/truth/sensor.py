"""The current sensor's truth stages: ``y = gain * i + offset + v``, ``v ~ N(0, R)``, rounded to the ADC step.

The noise model (4) (docs/model.md, 'The noise model (4)') has ``y = [i_alpha, i_beta] + v``; a real drive's sensors
add an offset and a gain error per axis and quantize (the ADC). The scenario's truth sets them
(:mod:`pmsm.truth.scenarios`); the estimators keep model (4). Each is a :class:`pmsm.plugins.contracts.Stage` of kind
``"sensor"``, present in a loop only where the truth has it, so the ideal sensor takes the seed's arithmetic
exactly (no multiply by 1, no added 0, no branch: a branch alone cost 10% of a closed-loop step) and the seed's
scenarios give the same numbers bit for bit.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pmsm.model.params import psd_factor
from pmsm.numerics.jit import inline_kernel
from pmsm.plugins.contracts import Stage

__all__ = ["GAIN_OFFSET", "NOISE", "QUANTIZATION", "GainOffsetParams", "NoiseParams", "QuantizationParams"]


class NoiseParams(NamedTuple):
    """The parameters of :data:`NOISE`: a factor of the noise covariance, so that one step draws ``v = F_R z``.

    Attributes
    ----------
    F_R : ndarray
        (2, 2) with ``F_R F_R' = R``, model (4)'s current-noise covariance [A].
    """

    F_R: np.ndarray  # (2, 2), F_R F_R' = R [A^2]


class GainOffsetParams(NamedTuple):
    """The parameters of :data:`GAIN_OFFSET`, per axis (alpha, beta).

    Attributes
    ----------
    gain : ndarray
        (2,) each axis's gain [-] (1: exact).
    offset : ndarray
        (2,) each axis's offset [A].
    """

    gain: np.ndarray  # (2,) per axis
    offset: np.ndarray  # (2,) [A]


class QuantizationParams(NamedTuple):
    """The parameters of :data:`QUANTIZATION`: the ADC's step.

    Attributes
    ----------
    step : float
        The ADC step [A], > 0 (a truth without quantization has no such stage).
    """

    step: float  # ADC step [A], > 0


@inline_kernel
def gain_offset(p: GainOffsetParams, s, y_alpha: float, y_beta: float, z0: float, z1: float):
    """The sensor's gain and offset per axis: ``gain * y + offset``."""
    return p.gain[0] * y_alpha + p.offset[0], p.gain[1] * y_beta + p.offset[1]


@inline_kernel
def noise(p: NoiseParams, s, y_alpha: float, y_beta: float, z0: float, z1: float):
    """Model (4)'s noise ``v = F_R z``, from the sample's two sensor normals ``z0, z1``."""
    F = p.F_R
    return y_alpha + F[0, 0] * z0 + F[0, 1] * z1, y_beta + F[1, 0] * z0 + F[1, 1] * z1


@inline_kernel
def quantize(p: QuantizationParams, s, y_alpha: float, y_beta: float, z0: float, z1: float):
    """The ADC: each axis rounded to a multiple of the step."""
    q = p.step
    return q * math.floor(y_alpha / q + 0.5), q * math.floor(y_beta / q + 0.5)


def _gain_offset_params(scenario, config) -> GainOffsetParams | None:
    s = scenario.truth.sensor
    if list(s.gain) == [1.0, 1.0] and list(s.offset) == [0.0, 0.0]:
        return None
    return GainOffsetParams(np.array(s.gain, dtype=float), np.array(s.offset, dtype=float))


def _noise_params(scenario, config) -> NoiseParams:
    return NoiseParams(psd_factor(config.noise.R_array))


def _quantization_params(scenario, config) -> QuantizationParams | None:
    step = float(scenario.truth.sensor.quantization)
    return QuantizationParams(step) if step > 0.0 else None


GAIN_OFFSET = Stage("sensor-gain-offset", "current sensor gain and offset per axis (truth.sensor)", "sensor",
                    gain_offset, _gain_offset_params)  # fmt: skip
NOISE = Stage("sensor-noise", "model (4)'s current-sensor noise N(0, R)", "sensor", noise, _noise_params)
QUANTIZATION = Stage("sensor-quantization", "the ADC's rounding to truth.sensor.quantization [A]", "sensor",
                     quantize, _quantization_params)  # fmt: skip
