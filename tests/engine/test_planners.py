"""Planner properties on random scenes (docs/design.md §6, §7): PIHR and the baselines CC1 and CC2.

Scenes here have every coordinate a multiple of 1/64 m and are translated by multiples of
1/4 m, so that differences of positions are exact in floating point. PIHR decides in a frame
centred on the object (selection) or the virtual target (placement), so its scores, choices, D
and R are bitwise the same after a translation; positions come back with one rounding
(``x_rel + ref``), hence the 1e-12 tolerance on them."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pihr.server.engine import CC1, CC2, METHODS, PIHR, PRESETS, EngineSettings, Scene, Table, make_planner
from pihr.server.engine.gains import gains, needs_reset
from pihr.server.engine.planners import Decision, geometric_median

FOOT = EngineSettings().footprint
OVERLAP_TOL = 1e-9


# ---- strategies ----------------------------------------------------------------------------------
def q(k: int) -> float:
    return k / 64.0


@st.composite
def scenes(draw, max_props=8, max_objects=15):
    w = draw(st.integers(32, 192))  # 0.5 m … 3 m, in 1/64 m
    h = draw(st.integers(32, 192))
    ox, oy = draw(st.integers(-128, 128)), draw(st.integers(-128, 128))
    table = Table((q(w), q(h)), (q(ox), q(oy)))
    n_props = draw(st.integers(1, max_props))
    n_objects = draw(st.integers(1, max_objects))
    # props with their footprint on the table (4/64 m > half of 10 cm)
    px = st.integers(ox + 4, ox + w - 4)
    py = st.integers(oy + 4, oy + h - 4)
    props = [[q(draw(px)), q(draw(py))] for _ in range(n_props)]
    anyx, anyy = st.integers(ox, ox + w), st.integers(oy, oy + h)
    objects = [[q(draw(anyx)), q(draw(anyy))] for _ in range(n_objects)]
    scene = Scene(table, np.array(props), np.array(objects))
    point = st.tuples(anyx, anyy).map(lambda t: np.array([q(t[0]), q(t[1])]))
    return scene, point


thresholds = st.builds(lambda n, rule: PRESETS[n].with_rule(rule), st.sampled_from(["T1", "T2", "T3"]),
                       st.sampled_from(["one-sided", "two-sided"]))
methods = st.sampled_from(sorted(METHODS))
translations = st.tuples(st.integers(-16, 16), st.integers(-16, 16)).map(lambda t: np.array(t, float) / 4.0)


@st.composite
def placement_case(draw):
    scene, point = draw(scenes())
    prop = draw(st.integers(0, scene.n_props - 1))
    obj = draw(st.integers(0, scene.n_objects - 1))
    return scene, prop, obj, draw(point), draw(point)


@st.composite
def selection_case(draw):
    scene, point = draw(scenes())
    obj = draw(st.integers(0, scene.n_objects - 1))
    mask = draw(st.lists(st.booleans(), min_size=scene.n_props, max_size=scene.n_props))
    if not any(mask):
        mask[draw(st.integers(0, scene.n_props - 1))] = True
    return scene, obj, draw(point), draw(point), np.array(mask)


# ---- helpers -------------------------------------------------------------------------------------
FIELDS = [f.name for f in dataclasses.fields(Decision)]
POSITIONS = ("location", "virtual_target", "origin_real", "origin_virtual", "candidates")


def _eq(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return a is not None and b is not None and np.array_equal(a, b)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_eq(a[k], b[k]) for k in a)
    return a == b


def assert_identical(d1: Decision, d2: Decision):
    for name in FIELDS:
        assert _eq(getattr(d1, name), getattr(d2, name)), name


def assert_translated(d0: Decision, d1: Decision, shift, exact_scores: bool):
    """d1 is d0 after the whole scene moved by ``shift``."""
    for name in FIELDS:
        a, b = getattr(d0, name), getattr(d1, name)
        if name in POSITIONS:
            if a is None:
                assert b is None, name
            else:
                assert a.shape == b.shape and np.allclose(b - shift, a, atol=1e-12, rtol=0), name
        elif name == "extra":
            assert a.keys() == b.keys()
            for k in a:
                if np.shape(a[k]) == (2,):  # a position (CC2's median)
                    assert np.allclose(np.asarray(b[k]) - shift, a[k], atol=1e-9), k
                else:  # a count or score: the same
                    assert a[k] == pytest.approx(b[k], abs=1e-9), k
        elif exact_scores:
            assert _eq(a, b), name
        elif name == "theta":  # arccos near 1 resolves angles near 0 to ~1e-6 degrees only
            assert a == pytest.approx(b, abs=1e-5), name
        elif isinstance(a, (float, np.ndarray)) and a is not None:
            assert np.allclose(a, b, atol=1e-9, rtol=1e-12, equal_nan=False), name
        else:
            assert _eq(a, b), name


def fits(scene: Scene, prop: int, location, tol=OVERLAP_TOL) -> bool:
    """The moving prop's footprint at ``location`` is on the table and overlaps no other prop."""
    half = FOOT / 2
    lo, hi = scene.table.lo, scene.table.hi
    if np.any(location - half < lo - tol) or np.any(location + half > hi + tol):
        return False
    for k in range(scene.n_props):
        if k != prop and np.all(np.abs(location - scene.props[k]) < FOOT - tol):
            return False
    return True


