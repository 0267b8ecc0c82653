"""pmsm: sensorless PMSM drives, compiled Monte Carlo closed loops with Bayesian estimators and LQG control.

Start with :func:`pmsm.loop.simulation.run_study` and :func:`pmsm.loop.simulation.simulate`, or the ``pmsm`` command.
"""

__version__ = "0.1.0"
