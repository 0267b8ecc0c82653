"""Conjecture 1 as a plug-in: run a controller on a reduced hyper-state instead of the full belief.

The conjecture says ``H = [i_alpha, i_beta, omega, theta, P(3,3), P(4,4)]`` suffices, i.e. a controller
needs the mean and the variances of omega and theta but no other moment. :func:`hyperstate` wraps any
controller so that it sees the covariance ``diag(0, 0, P33, P44)`` (``keep_p34=False``) or that plus the
omega-theta covariance ``P34`` (``keep_p34=True``), everything else of the belief unchanged. Comparing the
wrapped and unwrapped controller on common random numbers tests the conjecture (docs/hyperstate.md).
docs/model.md, 'Conjecture 1': the covariance recursion needs ``P34`` (theta integrates omega), so a controller that
predicts ``P`` (the dual one) is where dropping it can matter.
"""

from __future__ import annotations

from pmsm.numerics.jit import kernel
from pmsm.numerics.linalg import view2
from pmsm.plugins.contracts import Controller

__all__ = ["hyperstate"]


def hyperstate(inner: Controller, keep_p34: bool) -> Controller:
    """``inner`` fed the hyper-state covariance; a new plug-in named ``<inner>-h`` or ``<inner>-h34``.

    Parameters
    ----------
    inner : Controller
        The controller to wrap.
    keep_p34 : bool
        Keep the omega-theta covariance ``P34`` as well as the variances ``P33``, ``P44``.

    Returns
    -------
    Controller
        The wrapped plug-in, its work array 16 entries longer (the reduced covariance).
    """
    inner_init = inner.init
    inner_step = inner.step
    p34 = bool(keep_p34)

    @kernel(cache=False)
    def init(p, ws) -> None:
        inner_init(p, ws[16:])

    @kernel(cache=False)
    def step(p, ws, xh, Ph, x, ref, t, u) -> None:
        H = view2(ws, 0, 4, 4)
        for i in range(4):
            for j in range(4):
                H[i, j] = 0.0
        H[2, 2] = Ph[2, 2]
        H[3, 3] = Ph[3, 3]
        if p34:
            H[2, 3] = Ph[2, 3]
            H[3, 2] = Ph[3, 2]
        inner_step(p, ws[16:], xh, H, x, ref, t, u)

    kept = "P33, P44, P34" if p34 else "P33, P44"
    inner_size = inner.work_size
    return Controller(
        name=f"{inner.name}-h34" if p34 else f"{inner.name}-h",
        description=f"{inner.name} on the hyper-state [x_hat, {kept}] (Conjecture 1)",
        init=init,
        step=step,
        make_params=inner.make_params,
        work_size=lambda params: 16 + int(inner_size(params)),
        options=inner.options,
    )