def check_decision_sane(dec: Decision, scene: Scene):
    assert np.all(np.isfinite(dec.location)) and dec.location.shape == (2,)
    assert not math.isnan(dec.theta) and not math.isnan(dec.gain)
    assert 0.0 <= dec.theta <= 180.0 and dec.gain > 0.0  # one-sided g < 1 when the virtual path is shorter
    if dec.d_valid is not None:
        # D = 0 when every prop stands on every object (all pair distances 0, Algorithm 1's 2 × 0)
        assert math.isfinite(dec.d_valid) and dec.d_valid >= 0
        assert math.isfinite(dec.r_region) and dec.r_region >= 0 and (dec.r_region > 0) == (dec.d_valid > 0)
    if dec.importance is not None:
        for arr in (dec.pc, dec.pr, dec.pn):
            assert not np.isnan(arr).any()
        assert np.all(np.isfinite(dec.pc)) and np.all(np.isfinite(dec.pr))
        assert np.all((dec.pr >= 0) & (dec.pr <= 1))
        assert np.array_equal(~np.isfinite(dec.importance), np.isinf(dec.pn))
        assert dec.chosen is not None and 0 <= dec.chosen < len(dec.importance)
        assert np.array_equal(dec.candidates[dec.chosen], dec.location)


# ---- placement -----------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(placement_case(), thresholds, methods, translations)
def test_placement_properties(case, t, method, shift):
    scene, prop, obj, target, _ = case
    planner = make_planner(method, t)
    dec = planner.place(scene, prop, obj, target)
    assert dec.kind == "place" and dec.prop == prop and dec.obj == obj and dec.method == method
    check_decision_sane(dec, scene)
    assert np.array_equal(dec.virtual_target, target)
    # never off the table or overlapping another prop (a full table is the only excuse)
    if dec.fallback != "table_full":
        assert fits(scene, prop, dec.location)
    if method == "pihr" and dec.fallback is None:
        assert np.linalg.norm(dec.location - target) <= dec.d_valid + 1e-12
        assert np.all(dec.importance[dec.chosen] >= dec.importance)
    # deterministic
    assert_identical(dec, planner.place(scene, prop, obj, target))
    # invariant under translating the whole scene with the table
    moved = planner.place(scene.translated(shift), prop, obj, target + shift)
    assert_translated(dec, moved, shift, exact_scores=(method == "pihr"))


