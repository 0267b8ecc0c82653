"""A linear policy on the learning environment's observation, as a controller: what an agent learned through
:mod:`pmsm.gym` runs in the engine beside PI, in any study.

At sample ``t`` the controller forms the environment's observation (:mod:`pmsm.controllers.observation`, float32
values) and
acts as the agent did: ``a = clip(b + W f, -1, 1)`` (2,), the d-q voltage ``a * action_scale`` in the estimated
frame (the true one for ``observe = "true"``), through the inverse Park transform and the limit
(:func:`pmsm.truth.inverter.limit_dq`). The same arithmetic as the environment's step, so a policy's runs in a study are
its episodes in the environment, bit for bit, seed for seed (tests/loop/test_gym.py).

The weights come from a JSON file named by the controller option ``weights`` (``controller_options={"weights":
"policy.json"}``; on the command line the controller options' ``weights=FILE``), as :func:`save_policy` writes it;
without one, the policy that ``examples/gym_policy.py`` learned (``linear_policy.json`` beside this module)::

    {"format": "pmsm-linear-policy", "version": 1, "observe": "belief", "preview": 0, "action_scale": 100.0,
     "features": ["i_d_hat", ...], "W": [[...], [...]], "b": [0.0, 0.0], "trained": {...}}
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from pmsm.controllers.observation import OBSERVE, observation_bounds, observation_names, write_observation
from pmsm.model.params import Coeffs, DriveConfig, coeffs
from pmsm.numerics.jit import kernel
from pmsm.plugins.contracts import Controller
from pmsm.truth.inverter import limit_dq

__all__ = ["DEFAULT_WEIGHTS", "LINEAR", "LinearParams", "linear_action", "load_policy", "make_params", "save_policy"]

FORMAT = "pmsm-linear-policy"
#: The policy used without a ``weights`` option (learned by examples/gym_policy.py).
DEFAULT_WEIGHTS = Path(__file__).with_name("linear_policy.json")


class LinearParams(NamedTuple):
    """Parameters of the linear policy (module docstring), read from its file by :func:`make_params`.

    Attributes
    ----------
    co : Coeffs
        The drive's coefficients.
    W : ndarray
        Weights, shape (2, K).
    b : ndarray
        Offsets, shape (2,).
    belief : bool
        Observe the belief (else the truth).
    n_preview : int
        Samples of the request's preview in the observation.
    scale : float
        The d-q voltage [V] of an action of 1.
    lo, hi : ndarray
        The observation's bounds, shape (K,): each observed value is clipped to them, as in the environment.
    """

    co: Coeffs
    W: np.ndarray  # (2, K)
    b: np.ndarray  # (2,)
    belief: bool  # observe the belief (else the truth)
    n_preview: int
    scale: float  # [V] of an action of 1
    lo: np.ndarray  # (K,) the observation's bounds
    hi: np.ndarray


def save_policy(
    path: str | Path,
    W: np.ndarray,
    b: np.ndarray,
    *,
    observe: str = "belief",
    preview: int = 0,
    action_scale: float = 100.0,
    trained: dict[str, Any] | None = None,
) -> None:
    """Write a linear policy's file (module docstring).

    Parameters
    ----------
    path
        The JSON file to write.
    W, b
        The weights (2, K) and offsets (2,) of ``a = b + W f`` on the observation ``f`` (K entries).
    observe, preview, action_scale
        The environment's, as :class:`pmsm.gym.PMSMEnv` takes them (``action_scale`` [V]).
    trained
        What it was learned on (scenario, estimator, seeds, ...), kept in the file for the record.
    """
    data = {
        "format": FORMAT, "version": 1, "observe": observe, "preview": int(preview),
        "action_scale": float(action_scale), "features": list(observation_names(observe, preview)),
        "W": np.asarray(W, dtype=float).tolist(), "b": np.asarray(b, dtype=float).tolist(), "trained": trained or {},
    }  # fmt: skip
    Path(path).write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    load_policy(path)  # what is written can be read


def load_policy(path: str | Path) -> dict[str, Any]:
    """Read and check a linear policy's file; ``ValueError`` with one line naming the file and the problem.

    Parameters
    ----------
    path : str or Path
        The policy file, as :func:`save_policy` wrote it.

    Returns
    -------
    dict
        ``observe``, ``preview``, ``action_scale``, ``W`` (2, K) and ``b`` (2,) arrays, and the file's other keys.
    """
    p = Path(path)
    where = f"linear policy file {p}"
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise ValueError(f"cannot read {where}: {e.strerror or e}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{where} is not JSON ({e.msg} at line {e.lineno}); write it with save_policy") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or data.get("version") != 1:
        raise ValueError(f"{where} is not a {FORMAT} file of version 1; write it with save_policy")
    observe, preview, scale = data.get("observe"), data.get("preview"), data.get("action_scale")
    if observe not in OBSERVE:
        raise ValueError(f"{where}: observe must be one of {', '.join(OBSERVE)}, got {observe!r}")
    if isinstance(preview, bool) or not isinstance(preview, int) or not 0 <= preview <= 10_000:
        raise ValueError(f"{where}: preview must be an integer in [0, 10000], got {preview!r}")
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"{where}: action_scale must be a number > 0 [V], got {scale!r}")
    names = list(observation_names(observe, preview))
    if data.get("features") != names:
        raise ValueError(f"{where}: features must be {names} for observe={observe!r}, preview={preview}")
    try:
        W = np.array(data.get("W"), dtype=float)
        b = np.array(data.get("b"), dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: W and b must be arrays of numbers") from None
    if W.shape != (2, len(names)) or b.shape != (2,):
        raise ValueError(f"{where}: W must be 2 x {len(names)} and b 2 numbers, got {W.shape} and {b.shape}")
    if not (np.isfinite(W).all() and np.isfinite(b).all()):
        raise ValueError(f"{where}: W and b must be finite")
    return {**data, "W": W, "b": b, "action_scale": float(scale)}


def make_params(config: DriveConfig, weights: str | Path | None = None) -> LinearParams:
    """The controller's parameters from the policy file ``weights`` (None: :data:`DEFAULT_WEIGHTS`).

    Parameters
    ----------
    config : DriveConfig
        The drive.
    weights : str or Path, optional
        The policy file (:func:`save_policy`).

    Returns
    -------
    LinearParams
        The parameters.
    """
    pol = load_policy(DEFAULT_WEIGHTS if weights is None else weights)
    observe, preview = pol["observe"], pol["preview"]
    lo, hi = observation_bounds(observe, preview)
    W = np.ascontiguousarray(pol["W"])
    return LinearParams(coeffs(config), W, np.ascontiguousarray(pol["b"]), observe == "belief", preview,
                        pol["action_scale"], lo, hi)  # fmt: skip


@kernel
def linear_action(W, b, f, a) -> None:
    """``a = clip(b + W f, -1, 1)``: the policy on the observation ``f``, summed in index order.

    The same order as the environment's step, so the controller and the environment agree bit for bit.

    Parameters
    ----------
    W : ndarray
        Weights, shape (2, K).
    b : ndarray
        Offsets, shape (2,).
    f : ndarray
        The observation, shape (K,).
    a : ndarray
        Output, the action in [-1, 1], shape (2,).
    """
    for j in range(2):
        v = b[j]
        for k in range(f.shape[0]):
            v += W[j, k] * f[k]
        a[j] = min(max(v, -1.0), 1.0)


@kernel
def linear_init(p: LinearParams, ws) -> None:
    ws[:] = 0.0


@kernel
def linear_step(p: LinearParams, ws, xh, Ph, x, ref, t, u) -> None:
    K = p.W.shape[1]
    f = ws[:K]
    c, s = write_observation(f, x, xh, Ph, ref, t, p.belief, p.n_preview, p.lo, p.hi)
    a = ws[K : K + 2]
    linear_action(p.W, p.b, f, a)
    u[0], u[1] = limit_dq(p.co, c, s, a[0] * p.scale, a[1] * p.scale)


LINEAR = Controller(
    "linear",
    "a linear policy on the learning environment's observation (pmsm.gym), weights from a file: weights=FILE",
    linear_init,
    linear_step,
    make_params,
    lambda params: params.W.shape[1] + 2,
    ("weights",),
)
