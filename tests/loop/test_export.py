"""``pmsm export``: the generated C library against the compiled kernels, in double and float32, on the host
and on an emulated Cortex-M4F.

- The double build (gcc, ``-ffp-contract=off``) replays a recorded closed-loop run of 16,000 samples (the
  measurements and the request fed to ``pmsm_step``): its commands and beliefs must equal the kernels' within
  1e-9 relative, for every exported pair. (They are equal bit for bit: the C repeats the kernels' operations in
  their order, and both call the same libm.)
- The library closed around the project's plant (ctypes from the engine's own loop, :mod:`pmsm.export.host`):
  the double build must reproduce the study's per-run outcomes and losses exactly; the float32 build must keep the
  wrong-direction and lost-lock counts within the double study's 95% intervals. The suite runs 100 runs of each
  scenario (``PMSM_EXPORT_RUNS`` raises it; tools/export_table.py runs the 1,000 of docs/export.md).
- The Cortex-M4F image under qemu (skipped, saying why, where the ARM tools are missing).
"""

from __future__ import annotations

import os
import shutil
import subprocess

import numpy as np
import pytest

from pmsm.cli import main
from pmsm.export import ARM_TOLERANCE, ESTIMATOR_EXPORTS, export_library
from pmsm.export.arm import APT_PACKAGES, arm_check, missing_tools
from pmsm.export.host import CHECK_FLAGS, build_host_library, compiler, replay
from pmsm.loop.simulation import simulate
from pmsm.truth.scenarios import get_scenario

pytestmark = pytest.mark.skipif(compiler() is None, reason="no host C compiler (gcc or $CC) to build the export")

STEPS = 16_000
RTOL = 1e-9
#: the scenario each estimator is replayed on: the load-aware filters where their load state matters
REPLAY_SCENARIO = {"ekf": "seed-ptheta-10", "reduced-ekf": "seed-ptheta-10", "gsf": "seed-ptheta-10",
                   "ekf-load": "load-step", "gsf-load": "load-step", "ekf-imm": "load-step"}  # fmt: skip


def _close(got: np.ndarray, want: np.ndarray, what: str) -> None:
    """Within RTOL relative, elementwise, with an absolute floor of RTOL times the column's largest magnitude
    (for values that cross zero)."""
    scale = np.max(np.abs(want), axis=0)
    assert np.all(np.isfinite(got)), what
    bad = np.abs(got - want) > RTOL * np.maximum(np.abs(want), scale)
    assert not bad.any(), f"{what}: {bad.sum()} entries differ by more than {RTOL:g} relative"


@pytest.mark.parametrize("estimator", list(ESTIMATOR_EXPORTS))
def test_double_build_replays_the_kernels_run(estimator, tmp_path):
    """16,000 samples of a recorded closed-loop run: commands and beliefs within 1e-9 relative."""
    scenario = REPLAY_SCENARIO[estimator]
    sc = get_scenario(scenario)
    tr = simulate(scenario, estimator=estimator, controller="pi", seed=0, run=3, horizon_s=STEPS * 125e-6)
    d = tr.data
    inputs = np.column_stack([d["y_alpha"], d["y_beta"], d["omega_bar"]])[:STEPS]
    lib = build_host_library(estimator, "pi", tmp_path)
    got = replay(lib, sc.x0, sc.P0, inputs)
    _close(got["u"], np.column_stack([d["u_alpha"], d["u_beta"]])[:STEPS], "command")
    xh = np.column_stack([d[c] for c in ("i_alpha_hat", "i_beta_hat", "omega_hat", "theta_hat")])[:STEPS]
    _close(got["xh"], xh, "belief mean")
    var = np.column_stack([d[c] for c in ("var_i_alpha", "var_i_beta", "var_omega", "var_theta", "cov_omega_theta")])
    Ph = got["Ph"]
    _close(np.column_stack([Ph[:, 0, 0], Ph[:, 1, 1], Ph[:, 2, 2], Ph[:, 3, 3], Ph[:, 2, 3]]), var[:STEPS], "cov")
    assert np.abs(got["u"]).max() > 1.0 and np.ptp(xh[:, 3]) > 3.0  # a real run: voltages, a turning rotor


