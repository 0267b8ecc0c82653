"""Test scenarios of section 2.5.

Every scenario has the prior ``x(0|0) = x0 = [0, 0, 1, pi/2]``, ``P0 = diag(0.01, 0.01, 0.01, P_theta)``
and the requested speed ``omega_bar = 1.0015`` rad/s. The true initial state of each Monte Carlo run is
drawn from ``N(x0, P0)`` (theta wrapped), so the prior is exactly right on average and the filter's
consistency can be checked (NEES).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["SCENARIOS", "Scenario", "get_scenario"]


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    x0: np.ndarray = field(repr=False)
    P0: np.ndarray = field(repr=False)
    omega_bar: float = 1.0015
    horizon_s: float = 2.0

    def __post_init__(self) -> None:
        x0 = np.asarray(self.x0, dtype=float)
        P0 = np.asarray(self.P0, dtype=float)
        if x0.shape != (4,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"scenario {self.name}: x0 must be 4 finite numbers")
        if P0.shape != (4, 4) or not np.allclose(P0, P0.T) or np.linalg.eigvalsh(P0)[0] < 0:
            raise ValueError(f"scenario {self.name}: P0 must be a symmetric PSD 4x4 matrix")
        if not (-30.0 <= self.omega_bar <= 30.0):
            raise ValueError(f"scenario {self.name}: omega_bar must lie in [-30, 30] rad/s (section 2.2)")
        object.__setattr__(self, "x0", x0)
        object.__setattr__(self, "P0", P0)


def _seed(p_theta: float) -> Scenario:
    return Scenario(
        name=f"seed-ptheta-{p_theta:g}",
        description=f"section 2.5: prior [0, 0, 1, pi/2], P0 = diag(0.01, 0.01, 0.01, {p_theta:g}), omega_bar = 1.0015",
        x0=np.array([0.0, 0.0, 1.0, math.pi / 2]),
        P0=np.diag([0.01, 0.01, 0.01, p_theta]),
    )


SCENARIOS: dict[str, Scenario] = {s.name: s for s in (_seed(0.01), _seed(1.0), _seed(10.0))}


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}") from None
