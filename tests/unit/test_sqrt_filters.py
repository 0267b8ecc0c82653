"""The square-root demonstration (examples/sqrt_filters.py): its numpy recursions are the plug-ins, and the
stored claims in docs/results/sqrt_filters.json and docs/estimators.md follow from today's code."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import numpy as np
import pytest

from pmsm.loop.simulation import estimate_offline
from pmsm.model.params import DriveConfig
from pmsm.truth.scenarios import get_scenario, scenario_names

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = scenario_names("seed")
STORED = json.loads((ROOT / "docs/results/sqrt_filters.json").read_text())
SHORT = 1200  # samples (0.15 s): past every step where the plain forms go wrong in float32, and float64's non-PD


def _load():
    spec = importlib.util.spec_from_file_location("sqrt_filters", ROOT / "examples/sqrt_filters.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


demo = _load()


@pytest.fixture(scope="module")
def recordings():
    return {name: demo.record(name, SHORT * 125e-6) for name in SCENARIOS}


def case(scenario, precision, form):
    return next(c for c in STORED["cases"] if (c["scenario"], c["precision"], c["form"]) == (scenario, precision, form))


@pytest.mark.parametrize(("form", "plugin"), [("joseph", "ekf"), ("srekf", "srekf")])
def test_float64_recursions_are_the_plugins(recordings, form, plugin):
    y, u = recordings["seed-ptheta-10"]
    res = demo.run_filter(form, y, u, get_scenario("seed-ptheta-10"), DriveConfig(), np.float64)
    xh, Ph, _ = estimate_offline(y, u, estimator=plugin, scenario="seed-ptheta-10")
    np.testing.assert_allclose(res["x"][:, :3], xh[:, :3], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (res["x"][:, 3] - xh[:, 3]))), 0.0, atol=1e-9)
    np.testing.assert_allclose(res["P"], Ph, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_stored_claims_are_reproduced(recordings, scenario):
    """Recompute the first 0.15 s of every stored case: where the unsymmetrised plain update goes indefinite
    and overflows (float32), where it goes indefinite (float64), and that the other two stay definite."""
    y, u = recordings[scenario]
    sc = get_scenario(scenario)
    config = DriveConfig()
    _, P_ref, _ = estimate_offline(y, u, estimator="ekf", scenario=scenario, config=config)
    got = {}
    for prec, dtype in (("float32", np.float32), ("float64", np.float64)):
        for form in demo.FORMS:
            if prec == "float64" and form != "unsym":
                continue
            meas = demo.measures(demo.run_filter(form, y, u, sc, config, dtype)["P"], P_ref)
            got[prec, form] = demo.summarise(meas)
            stored = case(scenario, prec, form)
            s = STORED["series"][f"{scenario}/{prec}/{form}"]
            k = np.array([i for i in s["step"] if 0 < i < SHORT])
            if form == "unsym":
                # the step is set by rounding (a BLAS with another summation order may move it a little)
                assert got[prec, form]["first_nonpd_step"] == pytest.approx(stored["first_nonpd_step"], rel=0.1)
                if prec == "float32":
                    assert got[prec, form]["first_nonfinite_step"] == pytest.approx(
                        stored["first_nonfinite_step"], rel=0.1
                    )
            else:
                assert got[prec, form]["first_nonpd_step"] is None and stored["first_nonpd_step"] is None
                assert stored["min_eigenvalue"] > 0.0
                stored_err = np.array([s["relerr"][s["step"].index(i)] for i in k])
                ratio = meas["relerr"][k] / stored_err
                assert 0.5 < np.median(ratio) < 2.0  # float32 rounding error, same order as stored
    # the square root's covariance is the more accurate one in float32, by several times (stored: over 2 s)
    j, r = case(scenario, "float32", "joseph"), case(scenario, "float32", "srekf")
    assert j["p_relerr_max"] > 3 * r["p_relerr_max"] and j["p_relerr_final"] > 3 * r["p_relerr_final"]
    assert got["float32", "srekf"]["asymmetry_max"] == 0.0 < got["float32", "joseph"]["asymmetry_max"]


def test_long_horizon_conditioning_is_reproduced():
    for got, stored in zip(demo.conditioning(DriveConfig()), STORED["conditioning"], strict=True):
        assert got["scenario"] == stored["scenario"]
        assert got["cond_max"] == pytest.approx(stored["cond_max"], rel=1e-6)
        assert got["min_eigenvalue"] == pytest.approx(stored["min_eigenvalue"], rel=1e-6)
        assert got["cond_max"] < 1e4  # far from float32's 1 / eps = 8.4e6: no loss of definiteness to expect


def test_docs_table_is_rendered_from_the_stored_results():
    text = (ROOT / "docs/estimators.md").read_text()
    m = re.search(r"<!-- sqrt-filters:begin -->\n(.*?)\n<!-- sqrt-filters:end -->", text, re.S)
    assert m
    assert m.group(1) == demo.table(STORED["cases"], STORED["conditioning"], STORED["recorded"]["horizon_s"])
    for name in ("sqrt_float32.png", "sqrt_symmetry.png"):
        assert (ROOT / "docs/figures" / name).stat().st_size > 10_000


def test_the_script_runs_end_to_end(tmp_path, monkeypatch):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs/estimators.md").write_text("<!-- sqrt-filters:begin -->\n<!-- sqrt-filters:end -->\n")
    monkeypatch.setattr("sys.argv", ["sqrt_filters.py", "--horizon", "0.03", "--no-long", "--root", str(tmp_path)])
    demo.main()
    data = json.loads((tmp_path / "docs/results/sqrt_filters.json").read_text())
    assert len(data["cases"]) == 3 * 4
    assert (tmp_path / "docs/figures/sqrt_float32.png").stat().st_size > 10_000
    assert "| seed-ptheta-10 | float32 | square-root EKF | never |" in (tmp_path / "docs/estimators.md").read_text()


def test_docs_reading_quotes_the_stored_figures():
    """The prose under the table is written by hand; every figure it quotes must follow from the data."""
    text = (ROOT / "docs/estimators.md").read_text()
    text = " ".join(text[text.index("Reading:") : text.index("## The unscented")].split())
    easy32, easy64 = case("seed-ptheta-0.01", "float32", "unsym"), case("seed-ptheta-0.01", "float64", "unsym")
    assert f"indefinite at sample {easy32['first_nonpd_step']} in float32 ({easy64['first_nonpd_step']} in" in text
    assert f"overflows at sample {easy32['first_nonfinite_step']} ({easy64['first_nonfinite_step']})" in text
    for name in SCENARIOS:
        for form in ("joseph", "srekf"):
            assert case(name, "float32", form)["first_nonpd_step"] is None
    j = {n: case(n, "float32", "joseph") for n in SCENARIOS}
    r = {n: case(n, "float32", "srekf") for n in SCENARIOS}
    worst = [j[n]["p_relerr_max"] / r[n]["p_relerr_max"] for n in SCENARIOS]
    final = [j[n]["p_relerr_final"] / r[n]["p_relerr_final"] for n in SCENARIOS]
    quoted = f"{min(worst):.0f} to {max(worst):.0f} times smaller, and at 2 s {min(final):.0f} to {max(final):.0f}"
    assert quoted in text
    assert all(2.5e-5 < j[n]["p_relerr_final"] < 3.5e-5 for n in SCENARIOS)  # "about 3e-5"
    assert all(5e-7 < r[n]["p_relerr_final"] < 2e-6 for n in SCENARIOS)  # "near 1e-6"
    cond = {n: np.array(STORED["series"][f"{n}/float64/ekf"]["cond"]) for n in SCENARIOS}
    assert all(20 < cond[n][-1] < 40 for n in SCENARIOS)  # "about 30"
    assert 1e4 < cond["seed-ptheta-10"].max() <= 2e4  # "at most 2e4"
    assert "1/eps = 8.4e6" in text and 1 / np.finfo(np.float32).eps == pytest.approx(8.4e6, rel=0.01)
    long, fast = STORED["conditioning"]
    assert long["horizon_s"] == 60 and fast["horizon_s"] == 10 and fast["cond_max"] < 300  # "under 300"
