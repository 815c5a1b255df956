"""Proxy importance I = a·PC + b·PR + c·PN (Algorithm 3, docs/design.md §6): the direction of each
factor as the paper's figures describe it, the VNUM = 0 rule, and the vectorised engine against
the plain-loop reference (``bench/reference_alg3.py``) on random scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pihr.bench.reference_alg3 as ref
from pihr.server.engine import PIHR, PRESETS, EngineSettings, Scene, Table
from pihr.server.engine.importance import combine, proxy_closeness, punishment, reset_avoidance

T2 = PRESETS["T2"]


# ---- PC: the paper's Fig. 4 -----------------------------------------------------------------------
# V1 is selected; R1 and R2 are within D of it. R1 can also proxy V4; R2 can proxy V2 and V3.
FIG4_R1, FIG4_R2, FIG4_R3 = [0.8, 1.0], [1.2, 1.0], [1.45, 0.8]
FIG4_OBJECTS = np.array([[1.0, 1.0],    # V1 (selected)
                         [1.5, 1.0],    # V2: 0.3 from R2, 0.206 from R3
                         [1.2, 0.7],    # V3: 0.3 from R2, 0.269 from R3
                         [0.8, 1.25]])  # V4: 0.25 from R1, 0.47 from R2


def _pc(props, cand_index, d_valid):
    props = np.asarray(props, float)
    return proxy_closeness(props[cand_index], FIG4_OBJECTS[1:], np.ones(3), props, d_valid, len(props))


def test_pc_fig4_direct():
    d = 0.4
    left = [FIG4_R1, FIG4_R2]
    pc_left = _pc(left, [0, 1], d)
    # R2 covers two objects, closely enough: PC(R2) > PC(R1)
    assert pc_left[1] > pc_left[0]
    assert pc_left[0] == pytest.approx(-0.25)
    assert pc_left[1] == pytest.approx(-0.6 / 2 ** 1.5)
    right = [FIG4_R1, FIG4_R2, FIG4_R3]
    pc_right = _pc(right, [0, 1], d)
    # R3 is closer to V2 and V3: R2 drops to rank 2 for both and now has the lower PC
    assert pc_right[1] < pc_left[1]
    assert pc_right[0] == pytest.approx(pc_left[0])
    assert pc_right[0] > pc_right[1]
    assert pc_right[1] == pytest.approx(-0.6 * math.sqrt(2) / 2 ** 1.5)
    # the reference agrees
    for props, pcs in ((left, pc_left), (right, pc_right)):
        for i in (0, 1):
            others = [p for k, p in enumerate(props) if k != i]
            assert ref.proxy_closeness(props[i], FIG4_OBJECTS, [1.0] * 4, 0, others, d, len(props)) == \
                pytest.approx(pcs[i], abs=1e-12)


def test_pc_fig4_through_the_planner():
    """With the hand straight below V1, PN is the same for R1 and R2, so the selection (lowest I)
    follows PC: it takes R1 and keeps R2 (left), and takes R2 once R3 is there (right). RATIO_D is
    set per layout so that D lands between 0.3 and 0.47 in both, as in the figure."""
    hand = [1.0, 0.0]
    picks = []
    for props, ratio in (([FIG4_R1, FIG4_R2], 1.25), ([FIG4_R1, FIG4_R2, FIG4_R3], 1.75)):
        pl = PIHR(T2, EngineSettings(ratio_d=ratio))
        dec = pl.select(Scene(Table(), np.array(props), FIG4_OBJECTS), 0, hand, hand)
        assert 0.3 < dec.d_valid < 0.47
        assert list(dec.candidate_props) == [0, 1]
        assert dec.pn[0] == pytest.approx(dec.pn[1], abs=1e-12)
        picks.append((dec.prop, dec.pc[1] > dec.pc[0]))
    assert picks == [(0, True), (1, False)]


# ---- PR: the idea of the paper's Fig. 5 ------------------------------------------------------------
def test_pr_direction_fig5():
    """A placement from which the next redirection to the other (prop, object) pairs needs no
    reset scores a higher PR. L2 = T + (P' − V') makes the next move to (P', V') offset-free."""
    target = np.array([1.0, 1.0])
    cands = np.array([[1.0, 0.8], [1.0, 1.2]])  # L1, L2
    big_r = 5.0
    props, objs = np.array([[1.5, 1.2]]), np.array([[1.5, 1.0]])
    pr = reset_avoidance(cands, np.zeros(2), target, props, objs, np.ones(1), big_r, T2)
    assert pr.tolist() == [0.0, 1.0]
    # another prop R2 with two objects that the next redirection from L1 reaches without reset
    props = np.array([[1.5, 1.2], [0.5, 0.8]])
    objs = np.array([[1.5, 1.0], [0.5, 1.0], [0.5, 1.05]])
    pr = reset_avoidance(cands, np.zeros(2), target, props, objs, np.ones(3), big_r, T2)
    assert pr[0] > pr[1]
    assert pr == pytest.approx([2 / 6, 1 / 6])
    # weights shift it back: (P', V') three times as important
    pr_w = reset_avoidance(cands, np.zeros(2), target, props, objs, np.array([3.0, 1.0, 1.0]), big_r, T2)
    assert pr_w == pytest.approx([2 / 10, 3 / 10])
    # no pair within the reset region: PR = 0
    assert reset_avoidance(cands, np.zeros(2), target, props, objs, np.ones(3), 0.0, T2).tolist() == [0.0, 0.0]
    # the reference agrees
    for i, c in enumerate(cands):
        assert ref.reset_avoidance(tuple(c), tuple(target), props, objs, [1.0] * 3, -1, -1, big_r, T2) == \
            pytest.approx(pr[i], abs=1e-12)
    # and b > 0 makes the higher PR the more important placement
    assert combine(np.zeros(2), pr, np.zeros(2), 2.0, 5.0, -1.0).argmax() == 0


def test_pn_is_gain_plus_penalty():
    origin_real, origin_virtual = np.array([0.0, 0.0]), np.array([0.0, 0.0])
    cands = np.array([[1.0, 0.0], [1.0, 0.1], [1.0, 0.5], [0.0, 0.0]])
    pn, theta, g, needs = punishment(origin_real, origin_virtual, cands, np.array([1.0, 0.0]), T2)
    assert pn[0] == 0.0 and not needs[0]
    assert not needs[1] and pn[1] == pytest.approx(max(theta[1] / 15.0, math.log(g[1]) / math.log(1.2)))
    assert needs[2] and pn[2] == pytest.approx(max(theta[2] / 15.0, math.log(g[2]) / math.log(1.2)) + 1.0)
    assert needs[3] and pn[3] == math.inf  # the real hand does not move while the virtual one does


# ---- the VNUM = 0 rule ---------------------------------------------------------------------------
def test_vnum_zero_rule():
    objects = np.array([[0.0, 0.0], [1.0, 0.0]])
    props = np.array([[5.0, 5.0], [0.1, 0.0], [6.0, 6.0]])
    d = 0.5
    pc = proxy_closeness(props, objects, np.ones(2), props, d, 3)
    assert pc[0] == pytest.approx(-d * math.sqrt(3)) and pc[2] == pc[0]
    assert pc[1] == pytest.approx(-0.1)  # covers V at 0.1, rank 1
    # covered, but with weight 0: VNUM = 0 as well
    pc0 = proxy_closeness(props, objects, np.zeros(2), props, d, 3)
    assert np.allclose(pc0, -d * math.sqrt(3))
    # no other object at all
    pc_empty = proxy_closeness(props, np.zeros((0, 2)), np.zeros(0), props, d, 3)
    assert np.allclose(pc_empty, -d * math.sqrt(3))
    assert ref.proxy_closeness(props[0], objects, [1.0, 1.0], -1, props[1:], d, 3) == pytest.approx(pc[0])


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(1, 8), st.integers(1, 15), st.booleans())
def test_vnum_zero_is_the_lowest_pc_with_unit_weights(seed, n_props, n_objects, ownership):
    """docs/design.md §6: −D·√|props| is the lowest value PC can take. True whenever each covered object
    weighs 1 (Equivalent strategy) or 0 (Ownership strategy): Σ w·d·√r < D·√K·VNUM ≤ D·√K·VNUM^1.5."""
    rng = np.random.default_rng(seed)
    props = rng.uniform(0, 2, (n_props, 2))
    objects = rng.uniform(0, 2, (n_objects, 2))
    w = rng.integers(0, 2, n_objects).astype(float) if ownership else np.ones(n_objects)
    d = float(rng.uniform(0.05, 2.0))
    cands = rng.uniform(-0.5, 2.5, (200, 2))
    pc = proxy_closeness(cands, objects, w, props, d, n_props + 1)
    lowest = -d * math.sqrt(n_props + 1)
    assert np.all(pc >= lowest - 1e-12)
    covered = ((np.linalg.norm(cands[:, None] - objects[None], axis=2) < d) * w[None]).sum(axis=1) > 0
    assert np.all(pc[covered] > lowest)
    assert np.all(pc[~covered] == lowest)


@pytest.mark.xfail(strict=True, reason="docs/design.md §6 says −D·√|props| is the lowest PC, but with "
                   "weights below 1 (the §8 Weighted strategy: w1 = 0.5, w2 = 0.2) PC /= VNUM^1.5 "
                   "can go lower: one covered object of weight w gives −d·√r/√w")
def test_vnum_zero_is_the_lowest_pc_with_fractional_weights():
    d, k = 0.5, 5
    objects = np.array([[0.0, 0.0]])
    others = np.array([[0.01 * i, 0.0] for i in range(1, k)])  # 4 props closer to V'
    cand = np.array([[0.45, 0.0]])  # covers V' at 0.45 < D, rank 5
    pc = proxy_closeness(cand, objects, np.array([0.2]), others, d, k)
    assert pc[0] > -d * math.sqrt(k)


# ---- vectorised engine == plain-loop reference -----------------------------------------------------
def _close(engine, reference, atol=1e-9):
    e = np.asarray(engine, dtype=float)
    r = np.asarray(reference, dtype=float).reshape(e.shape)
    inf_e, inf_r = np.isinf(e), np.isinf(r)
    assert np.array_equal(inf_e, inf_r)
    assert np.array_equal(np.sign(e[inf_e]), np.sign(r[inf_r]))
    assert not np.isnan(e).any()
    fin = ~inf_e
    if fin.any():
        atol = np.broadcast_to(atol, e.shape)[fin]
        assert np.all(np.abs(e[fin] - r[fin]) <= atol), np.max(np.abs(e[fin] - r[fin]) - atol)


def _arccos_slack(dec, thresholds) -> np.ndarray:
    """Per candidate, how far θ/θ_T may differ between two correct computations of PN = max(θ/θ_T, …):
    the engine's lengths are np.hypot's, the reference's math.hypot's (a few ulps apart), and θ =
    arccos(cos) amplifies a cosine's ulp by 1/sin θ near 0° and 180° (at most √(2·ulp) rad there)."""
    from pihr.server.engine import gains
    theta, _ = gains(dec.origin_real, dec.origin_virtual, dec.candidates, dec.virtual_target, thresholds.translation_rule)
    ulps = 8 * np.finfo(float).eps
    rad = np.minimum(ulps / np.maximum(np.sin(np.radians(theta)), 1e-300), np.sqrt(2 * ulps))
    return np.degrees(rad) / thresholds.angular_deg


