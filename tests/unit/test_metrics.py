"""Aggregates over Monte Carlo runs: Wilson intervals, mean and standard error, and the study summary."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from pmsm.loop.columns import summarize
from pmsm.loop.metrics import Rate, mean_sem, wilson_interval


@pytest.mark.parametrize(
    ("k", "n"), [(0, 1), (1, 1), (0, 10), (3, 10), (10, 10), (1, 1000), (500, 1000), (999, 1000), (7, 13)]
)
@pytest.mark.parametrize("confidence", [0.95, 0.99, 0.8])
def test_wilson_interval_matches_scipy(k, n, confidence):
    ref = stats.binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    lo, hi = wilson_interval(k, n, confidence)
    assert lo == pytest.approx(ref.low, abs=1e-12)
    assert hi == pytest.approx(ref.high, abs=1e-12)
    if 0 < k < n:
        assert 0.0 < lo < k / n < hi < 1.0


@pytest.mark.parametrize(("k", "n"), [(0, 3), (0, 6), (10, 10), (13, 13)])
def test_wilson_interval_contains_the_observed_rate_at_the_edges(k, n):
    lo, hi = wilson_interval(k, n)
    ref = stats.binomtest(k, n).proportion_ci(method="wilson")
    assert (lo, hi) == pytest.approx((ref.low, ref.high), abs=1e-12)
    if k == 0:
        assert lo == 0.0 == ref.low
    else:
        assert hi == 1.0 == ref.high
    assert lo <= k / n <= hi


def test_wilson_interval_by_hand():
    # k = 2, n = 20, z = 1.959964: centre (0.1 + z^2/40) / (1 + z^2/20), half z sqrt(0.09/20 + z^2/1600) / (1 + z^2/20)
    z = 1.959963984540054
    den = 1 + z * z / 20
    centre = (0.1 + z * z / 40) / den
    half = z * math.sqrt(0.1 * 0.9 / 20 + z * z / 1600) / den
    lo, hi = wilson_interval(2, 20)
    assert lo == pytest.approx(centre - half, rel=1e-12)
    assert hi == pytest.approx(centre + half, rel=1e-12)
    assert (round(lo, 4), round(hi, 4)) == (0.0279, 0.3010)


def test_wilson_interval_empty():
    lo, hi = wilson_interval(0, 0)
    assert math.isnan(lo) and math.isnan(hi)


def test_rate():
    r = Rate(3, 12)
    assert r.rate == 0.25
    assert r.ci95 == wilson_interval(3, 12)
    assert math.isnan(Rate(0, 0).rate)


@pytest.mark.parametrize("n", [2, 3, 50, 1001])
def test_mean_sem_matches_numpy_and_scipy(n):
    v = np.random.default_rng(n).standard_normal(n) * 3.0 + 1.0
    m, s = mean_sem(v)
    assert m == pytest.approx(np.mean(v), rel=1e-14)
    assert s == pytest.approx(stats.sem(v), rel=1e-12)
    assert s == pytest.approx(np.std(v, ddof=1) / math.sqrt(n), rel=1e-12)


def test_mean_sem_small_inputs():
    m, s = mean_sem(np.array([4.0]))
    assert m == 4.0 and math.isnan(s)
    m, s = mean_sem(np.array([]))
    assert math.isnan(m) and math.isnan(s)
    assert mean_sem([1.0, 3.0]) == (2.0, 1.0)  # sd sqrt(2), sem sqrt(2)/sqrt(2)


def _per_run() -> dict[str, np.ndarray]:
    """Six hand-made runs: run 4 diverged (NaN loss), run 2 went the wrong way, run 5 has no NEES."""
    speed = np.array([1.0, 2.0, 30.0, 4.0, np.nan, 5.0])
    energy = np.array([100.0, 200.0, 300.0, 400.0, np.nan, 600.0])
    q = 0.01
    return {
        "run": np.arange(6),
        "speed_loss": speed,
        "input_energy": energy,
        "rmse_omega": np.array([0.1, 0.2, 0.3, 0.4, 9.0, 0.5]),
        "rmse_theta": np.array([0.3, 0.3, 0.3, 0.3, 9.0, 0.4]),
        "nees_mean": np.array([3.0, 4.0, 5.0, 4.0, np.nan, np.nan]),
        "nis_mean": np.array([2.0, 2.1, 1.9, 2.0, 50.0, 2.0]),
        "omega_tail_mean": np.array([1.0, 1.0, -1.0, 1.0, 0.0, 1.0]),
        "wrong_direction": np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]),
        "diverged": np.array([0.0, 0.0, 0.0, 0.0, 1.0, 0.0]),
        "steps": np.array([8.0, 8.0, 8.0, 8.0, 3.0, 8.0]),
        "loss": speed + q * energy,
    }


def test_summarize_hand_made_runs():
    s = summarize(_per_run(), q=0.01)
    loss = np.array([2.0, 4.0, 33.0, 8.0, 11.0])  # speed + 0.01 energy over the 5 runs that did not diverge
    assert s["runs"] == 6
    assert s["diverged"] == 1
    assert s["q"] == 0.01
    assert s["loss_mean"] == pytest.approx(11.6, rel=1e-14)
    assert s["loss_sem"] == pytest.approx(stats.sem(loss), rel=1e-12)
    assert s["loss_median"] == 8.0
    assert s["loss_p95"] == pytest.approx(np.percentile(loss, 95), rel=1e-14)
    assert s["loss_p95"] == pytest.approx(11.0 + 0.8 * 22.0, rel=1e-14)  # linear interpolation at 0.95 * 4
    assert s["speed_loss_mean"] == pytest.approx(42.0 / 5, rel=1e-14)
    assert s["speed_loss_sem"] == pytest.approx(stats.sem([1.0, 2.0, 30.0, 4.0, 5.0]), rel=1e-12)
    assert s["input_energy_mean"] == pytest.approx(320.0, rel=1e-14)
    assert s["wrong_direction"] == 1
    assert s["wrong_direction_rate"] == pytest.approx(0.2)
    assert s["wrong_direction_ci95"] == pytest.approx(list(wilson_interval(1, 5)), abs=1e-15)
    assert s["rmse_omega"] == pytest.approx(math.sqrt((0.01 + 0.04 + 0.09 + 0.16 + 0.25) / 5), rel=1e-14)
    assert s["rmse_theta"] == pytest.approx(math.sqrt((4 * 0.09 + 0.16) / 5), rel=1e-14)
    assert s["nees_mean"] == pytest.approx(4.0, rel=1e-14)  # NaN NEES (run 5) skipped, diverged run 4 excluded
    assert s["nis_mean"] == pytest.approx(2.0, rel=1e-14)


def test_summarize_when_every_run_diverged():
    pr = _per_run()
    pr["diverged"] = np.ones(6)
    s = summarize(pr, q=0.01)
    assert s["runs"] == 6 and s["diverged"] == 6
    for k in ("loss_mean", "loss_median", "loss_p95", "speed_loss_mean", "nees_mean", "rmse_omega",
              "wrong_direction_rate"):  # fmt: skip
        assert math.isnan(s[k]), k
    assert s["wrong_direction"] == 0


def test_paired_difference_matches_a_paired_t_test():
    from pmsm.loop.metrics import paired_difference

    rng = np.random.default_rng(3)
    a = rng.normal(1.0, 1.0, 200)
    b = a - 0.2 + rng.normal(0.0, 0.1, 200)
    d = paired_difference(a, b)
    ref = stats.ttest_rel(a, b).confidence_interval(0.95)
    assert d["mean"] == pytest.approx(np.mean(a - b), rel=1e-12)
    assert (d["ci_low"], d["ci_high"]) == pytest.approx((ref.low, ref.high), rel=1e-10)


def test_mcnemar_exact_counts_discordant_pairs():
    from pmsm.loop.metrics import mcnemar_exact

    a = np.array([1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 1], bool)
    b = np.array([0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1], bool)
    r = mcnemar_exact(a, b)
    assert (r["only_a"], r["only_b"]) == (8, 0)
    assert r["p_value"] == pytest.approx(2 * 0.5**8, rel=1e-12)
    assert mcnemar_exact(b, b)["p_value"] == 1.0
