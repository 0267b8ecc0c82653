"""The block engine (pmsm.loop.blocks) against the per-run path: bit for bit, for every registered plug-in (with its
own block form, or lane by lane from its single step), whatever the block size and the number of threads;
divergence masked run by run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pmsm.controllers import CONTROLLERS
from pmsm.controllers.pi import make_params as pi_params
from pmsm.controllers.pi import pi_block_init, pi_block_step, pi_init, pi_step
from pmsm.estimators import ESTIMATORS
from pmsm.loop.engine import METRICS, LoopSpec, kernels
from pmsm.loop.simulation import run_study
from pmsm.numerics.jit import kernel
from pmsm.plugins.contracts import Controller
from pmsm.truth.plants import PLANTS

#: the seed's easy and two-humped cases, a load step, a reversal through zero, and the inverter scenario
#: (computation delay, dead time, sensor offset, gain and quantization)
SCENARIOS = ("seed-ptheta-1", "seed-ptheta-10", "load-step", "reversal", "inverter")
RUNS = 21  # not a multiple of the block sizes below: the last block is partial
H = 0.3


def _with_blocks(registry, *fields):
    return [n for n in registry if all(getattr(registry[n], f) is not None for f in fields)]


BLOCK_ESTIMATORS = _with_blocks(ESTIMATORS, "block_init", "block_step")
BLOCK_CONTROLLERS = _with_blocks(CONTROLLERS, "block_init", "block_step")
BLOCK_PLANTS = _with_blocks(PLANTS, "block_step")


def assert_rows_equal(a: dict, b: dict) -> None:
    for m in METRICS:
        np.testing.assert_array_equal(a[m], b[m], err_msg=m)


def _study(scenario, estimator, controller, block_size, threads, plant=None, runs=RUNS, horizon_s=H, seed=3):
    return run_study(
        scenario,
        estimator=estimator,
        controller=controller,
        plant=plant,
        runs=runs,
        horizon_s=horizon_s,
        seed=seed,
        threads=threads,
        block_size=block_size,
    )


def test_the_fast_path_plug_ins_have_block_forms():
    assert {"ekf"} <= set(BLOCK_ESTIMATORS)
    assert {"pi", "oracle"} <= set(BLOCK_CONTROLLERS)
    assert {"euler-ab"} <= set(BLOCK_PLANTS)
    # blocks by default where the estimator and the controller have their block forms
    assert kernels(LoopSpec(PLANTS["salient-dq"], ESTIMATORS["ekf"], CONTROLLERS["pi"])).prefer_blocks
    for e in [e for e in ESTIMATORS if e not in BLOCK_ESTIMATORS][:2]:
        assert not kernels(LoopSpec(PLANTS["euler-ab"], ESTIMATORS[e], CONTROLLERS["pi"])).prefer_blocks
    for c in [c for c in CONTROLLERS if c not in BLOCK_CONTROLLERS][:2]:
        assert not kernels(LoopSpec(PLANTS["euler-ab"], ESTIMATORS["ekf"], CONTROLLERS[c])).prefer_blocks


# each estimator with a block form with PI on every scenario, and each controller with one on the EKF (every
# pair would compile a block kernel per sensor model: minutes of CI for no new arithmetic)
PAIRS = [(e, "pi") for e in BLOCK_ESTIMATORS] + [("ekf", c) for c in BLOCK_CONTROLLERS if c != "pi"]


# the inverter and sensor stages are the engine's: checked once, with ekf + pi
CASES = [(s, e, c) for e, c in PAIRS for s in SCENARIOS if s != "inverter" or (e, c) == ("ekf", "pi")]


@pytest.mark.parametrize(("scenario", "estimator", "controller"), CASES)
def test_block_path_equals_the_per_run_path(scenario, estimator, controller):
    ref = _study(scenario, estimator, controller, block_size=1, threads=1)
    assert ref.per_run["diverged"].sum() == 0
    for block, threads in ((3, 1), (16, 2), (64, 2)):
        assert_rows_equal(_study(scenario, estimator, controller, block, threads).per_run, ref.per_run)


@pytest.mark.parametrize("plant", list(PLANTS))
def test_every_plant_runs_in_blocks(plant):
    ref = _study("seed-ptheta-1", "ekf", "pi", block_size=1, threads=1, plant=plant)
    assert_rows_equal(_study("seed-ptheta-1", "ekf", "pi", 8, 1, plant=plant).per_run, ref.per_run)


@pytest.mark.parametrize("estimator", list(ESTIMATORS))
def test_every_estimator_runs_in_blocks(estimator):
    """Each registered estimator, with its block form or lane by lane, on the two-humped seed case and a load
    step (runs that go backwards, lose lock, or whose particles resample)."""
    for scenario in ("seed-ptheta-10", "load-step"):
        ref = _study(scenario, estimator, "pi", block_size=1, threads=1, runs=9)
        for block, threads in ((4, 1), (16, 2)):
            assert_rows_equal(_study(scenario, estimator, "pi", block, threads, runs=9).per_run, ref.per_run)


@pytest.mark.parametrize("controller", list(CONTROLLERS))
def test_every_controller_runs_in_blocks(controller):
    """Each registered controller, with its block form or lane by lane (the LQ controllers' preview of the
    reversal's request included)."""
    for scenario in ("seed-ptheta-10", "reversal"):
        ref = _study(scenario, "ekf", controller, block_size=1, threads=1, runs=9, horizon_s=0.1)
        for block, threads in ((4, 1), (16, 2)):
            got = _study(scenario, "ekf", controller, block, threads, runs=9, horizon_s=0.1)
            assert_rows_equal(got.per_run, ref.per_run)


def test_results_do_not_depend_on_the_block_size_or_threads_over_a_long_horizon():
    """One full seed horizon (2 s, 16,000 steps) with wrong-direction runs: the rows the studies store."""
    a = run_study("seed-ptheta-10", runs=40, seed=11, threads=1, block_size=1)
    assert a.per_run["wrong_direction"].sum() > 0
    for block, threads in ((32, 2), (7, 1)):
        b = run_study("seed-ptheta-10", runs=40, seed=11, threads=threads, block_size=block)
        assert_rows_equal(b.per_run, a.per_run)


# --- divergence: a run that turns non-finite is masked in its block, the others go on -------------------


@kernel
def _nan_when_fast_step(p, ws, xh, Ph, x, ref, t, u):
    pi_step(p, ws, xh, Ph, x, ref, t, u)
    if x[2] > 1.1:
        u[0] = math.nan


@kernel
def _nan_when_fast_block_step(p, CW, W, XH, PH, X, ref, t, U):
    pi_block_step(p, CW, W, XH, PH, X, ref, t, U)
    for b in range(XH.shape[1]):
        if X[2, b] > 1.1:
            U[0, b] = math.nan


NAN_WHEN_FAST = Controller(
    "nan-when-fast", "PI that writes NaN when omega > 1.1 (test only)", pi_init, _nan_when_fast_step, pi_params,
    lambda params: 3, (), pi_block_init, _nan_when_fast_block_step,
)  # fmt: skip


def test_diverging_runs_are_masked_in_their_block():
    kw = {"runs": 20, "horizon_s": 0.05, "seed": 5}  # as tests/loop/test_engine.py: some of these runs diverge
    ref = _study("seed-ptheta-0.01", "ekf", NAN_WHEN_FAST, 1, 1, **kw)
    div = ref.per_run["diverged"] == 1.0
    assert 0 < div.sum() < 20
    assert np.any(ref.per_run["steps"][div] < ref.per_run["steps"].max())
    for block, threads in ((4, 1), (20, 1), (8, 2)):
        assert_rows_equal(_study("seed-ptheta-0.01", "ekf", NAN_WHEN_FAST, block, threads, **kw).per_run, ref.per_run)


def test_block_size_is_validated():
    for bad in (0, -1, 4097, 2.5, "8"):
        with pytest.raises(ValueError, match="block_size"):
            run_study("seed-ptheta-1", runs=2, horizon_s=0.01, block_size=bad)