@settings(max_examples=30, deadline=None)
@given(placement_case(), thresholds, translations)
def test_pihr_placement_with_rest_point_and_weights(case, t, shift):
    scene, prop, obj, target, rest = case
    w = np.linspace(0.2, 1.0, scene.n_objects)
    pl = PIHR(t)
    dec = pl.place(scene, prop, obj, target, weights=w, next_from_virtual=rest,
                   origin_real=scene.props[prop] + 0.125, origin_virtual=scene.objects[obj])
    check_decision_sane(dec, scene)
    assert np.array_equal(dec.origin_real, scene.props[prop] + 0.125)
    if dec.fallback != "table_full":
        assert fits(scene, prop, dec.location)
    again = pl.place(scene, prop, obj, target, weights=w, next_from_virtual=rest,
                     origin_real=scene.props[prop] + 0.125, origin_virtual=scene.objects[obj])
    assert_identical(dec, again)
    moved = pl.place(scene.translated(shift), prop, obj, target + shift, weights=w, next_from_virtual=rest + shift,
                     origin_real=scene.props[prop] + shift + 0.125, origin_virtual=scene.objects[obj] + shift)
    assert_translated(dec, moved, shift, exact_scores=True)


# ---- selection -----------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(selection_case(), thresholds, methods, translations, st.booleans())
def test_selection_properties(case, t, method, shift, weighted):
    scene, obj, hand_r, hand_v, mask = case
    planner = make_planner(method, t)
    w = np.linspace(1.0, 0.1, scene.n_objects) if weighted else None
    dec = planner.select(scene, obj, hand_r, hand_v, available=mask, weights=w)
    assert dec.kind == "select" and dec.obj == obj
    check_decision_sane(dec, scene)
    assert mask[dec.prop], "picked a prop another user holds"
    assert np.array_equal(dec.location, scene.props[dec.prop])
    assert np.array_equal(dec.virtual_target, scene.objects[obj])
    dist = np.linalg.norm(scene.props - scene.objects[obj], axis=1)
    if method == "pihr":
        within = np.flatnonzero(mask & (dist < dec.d_valid))
        if within.size:
            assert dec.fallback is None and list(dec.candidate_props) == list(within)
            assert dec.importance[dec.chosen] == dec.importance.min()
            assert np.all(dec.pr == 0)
        else:
            assert dec.fallback == "nearest_free_prop" and len(dec.candidate_props) == 1
    if method in ("cc1", "cc2") or (method == "pihr" and dec.fallback):
        assert dist[dec.prop] == np.min(np.where(mask, dist, np.inf))  # the nearest free prop
    if method in ("expected",) or method.startswith("lookahead"):
        # no target known (free mode): a reset-free pick whenever a free prop allows one
        theta, g = gains(hand_r, hand_v, scene.props, scene.objects[obj], t.translation_rule)
        free_ok = mask & ~needs_reset(theta, g, t)
        assert dec.needs_reset == (not free_ok.any())
    assert_identical(dec, planner.select(scene, obj, hand_r, hand_v, available=mask, weights=w))
    moved = planner.select(scene.translated(shift), obj, hand_r + shift, hand_v + shift, available=mask, weights=w)
    assert_translated(dec, moved, shift, exact_scores=(method == "pihr"))


@pytest.mark.parametrize("method", sorted(METHODS))
def test_selection_raises_when_no_prop_is_free(method):
    scene = Scene(Table(), np.array([[0.5, 0.5], [1.5, 1.5]]), np.array([[1.0, 1.0], [0.2, 0.2]]))
    planner = make_planner(method, PRESETS["T2"])
    with pytest.raises(ValueError):
        planner.select(scene, 0, [1, 1], [1, 1], available=np.array([False, False]))
    # and works as soon as one is free
    assert planner.select(scene, 0, [1, 1], [1, 1], available=np.array([False, True])).prop == 1


def test_make_planner():
    assert isinstance(make_planner("PIHR", PRESETS["T1"]), PIHR)
    assert isinstance(make_planner("cc1", PRESETS["T1"]), CC1)
    assert isinstance(make_planner("Cc2", PRESETS["T1"]), CC2)
    with pytest.raises(ValueError):
        make_planner("cc3", PRESETS["T1"])


# ---- fallbacks -------------------------------------------------------------------------------------
def _clustered_scene():
    """Five objects, each with a prop 2 cm away (so D ≈ 2 cm), and a sixth prop at (1, 1)."""
    objects = np.array([[0.3, 0.3], [0.3, 1.7], [1.7, 0.3], [1.7, 1.7], [1.0, 0.4]])
    props = np.vstack([objects + [0.02, 0.0], [[1.0, 1.0]]])
    return Scene(Table(), props, objects)


