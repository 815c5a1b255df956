"""Scene parameters D (valid proxy distance, Algorithm 1) and R (reset region radius,
Algorithm 2), docs/design.md §5."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pihr.bench.reference_alg3 as ref
from pihr.server.engine import PIHR, PRESETS, Thresholds, reset_region_radius, valid_proxy_distance
from pihr.server.engine.scene_parameters import coverage, no_reset_fraction, pair_distances

TOL = 1e-3


# ---- the paper's Fig. 3 ---------------------------------------------------------------------------
# Two props R1, R2 and nine objects V1–V9: R1 proxies V1, V2, V3, V9; R2 proxies V2, V6, V7, V9;
# V4, V5, V8 have no prop within D. 8 pairs over 9 objects = 88.9% ≥ 80%; 7 would be 77.8% < 80%.
FIG3_PROPS = np.array([[0.5, 1.0], [1.5, 1.0]])
FIG3_OBJECTS = np.array([
    [0.35, 1.15],  # V1  near R1
    [1.0, 1.2],    # V2  between R1 and R2
    [0.40, 0.80],  # V3  near R1
    [0.1, 1.9],    # V4  far from both
    [1.0, 0.05],   # V5  far from both
    [1.65, 1.13],  # V6  near R2
    [1.70, 0.85],  # V7  near R2
    [1.9, 1.9],    # V8  far from both
    [1.0, 0.8],    # V9  between R1 and R2
])


def test_fig3_coverage_example():
    d = valid_proxy_distance(FIG3_PROPS, FIG3_OBJECTS)
    dist = pair_distances(FIG3_PROPS, FIG3_OBJECTS)
    covered = {(f"R{i + 1}", f"V{j + 1}") for i, j in zip(*np.nonzero(dist < d))}
    assert covered == {("R1", "V1"), ("R1", "V2"), ("R1", "V3"), ("R1", "V9"),
                       ("R2", "V2"), ("R2", "V6"), ("R2", "V7"), ("R2", "V9")}
    assert coverage(dist, 9, d) == pytest.approx(8 / 9)
    assert round(100 * coverage(dist, 9, d), 1) == 88.9
    # D is the smallest such distance: it sits just above the 8th closest pair (V2/V9 to R1/R2)
    eighth = np.sort(dist.ravel())[7]
    assert eighth < d <= eighth + TOL
    assert coverage(dist, 9, eighth) < 0.8  # at any smaller D at most 7 pairs (77.8%) count
    # The objects with a prop: 6 of 9 (V1, V2, V3, V6, V7, V9): counting objects would give 66.7%
    assert len({v for _, v in covered}) == 6
    assert ref.coverage(FIG3_PROPS, FIG3_OBJECTS, d) == pytest.approx(8 / 9)
    assert ref.valid_proxy_distance(FIG3_PROPS, FIG3_OBJECTS) == pytest.approx(d, abs=1e-12)


# ---- D against a brute-force scan -----------------------------------------------------------------
def brute_force_d(props, objects, ratio=0.8):
    """Scan the sorted pair distances: the infimum of {D : coverage(D) ≥ ratio} is the smallest
    pair distance d_k with coverage(d_k⁺) ≥ ratio (coverage counts d < D, so it is not attained)."""
    dist = np.sort(pair_distances(props, objects).ravel())
    m = len(objects)
    for d in dist:
        if np.count_nonzero(dist <= d) / m >= ratio:
            return float(d), bool(d == dist[-1])
    return float(dist[-1]), True  # unreachable (ratio above #props): like reaching it only at the max


scene_strategy = st.tuples(st.integers(1, 8), st.integers(1, 15), st.integers(0, 2 ** 32 - 1),
                           st.floats(0.3, 3.0))


def _scene(n_props, n_objects, seed, size):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, size, (n_props, 2)), rng.uniform(0, size, (n_objects, 2))


@settings(max_examples=150, deadline=None)
@given(scene_strategy, st.sampled_from([0.5, 0.8, 1.0, 1.5]))
def test_d_within_a_millimetre_of_brute_force(params, ratio):
    props, objects = _scene(*params)
    d = valid_proxy_distance(props, objects, ratio_d=ratio)
    best, at_max = brute_force_d(props, objects, ratio)
    dist = pair_distances(props, objects)
    hi = dist.max()
    if at_max or best > hi - TOL:
        # No probe satisfies it when the critical distance is the largest pair distance, or lies
        # within the last ½–1 mm below it, which the probes never reach: then D = 2 × the final
        # midpoint (Algorithm 1, lines 20-23), about twice the largest pair distance. (A quirk of
        # the paper's algorithm, kept by docs/design.md §5: it only shows with one or two props.)
        lo = dist.min()
        fallback = (2 * hi - 2 * TOL <= d < 2 * hi) or (hi - lo < TOL and d == pytest.approx(hi + lo))
        assert fallback or (not at_max and best < d <= best + TOL)
    else:
        assert best < d <= best + TOL
        assert coverage(dist, len(objects), d) >= ratio
        assert coverage(dist, len(objects), d - TOL) < ratio or d - TOL <= best
    # the plain-loop reference runs the same search: the same D
    assert ref.valid_proxy_distance(props, objects, ratio, TOL) == pytest.approx(d, abs=1e-9)


def test_d_degenerate_layouts():
    # one prop, one object: every probe interval is empty; D = 2 × the distance
    assert valid_proxy_distance([[0, 0]], [[0.3, 0.4]]) == pytest.approx(1.0)
    # one prop, four objects: 80% needs all four pairs, only reached at the largest distance
    objs = [[0.1, 0], [0.2, 0], [0.3, 0], [0.4, 0]]
    d = valid_proxy_distance([[0, 0]], objs)
    assert 0.8 - 2 * TOL <= d < 0.8
    # the quirk of Algorithm 1's fallback: a critical distance (0.5) within 1 mm of the largest
    # (0.5003) is never probed, so D doubles; 0.1 m further out it would not
    near = [[0.1, 0], [0.2, 0], [0.3, 0], [0.5, 0], [0.5003, 0]]
    assert valid_proxy_distance([[0, 0]], near) == pytest.approx(2 * 0.5, abs=2 * TOL)
    far = near[:4] + [[0.6, 0]]
    assert 0.5 < valid_proxy_distance([[0, 0]], far) <= 0.5 + TOL
    assert ref.valid_proxy_distance([[0, 0]], near) == pytest.approx(valid_proxy_distance([[0, 0]], near), abs=1e-12)
    with pytest.raises(ValueError):
        valid_proxy_distance(np.zeros((0, 2)), objs)
    # translation does not change D (pair distances only)
    props, objects = _scene(5, 10, 7, 2.0)
    assert valid_proxy_distance(props + 3.25, objects + 3.25) == pytest.approx(valid_proxy_distance(props, objects),
                                                                               abs=1e-12)


# ---- R against a brute-force scan -----------------------------------------------------------------
def brute_force_r(d, thresholds, step, ratio=0.5, k=28):
    """Smallest r on a grid of ``step`` whose K-point circle has a no-reset fraction ≥ ratio,
    computed independently of the engine (vectorised over r)."""
    theta_t, g_t = thresholds.angular_deg, thresholds.translation
    phi = 2 * np.pi * np.arange(k) / k
    r_hi = d
    while True:
        rs = np.arange(0.0, r_hi + step, step)
        cx = d / 2 + rs[:, None] * np.cos(phi)[None, :]
        cy = rs[:, None] * np.sin(phi)[None, :]
        px, py = cx, cy               # real hand: prop at the origin → c
        vx, vy = cx - d, cy           # virtual hand: object at (d, 0) → c
        lp, lv = np.hypot(px, py), np.hypot(vx, vy)
        cos = np.clip((px * vx + py * vy) / (lp * lv), -1, 1)
        theta = np.degrees(np.arccos(cos))
        g = np.maximum(lv / lp, lp / lv) if thresholds.translation_rule == "two-sided" else lv / lp
        ok = (theta <= theta_t) & (g <= g_t) & (lp >= 1e-3) & (lv >= 1e-3)
        frac = ok.sum(axis=1) / k
        hit = np.flatnonzero(frac >= ratio)
        if hit.size:
            return float(rs[hit[0]])
        r_hi *= 2


@pytest.mark.parametrize("rule", ["one-sided", "two-sided"])
@pytest.mark.parametrize("name", ["T1", "T2", "T3"])
@pytest.mark.parametrize("d", [0.05, 0.43, 1.3])
def test_r_within_a_millimetre_of_brute_force(name, d, rule):
    t = Thresholds.preset(name, rule)
    step = 2.5e-4
    best = brute_force_r(d, t, step)
    r = reset_region_radius(d, t)
    # the scan's first hit is within one step above the true crossing
    assert best - step - TOL <= r <= best + TOL
    assert no_reset_fraction(r, d, t, 28) >= 0.5
    r_ref = ref.reset_region_radius(d, t)
    assert abs(r_ref - r) <= TOL
    assert ref.no_reset_fraction(r_ref, d, t) >= 0.5


@pytest.mark.parametrize("name, rule, factor", [
    ("T1", "two-sided", 10.24), ("T2", "two-sided", 3.80), ("T3", "two-sided", 2.32),
    ("T1", "one-sided", 9.46), ("T2", "one-sided", 3.44), ("T3", "one-sided", 1.83)])
def test_r_over_d_as_design_says(name, rule, factor):
    """docs/design.md §5: R/D is a constant of the thresholds, near 10 at T1, 3.8 at T2 and 2.3 at
    T3 two-sided; one-sided a little less (9.5, 3.4, 1.8), as more of the circle passes."""
    t = Thresholds.preset(name, rule)
    for d in (0.1, 0.43, 1.0, 2.0):
        ratio = reset_region_radius(d, t) / d
        assert ratio == pytest.approx(factor, rel=0.01)
    assert reset_region_radius(0.43, Thresholds.preset("T2", "two-sided")) == pytest.approx(1.6, abs=0.05)


def test_r_degenerate_and_scaling():
    t = PRESETS["T2"]
    assert reset_region_radius(0.0, t) == 0.0
    assert reset_region_radius(-1.0, t) == 0.0
    # gains depend only on angles and length ratios: R scales with D (to the search's tolerance)
    for d in (0.01, 0.2, 0.7, 5.0):
        assert reset_region_radius(d, t) == pytest.approx(d * reset_region_radius(1.0, t), abs=1e-9)
        assert abs(ref.reset_region_radius(d, t) - reset_region_radius(d, t)) <= TOL


def test_no_reset_fraction_monotone_in_r():
    """The binary search relies on the fraction growing with r; check it on a fine scan."""
    for t in PRESETS.values():
        rs = np.linspace(0, 12, 2401)
        frac = np.array([no_reset_fraction(r, 1.0, t, 28) for r in rs])
        assert np.all(np.diff(frac) >= 0)
        assert frac[0] == 0.0 and frac[-1] >= 0.5


def test_planner_scene_parameters_use_the_settings():
    from pihr.server.engine import EngineSettings
    props, objects = _scene(5, 10, 3, 2.0)
    pl = PIHR(PRESETS["T2"], EngineSettings(ratio_d=1.0, ratio_r=0.75))
    d, r = pl.scene_parameters(props, objects)
    assert d == valid_proxy_distance(props, objects, 1.0)
    assert r == reset_region_radius(d, PRESETS["T2"], 0.75)
    assert math.isfinite(d) and math.isfinite(r) and r > d > 0
