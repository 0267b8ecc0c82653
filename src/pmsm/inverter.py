"""The inverter's voltage limit: the circle ``|u| <= u_max`` or the box ``|u_alpha|, |u_beta| <= u_max``.

The engine applies it to every controller output (it is the actuator), so the plant and the estimator
always see the voltage that was really applied; controllers may also call it to plan with it.
"""

from __future__ import annotations

import math

import numpy as np

from pmsm.jit import inline_kernel
from pmsm.params import Coeffs

__all__ = ["saturate"]


@inline_kernel
def saturate(co: Coeffs, u: np.ndarray) -> None:
    """Project ``u`` (2,) onto the voltage limit, in place. A circle keeps the direction of ``u``."""
    m = co.u_max
    if co.limit_box != 0.0:
        u[0] = min(max(u[0], -m), m)
        u[1] = min(max(u[1], -m), m)
    else:
        r2 = u[0] * u[0] + u[1] * u[1]
        if r2 > m * m:
            f = m / math.sqrt(r2)
            u[0] *= f
            u[1] *= f
