"""A plug-in written outside the package runs through the unedited engine, loops and renderers.

The example is the fading-memory EKF (Sorenson and Sacks 1971): before each prediction the covariance is
inflated by ``alpha^2`` (``alpha >= 1``), so old measurements count less. With ``alpha = 1`` it is the EKF,
whose every product with ``1.0`` leaves the bits alone: its per-run rows must then be the EKF's bit for bit,
in the per-run and the block path, by name from a study file and from ``pmsm compare``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest

from pmsm.estimators import ESTIMATORS
from pmsm.estimators.ekf import EKFParams, ekf_init, ekf_step
from pmsm.estimators.ekf import make_params as ekf_params
from pmsm.loop.simulation import run_study
from pmsm.numerics.jit import kernel
from pmsm.plugins.contracts import Estimator


class FadingParams(NamedTuple):
    ekf: EKFParams
    alpha2: float  # the inflation of P per step [-]


@kernel
def fading_init(p: FadingParams, x0, P0, y0, xh, Ph, st):
    return ekf_init(p.ekf, x0, P0, y0, xh, Ph, st)


@kernel
def fading_step(p: FadingParams, xh, Ph, ws, u, y) -> float:
    for i in range(4):
        for j in range(4):
            Ph[i, j] *= p.alpha2
    return ekf_step(p.ekf, xh, Ph, ws, u, y)


def fading_params(config, alpha: float = 1.0) -> FadingParams:
    if not alpha >= 1.0:
        raise ValueError(f"alpha must be >= 1, got {alpha}")
    return FadingParams(ekf_params(config), float(alpha) ** 2)


FADING = Estimator("fading-ekf", "fading-memory EKF (test-only)", fading_init, fading_step, fading_params,
                   options=("alpha",))  # fmt: skip


@pytest.fixture
def registered():
    ESTIMATORS.register("fading-ekf", FADING.description, lambda: FADING)
    yield "fading-ekf"
    ESTIMATORS.unregister("fading-ekf")


RUNS = dict(scenario="seed-ptheta-1", runs=12, horizon_s=0.1, seed=4, threads=1)


def _rows(estimator, **kw):
    return run_study(estimator=estimator, **RUNS, **kw).per_run


@pytest.mark.parametrize("block_size", [1, 4])
def test_an_outside_estimator_runs_in_the_unedited_engine(block_size):
    ekf = _rows("ekf", block_size=block_size)
    same = _rows(FADING, block_size=block_size)
    for k in ekf:
        np.testing.assert_array_equal(same[k], ekf[k], err_msg=k)
    fading = _rows(FADING, block_size=block_size, estimator_options={"alpha": 1.01})
    assert not np.array_equal(fading["rmse_theta"], ekf["rmse_theta"])
    assert (fading["diverged"] == 0).all()


def test_an_outside_estimator_runs_by_name_in_studies_and_commands(registered, tmp_path, capsys):
    from pmsm.cli import main
    from pmsm.studies.store import Store
    from pmsm.studies.study import run_study_file
    from pmsm.studies.studyfile import parse_study

    text = 'name = "x"\nscenarios = ["seed-ptheta-1"]\nestimators = ["ekf", "fading-ekf"]\ncontrollers = ["pi"]\n'
    text += "runs = 12\nhorizon_s = 0.1\nseed = 4\n"
    run_study_file(parse_study(text), tmp_path / "s", threads=1, progress=False)
    store = Store.open(tmp_path / "s")
    a, b = (store.read_cell(c["id"])[0] for c in store.cells())
    np.testing.assert_array_equal(a["loss"], b["loss"])
    with pytest.raises(SystemExit) as e:
        main(["compare", "--scenario", "seed-ptheta-1", "--runs", "2", "--horizon", "0.02", "--estimator",
              "fading-ekf", "--eopt", "alpha=0.5"])  # fmt: skip
    assert e.value.code == 2
    assert "alpha must be >= 1" in capsys.readouterr().err


def test_register_refuses_a_taken_name():
    with pytest.raises(ValueError, match="registered already"):
        ESTIMATORS.register("ekf", "x", lambda: FADING)
