"""Controllers: each module provides :class:`pmsm.plugins.Controller` records; ``CONTROLLERS`` maps CLI names.

Register a new controller here: its name, one-line description and ``"module:attribute"`` (or a function
that builds it). Nothing is imported until a controller is looked up (:mod:`pmsm.registry`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pmsm.registry import Registry

if TYPE_CHECKING:  # pmsm.plugins imports numba, which listing names must not
    from pmsm.plugins import Controller


def _dual_on_hyperstate(keep_p34: bool):
    def build() -> Controller:
        from pmsm.controllers.dual import DUAL
        from pmsm.controllers.hyperstate import hyperstate

        return hyperstate(DUAL, keep_p34)

    return build


CONTROLLERS: Registry[Controller] = Registry(
    "controller",
    {
        "pi": (
            "cascaded PI in d-q on the estimate, gains Pi=3 Ii=0.00375 Pu=20 Iu=0.5",
            "pmsm.controllers.pi:PI",
        ),
        "oracle": (
            "the same PI cascade fed the true state: the perfect-knowledge reference",
            "pmsm.controllers.pi:ORACLE",
        ),
        "lqg": (
            "certainty-equivalent receding-horizon LQG on the linearisation at the estimate, v=0.0001 h=10",
            "pmsm.controllers.lqg:LQG",
        ),
        "cautious": (
            "cautious LQG: LQ cost averaged over the angle uncertainty (trigonometric sigma points, "
            "persistent torque error), v=1e-05 h=10",
            "pmsm.controllers.cautious:CAUTIOUS",
        ),
        "dual": (
            "poor-man's dual LQG: CE-LQG plus lam * predicted speed variance P_t+2[omega, omega], "
            "v=0.0001 h=10 lam=100",
            "pmsm.controllers.dual:DUAL",
        ),
        "dual-h": ("dual on the hyper-state [x_hat, P33, P44] (Conjecture 1)", _dual_on_hyperstate(False)),
        "dual-h34": ("dual on the hyper-state [x_hat, P33, P44, P34] (Conjecture 1)", _dual_on_hyperstate(True)),
        "linear": (
            "a linear policy on the learning environment's observation (pmsm.gym), weights from a file: weights=FILE",
            "pmsm.controllers.linear:LINEAR",
        ),
    },
)

__all__ = ["CONTROLLERS"]