def _same_choice(engine_chosen, engine_imp, ref_chosen, ref_imp, maximise):
    if engine_chosen == ref_chosen:
        return
    # only a tie within rounding may be broken differently
    imp = np.asarray(ref_imp)
    best = imp.max() if maximise else imp.min()
    assert abs(imp[engine_chosen] - best) <= 1e-9, (engine_chosen, ref_chosen)


def _random_weights(rng, n, kind):
    if kind == "uniform":
        return None
    if kind == "ownership":
        w = rng.integers(0, 2, n).astype(float)
        return w
    if kind == "weighted":
        return rng.choice([1.0, 0.5, 0.2, 1.5, 1 / 1.5], n)
    return rng.uniform(0.0, 2.0, n)


scene_params = st.fixed_dictionaries({
    "seed": st.integers(0, 2 ** 32 - 1),
    "n_props": st.integers(1, 8),
    "n_objects": st.integers(1, 15),
    "threshold": st.sampled_from(["T1", "T2", "T3"]),
    "rule": st.sampled_from(["one-sided", "two-sided"]),  # the engine and the reference read g alike
    "weights": st.sampled_from(["uniform", "ownership", "weighted", "random"]),
})


def _random_scene(p, max_size=2.0):
    rng = np.random.default_rng(p["seed"])
    size = rng.uniform(0.6, 2.0, 2) * (max_size / 2.0)
    origin = rng.uniform(-1.0, 1.0, 2)
    table = Table(tuple(size), tuple(origin))
    props = origin + 0.05 + rng.uniform(0.0, 1.0, (p["n_props"], 2)) * (size - 0.1)  # footprints on the table
    objects = origin + rng.uniform(0.0, 1.0, (p["n_objects"], 2)) * size
    return rng, table, props, objects


