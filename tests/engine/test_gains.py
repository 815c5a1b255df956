"""Redirection gains and thresholds (docs/design.md §2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pihr.bench.reference_alg3 as ref
from pihr.server.engine.gains import (EPS, ONE_SIDED, PRESETS, TRANSLATION_RULES, TWO_SIDED, Thresholds, gains,
                                      gains_of_moves, needs_reset, normalised_gain, passes)


# ---- thresholds ---------------------------------------------------------------------------------
def test_presets_are_the_papers():
    assert (PRESETS["T1"].angular_deg, PRESETS["T1"].translation) == (5.0, 1.1)
    assert (PRESETS["T2"].angular_deg, PRESETS["T2"].translation) == (15.0, 1.2)
    assert (PRESETS["T3"].angular_deg, PRESETS["T3"].translation) == (30.0, 1.3)
    for name in ("T1", "T2", "T3"):
        assert Thresholds.preset(name) is PRESETS[name]
        assert Thresholds.preset(name.lower()) is PRESETS[name]
        assert PRESETS[name].name == name


def test_unknown_preset_and_invalid_thresholds_raise():
    with pytest.raises(ValueError):
        Thresholds.preset("T4")
    for angle, trans in [(0.0, 1.2), (-1.0, 1.2), (181.0, 1.2), (math.nan, 1.2), (15.0, 1.0),
                         (15.0, 0.9), (15.0, math.inf), (15.0, math.nan)]:
        with pytest.raises(ValueError):
            Thresholds(angle, trans)


# ---- plain values -------------------------------------------------------------------------------
@pytest.mark.parametrize("p, v, theta, g_one, g_two", [
    ((1, 0), (1, 0), 0.0, 1.0, 1.0),
    ((1, 0), (0, 1), 90.0, 1.0, 1.0),
    ((1, 0), (-2, 0), 180.0, 2.0, 2.0),
    ((2, 0), (0, 1), 90.0, 0.5, 2.0),      # the virtual path half the real one
    ((0.3, 0.4), (0.6, 0.8), 0.0, 2.0, 2.0),
    ((0.6, 0.8), (0.3, 0.4), 0.0, 0.5, 2.0),
])
def test_known_gains(p, v, theta, g_one, g_two):
    for rule, g in ((ONE_SIDED, g_one), (TWO_SIDED, g_two)):
        th, gg = gains_of_moves(np.array(p, float), np.array(v, float), rule)
        assert th == pytest.approx(theta, abs=1e-6)
        assert gg == pytest.approx(g, rel=1e-12)
        th2, gg2 = gains((5, 5), (-1, 2), np.add((5, 5), p), np.add((-1, 2), v), rule)
        assert th2 == pytest.approx(theta, abs=1e-6) and gg2 == pytest.approx(g, rel=1e-12)
    assert gains_of_moves(np.array(p, float), np.array(v, float))[1] == pytest.approx(g_one)  # the default


def test_one_sided_shrinking_is_free_two_sided_is_not():
    """A virtual path 0.7 of the real one, straight ahead: no reset one-sided (g = 0.7, G = 0),
    a reset two-sided at T2 (g = 1/0.7 ≈ 1.43 > 1.2)."""
    one, two = Thresholds.preset("T2"), Thresholds.preset("T2", TWO_SIDED)
    p, v = np.array([1.0, 0.0]), np.array([0.7, 0.0])
    th, g = gains_of_moves(p, v, one.translation_rule)
    assert g == pytest.approx(0.7) and not needs_reset(th, g, one) and normalised_gain(th, g, one) == 0.0
    th, g = gains_of_moves(p, v, two.translation_rule)
    assert g == pytest.approx(1 / 0.7) and needs_reset(th, g, two)
    assert normalised_gain(th, g, two) == pytest.approx(math.log(1 / 0.7) / math.log(1.2))
    # stretching is limited the same under both
    for t in (one, two):
        th, g = gains_of_moves(p, np.array([1.3, 0.0]), t.translation_rule)
        assert g == pytest.approx(1.3) and needs_reset(th, g, t)


def test_translation_rule_is_checked():
    with pytest.raises(ValueError, match="one-sided or two-sided"):
        Thresholds(15.0, 1.2, translation_rule="both")
    with pytest.raises(ValueError, match="translation rule"):
        gains_of_moves(np.ones(2), np.ones(2), "sideways")
    assert Thresholds.preset("T2", TWO_SIDED).translation_rule == TWO_SIDED
    assert PRESETS["T2"].translation_rule == ONE_SIDED
    assert Thresholds.preset("T2", TWO_SIDED) != PRESETS["T2"]  # a distinct key for every cache


def test_gains_broadcast_over_candidates():
    p1 = np.random.default_rng(0).uniform(-1, 1, (7, 5, 2))
    th, g = gains(np.zeros(2), np.array([0.5, 0.0]), p1, np.array([1.0, 1.0]))
    assert th.shape == g.shape == (7, 5)


# ---- degenerate moves ---------------------------------------------------------------------------
def test_degenerate_moves():
    zero = np.zeros(2)
    tiny = np.array([0.6e-3, 0.7e-3])  # |.| ≈ 0.92 mm < 1 mm
    big = np.array([0.5, 0.0])
    th, g = gains_of_moves(zero, zero)
    assert (th, g) == (0.0, 1.0)
    th, g = gains_of_moves(tiny, -tiny)  # both below ε, opposite: still no redirection
    assert (th, g) == (0.0, 1.0)
    for rule in TRANSLATION_RULES:
        assert gains_of_moves(zero, zero, rule) == (0.0, 1.0)
        for p, v in [(zero, big), (big, zero), (tiny, big), (big, tiny)]:  # impossible under both readings
            th, g = gains_of_moves(p, v, rule)
            assert g == math.inf and not math.isnan(th)
            t = Thresholds.preset("T2", rule)
            assert normalised_gain(th, g, t) == math.inf
            assert needs_reset(th, g, t)
            assert not passes(*p, *v, t)
    assert normalised_gain(0.0, 1.0, PRESETS["T2"]) == 0.0
    assert not needs_reset(0.0, 1.0, PRESETS["T1"])


lengths = st.one_of(st.just(0.0), st.floats(0.0, 2e-3), st.floats(0.0, 3.0),
                    st.floats(1e-12, 1e-6))
angles = st.floats(0.0, 2 * math.pi)


@settings(max_examples=200, deadline=None)
@given(lengths, angles, lengths, angles, st.sampled_from(TRANSLATION_RULES))
def test_gains_never_nan_and_in_range(lp, ap, lv, av, rule):
    p = np.array([lp * math.cos(ap), lp * math.sin(ap)])
    v = np.array([lv * math.cos(av), lv * math.sin(av)])
    th, g = gains_of_moves(p, v, rule)
    assert not (np.isnan(th) or np.isnan(g))
    assert 0.0 <= th <= 180.0 and g > 0.0
    small_p, small_v = np.hypot(*p) < EPS, np.hypot(*v) < EPS
    if small_p and small_v:
        assert (th, g) == (0.0, 1.0)
    elif small_p or small_v:
        assert g == math.inf
    else:
        assert math.isfinite(g)
        th2, g2 = gains_of_moves(v, p, rule)
        assert th2 == pytest.approx(float(th), abs=1e-9)
        if rule == TWO_SIDED:  # symmetric in p and v, and never below 1
            assert g >= 1.0 and g2 == pytest.approx(float(g), rel=1e-12)
        else:  # swapping the moves inverts the ratio
            assert g == pytest.approx(np.hypot(*v) / np.hypot(*p), rel=1e-12)
            assert g2 == pytest.approx(1.0 / float(g), rel=1e-9)
    for t in PRESETS.values():
        t = t.with_rule(rule)
        assert not np.isnan(normalised_gain(th, g, t)) and normalised_gain(th, g, t) >= 0.0
    # the reference agrees
    rth, rg = ref.gains((0.0, 0.0), (0.0, 0.0), tuple(p), tuple(v), rule)
    assert rg == pytest.approx(float(g), rel=1e-12)
    if math.isfinite(rg):
        assert rth == pytest.approx(float(th), abs=1e-5)  # arccos near ±1: ~sqrt(ulp) rad


# ---- thresholds are strict ----------------------------------------------------------------------
@pytest.mark.parametrize("name", ["T1", "T2", "T3"])
def test_needs_reset_is_strict(name):
    t = PRESETS[name]
    assert not needs_reset(t.angular_deg, 1.0, t)
    assert not needs_reset(0.0, t.translation, t)
    assert not needs_reset(t.angular_deg, t.translation, t)
    assert needs_reset(np.nextafter(t.angular_deg, 180.0), 1.0, t)
    assert needs_reset(0.0, np.nextafter(t.translation, 10.0), t)
    assert needs_reset(180.0, 1.0, t) and needs_reset(0.0, math.inf, t)
    # vectorised: elementwise
    th = np.array([0.0, t.angular_deg, t.angular_deg + 1e-9, 0.0])
    g = np.array([1.0, 1.0, 1.0, t.translation + 1e-9])
    assert needs_reset(th, g, t).tolist() == [False, False, True, True]


@pytest.mark.parametrize("name", ["T1", "T2", "T3"])
def test_normalised_gain_is_one_on_the_threshold(name):
    t = PRESETS[name]
    assert normalised_gain(t.angular_deg, 1.0, t) == pytest.approx(1.0, abs=1e-15)
    assert normalised_gain(0.0, t.translation, t) == pytest.approx(1.0, abs=1e-15)
    assert normalised_gain(t.angular_deg, t.translation, t) == pytest.approx(1.0, abs=1e-15)
    assert normalised_gain(t.angular_deg / 2, 1.0, t) == pytest.approx(0.5)
    assert normalised_gain(0.0, t.translation ** 2, t) == pytest.approx(2.0)
    # G > 1 exactly when a reset is needed (away from rounding at the threshold)
    rng = np.random.default_rng(1)
    th = rng.uniform(0, 180, 10_000)
    g = np.exp(rng.uniform(0, 1, 10_000))
    assert np.array_equal(normalised_gain(th, g, t) > 1.0, needs_reset(th, g, t))


# ---- passes == ~needs_reset(gains_of_moves) -------------------------------------------------------
def _random_moves(rng, n):
    """Moves of log-uniform length from 10 µm to 3 m (a good share below ε = 1 mm), some zero."""
    def moves():
        length = 10.0 ** rng.uniform(-5, 0.5, n)
        length[rng.random(n) < 0.05] = 0.0
        phi = rng.uniform(0, 2 * np.pi, n)
        return np.stack([length * np.cos(phi), length * np.sin(phi)], axis=1)
    p, v = moves(), moves()
    # a share of nearly aligned pairs of similar length, so that passing cases are common
    k = n // 3
    turn = np.radians(rng.uniform(-40, 40, k))
    scale = rng.uniform(0.7, 1.4, k)
    c, s = np.cos(turn), np.sin(turn)
    v[:k] = scale[:, None] * np.stack([c * p[:k, 0] - s * p[:k, 1], s * p[:k, 0] + c * p[:k, 1]], axis=1)
    return p, v


@pytest.mark.parametrize("rule", TRANSLATION_RULES)
@pytest.mark.parametrize("name", ["T1", "T2", "T3"])
def test_passes_equals_not_needs_reset(name, rule):
    t = Thresholds.preset(name, rule)
    rng = np.random.default_rng({"T1": 11, "T2": 12, "T3": 13}[name])
    p, v = _random_moves(rng, 200_000)
    # exact degenerate cases
    p[:4] = [[0, 0], [0, 0], [1, 0], [2e-4, 0]]
    v[:4] = [[0, 0], [1, 0], [0, 0], [-3e-4, 1e-4]]
    th, g = gains_of_moves(p, v, rule)
    expected = ~needs_reset(th, g, t)
    got = passes(p[:, 0], p[:, 1], v[:, 0], v[:, 1], t)
    assert got.dtype == bool
    mismatch = got != expected
    if mismatch.any():
        # Only rounding on a threshold could make the two formulations differ; random
        # continuous inputs essentially never land there.
        lp, lv = np.hypot(p[:, 0], p[:, 1]), np.hypot(v[:, 0], v[:, 1])
        near = ((np.abs(th - t.angular_deg) < 1e-9) | (np.abs(g - t.translation) < 1e-12)
                | (np.abs(lp - EPS) < 1e-15) | (np.abs(lv - EPS) < 1e-15))
        assert near[mismatch].all(), (p[mismatch][:5], v[mismatch][:5])
    assert expected.sum() > 10_000  # both outcomes are well represented
    assert (~expected).sum() > 10_000
    assert got[:4].tolist() == [True, False, False, True]


# ---- the paper's random-plane averages (docs/design.md §2) ----------------------------------------------
N_PLANE = 1_000_000


@pytest.fixture(scope="module")
def plane_moves():
    """One million random start/end pairs for the real and the virtual hand, uniform on the
    2 m × 2 m plane (fixed seed)."""
    rng = np.random.default_rng(20240601)
    pts = rng.uniform(0.0, 2.0, (4, N_PLANE, 2))
    return pts[1] - pts[0], pts[3] - pts[2]


def test_random_plane_averages(plane_moves):
    """docs/design.md §2: mean θ = 90°, mean two-sided g = max(|v|/|p|, |p|/|v|) ≈ 2.52 (exact 2.5155), mean
    one-sided g = |v|/|p| ≈ 1.55: the engine's g under each reading.

    Exact values, for comparison (|p|, |v| are iid distances between two uniform points of a
    square; the ratio is scale-free): E θ = 90° exactly (p → −p maps θ to 180° − θ);
    E |v|/|p| = E|p| · E(1/|p|) = 0.521405 × 2.973210 = 1.5502 (unit-square mean distance and mean
    inverse distance, in closed form); E max(|v|/|p|, |p|/|v|) = 2.5155 (numerical quadrature of
    the distance density). Both means are finite: the density of |p| vanishes linearly at 0 in
    two dimensions, so E(1/|p|) converges, but E(1/|p|²) diverges (logarithmically), so the
    sample means have heavy tails and converge slowly; 30 seeds at 10⁶ samples spread with a
    standard deviation of 0.0036 (|v|/|p|) and 0.0048 (max). No trimming is needed at this size
    with a fixed seed; the tolerances below are about 5 such deviations.

    the design's two-decimal figures, 2.50 and 1.54, sit 0.015 and 0.010 below the exact means (the
    paper itself says 2.5): the test holds them with a tolerance that allows for that, and the
    exact means with the tight one.

    Moves with |p| or |v| under ε = 1 mm (g = ∞ by §2; about 2 in 10⁶ here) are left out of the
    engine's average of g, as the paper's simulation has no such rule."""
    p, v = plane_moves
    theta, g = gains_of_moves(p, v, TWO_SIDED)
    _, g_one = gains_of_moves(p, v, ONE_SIDED)
    lp, lv = np.hypot(p[:, 0], p[:, 1]), np.hypot(v[:, 0], v[:, 1])
    proper = (lp >= EPS) & (lv >= EPS)
    assert (~proper).sum() < 20
    assert not np.isnan(theta).any() and not np.isnan(g).any()
    assert np.isinf(g[~proper]).all() and np.isfinite(g[proper]).all()

    mean_theta = theta.mean()
    mean_g = g[proper].mean()
    ratio = lv[proper] / lp[proper]
    mean_ratio = ratio.mean()
    mean_two_sided = np.maximum(ratio, 1.0 / ratio).mean()

    assert mean_theta == pytest.approx(90.0, abs=0.3)
    assert mean_g == pytest.approx(mean_two_sided, rel=1e-12)  # the engine's two-sided g
    assert g_one[proper].mean() == pytest.approx(mean_ratio, rel=1e-12)  # and its one-sided g
    assert mean_g == pytest.approx(2.5155, abs=0.025)
    assert mean_ratio == pytest.approx(1.5502, abs=0.02)
    # docs/design.md §2's figures
    assert mean_g == pytest.approx(2.50, abs=0.04)
    assert round(mean_g, 1) == 2.5
    assert mean_ratio == pytest.approx(1.54, abs=0.03)
    # and the reading of g matters: one-sided |v|/|p| does not give 2.5
    assert abs(mean_ratio - 2.5) > 0.9


def test_exact_plane_means():
    """The closed forms quoted above: mean distance and mean inverse distance in the unit square."""
    s2 = math.sqrt(2.0)
    mean_d = (2 + s2 + 5 * math.log(1 + s2)) / 15
    mean_inv = 4 * math.log(1 + s2) - 4 / 3 * (s2 - 1)
    assert mean_d * mean_inv == pytest.approx(1.5502, abs=1e-4)


def test_module_exports_eps_of_one_millimetre():
    assert EPS == 1e-3 == ref.EPS