def test_selection_falls_back_to_the_nearest_free_prop():
    scene = _clustered_scene()
    pl = PIHR(PRESETS["T2"])
    mask = np.ones(6, bool)
    mask[0] = False  # the only prop within D of object 0 is held by someone else
    dec = pl.select(scene, 0, [1.0, 0.0], [1.0, 0.0], available=mask)
    assert dec.fallback == "nearest_free_prop"
    dist = np.linalg.norm(scene.props - scene.objects[0], axis=1)
    assert dec.prop == int(np.argmin(np.where(mask, dist, np.inf)))
    assert list(dec.candidate_props) == [dec.prop] and dec.chosen == 0
    assert dec.pc.shape == (1,) and np.isfinite(dec.importance[0])
    # without the mask, prop 0 is within D and chosen normally
    dec0 = pl.select(scene, 0, [1.0, 0.0], [1.0, 0.0])
    assert dec0.fallback is None and dec0.prop == 0


def test_pihr_placement_falls_back_to_the_nearest_free_location():
    scene = _clustered_scene()
    pl = PIHR(PRESETS["T2"])
    target = np.array([1.0, 1.0])  # on prop 5: every candidate within D (< 10 cm) overlaps it
    dec = pl.place(scene, 0, 0, target)
    assert dec.d_valid < FOOT
    assert dec.fallback == "nearest_free_location"
    assert dec.candidates is None and dec.importance is None
    assert fits(scene, 0, dec.location)
    # nearest: 10 cm (one footprint) from the blocking prop's centre, on one axis, within the 1 cm search step
    gap = np.abs(dec.location - scene.props[5])
    assert gap.max() == pytest.approx(FOOT, abs=0.01) and np.linalg.norm(dec.location - target) < FOOT + 0.015
    # translation (the fallback is searched in the target's frame too); this scene's coordinates
    # are not dyadic, so D moves by rounding
    shift = np.array([0.75, -1.25])
    moved = pl.place(scene.translated(shift), 0, 0, target + shift)
    assert_translated(dec, moved, shift, exact_scores=False)


def test_placement_on_a_full_table():
    table = Table((0.2, 0.2))
    scene = Scene(table, np.array([[0.05, 0.05], [0.1, 0.1]]), np.array([[0.1, 0.1]]))
    for method in sorted(METHODS):
        dec = make_planner(method, PRESETS["T2"]).place(scene, 0, 0, np.array([0.02, 0.19]))
        assert dec.fallback == "table_full", method
        assert np.all(np.isfinite(dec.location))
        half = FOOT / 2
        assert np.all(dec.location - half >= table.lo - 1e-12) and np.all(dec.location + half <= table.hi + 1e-12)


# ---- CC1 / CC2 -----------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(placement_case(), thresholds)
def test_cc1_keeps_the_offset_when_free(case, t):
    scene, prop, obj, target, _ = case
    dec = CC1(t).place(scene, prop, obj, target)
    wanted = scene.props[prop] + (target - scene.objects[obj])
    if fits(scene, prop, wanted, tol=1e-12):
        assert dec.fallback is None and np.array_equal(dec.location, wanted)
    else:
        assert dec.fallback in ("nearest_free_location", "table_full")
        if dec.fallback == "nearest_free_location":
            assert fits(scene, prop, dec.location)


def test_cc1_keeps_the_offset_and_moves_off_a_collision():
    scene = Scene(Table(), np.array([[0.5, 0.5], [1.2, 1.0]]), np.array([[0.7, 0.5], [1.5, 1.5]]))
    dec = CC1(PRESETS["T2"]).place(scene, 0, 0, np.array([1.1, 1.1]))
    assert dec.fallback is None and np.allclose(dec.location, [0.9, 1.1])
    dec = CC1(PRESETS["T2"]).place(scene, 0, 0, np.array([1.4, 1.0]))  # wanted (1.2, 1.0): prop 1 is there
    assert dec.fallback == "nearest_free_location"
    assert fits(scene, 0, dec.location)
    assert np.linalg.norm(dec.location - [1.2, 1.0]) == pytest.approx(FOOT, abs=0.011)