@settings(max_examples=60, deadline=None)
@given(scene_params, st.booleans(), st.booleans())
def test_selection_matches_reference(p, restrict, hand_at_object):
    rng, table, props, objects = _random_scene(p)
    scene = Scene(table, props, objects)
    t = PRESETS[p["threshold"]].with_rule(p["rule"])
    obj = int(rng.integers(scene.n_objects))
    available = None
    if restrict:
        available = rng.random(scene.n_props) < 0.6
        if not available.any():
            available[int(rng.integers(scene.n_props))] = True
    if hand_at_object:
        hand_r = hand_v = objects[obj]  # a degenerate virtual move (PN may be ∞)
    else:
        hand_r = table.lo + rng.uniform(0, 1, 2) * np.asarray(table.size)
        hand_v = hand_r + rng.normal(0, 0.1, 2)
    w = _random_weights(rng, scene.n_objects, p["weights"])
    dec = PIHR(t).select(scene, obj, hand_r, hand_v, available=available, weights=w)
    r = ref.reference_select(props, objects, obj, hand_r, hand_v, t, available=available, weights=w,
                             d_valid=dec.d_valid, r_region=dec.r_region)
    assert list(dec.candidate_props) == r.candidate_props
    assert dec.fallback == r.fallback
    _close(dec.candidates, r.candidates, 1e-12)
    _close(dec.pc, r.pc)
    _close(dec.pr, r.pr)
    _close(dec.pn, r.pn)
    _close(dec.importance, r.importance)
    _same_choice(dec.chosen, dec.importance, r.chosen, r.importance, maximise=False)
    # the reference's own Algorithms 1 and 2 give the engine's D and R
    assert ref.valid_proxy_distance(props, objects) == pytest.approx(dec.d_valid, abs=1e-9)
    assert abs(ref.reset_region_radius(dec.d_valid, t) - dec.r_region) <= 1e-3


