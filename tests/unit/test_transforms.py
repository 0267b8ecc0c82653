"""Clarke and Park transforms and angle wrapping."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pmsm.model.transforms import clarke, inv_clarke, inv_park, park, wrap_angle

values = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)
angles = st.floats(min_value=-100.0, max_value=100.0, allow_nan=False)


@given(values, values, angles)
def test_park_inverse_park_round_trip(a, b, th):
    d, q = park(a, b, th)
    a2, b2 = inv_park(d, q, th)
    scale = max(1.0, abs(a), abs(b))
    assert a2 == pytest.approx(a, abs=1e-12 * scale)
    assert b2 == pytest.approx(b, abs=1e-12 * scale)
    # a rotation keeps the length
    assert math.hypot(d, q) == pytest.approx(math.hypot(a, b), abs=1e-12 * scale)


def test_park_matches_the_section_1_1_matrix():
    th = 0.4
    M = np.array([[math.cos(th), math.sin(th)], [-math.sin(th), math.cos(th)]])
    v = np.array([2.0, -3.0])
    np.testing.assert_allclose(park(v[0], v[1], th), M @ v, rtol=1e-15)
    np.testing.assert_allclose(inv_park(v[0], v[1], th), M.T @ v, rtol=1e-15)
    # quarter turn: d = beta, q = -alpha
    np.testing.assert_allclose(park(1.0, 2.0, math.pi / 2), (2.0, -1.0), atol=1e-15)
    assert park(1.0, 2.0, 0.0) == (1.0, 2.0)


# several turns either way; the ulp-level edge cases far out are tested below
@given(st.floats(min_value=-20.0, max_value=20.0, allow_nan=False))
def test_wrap_angle_range_and_multiple_of_two_pi(theta):
    w = wrap_angle(theta)
    assert -math.pi < w <= math.pi
    k = (theta - w) / (2 * math.pi)
    assert abs(k - round(k)) < 1e-12


@pytest.mark.parametrize(
    ("theta", "expected"),
    [
        (0.0, 0.0),
        (math.pi, math.pi),
        (-math.pi, math.pi),  # the open end maps to the closed one
        (3 * math.pi, math.pi),
        (-3 * math.pi, math.pi),
        (2 * math.pi, 0.0),
        (math.pi + 0.1, -math.pi + 0.1),
        (-math.pi - 0.1, math.pi - 0.1),
        (7.0, 7.0 - 2 * math.pi),
        (-7.0, -7.0 + 2 * math.pi),
        (1.0, 1.0),
    ],
)
def test_wrap_angle_values(theta, expected):
    assert wrap_angle(theta) == pytest.approx(expected, abs=1e-12)


def test_wrap_angle_keeps_inputs_already_in_range_exactly():
    for th in np.linspace(-math.pi, math.pi, 101)[1:]:
        assert wrap_angle(float(th)) == th


@pytest.mark.parametrize("theta", [17 * math.pi, -11 * math.pi, 1e20, -1e20, 1e300])
def test_wrap_angle_range_at_odd_multiples_of_pi_and_huge_angles(theta):
    w = wrap_angle(theta)
    assert -math.pi < w <= math.pi


@given(st.floats(min_value=0.0, max_value=1e3), st.floats(min_value=-10.0, max_value=10.0))
def test_clarke_of_balanced_set(amp, phi):
    abc = amp * np.cos(phi - 2 * math.pi * np.arange(3) / 3)
    ab = clarke(abc)
    # amplitude-invariant: a balanced set of amplitude A is the vector A [cos phi, sin phi]
    np.testing.assert_allclose(ab, [amp * math.cos(phi), amp * math.sin(phi)], atol=1e-12 * max(1.0, amp))
    np.testing.assert_allclose(inv_clarke(ab), abc, atol=1e-12 * max(1.0, amp))


def test_clarke_round_trips_arrays():
    rng = np.random.default_rng(5)
    ab = rng.standard_normal((50, 2))
    abc = inv_clarke(ab)
    assert abc.shape == (50, 3)
    np.testing.assert_allclose(abc.sum(axis=-1), 0.0, atol=1e-14)  # balanced
    np.testing.assert_allclose(clarke(abc), ab, rtol=1e-14, atol=1e-14)


def test_clarke_drops_the_zero_sequence():
    np.testing.assert_allclose(clarke(np.array([2.0, 2.0, 2.0])), [0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(clarke(np.array([3.0, 1.0, 1.0])), clarke(np.array([2.0, 0.0, 0.0])), atol=1e-15)


@given(st.floats(min_value=-math.pi - 0.5, max_value=math.pi + 0.5, allow_nan=False))
def test_wrap_angle_one_turn_is_exact(theta):
    # the engine wraps after every step, so its angles are within half a turn of the range: exact there
    w = wrap_angle(theta)
    assert -math.pi < w <= math.pi
    assert w in (theta, theta - 2 * math.pi, theta + 2 * math.pi)