def _sum_dist(points, y):
    return float(np.linalg.norm(points - y, axis=1).sum())


def _true_median(points):
    """The geometric median, independently: a data point if it satisfies Kuhn's optimality
    condition (|Σ unit vectors to the others| ≤ its multiplicity), else the smooth minimum."""
    from scipy.optimize import minimize
    for x in points:
        same = np.all(points == x, axis=1)
        others = points[~same]
        if others.shape[0] == 0:
            return x
        pull = ((others - x) / np.linalg.norm(others - x, axis=1)[:, None]).sum(axis=0)
        if np.linalg.norm(pull) <= same.sum():
            return x
    res = minimize(lambda y: _sum_dist(points, y), points.mean(axis=0), method="Nelder-Mead",
                   options={"xatol": 1e-10, "fatol": 1e-13, "maxiter": 20000})
    return res.x


# Weiszfeld's iteration converges slowly where the sum of distances is nearly flat (nearly
# collinear points, a Fermat angle near 120°): the location can then be centimetres off while the
# sum is within micrometres of the minimum. So the property test holds the sum, not the point.
SUM_TOL = 1e-3


@settings(max_examples=40, deadline=None)
@given(placement_case(), thresholds)
def test_cc2_goes_to_the_geometric_median_when_free(case, t):
    scene, prop, obj, target, _ = case
    dec = CC2(t).place(scene, prop, obj, target)
    after = scene.objects.copy()
    after[obj] = target
    median = dec.extra["median"]
    true = _true_median(after)
    assert _sum_dist(after, median) <= _sum_dist(after, true) + SUM_TOL
    if fits(scene, prop, median, tol=1e-12):
        assert dec.fallback is None and np.array_equal(dec.location, median)
    else:
        assert dec.fallback in ("nearest_free_location", "table_full")
        if dec.fallback == "nearest_free_location":
            assert fits(scene, prop, dec.location)


def test_cc2_median_examples():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    assert np.allclose(geometric_median(square), [0.5, 0.5])
    # a majority point is the median (Weiszfeld's undefined step on a data point)
    pts = np.array([[0.2, 0.2], [0.2, 0.2], [0.2, 0.2], [1.0, 0.0], [0.0, 1.0]])
    assert np.allclose(geometric_median(pts), [0.2, 0.2])
    # collinear: the middle point
    assert np.allclose(geometric_median(np.array([[0.0, 0.0], [0.3, 0.0], [1.0, 0.0]])), [0.3, 0.0], atol=1e-6)
    # a triangle with an angle over 120°: the median is that vertex, exactly (Weiszfeld alone
    # stops ~2 mm short of it after 200 iterations)
    for angle in (121.0, 120.3, 120.01):
        h = math.radians(angle / 2)
        tri = np.array([[0.0, 0.0], [math.sin(h), math.cos(h)], [-math.sin(h), math.cos(h)]])
        assert np.array_equal(geometric_median(tri), [0.0, 0.0])
    # under 120°: the Fermat point inside, where the three sides subtend 120° each
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.8]])
    m = geometric_median(tri)
    u = (tri - m) / np.linalg.norm(tri - m, axis=1)[:, None]
    assert np.allclose(u.sum(axis=0), 0.0, atol=1e-6)
    # CC2 blocked by a prop on the median moves to the nearest free location
    objects = np.array([[0.5, 0.5], [1.5, 0.5], [0.5, 1.5], [1.5, 1.5]])
    scene = Scene(Table(), np.array([[0.2, 0.2], [1.0, 1.0]]), objects)
    dec = CC2(PRESETS["T2"]).place(scene, 0, 0, np.array([0.5, 0.5]))
    assert np.allclose(dec.extra["median"], [1.0, 1.0], atol=1e-6)
    assert dec.fallback == "nearest_free_location" and fits(scene, 0, dec.location)
