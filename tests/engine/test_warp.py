"""Body warping with a carried-over offset (docs/design.md §3)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from pihr.server.engine.warp import Redirection, warp_offset

coord = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
point = st.tuples(coord, coord).map(np.array)
dyadic = st.integers(-256, 256).map(lambda k: k / 64.0)
dyadic_point = st.tuples(dyadic, dyadic).map(np.array)


def _alpha(hand, origin, target):
    d_o = np.linalg.norm(hand - origin)
    d_t = np.linalg.norm(hand - target)
    return 1.0 if d_t == 0 else d_o / (d_o + d_t)


@settings(max_examples=100, deadline=None)
@given(point, point, point, point)
def test_exact_at_both_ends(p0, v0, p1, v1):
    # a zero-length redirection has one end (α = 1 there); and below ~1e-154 m the distance
    # underflows to 0, which is no concern on a table
    assume(np.linalg.norm(p1 - p0) > 1e-9)
    red = Redirection.between(p0, v0, p1, v1)
    assert np.allclose(p0 + red.offset(p0), v0, atol=1e-12, rtol=0)
    assert np.allclose(p1 + red.offset(p1), v1, atol=1e-12, rtol=0)
    # α = 1 on the target: the offset there is exactly the target offset
    assert np.array_equal(red.offset(p1), v1 - p1)


@settings(max_examples=100, deadline=None)
@given(dyadic_point, dyadic_point, dyadic_point, dyadic_point)
def test_exact_at_both_ends_bitwise_on_dyadic_points(p0, v0, p1, v1):
    red = Redirection.between(p0, v0, p1, v1)
    if not np.array_equal(p0, p1):
        assert np.array_equal(p0 + red.offset(p0), v0)
    assert np.array_equal(p1 + red.offset(p1), v1)


@settings(max_examples=100, deadline=None)
@given(point, point, point, point, point)
def test_offset_is_the_clamped_blend(p0, v0, p1, v1, hand):
    red = Redirection.between(p0, v0, p1, v1)
    a = _alpha(hand, p0, p1)
    assert 0.0 <= a <= 1.0
    expected = (1 - a) * (v0 - p0) + a * (v1 - p1)
    assert np.allclose(red.offset(hand), expected, atol=1e-9, rtol=0)


@settings(max_examples=60, deadline=None)
@given(point, point, point, point, st.floats(0.0, 1.0))
def test_linear_along_the_straight_path(p0, v0, p1, v1, t):
    """On the segment O→P1, dO + dT = |P1 − O|, so α = t and the offset blends linearly."""
    if np.linalg.norm(p1 - p0) < 1e-6:
        return
    red = Redirection.between(p0, v0, p1, v1)
    hand = p0 + t * (p1 - p0)
    expected = (1 - t) * (v0 - p0) + t * (v1 - p1)
    assert np.allclose(red.offset(hand), expected, atol=1e-8, rtol=0)


def test_alpha_clamped_far_away_and_beyond_the_target():
    o, p1 = np.array([0.0, 0.0]), np.array([1.0, 0.0])
    o0, o1 = np.array([0.0, 0.5]), np.array([0.3, -0.2])
    for hand in ([100.0, 0.0], [-100.0, 50.0], [1.0, 1e-9], [2.0, 0.0], [0.5, 1e6]):
        off = warp_offset(np.array(hand), o, o0, p1, o1)
        # a convex combination of O0 and O1, never an extrapolation
        a = np.dot(off - o0, o1 - o0) / np.dot(o1 - o0, o1 - o0)
        assert -1e-12 <= a <= 1 + 1e-12
        assert np.allclose(off, (1 - a) * o0 + a * o1, atol=1e-12)


def test_vectorised_and_three_dimensional():
    rng = np.random.default_rng(5)
    o, p1 = rng.normal(size=3), rng.normal(size=3)
    o0, o1 = rng.normal(size=3), rng.normal(size=3)
    hands = rng.normal(size=(4, 6, 3))
    offs = warp_offset(hands, o, o0, p1, o1)
    assert offs.shape == (4, 6, 3)
    for idx in np.ndindex(4, 6):
        assert np.allclose(offs[idx], warp_offset(hands[idx], o, o0, p1, o1), atol=1e-15)
    assert np.allclose(warp_offset(o, o, o0, p1, o1), o0) and np.array_equal(warp_offset(p1, o, o0, p1, o1), o1)


def test_zero_length_redirection():
    """Origin on the target: α = 1 everywhere that matters, never NaN."""
    o = np.array([0.4, 0.4])
    off = warp_offset(o, o, np.array([0.1, 0.0]), o, np.array([0.0, 0.2]))
    assert np.array_equal(off, [0.0, 0.2])
    off = warp_offset(np.array([1.0, 1.0]), o, np.array([0.1, 0.0]), o, np.array([0.0, 0.2]))
    assert np.all(np.isfinite(off))


@settings(max_examples=80, deadline=None)
@given(point, point, point, point, point, st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_continuous(p0, v0, p1, v1, hand, dx, dy):
    """|Δoffset| ≤ |O1 − O0|·|Δα| and |Δα| ≤ 2|δ|/(dO + dT) ≤ 2|δ|/|P1 − O|: Lipschitz away
    from a zero-length redirection."""
    span = np.linalg.norm(p1 - p0)
    if span < 1e-3:
        return
    red = Redirection.between(p0, v0, p1, v1)
    delta = np.array([dx, dy]) * 1e-4
    jump = np.linalg.norm(red.offset(hand + delta) - red.offset(hand))
    o_diff = np.linalg.norm((v1 - p1) - (v0 - p0))
    assert jump <= o_diff * 2 * np.linalg.norm(delta) / span + 1e-9
    # and in particular no jump when the hand reaches the target
    near = p1 + delta * 1e-3
    assert np.linalg.norm(red.offset(near) - (v1 - p1)) <= o_diff * 2 * np.linalg.norm(delta * 1e-3) / span + 1e-9


def test_redirection_fields():
    red = Redirection.between([0, 0], [1, 1], [2, 0], [2, 3])
    assert np.array_equal(red.origin_offset, [1, 1])
    assert np.array_equal(red.target_offset, [0, 3])
    with pytest.raises(Exception):
        red.origin = np.zeros(2)  # frozen


def test_the_per_pose_float_path_is_the_vectorised_warp():
    """``offset_at`` (plain floats, run for every pose) against ``offset`` (numpy), including the
    origin, the target and a redirection that starts on its target."""
    from pihr.server.engine import Redirection

    rng = np.random.default_rng(7)
    for _ in range(200):
        r0, v0, r1, v1 = rng.uniform(0, 2, (4, 2))
        red = Redirection.between(r0, v0, r1, v1)
        hands = np.vstack([rng.uniform(-0.5, 2.5, (20, 2)), r0, r1])
        for h in hands:
            assert np.allclose(red.offset_at(*h), red.offset(h), rtol=0, atol=1e-12)
        assert red.offset_at(*r1) == tuple(v1 - r1)  # exact on the target
    same = Redirection.between((1.0, 1.0), (1.2, 1.0), (1.0, 1.0), (1.1, 1.0))
    assert np.allclose(same.offset_at(1.0, 1.0), (0.1, 0.0))
