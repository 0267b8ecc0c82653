"""Controllers: each module provides :class:`pmsm.plugins.Controller` records; ``CONTROLLERS`` maps CLI names."""

from pmsm.controllers.cautious import CAUTIOUS
from pmsm.controllers.dual import DUAL
from pmsm.controllers.hyperstate import hyperstate
from pmsm.controllers.lqg import LQG
from pmsm.controllers.pi import ORACLE, PI
from pmsm.plugins import Controller

CONTROLLERS: dict[str, Controller] = {
    c.name: c for c in (PI, ORACLE, LQG, CAUTIOUS, DUAL, hyperstate(DUAL, False), hyperstate(DUAL, True))
}

__all__ = ["CONTROLLERS", "Controller"]
