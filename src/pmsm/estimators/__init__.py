"""Estimators: each module provides :class:`pmsm.plugins.contracts.Estimator` records; ``ESTIMATORS`` maps CLI names.

Register a new estimator here: its name, one-line description and ``"module:attribute"``. Nothing is
imported until an estimator is looked up (:mod:`pmsm.plugins.registry`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pmsm.plugins.registry import Registry

if TYPE_CHECKING:  # pmsm.plugins.contracts imports numba, which listing names must not
    from pmsm.plugins.contracts import Estimator

ESTIMATORS: Registry[Estimator] = Registry(
    "estimator",
    {
        "ekf": (
            "4-state EKF on [i_alpha, i_beta, omega, theta], Joseph-form update",
            "pmsm.estimators.ekf:EKF",
        ),
        "reduced-ekf": (
            "2-state EKF on [omega, theta] with measured currents as inputs",
            "pmsm.estimators.reduced_ekf:REDUCED_EKF",
        ),
        "gsf": (
            "Gaussian-sum EKF: up to 9 EKFs over angle hypotheses, likelihood-weighted, pruned, merged",
            "pmsm.estimators.gsf:GSF",
        ),
        "srekf": (
            "square-root 4-state EKF: Householder (array) time and measurement updates of P = S S'",
            "pmsm.estimators.srekf:SREKF",
        ),
        "reduced-srekf": (
            "square-root reduced 2-state EKF on [omega, theta], array updates of P = S S'",
            "pmsm.estimators.srekf:REDUCED_SREKF",
        ),
        "ukf": (
            "unscented KF on model (3): scaled sigma points, circular angle mean, exact linear update",
            "pmsm.estimators.ukf:UKF",
        ),
        "ekf-load": (
            "5-state EKF: the EKF plus the load torque as a random walk (model (1)); publishes T_L_hat",
            "pmsm.estimators.ekf_load:EKF_LOAD",
        ),
        "gsf-load": (
            "Gaussian sum of up to 9 load-aware EKFs (ekf-load) over angle hypotheses; publishes T_L_hat",
            "pmsm.estimators.gsf:GSF_LOAD",
        ),
        "ekf-imm": (
            "IMM of two load-aware EKFs (a nearly constant load and a jumping one); publishes T_L_hat",
            "pmsm.estimators.imm:EKF_IMM",
        ),
        "gsf-imm": (
            "Gaussian sum of up to 9 load IMMs (ekf-imm) over angle hypotheses; publishes T_L_hat",
            "pmsm.estimators.gsf:GSF_IMM",
        ),
        "mpf": (
            "marginalized particle filter: particles over (omega, theta), an exact KF for the currents in each",
            "pmsm.estimators.mpf:MPF",
        ),
        "flux-observer": (
            "nonlinear flux observer (Ortega et al. 2010) with a PLL, as VESC runs it; fixed stated covariance",
            "pmsm.estimators.flux_observer:FLUX_OBSERVER",
        ),
    },
)

__all__ = ["ESTIMATORS"]