@settings(max_examples=50, deadline=None)
@given(scene_params, st.sampled_from([0.03, 0.05, 0.08]), st.sampled_from(["none", "origin", "rest"]),
       st.booleans())
def test_placement_matches_reference(p, cell, variant, sized):
    _check_placement(p, cell, variant, sized)


@pytest.mark.parametrize("seed", range(8))
def test_placement_matches_reference_fixed_seeds(seed):
    """Hypothesis favours small scenes; these are full-size ones (3 cm cells, hundreds of candidates)."""
    p = {"seed": 1000 + seed, "n_props": 3 + seed % 6, "n_objects": 6 + seed, "threshold": f"T{1 + seed % 3}",
         "weights": ["uniform", "ownership", "weighted", "random"][seed % 4],
         "rule": ["one-sided", "two-sided"][(seed // 2) % 2]}
    _check_placement(p, 0.03, ["none", "origin", "rest"][seed % 3], seed % 2 == 1, max_size=2.5)


def _check_placement(p, cell, variant, sized, max_size=2.0):
    rng, table, props, objects = _random_scene(p, max_size)
    prop_sizes = rng.uniform(0.05, 0.15, p["n_props"]) if sized else None
    scene = Scene(table, props, objects, prop_sizes=prop_sizes)
    t = PRESETS[p["threshold"]].with_rule(p["rule"])
    prop, obj = int(rng.integers(scene.n_props)), int(rng.integers(scene.n_objects))
    target = table.lo + rng.uniform(0, 1, 2) * np.asarray(table.size)
    kw = {}
    if variant == "origin":
        kw = dict(origin_real=props[prop] + rng.normal(0, 0.05, 2), origin_virtual=objects[obj] + rng.normal(0, 0.05, 2))
    rest = table.lo + rng.uniform(0, 1, 2) * np.asarray(table.size) if variant == "rest" else None
    w = _random_weights(rng, scene.n_objects, p["weights"])
    settings_ = EngineSettings(cell=cell).full_grid()  # the reference scores every point of the fixed grid
    dec = PIHR(t, settings_).place(scene, prop, obj, target, weights=w, next_from_virtual=rest, **kw)
    r = ref.reference_place(props, objects, prop, obj, target, kw.get("origin_real"), kw.get("origin_virtual"), t,
                            table_origin=table.origin, table_size=table.size, prop_sizes=prop_sizes, weights=w,
                            next_from_virtual=rest, d_valid=dec.d_valid, r_region=dec.r_region, cell=cell)
    if dec.candidates is None:
        assert r.candidates == [] and dec.fallback in ("nearest_free_location", "table_full")
        return
    assert dec.candidates.shape == (len(r.candidates), 2)
    _close(dec.candidates, r.candidates, 1e-12)  # the same grid, in the same order
    _close(dec.pc, r.pc)
    _close(dec.pr, r.pr)
    slack = _arccos_slack(dec, t)
    _close(dec.pn, r.pn, 1e-9 + slack)
    _close(dec.importance, r.importance, 1e-9 + settings_.weight_pn * slack)
    _same_choice(dec.chosen, dec.importance, r.chosen, r.importance, maximise=True)
    assert np.allclose(dec.location, r.candidates[dec.chosen], atol=1e-12)


def test_placement_matches_reference_on_the_paper_scene():
    """One fixed, candidate-rich case (scene-U-like: 10 objects, 5 props, T2) with the reference's
    own D and R, as the benchmark runs it."""
    rng = np.random.default_rng(2)
    props = rng.uniform(0.1, 1.9, (5, 2))
    objects = rng.uniform(0.0, 2.0, (10, 2))
    scene = Scene(Table(), props, objects)
    target = np.array([1.0, 1.0])
    dec = PIHR(T2, EngineSettings().full_grid()).place(scene, 0, 0, target)  # the reference: every point, 3 cm
    r = ref.reference_place(props, objects, 0, 0, target, None, None, T2)
    assert r.d_valid == pytest.approx(dec.d_valid, abs=1e-12)
    assert abs(r.r_region - dec.r_region) <= 1e-3
    assert len(r.candidates) == len(dec.candidates) > 300
    _close(dec.pc, r.pc)
    _close(dec.pn, r.pn)
    assert dec.chosen == r.chosen
    cands, pc, pr, pn, imp, chosen = r  # the unpacking API the benchmark uses
    assert chosen == r.chosen and len(cands) == len(pc) == len(pr) == len(pn) == len(imp)
