"""The truth's stages (pmsm.plugins.contracts.Stage): every registered stage's block form against its single form, and a
test-only stage, registered here, run by the engine in both paths without any change to the engine or loops."""

from __future__ import annotations

import re
from typing import NamedTuple

import numpy as np
import pytest
from pydantic import BaseModel, ConfigDict, Field

from pmsm.loop.simulation import prepare_loop, run_study, simulate
from pmsm.loop.step import METRICS, block_chain, chain
from pmsm.model.params import DriveConfig
from pmsm.numerics.jit import kernel
from pmsm.plugins.contracts import STAGE_KINDS, Stage
from pmsm.plugins.registry import STAGES
from pmsm.truth.scenarios import Scenario, get_scenario


@kernel
def _single(f, p, s, A, B_, out):
    """The single form run after run (each run with its own state column ``s[:, b]``, lane ``b``)."""
    for b in range(A.shape[1]):
        out[0, b], out[1, b] = f(p, s, b, A[0, b], A[1, b], B_[0, b], B_[1, b])


def _every_non_ideality():
    """The inverter scenario with the computation delay and the ADC's quantization too: a truth with every stage."""
    sc = get_scenario("inverter")
    truth = sc.truth.model_copy(
        update={"delay_samples": 1, "sensor": sc.truth.sensor.model_copy(update={"quantization": 0.01})}
    )
    return sc.model_copy(update={"truth": truth})


def _params(stage: Stage):
    p = stage.make_params(_every_non_ideality(), DriveConfig())
    assert p is not None, f"the test's truth lacks the stage {stage.name!r}"
    return p


@pytest.mark.parametrize("name", list(STAGES))
def test_every_stage_s_block_form_is_its_single_form(name):
    stage = STAGES[name]
    assert stage.kind in STAGE_KINDS and stage.name == name
    rng = np.random.default_rng(0)
    B, n_s = 17, max(stage.state_size, 1)
    A = rng.normal(0, 3, size=(2, B))
    B_ = rng.normal(0, 3, size=(2, B))
    B_[:, :3] = 0.0  # currents at zero (the dead time's sign)
    S = rng.normal(size=(n_s, B))
    params = (_params(stage),)
    got, S_got = A.copy(), S.copy()
    block_chain((stage,))(params, S_got, got, B_)
    want, S_want = np.empty_like(A), S.copy()
    _single(chain((stage,)), params, S_want, A, B_, want)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(S_got, S_want)


# --- a test-only non-ideality: a voltage gain error of the inverter, one module's worth plus one registry line --


class GainErrorParams(NamedTuple):
    gain: float


class GainErrorOptions(BaseModel):
    """Its table in a scenario file, ``[truth.stages.test-gain-error]``."""

    model_config = ConfigDict(extra="forbid", strict=True)
    gain: float = Field(gt=0.0, le=2.0)


@kernel
def gain_error(p, s, u_alpha, u_beta, i_alpha, i_beta):
    return p.gain * u_alpha, p.gain * u_beta


def _gain_error_params(scenario, config):
    opts = scenario.truth.stage_options("test-gain-error")
    return None if opts is None else GainErrorParams(opts["gain"])


GAIN_ERROR = Stage("test-gain-error", "the inverter's voltage gain error (test only)", "actuator", gain_error,
                   _gain_error_params, options=GainErrorOptions)  # fmt: skip


@pytest.fixture
def gain_error_stage():
    STAGES.register(GAIN_ERROR.name, GAIN_ERROR.description, lambda: GAIN_ERROR)
    try:
        yield GAIN_ERROR
    finally:
        STAGES.unregister(GAIN_ERROR.name)


def _with_gain_error(sc, gain: float = 0.97):
    """``sc`` with the test stage's table, through the scenario loader (as a scenario file gives it)."""
    data = sc.model_dump()
    data["truth"]["stages"] = {"test-gain-error": {"gain": gain}}
    return Scenario.model_validate(data)


def test_a_new_stage_runs_in_both_paths_without_editing_the_engine(gain_error_stage):
    """With every registered stage too (delay, dead time, gain and offset, noise, quantization); its parameters
    come from the scenario's ``[truth.stages.test-gain-error]`` table, with no field added to the format."""
    sc = _with_gain_error(_every_non_ideality())
    assert not sc.truth.ideal
    without = prepare_loop(_every_non_ideality(), "ekf", "pi", None, None, None)
    assert "test-gain-error" not in [s.name for s in without.spec.actuator]  # no table: the stage is left out
    kw = {"estimator": "ekf", "controller": "pi", "runs": 9, "horizon_s": 0.1, "seed": 3, "threads": 1}
    loop = prepare_loop(sc, "ekf", "pi", None, None, None)
    assert [s.name for s in loop.spec.actuator] == ["computation-delay", "dead-time", "test-gain-error"]
    assert [s.name for s in loop.spec.sensor] == ["sensor-gain-offset", "sensor-noise", "sensor-quantization"]
    per_run = run_study(sc, block_size=1, **kw).per_run
    blocks = run_study(sc, block_size=4, **kw).per_run
    for m in METRICS:
        np.testing.assert_array_equal(blocks[m], per_run[m], err_msg=m)
    tr = simulate(sc, seed=3, run=2, horizon_s=0.1)
    np.testing.assert_array_equal(tr.metrics["speed_loss"], per_run["speed_loss"][2])
    STAGES.unregister(GAIN_ERROR.name)  # the same study without it differs
    try:
        assert not np.array_equal(run_study(sc, block_size=1, **kw).per_run["speed_loss"], per_run["speed_loss"])
    finally:
        STAGES.register(GAIN_ERROR.name, GAIN_ERROR.description, lambda: GAIN_ERROR)


def test_a_stage_s_table_is_checked_by_its_options_model(gain_error_stage):
    from pmsm.truth.scenarios import parse_scenario

    base = 'name = "x"\n[prior]\nx0 = [0.0, 0.0, 1.0, 0.0]\nP0 = [0.01, 0.01, 0.01, 0.01]\n'
    sc = parse_scenario(base + "[truth.stages.test-gain-error]\ngain = 0.9\n")
    assert sc.truth.stage_options("test-gain-error") == {"gain": 0.9}
    for table, says in (
        ("[truth.stages.test-gain-eror]\ngain = 0.9\n", "test-gain-error"),  # a typo: the close name offered
        ("[truth.stages.test-gain-error]\ngain = 3.0\n", "truth.stages: test-gain-error.gain: "),
        ("[truth.stages.test-gain-error]\ngain = 0.9\ngian = 0.9\n", "truth.stages: test-gain-error.gian: "),
        ("[truth.stages.dead-time]\nU = 1.0\n", "its parameters have keys"),  # the seed's stages have keys
    ):
        with pytest.raises(ValueError, match=re.escape(says)) as e:
            parse_scenario(base + table)
        assert "\n" not in str(e.value), str(e.value)
