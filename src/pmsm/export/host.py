"""The exported library on the host: built with the system's C compiler, loaded with ctypes, replayed along a
recorded run and closed around the project's plant.

Why here and not only in the tests. The same three uses serve the test suite (tests/loop/test_export.py), the
measurement scripts (benchmarks/export_speed.py, tools/export_table.py) and a user who wants to see what the
float32 build does to a study: :func:`replay` runs the library over a recorded run's measurements and request,
:func:`plugins` wraps it as an :class:`pmsm.plugins.contracts.Estimator` and a
:class:`pmsm.plugins.contracts.Controller` whose
compiled steps call the C functions (numba calls ctypes functions directly), so :func:`pmsm.loop.simulation.run_study`
runs the unedited engine, plant and metrics around it.

The library keeps one static state (``templates/bridge.c``): a loop that uses it runs one run after another
in one thread (``threads=1``).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pmsm.export.generate import generate_library, template
from pmsm.model.params import DriveConfig

__all__ = ["HostLibrary", "build_host_library", "closed_loop", "compiler", "plugins", "replay"]

#: Flags of the checked build: no fused multiply-add contraction, so the double build repeats the compiled
#: kernels' arithmetic (numba does not contract either).
CHECK_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror")


def compiler() -> str | None:
    """The host C compiler (``$CC``, else gcc or cc on the path), or None.

    Returns
    -------
    str or None
        The compiler's command; None where none is found (the host checks are then skipped or refused).
    """
    for cc in (os.environ.get("CC"), "gcc", "cc"):
        if cc and shutil.which(cc):
            return cc
    return None


@dataclass
class HostLibrary:
    """A built shared library of one exported pair and its ctypes functions.

    Made by :func:`build_host_library`; creating one declares the bridge's (``templates/bridge.c``) argument
    and result types (``bridge_observe``'s NIS is a double, not ctypes' default int), so that ctypes and numba
    call the C functions correctly.

    Attributes
    ----------
    path : Path
        The shared library's file.
    estimator : str
        The exported estimator's name.
    controller : str
        The exported controller's name.
    real : str
        The build's scalar type, ``"float"`` or ``"double"``.
    lib : ctypes.CDLL
        The loaded library.
    """

    path: Path
    estimator: str
    controller: str
    real: str
    lib: ctypes.CDLL

    def __post_init__(self) -> None:
        D = ctypes.POINTER(ctypes.c_double)
        specs = {
            "bridge_init": ([D, D, D, D, D], None),
            "bridge_observe": ([D, D, D], ctypes.c_double),
            "bridge_command": ([ctypes.c_double, D], None),
            "bridge_replay": ([ctypes.c_long, D, D, D, D], None),
            "bridge_indefinite": ([ctypes.POINTER(ctypes.c_long)] * 2, None),
            "bridge_set_start": ([ctypes.c_int], None),
        }
        for name, (args, res) in specs.items():
            fn = getattr(self.lib, name)
            fn.argtypes = args
            fn.restype = res
        self.lib.bridge_set_start(2 if self.estimator == "reduced-ekf" else 0)

    def indefinite(self) -> tuple[int, int]:
        """Updates, and runs, whose belief covariance (its estimated block) was not positive definite since the
        last call: where a float32 filter loses definiteness.

        The library's counters are reset by the call, so a first call before a study starts it from zero.

        Returns
        -------
        steps : int
            Updates with an indefinite covariance.
        runs : int
            Runs with at least one such update.
        """
        steps, runs = ctypes.c_long(0), ctypes.c_long(0)
        self.lib.bridge_indefinite(ctypes.byref(steps), ctypes.byref(runs))
        return int(steps.value), int(runs.value)


def build_host_library(
    estimator: str,
    controller: str,
    folder: str | os.PathLike[str] | None = None,
    *,
    real: str = "double",
    config: DriveConfig | None = None,
    flags: tuple[str, ...] = CHECK_FLAGS,
) -> HostLibrary:
    """Generate the pair's library and build it, with the ctypes bridge, as a shared library.

    Parameters
    ----------
    estimator, controller
        The exported pair.
    folder
        Where the sources and the shared library go (default: a new temporary folder).
    real
        ``"float"`` or ``"double"``: the build's scalar type.
    config
        The nominal drive (default :class:`pmsm.model.params.DriveConfig`).
    flags
        Compiler flags (:data:`CHECK_FLAGS` by default).

    Returns
    -------
    HostLibrary
        The loaded library.
    """
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler found (set CC, or install gcc)")
    folder = Path(folder or tempfile.mkdtemp(prefix=f"pmsm-export-{estimator}-"))
    folder.mkdir(parents=True, exist_ok=True)
    config = config or DriveConfig()
    files = generate_library(estimator, controller, config, real, np.zeros(4), np.eye(4), "none")
    files["bridge.c"] = template("bridge.c")
    for name, text in files.items():
        (folder / name).write_text(text, encoding="utf-8")
    so = folder / f"libpmsm_{estimator}_{controller}_{real}.so"
    define = "-DPMSM_REAL_FLOAT" if real == "float" else "-DPMSM_REAL_DOUBLE"
    cmd = [cc, *flags, "-fPIC", "-shared", define, "-o", str(so), "bridge.c", "-lm"]  # bridge.c includes the source
    done = subprocess.run(cmd, cwd=folder, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr}")
    return HostLibrary(so, estimator, controller, real, ctypes.CDLL(str(so)))


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


def replay(lib: HostLibrary, x0: np.ndarray, P0: np.ndarray, inputs: np.ndarray) -> dict[str, np.ndarray]:
    """Run the library over a recorded run.

    Parameters
    ----------
    lib
        The built library.
    x0, P0
        The prior (4,) and (4, 4): [A, A, rad/s, rad].
    inputs
        (N, 3): ``y_alpha, y_beta`` [A] and ``omega_ref`` [rad/s] of samples ``k = 0 .. N - 1``.

    Returns
    -------
    dict
        ``u`` (N, 2) [V]: the commands; ``xh`` (N, 4) and ``Ph`` (N, 4, 4): the beliefs ``x(k|k)``.
    """
    inputs = np.ascontiguousarray(inputs, dtype=float)
    n = inputs.shape[0]
    out = np.empty((n, 22))
    x0 = np.ascontiguousarray(x0, dtype=float)
    P0 = np.ascontiguousarray(P0, dtype=float)
    lib.lib.bridge_replay(n, _ptr(x0), _ptr(P0), _ptr(inputs), _ptr(out))
    return {"u": out[:, :2], "xh": out[:, 2:6], "Ph": out[:, 6:].reshape(n, 4, 4)}


def plugins(lib: HostLibrary) -> tuple:
    """The library as an estimator and a controller plug-in (:mod:`pmsm.plugins.contracts`) for the engine.

    Parameters
    ----------
    lib : HostLibrary
        The built library. Its state is static: the plug-ins run one run at a time, in one thread.

    The estimator's ``init`` is the library's ``pmsm_init`` followed by the sample ``y_0``, its ``step`` the
    library's update with ``y_{t+1}`` (predicting with the command the library returned, which is the ``u_t``
    the engine passes); the controller's ``step`` is the library's command on that belief with ``ref[t]``,
    within the controller's own voltage limit, the engine then applying the inverter's (``bridge_command``
    keeps the twice-limited command for the next prediction). Together they are ``pmsm_step``, split where
    the engine puts its limit and the plant in between.

    Returns
    -------
    (Estimator, Controller)
        Named ``c-<estimator>-<real>`` and ``c-<controller>-<real>``.
    """
    import numba

    from pmsm.plugins.contracts import Controller, Estimator

    c_init = lib.lib.bridge_init
    c_observe = lib.lib.bridge_observe
    c_command = lib.lib.bridge_command

    @numba.njit
    def init(ep, x0, P0, y0, xh, Ph, st):
        x0c = np.ascontiguousarray(x0)
        P0c = np.ascontiguousarray(P0)
        y0c = np.ascontiguousarray(y0)
        c_init(x0c.ctypes, P0c.ctypes, y0c.ctypes, xh.ctypes, Ph.ctypes)
        return 0

    @numba.njit
    def step(ep, xh, Ph, ws, u, y):
        yc = np.ascontiguousarray(y)
        return c_observe(yc.ctypes, xh.ctypes, Ph.ctypes)

    @numba.njit
    def ctrl_init(cp, ws):
        pass

    @numba.njit
    def ctrl_step(cp, ws, xh, Ph, x, ref, t, u):
        c_command(ref[t], u.ctypes)

    nees_start = 2 if lib.estimator == "reduced-ekf" else 0
    est = Estimator(
        f"c-{lib.estimator}-{lib.real}", f"exported C {lib.estimator} ({lib.real})", init, step,
        lambda config, **_: 0.0, nees_start=nees_start,
    )  # fmt: skip
    ctrl = Controller(f"c-{lib.controller}-{lib.real}", f"exported C {lib.controller} ({lib.real})", ctrl_init,
                      ctrl_step, lambda config, **_: 0.0)  # fmt: skip
    return est, ctrl


def closed_loop(
    lib: HostLibrary, scenario: str, runs: int, seed: int = 0, plugs: tuple | None = None, first_run: int = 0
) -> dict:
    """A Monte Carlo study of the library closed around the scenario's plant (:func:`pmsm.loop.simulation.run_study`,
    one thread: the library's state is static).

    Parameters
    ----------
    lib
        The built library.
    scenario
        The scenario (prior, request, load, truth).
    runs
        Runs ``first_run .. first_run + runs - 1`` of ``seed`` (the same noise as the study of the compiled
        pair).
    seed
        The study seed.
    plugs
        :func:`plugins` of ``lib`` already compiled (a new pair is compiled otherwise).
    first_run
        The first run's index.

    Returns
    -------
    dict
        ``result`` (:class:`pmsm.loop.simulation.StudyResult`), ``indefinite_steps`` and ``indefinite_runs`` (updates
        and runs whose belief covariance lost definiteness).
    """
    from pmsm.loop.simulation import run_study

    est, ctrl = plugs or plugins(lib)
    lib.indefinite()  # reset the counters
    result = run_study(
        scenario, estimator=est, controller=ctrl, runs=runs, seed=seed, threads=1, block_size=1, first_run=first_run
    )
    steps, bad_runs = lib.indefinite()
    return {"result": result, "indefinite_steps": steps, "indefinite_runs": bad_runs}
