"""pmsm: sensorless PMSM drives, compiled Monte Carlo closed loops with Bayesian estimators and LQG control.

The user's layer is three calls, importable from here: :func:`run_study` (Monte Carlo runs of one closed
loop, a row per run and the cell's record), :func:`simulate` (one run recorded sample by sample) and
:func:`estimate_offline` (a filter over recorded data), all defined in :mod:`pmsm.loop.simulation`; and the
``pmsm`` command (:mod:`pmsm.cli`). They are imported on first use, so that ``import pmsm`` (and the
command's start) does not load numba.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"
__all__ = ["estimate_offline", "run_study", "simulate"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from pmsm.loop import simulation

        return getattr(simulation, name)
    raise AttributeError(f"module 'pmsm' has no attribute {name!r}")
