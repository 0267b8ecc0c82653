"""Counter-based random streams: SplitMix64 reference values, normal statistics, independence, reproducibility."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from pmsm.numerics.rng import ESTIMATOR, PLANT, new_stream, normal, normals, stream_key, uniform

MASK = (1 << 64) - 1
GAMMA = 0x9E3779B97F4A7C15


def mix64(z: int) -> int:
    """SplitMix64's output function (Steele, Lea & Flood 2014), in Python integers."""
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
    return z ^ (z >> 31)


def draw(seed: int, run: int, stream: int, n: int) -> np.ndarray:
    out = np.empty(n)
    normals(new_stream(seed, run, stream), out)
    return out


N = 200_000


@pytest.fixture(scope="module")
def big_sample() -> np.ndarray:
    return draw(2024, 0, PLANT, N)


def test_uniform_is_splitmix64_reference_sequence():
    # published SplitMix64 outputs from state 0: e220a8397b1dcdaf, 6e789e6aa1b965f4, 06c45d188009454f
    st = np.zeros(1, dtype=np.uint64)
    for ref in (0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4, 0x06C45D188009454F):
        assert uniform(st) == (ref >> 11) * 2.0**-53
    assert int(st[0]) == (3 * GAMMA) & MASK


def test_stream_key_is_the_documented_hash():
    def key(seed, run, stream):
        k = mix64((seed + GAMMA) & MASK)
        k = mix64(k ^ ((run * 0xBF58476D1CE4E5B9 + GAMMA) & MASK))
        return mix64(k ^ ((stream * 0x94D049BB133111EB + GAMMA) & MASK))

    for seed, run, stream in [(0, 0, 0), (1, 2, 1), (2**63 - 1, 10**6, 0), (12345, 999, 1)]:
        assert int(stream_key(seed, run, stream)) == key(seed, run, stream)
        assert int(new_stream(seed, run, stream)[0]) == key(seed, run, stream)


def test_normals_are_marsaglia_polar_on_the_uniforms():
    st_ref = new_stream(7, 3, PLANT)
    expected = []
    while len(expected) < 6:
        v1 = 2.0 * uniform(st_ref) - 1.0
        v2 = 2.0 * uniform(st_ref) - 1.0
        s = v1 * v1 + v2 * v2
        if 0.0 < s < 1.0:
            f = math.sqrt(-2.0 * math.log(s) / s)
            expected += [v1 * f, v2 * f]
    np.testing.assert_allclose(draw(7, 3, PLANT, 6), expected, rtol=1e-14)


def test_normals_mean_and_variance_within_clt_bounds(big_sample):
    z = big_sample
    # 4.5 sigma bands: mean ~ N(0, 1/N), sample variance ~ N(1, 2/N), third moment ~ N(0, 15/N)
    assert abs(z.mean()) < 4.5 / math.sqrt(N)
    assert abs(z.var(ddof=1) - 1.0) < 4.5 * math.sqrt(2.0 / N)
    assert abs(np.mean(z**3)) < 4.5 * math.sqrt(15.0 / N)
    assert abs(np.mean(z**4) - 3.0) < 4.5 * math.sqrt(96.0 / N)
    assert np.isfinite(z).all()


def test_normals_pass_kolmogorov_smirnov(big_sample):
    res = stats.kstest(big_sample, stats.norm.cdf)
    assert res.pvalue > 0.01


def test_uniform_pass_kolmogorov_smirnov_and_range():
    st = new_stream(99, 0, ESTIMATOR)
    u = np.array([uniform(st) for _ in range(20_000)])
    assert u.min() >= 0.0 and u.max() < 1.0
    assert stats.kstest(u, stats.uniform.cdf).pvalue > 0.01


def test_same_seed_run_stream_gives_identical_draws():
    a = draw(5, 17, PLANT, 1001)
    b = draw(5, 17, PLANT, 1001)
    np.testing.assert_array_equal(a, b)


def test_draws_in_pieces_equal_one_long_draw():
    # the engine draws 6 normals per step from one stream: even-sized pieces continue the sequence
    st = new_stream(5, 4, PLANT)
    pieces = []
    for _ in range(10):
        z = np.empty(6)
        normals(st, z)
        pieces.append(z)
    np.testing.assert_array_equal(np.concatenate(pieces), draw(5, 4, PLANT, 60))
    # an odd size uses the first value of its last pair
    np.testing.assert_array_equal(draw(5, 4, PLANT, 5), draw(5, 4, PLANT, 6)[:5])
    assert normal(new_stream(5, 4, PLANT)) == draw(5, 4, PLANT, 1)[0]


@pytest.mark.parametrize(
    "other",
    [(5, 18, PLANT), (6, 17, PLANT), (5, 17, ESTIMATOR), (0, 0, PLANT)],
    ids=["next-run", "next-seed", "other-stream", "zero"],
)
def test_different_streams_differ_and_are_uncorrelated(other):
    n = 20_000
    a = draw(5, 17, PLANT, n)
    b = draw(*other, n)
    assert not np.array_equal(a, b)
    assert np.mean(a == b) == 0.0
    # independent draws: the sample correlation is ~ N(0, 1/n); also no lag-1 cross-correlation
    bound = 4.5 / math.sqrt(n)
    assert abs(np.corrcoef(a, b)[0, 1]) < bound
    assert abs(np.corrcoef(a[1:], b[:-1])[0, 1]) < bound


def test_within_stream_no_serial_correlation(big_sample):
    z = big_sample
    for lag in (1, 2, 6):
        assert abs(np.corrcoef(z[lag:], z[:-lag])[0, 1]) < 4.5 / math.sqrt(N)


def test_stream_keys_do_not_collide_on_a_grid():
    keys = {int(stream_key(s, r, k)) for s in range(8) for r in range(64) for k in (PLANT, ESTIMATOR)}
    assert len(keys) == 8 * 64 * 2


def test_many_runs_first_draws_are_standard_normal():
    # first draw of each of 5000 runs (what sets each run's initial state) is N(0, 1) across runs
    first = np.array([draw(3, r, PLANT, 2)[0] for r in range(5000)])
    assert stats.kstest(first, stats.norm.cdf).pvalue > 0.01
    assert abs(first.mean()) < 4.5 / math.sqrt(5000)