@pytest.mark.parametrize("estimator", list(ESTIMATOR_EXPORTS))
def test_float32_build_does_single_precision_arithmetic_only(estimator, tmp_path):
    """The float32 build compiles with -Wdouble-promotion -Wconversion as errors: no literal or call promotes
    an expression to double (which a Cortex-M4F would emulate in software, some hundred cycles each)."""
    strict = (*CHECK_FLAGS, "-Wdouble-promotion", "-Wfloat-conversion", "-Wconversion")
    lib = build_host_library(estimator, "pi", tmp_path, real="float", flags=strict)
    assert lib.path.is_file()


_NO_MAKE = pytest.mark.skipif(shutil.which("make") is None, reason="the exported Makefile needs make")


@_NO_MAKE
def test_cli_writes_a_library_that_checks_itself_from_a_shell(tmp_path):
    """``pmsm export`` then ``make check``: the example binary reads the bundled run's CSV on stdin and its
    double build matches the reference written by pmsm (the shell path of the check above)."""
    out = tmp_path / "ekf_pi"
    main(["export", "--estimator", "ekf", "--controller", "pi", "--out", str(out)])
    for name in ("pmsm_drive.h", "pmsm_drive.c", "Makefile", "README.md", "main.c", "input.csv", "reference.csv"):
        assert (out / name).is_file(), name
    source = (out / "pmsm_drive.c").read_text()
    assert "#include <math.h>" in source and "malloc" not in source and "stdio" not in source
    done = subprocess.run(["make", "-s", "check"], cwd=out, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "2000 rows, tolerance 1e-09 relative: ok" in done.stdout
    rows = (out / "host_double.csv").read_text().splitlines()
    assert rows[0] == "u_alpha,u_beta,omega_hat,theta_hat" and len(rows) == 2001
    bad = subprocess.run(["./example-double"], cwd=out, input="x,y\n1,2\n", capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("error:")


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--estimator", "ukf"], "--estimator ukf: not exported to C; choose from ekf, reduced-ekf"),
        (["--estimator", "ekff"], "did you mean 'ekf'?"),
        (["--controller", "lqg"], "--controller lqg: not exported to C; choose from pi"),
        (["--real", "half"], "--real takes float or double"),
        (["--scenario", "nope"], "unknown scenario 'nope'"),
        (["--config", "{tmp}/bad.json"], "motor.Rs"),
        (["--config", "{tmp}/missing.json"], "cannot read configuration"),
        (["--out", "{tmp}/no/such/folder"], "does not exist"),
        (["--out", "{tmp}/bad.json"], "is a file"),
        ([], "--out takes the folder"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, says, tmp_path, capsys):
    (tmp_path / "bad.json").write_text('{"motor": {"Rs": "0.28"}}')
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    if "--out" not in args:
        args += ["--out", str(tmp_path / "lib")] if args else []
    before = sorted(tmp_path.rglob("*"))
    with pytest.raises(SystemExit) as e:
        main(["export", *args])
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.count("\n") == 1 and err.startswith("error:") and says in err, err
    assert sorted(tmp_path.rglob("*")) == before  # nothing written


CLOSED_LOOP_RUNS = int(os.environ.get("PMSM_EXPORT_RUNS", "100"))


@pytest.mark.parametrize(
    ("estimator", "scenario"), [("gsf", "seed-ptheta-10"), ("ekf-imm", "load-step"), ("ekf-imm", "seed-ptheta-10")]
)
def test_closed_loop_double_reproduces_the_study_and_float32_keeps_its_intervals(estimator, scenario):
    """The Gaussian sum (the heaviest filter, nine covariances) on seed-ptheta-10, and the IMM (two 5-state
    EKFs mixed every step, the mode probabilities from log-likelihoods) on both scenarios, closed around the
    plant: the double build's runs are the study's runs (every outcome and loss equal); float32 keeps the
    wrong-direction and lost-lock counts within the double study's 95% intervals and no belief covariance loses
    definiteness. The suite runs 100 runs (PMSM_EXPORT_RUNS); docs/export.md has 1,000 runs of every pair on
    two scenarios."""
    from pmsm.export.host import closed_loop
    from pmsm.loop.metrics import wilson_interval
    from pmsm.loop.simulation import run_study

    n = CLOSED_LOOP_RUNS
    ref = run_study(scenario, estimator=estimator, controller="pi", runs=n, seed=0, threads=2).per_run
    double = closed_loop(build_host_library(estimator, "pi", real="double"), scenario, n)
    got = double["result"].per_run
    for k in ("wrong_direction", "lost_lock", "diverged", "steps"):
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)
    np.testing.assert_array_equal(got["loss"], ref["loss"], err_msg="loss")  # bit for bit
    single = closed_loop(build_host_library(estimator, "pi", real="float"), scenario, n)
    f = single["result"].per_run
    for k in ("wrong_direction", "lost_lock"):
        lo, hi = wilson_interval(int(ref[k].sum()), n)
        assert lo <= f[k].mean() <= hi, f"{k}: float32 {int(f[k].sum())} of {n}, double's interval [{lo}, {hi}]"
    assert f["diverged"].sum() == 0 and single["indefinite_runs"] == 0 and double["indefinite_runs"] == 0
    # the loss moves by rounding only: the float32 runs stay the double runs, to 1e-3 of the mean loss
    assert abs(f["loss"].mean() - ref["loss"].mean()) < 1e-3 * ref["loss"].mean()


def test_closed_loop_limits_the_command_once_more_as_the_engine_does():
    """Run 397 of gsf-load on seed-ptheta-10 reaches the voltage limit where a third projection onto it rounds
    the command differently in the last bit: closed around the plant, the double build's loss is the study's
    bit for bit (it was 7.8e-13 relative off while the bridge handed the engine pmsm_command's twice-limited
    command, which the engine then limited again)."""
    from pmsm.export.host import closed_loop
    from pmsm.loop.simulation import run_study

    scenario, run = "seed-ptheta-10", 397
    ref = run_study(scenario, estimator="gsf-load", controller="pi", runs=1, first_run=run, threads=1).per_run
    got = closed_loop(build_host_library("gsf-load", "pi"), scenario, 1, first_run=run)["result"].per_run
    assert got["loss"][0] == ref["loss"][0], (got["loss"][0], ref["loss"][0])


@pytest.mark.skipif(bool(missing_tools()), reason=f"the ARM check needs {', '.join(missing_tools())}: install the "
                    f"Debian packages {', '.join(APT_PACKAGES)}")  # fmt: skip
@pytest.mark.parametrize("estimator", ["ekf", "gsf", "ekf-imm"])
def test_cortex_m4f_image_under_qemu_equals_the_host_float32_build(estimator, tmp_path):
    """``make arm`` and ``make qemu`` in an exported folder: the float32 image on mps2-an386 reproduces the host
    float32 build within ARM_TOLERANCE relative on the bundled run (2,000 samples of seed-ptheta-10; load-step
    for ekf-imm), and the emulator counts the instructions of each step (the Gaussian sum's first steps run
    all nine components; the IMM runs its two 5-state EKFs every step)."""
    export_library(estimator, "pi", tmp_path)
    r = arm_check(tmp_path)
    assert r["ok"], r["report"]
    assert max(r["max_relative"].values()) <= ARM_TOLERANCE and r["steps"] == 2000
    assert 500 < r["instructions_per_step"] <= r["max_instructions_per_step"] < 100_000
    if estimator == "gsf":
        assert r["max_instructions_per_step"] > 5 * 1500  # nine EKFs at the start, not one
    if estimator == "ekf-imm":
        assert r["instructions_per_step"] > 2 * 2000  # two load-aware EKFs every step, and their mixing
    assert r["library"]["text"] > 1000 and r["flash_bytes"] > r["library"]["text"] and r["state_bytes"] > 100


def _load_script(path: str):
    import importlib.util
    from pathlib import Path

    file = Path(__file__).resolve().parents[2] / path
    spec = importlib.util.spec_from_file_location(file.stem, file)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _block(text: str, name: str) -> str:
    import re

    m = re.search(rf"<!-- {name}:begin -->\n(.*?)\n<!-- {name}:end -->", text, re.S)
    assert m, f"docs/export.md has no {name} block"
    return m.group(1)


def test_docs_tables_are_rendered_from_the_stored_measurements():
    """docs/export.md's tables are the measurement scripts' JSON rendered, never typed: every exported pair
    has its emulator figures and its 1,000-run closed loops, and the stored study says what the text says (the
    double builds reproduce every run; float32 stays in the intervals without an indefinite covariance)."""
    import json
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    doc = (root / "docs" / "export.md").read_text()
    tool = _load_script("tools/export_table.py")
    data = json.loads((root / "docs" / "results" / "export.json").read_text())
    arm, loop = tool.render(data)
    assert _block(doc, "export-arm") == arm and _block(doc, "export-loop") == loop
    assert set(data["pairs"]) == set(ESTIMATOR_EXPORTS) and data["runs"] >= 1000
    for est, d in data["pairs"].items():
        assert d["arm"]["ok"] and d["arm"]["instructions_per_step"] > 0, est
        for sc, cell in d["loop"].items():
            # bit for bit (gsf-load from seed-ptheta-10 differed by 7.8e-13 while the bridge returned a command
            # that the engine then limited a third time; templates/bridge.c)
            assert cell["double"]["same_outcomes"] and cell["double"]["max_loss_rel_diff"] == 0.0, (est, sc)
            f, ref = cell["float"], cell["kernels"]
            for k in ("wrong_direction", "lost_lock"):
                lo, hi = ref[k + "_ci95"]
                assert lo <= f[k] / f["runs"] <= hi, (est, sc, k)
            assert f["indefinite_runs"] == 0 and f["same_outcomes"] and f["max_loss_rel_diff"] < 3e-3, (est, sc)

    # the reading of the ARM table: the Gaussian sums' first steps nearly fill (gsf) or overrun (gsf-load) 125 us,
    # the IMM takes about a third of it
    def share(a: dict) -> float:
        return a["max_instructions_per_step"] / tool.CLOCK_HZ * 1e6 / tool.SAMPLE_US

    assert all(share(data["pairs"][e]["arm"]) < 0.12 for e in ("ekf", "reduced-ekf", "ekf-load"))
    assert 0.8 < share(data["pairs"]["gsf"]["arm"]) < 1.0 < share(data["pairs"]["gsf-load"]["arm_worst"])
    assert 0.2 < share(data["pairs"]["ekf-imm"]["arm"]) < 0.5  # two 5-state EKFs and their mixing, every step
    speed = _load_script("benchmarks/export_speed.py")
    stored = json.loads((root / "docs" / "results" / "export_speed.json").read_text())
    assert _block(doc, "export-speed") == speed.render(stored)


@_NO_MAKE
@pytest.mark.parametrize("kind", ["circle", "box"])
def test_the_drive_configuration_is_compiled_in(kind, tmp_path):
    """``--config`` with a 2.5 V limit that the bundled run reaches: the exported constants are that drive's,
    and the double build (``make check``) still matches the kernels where the limit clips the command."""
    cfg = tmp_path / "drive.json"
    cfg.write_text(f'{{"limit": {{"kind": "{kind}", "u_max": 2.5}}, "motor": {{"Rs": 0.3}}}}')
    out = tmp_path / "lib"
    main(["export", "--estimator", "ekf", "--config", str(cfg), "--out", str(out)])
    source = (out / "pmsm_drive.c").read_text()
    assert "#define U_MAX K(2.5)" in source and f"#define LIMIT_BOX {int(kind == 'box')}" in source
    ref = np.loadtxt(out / "reference.csv", delimiter=",", skiprows=1)
    size = np.abs(ref[:, :2]).max(axis=1) if kind == "box" else np.hypot(ref[:, 0], ref[:, 1])
    assert np.sum(np.abs(size - 2.5) < 1e-12) > 0  # the limit clips some commands
    done = subprocess.run(["make", "-s", "check"], cwd=out, capture_output=True, text=True)
    assert done.returncode == 0 and "tolerance 1e-09 relative: ok" in done.stdout, done.stdout + done.stderr


def test_ci_has_the_export_toolchains():
    """CI (.ci/run sets PMSM_REQUIRE_ARM) installs gcc, make, the ARM toolchain and qemu: there the checks above
    must run, not skip."""
    if not os.environ.get("PMSM_REQUIRE_ARM"):
        pytest.skip("PMSM_REQUIRE_ARM is not set (only CI requires the ARM tools)")
    assert not missing_tools() and shutil.which("make") and compiler() is not None, missing_tools()
